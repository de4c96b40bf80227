"""What an hvnet ``.onnx`` file says about itself (ONNX ``metadata_props``), numpy only.

``hvnet export`` writes, and :func:`read_metadata` reads, these string entries
(JSON where the value is structured), so the onboard side needs nothing but the
file (docs/ARCHITECTURE.md §4.10):

=====================  ======================================================================
key                    value
=====================  ======================================================================
``hvnet_format``       ``"hvnet-onnx"``; ``hvnet_format_version``: :data:`FORMAT_VERSION`
``hvnet_version``      the package version that exported it
``model_name``         the checkpoint's network class (``"HVNet"``, ``"PVNet"``, …), for people
``variant``            the output contract (:mod:`hvnet.pose.contract`): ``"keypoints"``: the graph
                       votes (HVNet: Hough, HVNet paper) and outputs keypoints; ``"vector_field"``:
                       mask + vectors (PVNet, HVNet's stage 1), the runtime runs RANSAC voting in
                       numpy.  Older files say ``"hvnet"`` / ``"pvnet"``: read as those two
``precision``          ``"fp32"`` | ``"int8"`` (QDQ) | ``"fp16"`` (network; voting fp32)
``num_keypoints``      K the model was trained with
``keypoints_3d``       JSON (K, 3) mm, model frame, centre last
``obj_id``             BOP object id; ``object_name``, ``diameter_mm``, ``symmetric``
                       (``"true"``/``"false"``: ADD-S vs ADD)
``bbox_3d``            JSON ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` mm (model frame), for
                       overlays; ``bbox_3d_source``: ``"mesh"`` or ``"keypoints"``
``input_size``         JSON ``[H, W]`` the training input size (the graph takes any H, W)
``input_format``       ``"uint8"``: RGB 0–255, normalisation inside the graph; ``"float32"``:
                       RGB in [0, 1], normalisation inside the graph
``normalize``          JSON ``{"mean": [3], "std": [3]}`` applied after /255
``output_stride``      the backbone's; ``min_size``: the smallest H, W the runtime accepts
``camera_K``           JSON (3, 3) training camera, or ``null``
``camera_size``        JSON ``[H, W]`` the image size ``camera_K`` belongs to, or ``null`` (older
                       files: :func:`camera_image_size` infers it from ``input_size`` when the
                       training input was the whole frame)
``voting``             JSON keyword arguments of the voting (a vector field: :class:`~hvnet.pose.RansacParams` fields)
``pnp``                the PnP variant the file recommends (a name of :data:`hvnet.pose.PNP_VARIANTS`): the
                       runtime's default for the file; absent (older files): ``"weighted"``
``keypoint_sigma_px``  JSON K numbers > 0: each keypoint's error spread σ_k in the network input's pixels,
                       measured on the checkpoint's validation samples (the weights of a ``calibrated`` PnP,
                       ``"ransac_weighted"``, ``"ransac_weighted_mask"``); absent: no calibration (those variants are
                       refused)
``outputs``            JSON list of the graph's output names
``config``             JSON training config; ``metrics``: JSON validation metrics at save time
``export``             JSON export settings (opset, source checkpoint + sha256, date, …)
``parity``             JSON summary of the parity check run at export time
``zoom``               zoom-in models only (format version 2): JSON ``{"size": S, "padding": p}``, the
                       crop of the object's box the keypoint graph (input ``image``, S×S) sees
                       (:mod:`hvnet.geometry.zoom`), + ``"roll_axis": [x, y, z]`` for roll
                       normalisation (a second pass on the turned crop; a runtime that does not
                       know the key runs the first pass only); absent or ``null``: a whole-frame model
``localizer``          zoom-in models: JSON ``{"input_size": [h, w], "channels", "threshold",
                       "min_pixels", "input": "frame", "output": "loc_logits"}``: pass 1, the graph's
                       second input takes the frame resized to (h, w) (``cv2.INTER_AREA``), its
                       output is the object's logits at (h, w) (:mod:`hvnet.pose.localize`)
``track_points_3d``    zoom-in models: JSON (N, 3) mm model points whose projection's box is the
                       next frame's box while tracking; ``track_points_source``: ``"mesh"``
                       (farthest-point samples of its vertices), ``"bbox_3d"`` (the box corners)
=====================  ======================================================================

A zoom-in file is written with ``hvnet_format_version`` :data:`FORMAT_VERSION` (2), so a
runtime that predates the zoom-in refuses it by its version; whole-frame files keep
:data:`WHOLE_FRAME_FORMAT_VERSION` (1).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hvnet.common.plain import to_plain
from hvnet.geometry.zoom import Zoom
from hvnet.pose.contract import LEGACY_NAMES, OUTPUT_CONTRACTS, output_contract
from hvnet.pose.object import ObjectInfo
from hvnet.pose.postprocess import DEFAULT_PNP_VARIANT, check_keypoint_sigma, recommended_pnp, require_calibration
from hvnet.runtime.session import open_session

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "REQUIRED_KEYS",
    "WHOLE_FRAME_FORMAT_VERSION",
    "ModelInfo",
    "ZoomInfo",
    "LocalizerInfo",
    "camera_image_size",
    "encode_metadata",
    "parse_metadata",
    "read_metadata",
]

FORMAT = "hvnet-onnx"
#: The newest format this runtime reads (2: zoom-in files); whole-frame files are written as 1.
FORMAT_VERSION = 2
WHOLE_FRAME_FORMAT_VERSION = 1
REQUIRED_KEYS = (
    "hvnet_format",
    "hvnet_format_version",
    "model_name",
    "variant",
    "precision",
    "num_keypoints",
    "keypoints_3d",
    "obj_id",
    "diameter_mm",
    "symmetric",
    "input_size",
    "input_format",
    "normalize",
    "outputs",
)
_JSON_KEYS = (
    "keypoints_3d",
    "bbox_3d",
    "input_size",
    "normalize",
    "camera_K",
    "camera_size",
    "voting",
    "keypoint_sigma_px",
    "outputs",
    "config",
    "metrics",
    "export",
    "parity",
    "zoom",
    "localizer",
    "track_points_3d",
)
#: The ``variant`` values (:data:`hvnet.pose.OUTPUT_CONTRACTS`; the older names of
#: :data:`hvnet.pose.LEGACY_NAMES` are read as them).
VARIANTS = OUTPUT_CONTRACTS
INPUT_FORMATS = ("uint8", "float32")


#: A zoom-in model's crop, localiser size and tracking points: THE zoom type, :class:`hvnet.geometry.zoom.Zoom`
#: (the name the runtime has always used).
ZoomInfo = Zoom


@dataclass(frozen=True)
class LocalizerInfo:
    """A zoom-in model's pass 1: the frame resized to ``input_size`` (h, w) goes to the graph input
    ``input``, whose output ``output`` holds the object's logits at (h, w); the box is the best
    component of probability ≥ ``threshold`` with ≥ ``min_pixels`` pixels
    (:func:`hvnet.pose.localize.localize_frame`)."""

    input_size: tuple[int, int]
    threshold: float
    min_pixels: int
    input: str = "frame"
    output: str = "loc_logits"


@dataclass(frozen=True)
class ModelInfo:
    """The parsed metadata of an exported model (module docstring)."""

    model_name: str
    variant: str  # the output contract: "keypoints" | "vector_field" (older files' names mapped)
    precision: str
    keypoints_3d: np.ndarray  # (K, 3) mm
    obj_id: int
    object_name: str
    diameter_mm: float
    symmetric: bool
    input_size: tuple[int, int]
    input_format: str
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    outputs: tuple[str, ...]
    output_stride: int = 8
    min_size: int = 16
    camera_K: np.ndarray | None = None
    camera_size: tuple[int, int] | None = None  # (H, W) of camera_K's images, when recorded
    bbox_3d: np.ndarray | None = None  # (2, 3) mm
    bbox_3d_source: str = ""
    voting: dict = field(default_factory=dict)
    pnp: str = DEFAULT_PNP_VARIANT  # the PnP variant the file recommends (the runtime's default for it)
    keypoint_sigma_px: tuple[float, ...] | None = None  # per-keypoint error spread, network px (calibrated PnP)
    hvnet_version: str = ""
    zoom: Zoom | None = None  # a zoom-in model (pass 2 on S×S crops, its localiser size, tracking points)
    localizer: LocalizerInfo | None = None  # a zoom-in model's pass 1 in the file (threshold, input, output)
    raw: dict = field(default_factory=dict)  # every entry, decoded

    @property
    def track_points_3d(self) -> np.ndarray | None:
        """(N, 3) mm, the tracking box's model points (the zoom's), None: none stored."""
        return None if self.zoom is None else self.zoom.track_points

    @property
    def surface_points_3d(self) -> np.ndarray | None:
        """(N, 3) mm model points spread over the object's surface — the tracking points when a mesh gave them
        (metadata ``track_points_source`` ``"mesh"``) — the model points of the mask fit
        (:mod:`hvnet.geometry.maskfit`); None: none stored, or the 3D box's corners."""
        if self.track_points_3d is None or self.raw.get("track_points_source") != "mesh":
            return None
        return self.track_points_3d

    @property
    def is_zoom(self) -> bool:
        """A zoom-in model: the frame goes through the localiser, the keypoint graph sees crops."""
        return self.zoom is not None

    @property
    def num_keypoints(self) -> int:
        return int(self.keypoints_3d.shape[0])

    @property
    def object(self) -> ObjectInfo:
        """The exported object as the one object type (``obj_id``, ``object_name``,
        ``diameter_mm``, ``symmetric``, ``keypoints_3d``, ``bbox_3d``; no model points)."""
        return ObjectInfo(
            obj_id=self.obj_id,
            name=self.object_name,
            diameter_mm=self.diameter_mm,
            symmetric=self.symmetric,
            keypoints_3d=self.keypoints_3d,
            bbox_3d=self.bbox_3d,
        )


def encode_metadata(entries: dict) -> dict[str, str]:
    """Values → metadata strings: JSON for the structured keys, ``"true"``/``"false"`` for bools."""
    out = {}
    for key, value in entries.items():
        if key in _JSON_KEYS:
            out[key] = json.dumps(to_plain(value, where=key))
        elif isinstance(value, bool):
            out[key] = "true" if value else "false"
        else:
            out[key] = str(value)
    return out


def parse_metadata(props: dict[str, str], where: str = "model") -> ModelInfo:
    """``{key: string}`` (an ONNX file's metadata_props) → :class:`ModelInfo`.

    Raises ``ValueError`` naming ``where`` and the missing / malformed entry."""
    missing = [k for k in REQUIRED_KEYS if k not in props]
    if missing:
        raise ValueError(f"{where}: lacks the metadata {missing} (not an `hvnet export` file, or an older one)")
    if props["hvnet_format"] != FORMAT:
        raise ValueError(f"{where}: metadata hvnet_format is {props['hvnet_format']!r}, expected {FORMAT!r}")
    try:
        version = int(props["hvnet_format_version"])
    except ValueError:
        raise ValueError(f"{where}: hvnet_format_version {props['hvnet_format_version']!r} is not an integer") from None
    if version > FORMAT_VERSION:
        raise ValueError(f"{where}: hvnet_format_version {version}; this runtime reads ≤ {FORMAT_VERSION}")
    raw = {}
    for key, text in props.items():
        if key in _JSON_KEYS:
            try:
                raw[key] = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{where}: metadata {key!r} is not valid JSON ({exc})") from None
        else:
            raw[key] = text
    kp = np.asarray(raw["keypoints_3d"], dtype=np.float64)
    k = int(raw["num_keypoints"])
    if kp.ndim != 2 or kp.shape != (k, 3) or not np.all(np.isfinite(kp)):
        raise ValueError(f"{where}: keypoints_3d must be finite ({k}, 3) mm, got shape {kp.shape}")
    if raw["variant"] not in (*VARIANTS, *LEGACY_NAMES):
        raise ValueError(f"{where}: variant {raw['variant']!r} is not one of {VARIANTS} (or {tuple(LEGACY_NAMES)})")
    if raw["input_format"] not in INPUT_FORMATS:
        raise ValueError(f"{where}: input_format {raw['input_format']!r} is not one of {INPUT_FORMATS}")
    norm = raw["normalize"]
    mean, std = tuple(float(v) for v in norm["mean"]), tuple(float(v) for v in norm["std"])
    if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
        raise ValueError(f"{where}: normalize needs 3 means and 3 positive stds, got {norm}")
    cam = raw.get("camera_K")
    cam_size = raw.get("camera_size")
    if cam_size is not None and (len(cam_size) != 2 or min(int(v) for v in cam_size) < 1):
        raise ValueError(f"{where}: camera_size must be [H, W] px, got {cam_size}")
    bbox = raw.get("bbox_3d")
    pnp = recommended_pnp(raw.get("pnp"), f"{where}: metadata pnp")  # absent (files written before it): weighted
    sigma = raw.get("keypoint_sigma_px")
    sigma = None if sigma is None else check_keypoint_sigma(sigma, k, f"{where}: metadata keypoint_sigma_px")
    require_calibration(pnp, sigma, f"{where}: metadata pnp", "the file (metadata keypoint_sigma_px)", "re-export it")
    zoom, loc = _zoom_entries(raw, where)
    return ModelInfo(
        model_name=raw["model_name"],
        variant=output_contract(raw["variant"]),
        precision=raw["precision"],
        keypoints_3d=kp,
        obj_id=int(raw["obj_id"]),
        object_name=raw.get("object_name", ""),
        diameter_mm=float(raw["diameter_mm"]),
        symmetric=raw["symmetric"].lower() == "true",
        input_size=tuple(int(v) for v in raw["input_size"]),
        input_format=raw["input_format"],
        mean=mean,
        std=std,
        outputs=tuple(raw["outputs"]),
        output_stride=int(raw.get("output_stride", 8)),
        min_size=int(raw.get("min_size", 16)),
        camera_K=None if cam is None else np.asarray(cam, dtype=np.float64).reshape(3, 3),
        camera_size=None if cam_size is None else (int(cam_size[0]), int(cam_size[1])),
        bbox_3d=None if bbox is None else np.asarray(bbox, dtype=np.float64).reshape(2, 3),
        bbox_3d_source=raw.get("bbox_3d_source", ""),
        voting=dict(raw.get("voting") or {}),
        pnp=pnp,
        keypoint_sigma_px=sigma,
        hvnet_version=raw.get("hvnet_version", ""),
        zoom=zoom,
        localizer=loc,
        raw=raw,
    )


def _zoom_entries(raw: dict, where: str) -> tuple[Zoom | None, LocalizerInfo | None]:
    """The ``zoom`` / ``localizer`` / ``track_points_3d`` entries, checked (all three or none)."""
    z = raw.get("zoom")
    if z is None:
        return None, None
    loc = raw.get("localizer")
    if not isinstance(z, dict) or not isinstance(loc, dict):
        raise ValueError(
            f"{where}: a zoom-in file needs the metadata zoom {{size, padding}} and localizer {{input_size, …}}"
        )
    pts = raw.get("track_points_3d")
    track = None if pts is None else np.asarray(pts, dtype=np.float64)
    if track is not None and (track.ndim != 2 or track.shape[1] != 3 or not len(track) or not np.isfinite(track).all()):
        raise ValueError(f"{where}: track_points_3d must be finite (N, 3) mm, got shape {track.shape}")
    try:
        size = tuple(int(v) for v in loc["input_size"])
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"localizer input_size {loc.get('input_size')} out of range")
        zoom = Zoom.from_entry(z, f"{where}: zoom", localizer_size=size, track_points=track)
        info = LocalizerInfo(
            input_size=size,
            threshold=float(loc["threshold"]),
            min_pixels=int(loc["min_pixels"]),
            input=str(loc.get("input", "frame")),
            output=str(loc.get("output", "loc_logits")),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: malformed zoom / localizer metadata ({type(exc).__name__}: {exc})") from None
    return zoom, info


#: An older file's ``input_size`` is taken as its camera's image size when the camera's principal
#: point lies within this fraction of each side from that image's centre (a whole-frame model;
#: a crop around the object is smaller than the frame, and the principal point falls outside
#: or far off its centre).
_CENTRED_PRINCIPAL_POINT = 0.1


def camera_image_size(info: ModelInfo) -> tuple[int, int] | None:
    """(H, W) px of the images the stored camera ``info.camera_K`` belongs to: the recorded
    ``camera_size``, else ``input_size`` when the principal point sits near its centre (the model
    was trained on whole frames), else None (unknown: the camera was a crop's source)."""
    if info.camera_K is None:
        return None
    if info.camera_size is not None:
        return info.camera_size
    if info.zoom is not None:  # input_size is the crop's, never the frame's
        return None
    h, w = info.input_size
    cx, cy = float(info.camera_K[0, 2]), float(info.camera_K[1, 2])
    if abs(cx - (w - 1) / 2) <= _CENTRED_PRINCIPAL_POINT * w and abs(cy - (h - 1) / 2) <= _CENTRED_PRINCIPAL_POINT * h:
        return (int(h), int(w))
    return None


def read_metadata(path) -> ModelInfo:
    """The :class:`ModelInfo` of an exported ``.onnx`` file (read through onnxruntime, no onnx package).

    Raises ``FileNotFoundError`` (no file) or ``ValueError`` (unreadable / not an hvnet export)."""
    return parse_metadata(open_session(Path(path), threads=1)[0].get_modelmeta().custom_metadata_map, str(path))
