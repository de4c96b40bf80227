"""The typed configuration of :func:`hvnet.data.synth.scenes.synthesize` (``hvnet synth``).

:class:`SynthConfig` mirrors ``configs/synth.yaml`` key for key (``poses``,
``sequence_cfg``, ``background``, ``distractors``, ``noise`` and ``camera`` are nested
dataclasses).  The YAML is the one place for defaults: no field here has one.
:meth:`SynthConfig.from_mapping` builds the tree from a mapping with exactly the YAML's
keys (a Hydra ``DictConfig`` or a plain dict), rejecting unknown and missing keys by
their dotted names; every dataclass validates its values on construction (ValueError
naming the key, e.g. ``poses.euler_deg.roll``).  :func:`synth_config` composes the
packaged YAML with ``key=value`` overrides and converts it.

Also here: :data:`LIGHTING_PRESETS`, the presets the ``lighting`` key names.

numpy only (Hydra / OmegaConf only through :func:`hvnet.common.config.load_config`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import get_type_hints

import numpy as np

from hvnet.common.checks import check_int, dataclass_from_mapping
from hvnet.common.config import load_config
from hvnet.common.plain import to_plain
from hvnet.data.io.mesh import UNITS_MM
from hvnet.data.render import BACKEND_NAMES
from hvnet.data.synth.backgrounds import PROCEDURAL_KINDS
from hvnet.geometry import LINEMOD_K
from hvnet.pose import Symmetries

__all__ = [
    "LIGHTING_PRESETS",
    "EulerRanges",
    "PoseConfig",
    "POSE_FILE_SUFFIXES",
    "SymmetryConfig",
    "SequenceConfig",
    "BackgroundConfig",
    "DistractorConfig",
    "NoiseConfig",
    "CameraConfig",
    "SynthConfig",
    "synth_config",
    "LINEMOD_SIZE",
    "scale_camera",
]

#: The image size LINEMOD's camera (:data:`hvnet.geometry.LINEMOD_K`, ``configs/synth.yaml``'s
#: ``camera``) is calibrated for.
LINEMOD_SIZE = (640, 480)

#: name → light and post-processing parameters (the ``lighting`` key; ``random`` draws one
#: per image).  The L–V paper (Sensors 2021) §4.1 tests beacon extraction under weak,
#: normal and strong light; the HVNet paper (Information 2022) §4 lights the docking ring
#: with a 2000 W halogen lamp among reflective wrapping material.
LIGHTING_PRESETS = {
    "normal": dict(
        ambient=0.35,
        diffuse=0.65,
        specular=0.25,
        shininess=32.0,
        gain=(0.9, 1.1),
        gamma=1.0,
        noise=2.0,
        glare=False,
        backgrounds=None,
    ),
    "weak": dict(
        ambient=0.25,
        diffuse=0.45,
        specular=0.1,
        shininess=16.0,
        gain=(0.3, 0.5),
        gamma=1.0,
        noise=4.0,
        glare=False,
        backgrounds=None,
    ),
    "strong": dict(
        ambient=0.45,
        diffuse=0.9,
        specular=0.6,
        shininess=48.0,
        gain=(1.3, 1.7),
        gamma=1.0,
        noise=2.0,
        glare=False,
        backgrounds=None,
    ),
    "halogen": dict(
        ambient=0.12,
        diffuse=1.1,
        specular=1.6,
        shininess=80.0,
        gain=(1.2, 1.6),
        gamma=1.1,
        noise=3.0,
        glare=True,
        backgrounds=("foil", "dark"),
    ),
}

_POSE_MODES = ("sphere", "euler", "uniform", "list")
#: The suffixes a ``poses.file`` may have: JSON (a list of poses, BOP ``scene_gt.json``) or NPZ (``R``, ``t``).
POSE_FILE_SUFFIXES = (".json", ".npz")
_BACKGROUND_MODES = ("procedural", "folder", "none")


# --------------------------------------------------------------------------- value checks


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def _number(value, name: str, minimum: float | None = None, maximum: float | None = None) -> float:
    """A finite real number (not a bool) within [minimum, maximum]."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {value!r}")
    if maximum is not None and v > maximum:
        raise ValueError(f"{name}: must be <= {maximum}, got {value!r}")
    return v


def _numbers(value, n: int, name: str) -> tuple[float, ...]:
    """``n`` finite numbers as a tuple of floats."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or len(value) != n:
        raise ValueError(f"{name}: expected a list of {n} numbers, got {value!r}")
    return tuple(_number(v, f"{name}[{i}]") for i, v in enumerate(value))


def _range(value, name: str, minimum: float | None = None) -> tuple[float, float]:
    """``[low, high]`` with ``low <= high`` (and ``low >= minimum``)."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ValueError(f"{name}: expected [low, high] with low <= high, got {value!r}")
    lo, hi = (_number(v, name, minimum) for v in value)
    if not lo <= hi:
        raise ValueError(f"{name}: expected [low, high] with low <= high, got {value!r}")
    return lo, hi


def _choice(value, name: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {' | '.join(choices)}, got {value!r}")
    return str(value)


def _bool(value, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: expected true or false, got {value!r}")
    return bool(value)


def _text(value, name: str, optional: bool = False) -> str | None:
    if value is None and optional:
        return None
    if isinstance(value, Path):
        value = str(value)
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name}: expected a non-empty string{' or null' if optional else ''}, got {value!r}")
    return value


def scale_camera(camera: Mapping, width: int, height: int, size: tuple[int, int] = LINEMOD_SIZE) -> dict:
    """``{fx, fy, cx, cy}`` of ``camera`` (given for a ``size`` = (W, H) image) scaled to
    ``width`` × ``height`` (pixel centres stay pixel centres: c' = (c + 0.5)·s − 0.5);
    unchanged when the sizes are equal."""
    fx, fy, cx, cy = (float(camera[k]) for k in ("fx", "fy", "cx", "cy"))
    if (int(width), int(height)) == tuple(size):
        return {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    sx, sy = width / size[0], height / size[1]
    return {"fx": fx * sx, "fy": fy * sy, "cx": (cx + 0.5) * sx - 0.5, "cy": (cy + 0.5) * sy - 0.5}


def _dist_coeffs(value) -> tuple | None:
    """``dist_coeffs``: null, or OpenCV's 4, 5, 8, 12 or 14 lens coefficients as floats."""
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) not in (4, 5, 8, 12, 14):
        raise ValueError(
            f"dist_coeffs: expected null or OpenCV's 4, 5, 8, 12 or 14 lens coefficients (k1 k2 p1 p2 [k3 ...]), "
            f"got {value!r}"
        )
    return tuple(_number(v, "dist_coeffs") for v in value)


def _is_linemod(camera: CameraConfig) -> bool:
    return bool(np.array_equal(camera.matrix(), LINEMOD_K))


# --------------------------------------------------------------------------- the config tree


@dataclass(frozen=True)
class EulerRanges:
    """``poses.euler_deg``: ``[low, high]`` degrees of ``R = Rz(roll)·Ry(yaw)·Rx(pitch)``."""

    pitch: tuple[float, float]
    yaw: tuple[float, float]
    roll: tuple[float, float]

    def __post_init__(self) -> None:
        for key in ("pitch", "yaw", "roll"):
            _set(self, key, _range(getattr(self, key), f"poses.euler_deg.{key}"))


@dataclass(frozen=True)
class PoseConfig:
    """``poses``: how each image's object poses are drawn (``configs/synth.yaml`` explains each key).

    mode: ``sphere`` (view sphere about ``view_axis``: ``azimuth_deg``, ``elevation_deg``,
    ``inplane_deg``), ``euler`` (an approach corridor, ``euler_deg``), ``uniform`` (the full
    view sphere: rotations uniform over SO(3), a tumbling target) or ``list`` (the poses of
    ``file``, as given).  distance_mm: ``[near, far]`` mm or None (from ``image_fraction`` of the
    width and the object's diameter).  center_jitter: image-position jitter, fraction of half
    the image size.  file: required with ``list`` (a given file is used in any mode): a JSON
    list of ``{"R_m2c": 9 numbers, "t_m2c": 3 numbers (mm)}``, a BOP ``scene_gt.json`` (its
    first instance per image, images in id order) or an NPZ with ``R`` (N, 3, 3) and ``t``
    (N, 3) mm; one image each.
    """

    mode: str
    euler_deg: EulerRanges
    view_axis: tuple[float, float, float]
    azimuth_deg: tuple[float, float]
    elevation_deg: tuple[float, float]
    inplane_deg: tuple[float, float]
    distance_mm: tuple[float, float] | None
    image_fraction: tuple[float, float]
    center_jitter: float
    file: str | None

    def __post_init__(self) -> None:
        _set(self, "mode", _choice(self.mode, "poses.mode", _POSE_MODES))
        if not isinstance(self.euler_deg, EulerRanges):
            raise ValueError(f"poses.euler_deg: expected an EulerRanges, got {type(self.euler_deg).__name__}")
        axis = _numbers(self.view_axis, 3, "poses.view_axis")
        if not any(axis):
            raise ValueError("poses.view_axis: must be non-zero")
        _set(self, "view_axis", axis)
        for key in ("azimuth_deg", "elevation_deg", "inplane_deg"):
            _set(self, key, _range(getattr(self, key), f"poses.{key}"))
        # An empty value (null, []) means "from image_fraction", as the YAML says.
        distance = _range(self.distance_mm, "poses.distance_mm", 0.0) if self.distance_mm else None
        if distance is not None and distance[0] <= 0:
            raise ValueError(f"poses.distance_mm: the near distance must be > 0 mm, got {self.distance_mm!r}")
        _set(self, "distance_mm", distance)
        lo, hi = _range(self.image_fraction, "poses.image_fraction", 0.0)
        if lo <= 0:
            raise ValueError(f"poses.image_fraction: must be > 0, got {self.image_fraction!r}")
        _set(self, "image_fraction", (lo, hi))
        _set(self, "center_jitter", _number(self.center_jitter, "poses.center_jitter", 0.0))
        _set(self, "file", _text(self.file, "poses.file", optional=True))
        if self.mode == "list" and self.file is None:
            raise ValueError("poses.file: required with poses.mode=list (a JSON list of poses, scene_gt.json or .npz)")
        if self.file is not None and Path(self.file).suffix.lower() not in POSE_FILE_SUFFIXES:
            raise ValueError(
                f"poses.file: expected a {' or '.join(POSE_FILE_SUFFIXES)} file (poses list, scene_gt.json, "
                f"npz with R and t), got {self.file!r}"
            )


@dataclass(frozen=True)
class SymmetryConfig:
    """``symmetries``: the object's declared symmetries in BOP's ``models_info.json`` form,
    written into the dataset's ``models_info.json`` (they replace a built-in object's own).

    discrete: 4 × 4 row-major transforms, 16 numbers each (translation mm), the identity implied.
    continuous: ``{axis: [x, y, z], offset: [x, y, z] mm}`` each.  Both empty: none declared."""

    discrete: tuple
    continuous: tuple

    def __post_init__(self) -> None:
        for key in ("discrete", "continuous"):
            value = getattr(self, key)
            if value is None:
                value = ()
            if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
                raise ValueError(f"symmetries.{key}: expected a list, got {value!r}")
            _set(self, key, tuple(value))
        self.models_info()  # the one validator of BOP's fields

    @property
    def declared(self) -> bool:
        return bool(self.discrete or self.continuous)

    def models_info(self) -> dict:
        """The BOP fields (only the declared ones), validated: ``ValueError`` naming the entry."""
        sym = Symmetries.from_lists(self.discrete, self.continuous, "symmetries.discrete", "symmetries.continuous")
        return sym.to_models_info()


@dataclass(frozen=True)
class SequenceConfig:
    """``sequence_cfg``: the HVNet paper's (Information 2022) §4.2 approach: ``steps``
    positions ``step_mm`` apart along the camera's Z from ``start_t_mm`` (mm), the
    object at Euler angles ``euler_deg`` (pitch, yaw, roll; ``R = Rz·Ry·Rx``)."""

    steps: int
    step_mm: float
    start_t_mm: tuple[float, float, float]
    euler_deg: tuple[float, float, float]

    def __post_init__(self) -> None:
        _set(self, "steps", check_int(self.steps, "sequence_cfg.steps", 1))
        _set(self, "step_mm", _number(self.step_mm, "sequence_cfg.step_mm"))
        _set(self, "start_t_mm", _numbers(self.start_t_mm, 3, "sequence_cfg.start_t_mm"))
        _set(self, "euler_deg", _numbers(self.euler_deg, 3, "sequence_cfg.euler_deg"))


@dataclass(frozen=True)
class BackgroundConfig:
    """``background``: mode ``procedural`` (``kinds``: a subset of
    :data:`~hvnet.data.synth.backgrounds.PROCEDURAL_KINDS`, None: all), ``folder`` (crops of the
    images in ``folder``) or ``none`` (black)."""

    mode: str
    folder: str | None
    kinds: tuple[str, ...] | None

    def __post_init__(self) -> None:
        _set(self, "mode", _choice(self.mode, "background.mode", _BACKGROUND_MODES))
        _set(self, "folder", _text(self.folder, "background.folder", optional=self.mode != "folder"))
        if self.kinds is not None:
            if isinstance(self.kinds, str) or not isinstance(self.kinds, Sequence) or not self.kinds:
                raise ValueError(f"background.kinds: expected a non-empty list or null, got {self.kinds!r}")
            unknown = [k for k in self.kinds if k not in PROCEDURAL_KINDS]
            if unknown:
                raise ValueError(
                    f"background.kinds: unknown background kind(s) {unknown}; choose from {sorted(PROCEDURAL_KINDS)}"
                )
            _set(self, "kinds", tuple(str(k) for k in self.kinds))


@dataclass(frozen=True)
class DistractorConfig:
    """``distractors``: ``count`` [low, high] random primitives per image (unannotated),
    ``size`` [low, high] × the object's diameter, ``occluder_prob`` the probability of one
    primitive between the camera and an object.  ``meshes``: mesh files (the run's ``units``)
    drawn instead of the primitives, one per distractor at its own size and colours (e.g. the
    other objects of a BOP dataset's ``models/``: a cluttered table top rather than flat shapes);
    empty: primitives.  The occluder stays a primitive."""

    count: tuple[int, int]
    size: tuple[float, float]
    occluder_prob: float
    meshes: tuple[str, ...]

    def __post_init__(self) -> None:
        c = self.count
        if isinstance(c, (str, bytes)) or not isinstance(c, Sequence) or len(c) != 2:
            raise ValueError(f"distractors.count: expected [low, high] integers, got {c!r}")
        lo, hi = (check_int(v, "distractors.count", 0) for v in c)
        if lo > hi:
            raise ValueError(f"distractors.count: expected [low, high] with low <= high, got {c!r}")
        _set(self, "count", (lo, hi))
        _set(self, "size", _range(self.size, "distractors.size", 0.0))
        _set(self, "occluder_prob", _number(self.occluder_prob, "distractors.occluder_prob", 0.0, 1.0))
        m = self.meshes
        if isinstance(m, (str, bytes, Mapping)) or not isinstance(m, Sequence):
            raise ValueError(f"distractors.meshes: expected a list of mesh files (empty: primitives), got {m!r}")
        _set(self, "meshes", tuple(_text(v, f"distractors.meshes[{i}]") for i, v in enumerate(m)))


@dataclass(frozen=True)
class NoiseConfig:
    """``noise``: read noise ``scale`` × the lighting preset's σ, ``shot`` noise, blur
    (``blur_prob``, ``blur_sigma_max`` px, ``motion_px_max`` px), depth noise
    (``depth_sigma_at_1m`` mm, growing with z²) and ``depth_dropout`` (a fraction)."""

    scale: float
    shot: float
    blur_prob: float
    blur_sigma_max: float
    motion_px_max: float
    depth_sigma_at_1m: float
    depth_dropout: float

    def __post_init__(self) -> None:
        for key in ("scale", "shot", "blur_sigma_max", "motion_px_max", "depth_sigma_at_1m"):
            _set(self, key, _number(getattr(self, key), f"noise.{key}", 0.0))
        for key in ("blur_prob", "depth_dropout"):
            _set(self, key, _number(getattr(self, key), f"noise.{key}", 0.0, 1.0))


@dataclass(frozen=True)
class CameraConfig:
    """``camera``: pinhole intrinsics (px) for the ``width`` × ``height`` image."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for key in ("fx", "fy"):
            v = _number(getattr(self, key), f"camera.{key}")
            if v <= 0:
                raise ValueError(f"camera.{key}: must be > 0, got {v}")
            _set(self, key, v)
        for key in ("cx", "cy"):
            _set(self, key, _number(getattr(self, key), f"camera.{key}"))

    def matrix(self) -> np.ndarray:
        """K (3, 3) float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SynthConfig:
    """Everything :func:`~hvnet.data.synth.scenes.synthesize` needs (``configs/synth.yaml``, key for key).

    object: built-in names or mesh files (PLY, OBJ, STL, glTF / GLB; obj ids 1, 2, … in order
    in a new dataset; ``from_mapping`` accepts one name).  units: the length unit of the mesh
    files (``mm`` | ``cm`` | ``m`` | ``inch``; the built-in objects are mm).  num_images: ignored with ``sequence`` (its
    ``steps``) or a ``poses.file`` (its length).  out_dir: the dataset root (what may
    be there: :mod:`hvnet.data.synth.output`).  append: add the images to the scene of
    an existing hvnet synth dataset instead of refusing it.  overwrite: replace the images
    the scene holds instead of refusing them (not with ``append``).  split, scene_id: the scene
    folder ``{split}/{scene_id:06d}``.  seed: image i draws from ``Generator([seed, i])``.
    workers: processes (0: one per core).  progress: a progress bar.  render_backend:
    ``auto`` | ``egl`` | ``numpy``.  width, height: px.  camera: the intrinsics for that
    size; LINEMOD's (:data:`~hvnet.geometry.LINEMOD_K`, the YAML's default) with another
    size than its 640 × 480 is scaled to the size (:func:`scale_camera`); a principal point
    outside the image is an error of :meth:`check_camera`.  dist_coeffs: null, or OpenCV's lens distortion
    (k1 k2 p1 p2 [k3 …]; 4, 5, 8, 12 or 14 numbers): the images are rendered through that lens (pinhole, then
    warped; masks nearest) and scene_camera.json records it as ``dist_coeffs``.
    depth_scale: mm per depth-PNG unit, or ``auto``: per
    image the smallest of 0.1, 0.2, 0.5, 1, 2, … that holds its depth
    (:func:`~hvnet.data.io.bop_writer.depth_scale_for`), recorded in ``scene_camera.json``.
    sequence: the HVNet paper's approach sequence (``sequence_cfg``) instead of ``poses``.
    lighting: a :data:`LIGHTING_PRESETS` name or ``random``.  symmetries: the object's declared
    symmetries (:class:`SymmetryConfig`; declared ones need exactly one ``object``).
    """

    object: tuple[str, ...]
    units: str
    num_images: int
    out_dir: str
    append: bool
    overwrite: bool
    split: str
    scene_id: int
    seed: int
    workers: int
    progress: bool
    render_backend: str
    width: int
    height: int
    camera: CameraConfig
    dist_coeffs: tuple | None
    depth_scale: float | str
    poses: PoseConfig
    sequence: bool
    sequence_cfg: SequenceConfig
    background: BackgroundConfig
    lighting: str
    distractors: DistractorConfig
    noise: NoiseConfig
    symmetries: SymmetryConfig

    def __post_init__(self) -> None:
        names = [self.object] if isinstance(self.object, (str, Path)) else self.object
        if not isinstance(names, Sequence) or not names:
            raise ValueError(f"object: expected a name, a mesh file or a non-empty list of them, got {self.object!r}")
        _set(self, "object", tuple(_text(n, f"object[{i}]") for i, n in enumerate(names)))
        _set(self, "units", _choice(self.units, "units", tuple(UNITS_MM)))
        _set(self, "num_images", check_int(self.num_images, "num_images", 1))
        _set(self, "out_dir", _text(self.out_dir, "out_dir"))
        _set(self, "append", _bool(self.append, "append"))
        _set(self, "overwrite", _bool(self.overwrite, "overwrite"))
        if self.append and self.overwrite:
            raise ValueError(
                "append, overwrite: give one of them (append=true adds images after the scene's, "
                "overwrite=true replaces them)"
            )
        _set(self, "split", _text(self.split, "split"))
        _set(self, "scene_id", check_int(self.scene_id, "scene_id", 0))
        _set(self, "seed", check_int(self.seed, "seed", 0))
        _set(self, "workers", check_int(self.workers, "workers", 0))
        _set(self, "progress", _bool(self.progress, "progress"))
        _set(self, "render_backend", _choice(self.render_backend, "render_backend", BACKEND_NAMES))
        _set(self, "width", check_int(self.width, "width", 1))
        _set(self, "height", check_int(self.height, "height", 1))
        if self.depth_scale != "auto":
            depth_scale = _number(self.depth_scale, "depth_scale")
            if depth_scale <= 0:
                raise ValueError(f"depth_scale: must be > 0 (mm per unit) or auto, got {depth_scale}")
            _set(self, "depth_scale", depth_scale)
        _set(self, "sequence", _bool(self.sequence, "sequence"))
        _set(self, "lighting", _choice(self.lighting, "lighting", (*LIGHTING_PRESETS, "random")))
        for key, cls in _nested_types(SynthConfig).items():
            if not isinstance(getattr(self, key), cls):
                raise ValueError(f"{key}: expected a {cls.__name__}, got {type(getattr(self, key)).__name__}")
        if self.symmetries.declared and len(self.object) != 1:
            raise ValueError(
                f"symmetries: declared for one object, got {len(self.object)} objects; synthesize them one at a "
                "time (append=true adds the next object to the dataset)"
            )
        self._fit_camera()
        _set(self, "dist_coeffs", _dist_coeffs(self.dist_coeffs))

    def _fit_camera(self) -> None:
        """LINEMOD's camera (the YAML's default) scaled to another image size."""
        if _is_linemod(self.camera) and (self.width, self.height) != LINEMOD_SIZE:
            _set(self, "camera", CameraConfig(**scale_camera(vars(self.camera), self.width, self.height)))

    def check_camera(self) -> None:
        """ValueError when the camera's principal point lies outside the ``width`` × ``height``
        image (checked by :func:`~hvnet.data.synth.scenes.synthesize`, so that a config can be
        built and then given a principal point)."""
        c = self.camera
        if not (-0.5 <= c.cx <= self.width - 0.5 and -0.5 <= c.cy <= self.height - 0.5):
            raise ValueError(
                f"camera: the principal point ({c.cx:g}, {c.cy:g}) lies outside the "
                f"{self.width}x{self.height} image; give a camera for this size (or leave camera "
                f"at its LINEMOD default: it is scaled to width x height)"
            )

    @classmethod
    def from_mapping(cls, mapping) -> SynthConfig:
        """The config tree of a mapping with exactly ``configs/synth.yaml``'s keys (a
        ``DictConfig``, resolved, or nested dicts); ValueError naming unknown or missing
        keys (``poses.mode``) and bad values."""
        return dataclass_from_mapping(cls, to_plain(mapping, "synth"), "synth", source="configs/synth.yaml")


def _nested_types(cls) -> dict[str, type]:
    """field name → dataclass type of ``cls``'s nested-config fields."""
    hints = get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls) if is_dataclass(hints[f.name])}


def synth_config(overrides: Sequence[str] = ()) -> SynthConfig:
    """The packaged ``configs/synth.yaml`` with ``key=value`` overrides, as a :class:`SynthConfig`
    (give ``out_dir=...``: the YAML's default names the Hydra run folder)."""
    return SynthConfig.from_mapping(load_config("synth", overrides))
