"""BOP datasets, reading: :class:`BopReader` (a :class:`~hvnet.data.io.records.SampleSource`),
the ``read_*`` / ``parse_*`` functions of the JSON files and the image / mask lookups.

Layout and conventions: :mod:`hvnet.data.io.bop` (the facade that re-exports this module,
:mod:`hvnet.data.io.bop_gt_info` and :mod:`hvnet.data.io.bop_writer`).  Malformed files raise
:class:`BopFormatError` naming the file, the image / instance and the field.

When a scene has no masks, the reader renders them (:mod:`hvnet.data.render`): the
full silhouette by ``render`` of the object alone, the visible mask by
``render_scene`` of *all* annotated objects of the image and, when the image has a
depth file, BOP's depth test against it (:func:`~hvnet.data.io.bop_gt_info.depth_visible`;
see :mod:`hvnet.data.io.bop` for what it cannot know without depth).

numpy + OpenCV + json only (no torch).
"""

from __future__ import annotations

import json
import struct
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix, check_rotation
from hvnet.data.io.bop_gt_info import VISIB_DELTA_MM, bbox_from_mask, depth_visible
from hvnet.data.io.mesh import Mesh, load_mesh, load_models_info
from hvnet.data.io.records import Sample
from hvnet.data.render import render, render_scene, silhouette_stats
from hvnet.keypoints import fps_keypoints

__all__ = [
    "RGB_EXTS",
    "DEPTH_EXTS",
    "BopFormatError",
    "BopAnnotation",
    "BopImage",
    "BopReader",
    "parse_camera_entry",
    "parse_gt_entry",
    "parse_gt_info_entry",
    "read_scene_camera",
    "read_scene_gt",
    "read_scene_gt_info",
    "read_camera_json",
    "read_split_file",
    "read_keypoints_json",
    "image_size",
    "consensus_size",
    "scene_images",
    "read_image",
    "read_mask",
    "mask_filename",
    "find_image",
    "cached_mesh",
]

_MASK_SOURCES = ("auto", "files", "render")
RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif")
DEPTH_EXTS = (".png", ".tif")


class BopFormatError(ValueError):
    """A malformed BOP file: ``str()`` is ``"FILE: FIELD: message"``.

    file: the file's path.  field: where in it, e.g. ``"image 3, gt 2, cam_R_m2c"``.
    message: what is wrong, e.g. ``"must have 9 numbers, got 8"``.
    """

    def __init__(self, file, field: str, message: str):
        self.file = str(file)
        self.field = field
        self.message = message
        super().__init__(f"{self.file}: {field}: {message}")


# --------------------------------------------------------------------------- records


@dataclass
class BopAnnotation:
    """One ground-truth instance of one image (entry ``gt_index`` of scene_gt.json).

    R_m2c: (3, 3).  t_m2c: (3,) mm.  bbox_obj / bbox_visib: (4,) int [x, y, w, h] px or
    None (no scene_gt_info.json).  px_count_*: ints or None.  visib_fract: float or None.
    """

    obj_id: int
    gt_index: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    bbox_obj: np.ndarray | None = None
    bbox_visib: np.ndarray | None = None
    px_count_all: int | None = None
    px_count_visib: int | None = None
    visib_fract: float | None = None
    px_count_valid: int | None = None


@dataclass
class BopImage:
    """One image of a BOP scene.

    K: (3, 3).  depth_scale: depth PNG value × depth_scale = mm (None when the
    camera file gives none).  width, height: px, the scene's size (camera.json's, else
    the size most of its images have).  depth_path: None when the scene has no depth.
    split_dir: the scene folder (``ROOT/split/000002``).  dist_coeffs: OpenCV's lens distortion of the
    image (scene_camera.json's ``dist_coeffs``: 4, 5, 8, 12 or 14 numbers, k1 k2 p1 p2 [k3 …]), or None
    for a pinhole image (every BOP dataset's).
    """

    scene_id: int
    im_id: int
    rgb_path: Path
    depth_path: Path | None
    K: np.ndarray
    depth_scale: float | None
    width: int
    height: int
    annotations: list[BopAnnotation] = field(default_factory=list)
    split_dir: Path = Path(".")
    R_w2c: np.ndarray | None = None
    t_w2c: np.ndarray | None = None
    dist_coeffs: np.ndarray | None = None


# --------------------------------------------------------------------------- JSON parsing


def _load_json(path) -> object:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "file not found", str(path))
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BopFormatError(path, "json", f"not valid JSON ({exc})") from None


def _numbers(value, n: int, file, fld: str) -> np.ndarray:
    """``value`` as n finite float64 numbers, else BopFormatError naming file and field."""
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise BopFormatError(file, fld, f"must be a list of {n} numbers, got {type(value).__name__}")
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise BopFormatError(file, fld, f"must be a list of {n} numbers, got {str(value)[:60]}") from None
    if arr.size != n:
        raise BopFormatError(file, fld, f"must have {n} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise BopFormatError(file, fld, f"must be finite, got {arr[i]} at index {i}")
    return arr


def _number(value, file, fld: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BopFormatError(file, fld, f"must be a number, got {value!r}")
    x = float(value)
    if not np.isfinite(x):
        raise BopFormatError(file, fld, f"must be finite, got {x}")
    if positive and not x > 0:
        raise BopFormatError(file, fld, f"must be > 0, got {x}")
    return x


def _integer(value, file, fld: str) -> int:
    if isinstance(value, bool):
        raise BopFormatError(file, fld, f"must be an integer, got {value!r}")
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if not isinstance(value, int):
        raise BopFormatError(file, fld, f"must be an integer, got {value!r}")
    return int(value)


def _im_key(key: str, file) -> int:
    try:
        return int(key)
    except ValueError:
        raise BopFormatError(file, f"image {key!r}", "image id is not an integer") from None


def _top_dict(raw, file) -> dict:
    if not isinstance(raw, dict):
        raise BopFormatError(file, "json", f"expected an object keyed by image id, got {type(raw).__name__}")
    return raw


def parse_camera_entry(entry, file, im_id: int) -> dict:
    """One scene_camera.json entry -> ``{"K" (3,3), "depth_scale" float|None, "R_w2c", "t_w2c", "dist_coeffs"}``.

    ``dist_coeffs`` (an hvnet key, not BOP's; None when absent): the image's OpenCV lens distortion,
    k1 k2 p1 p2 [k3 [k4 k5 k6 …]] (4, 5, 8, 12 or 14 numbers; ``hvnet synth dist_coeffs=[...]``)."""
    where = f"image {im_id}"
    if not isinstance(entry, dict):
        raise BopFormatError(file, where, f"expected an object, got {type(entry).__name__}")
    if "cam_K" not in entry:
        raise BopFormatError(file, f"{where}, cam_K", "missing")
    K = _numbers(entry["cam_K"], 9, file, f"{where}, cam_K").reshape(3, 3)
    try:
        K = check_camera_matrix(K, "cam_K")
    except ValueError as exc:
        raise BopFormatError(file, f"{where}, cam_K", str(exc).removeprefix("cam_K: ")) from None
    depth_scale = None
    if "depth_scale" in entry:
        depth_scale = _number(entry["depth_scale"], file, f"{where}, depth_scale", positive=True)
    R_w2c = t_w2c = None
    if "cam_R_w2c" in entry:
        R_w2c = _rotation(entry["cam_R_w2c"], file, f"{where}, cam_R_w2c")
    if "cam_t_w2c" in entry:
        t_w2c = _numbers(entry["cam_t_w2c"], 3, file, f"{where}, cam_t_w2c")
    dist = None
    if entry.get("dist_coeffs") is not None:
        raw = entry["dist_coeffs"]
        n = len(raw) if isinstance(raw, list) else -1
        if n not in (4, 5, 8, 12, 14):
            raise BopFormatError(
                file, f"{where}, dist_coeffs", "must be a list of 4, 5, 8, 12 or 14 numbers (OpenCV's)"
            )
        dist = _numbers(raw, n, file, f"{where}, dist_coeffs")
    return {"K": K, "depth_scale": depth_scale, "R_w2c": R_w2c, "t_w2c": t_w2c, "dist_coeffs": dist}


def _rotation(value, file, fld: str) -> np.ndarray:
    R = _numbers(value, 9, file, fld).reshape(3, 3)
    try:
        check_rotation(R, "R")
    except ValueError as exc:
        raise BopFormatError(file, fld, str(exc).removeprefix("R: ")) from None
    return R


def parse_gt_entry(entry, file, im_id: int, gt_index: int) -> dict:
    """One scene_gt.json instance -> ``{"obj_id", "R_m2c" (3,3), "t_m2c" (3,) mm}``."""
    where = f"image {im_id}, gt {gt_index}"
    if not isinstance(entry, dict):
        raise BopFormatError(file, where, f"expected an object, got {type(entry).__name__}")
    for key in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
        if key not in entry:
            raise BopFormatError(file, f"{where}, {key}", "missing")
    return {
        "obj_id": _integer(entry["obj_id"], file, f"{where}, obj_id"),
        "R_m2c": _rotation(entry["cam_R_m2c"], file, f"{where}, cam_R_m2c"),
        "t_m2c": _numbers(entry["cam_t_m2c"], 3, file, f"{where}, cam_t_m2c"),
    }


def parse_gt_info_entry(entry, file, im_id: int, gt_index: int) -> dict:
    """One scene_gt_info.json instance -> bbox_obj / bbox_visib (4,) int, px_count_*, visib_fract."""
    where = f"image {im_id}, gt {gt_index}"
    if not isinstance(entry, dict):
        raise BopFormatError(file, where, f"expected an object, got {type(entry).__name__}")
    out: dict = {}
    for key in ("bbox_obj", "bbox_visib"):
        if key in entry:
            box = _numbers(entry[key], 4, file, f"{where}, {key}")
            if not np.all(box == np.round(box)):
                raise BopFormatError(file, f"{where}, {key}", f"must be integers, got {box.tolist()}")
            out[key] = box.astype(np.int64)
    for key in ("px_count_all", "px_count_valid", "px_count_visib"):
        if key in entry:
            v = _integer(entry[key], file, f"{where}, {key}")
            if v < 0:
                raise BopFormatError(file, f"{where}, {key}", f"must be >= 0, got {v}")
            out[key] = v
    if "visib_fract" in entry:
        v = _number(entry["visib_fract"], file, f"{where}, visib_fract")
        if not -1e-9 <= v <= 1.0 + 1e-9:
            raise BopFormatError(file, f"{where}, visib_fract", f"must be in [0, 1], got {v}")
        out["visib_fract"] = v
    return out


def read_scene_camera(path) -> dict[int, dict]:
    """scene_camera.json -> ``{im_id: {"K" (3,3), "depth_scale", "R_w2c", "t_w2c"}}`` (see parse_camera_entry)."""
    raw = _top_dict(_load_json(path), path)
    return {im: parse_camera_entry(v, path, im) for im, v in ((_im_key(k, path), v) for k, v in raw.items())}


def _read_instance_file(path, parse) -> dict[int, list[dict]]:
    raw = _top_dict(_load_json(path), path)
    out: dict[int, list[dict]] = {}
    for key, entries in raw.items():
        im = _im_key(key, path)
        if not isinstance(entries, list):
            raise BopFormatError(path, f"image {im}", f"expected a list of instances, got {type(entries).__name__}")
        out[im] = [parse(e, path, im, g) for g, e in enumerate(entries)]
    return out


def read_scene_gt(path) -> dict[int, list[dict]]:
    """scene_gt.json -> ``{im_id: [{"obj_id", "R_m2c" (3,3), "t_m2c" (3,) mm}, ...]}``.

    Raises FileNotFoundError, or :class:`BopFormatError` naming the file, image, gt
    index and field (wrong length, NaN, not a rotation within ``ROTATION_ATOL``)."""
    return _read_instance_file(path, parse_gt_entry)


def read_scene_gt_info(path) -> dict[int, list[dict]]:
    """scene_gt_info.json -> ``{im_id: [{"bbox_obj", "bbox_visib", "px_count_*", "visib_fract"}, ...]}``."""
    return _read_instance_file(path, parse_gt_info_entry)


def read_camera_json(path) -> dict:
    """ROOT/camera.json -> ``{"K" (3,3) or None, "width", "height", "depth_scale"}`` (missing keys None)."""
    raw = _load_json(path)
    if not isinstance(raw, dict):
        raise BopFormatError(path, "json", f"expected an object, got {type(raw).__name__}")
    out: dict = {"K": None, "width": None, "height": None, "depth_scale": None}
    for key in ("width", "height"):
        if key in raw:
            v = _integer(raw[key], path, key)
            if v <= 0:
                raise BopFormatError(path, key, f"must be > 0, got {v}")
            out[key] = v
    if all(k in raw for k in ("fx", "fy", "cx", "cy")):
        fx, fy, cx, cy = (_number(raw[k], path, k) for k in ("fx", "fy", "cx", "cy"))
        try:
            out["K"] = check_camera_matrix([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], "K")
        except ValueError as exc:
            raise BopFormatError(path, "fx/fy", str(exc)) from None
    if "depth_scale" in raw:
        out["depth_scale"] = _number(raw["depth_scale"], path, "depth_scale", positive=True)
    return out


def read_split_file(path) -> tuple[list[tuple[int | None, int]], dict[tuple[int, int], set[int]] | None]:
    """Image selection from a split file.

    A text file: one ``scene_id/im_id`` or ``im_id`` per line (blank lines and
    ``#`` comments ignored; a path such as ``rgb/000003.png`` counts by its stem).
    A JSON file: BOP's ``test_targets_bop19.json`` (a list of ``{scene_id, im_id,
    obj_id, inst_count}``).
    Returns ``(images, targets)``: images a list of ``(scene_id or None, im_id)`` in
    file order without repeats; targets ``{(scene_id, im_id): {obj_id, ...}}`` for a
    targets file, else None.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "split file not found", str(path))
    images: list[tuple[int | None, int]] = []
    seen: set = set()
    targets: dict[tuple[int, int], set[int]] | None = None
    if path.suffix.lower() == ".json":
        raw = _load_json(path)
        if not isinstance(raw, list):
            raise BopFormatError(path, "json", f"expected a list of targets, got {type(raw).__name__}")
        targets = {}
        for i, t in enumerate(raw):
            if not isinstance(t, dict) or not {"scene_id", "im_id", "obj_id"} <= set(t):
                raise BopFormatError(path, f"target {i}", "must be an object with scene_id, im_id, obj_id")
            key = (
                _integer(t["scene_id"], path, f"target {i}, scene_id"),
                _integer(t["im_id"], path, f"target {i}, im_id"),
            )
            targets.setdefault(key, set()).add(_integer(t["obj_id"], path, f"target {i}, obj_id"))
            if key not in seen:
                seen.add(key)
                images.append(key)
        return images, targets
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p for p in line.replace("\\", "/").split("/") if p]
        try:
            if len(parts) >= 2 and parts[-2].isdigit() and parts[-1].isdigit():
                key: tuple[int | None, int] = (int(parts[-2]), int(parts[-1]))
            else:
                key = (None, int(Path(parts[-1]).stem))
        except ValueError:
            raise BopFormatError(
                path, f"line {lineno}", f"expected 'scene_id/im_id' or 'im_id', got {line!r}"
            ) from None
        if key not in seen:
            seen.add(key)
            images.append(key)
    return images, targets


def read_keypoints_json(path) -> dict[int, np.ndarray]:
    """keypoints_3d.json -> ``{obj_id: (K, 3) float64 mm}`` (model frame, centre last by convention)."""
    raw = _load_json(path)
    if not isinstance(raw, dict):
        raise BopFormatError(path, "json", f"expected an object keyed by object id, got {type(raw).__name__}")
    out = {}
    for key, pts in raw.items():
        try:
            obj_id = int(key)
        except ValueError:
            raise BopFormatError(path, f"object {key!r}", "object id is not an integer") from None
        try:
            arr = np.asarray(pts, dtype=np.float64)
        except (TypeError, ValueError):
            raise BopFormatError(path, f"object {obj_id}", "keypoints must be a list of [x, y, z]") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
            raise BopFormatError(path, f"object {obj_id}", f"keypoints must be (K, 3), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise BopFormatError(path, f"object {obj_id}", "keypoints must be finite")
        out[obj_id] = arr
    return out


# --------------------------------------------------------------------------- images


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(f) -> tuple[int, int] | None:
    """(width, height) from a JPEG's start-of-frame marker (``f`` just past SOI), None if none is found."""
    while True:
        b = f.read(1)
        while b and b != b"\xff":
            b = f.read(1)
        while b == b"\xff":
            b = f.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            continue
        seg = f.read(2)
        if len(seg) < 2:
            return None
        length = struct.unpack(">H", seg)[0]
        if marker in _JPEG_SOF:
            body = f.read(5)
            if len(body) < 5:
                return None
            h, w = struct.unpack(">HH", body[1:5])
            return (int(w), int(h)) if w > 0 and h > 0 else None
        if length < 2:
            return None
        f.seek(length - 2, 1)


def image_size(path) -> tuple[int, int]:
    """(width, height) of an image file: PNG and JPEG from their headers, others by decoding.
    ValueError naming the file when it is empty or unreadable."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(24)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            w, h = struct.unpack(">II", head[16:24])
            if w > 0 and h > 0:
                return int(w), int(h)
        elif head[:2] == b"\xff\xd8":
            f.seek(2)
            size = _jpeg_size(f)
            if size is not None:
                return size
    im = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if head else None
    if im is None:
        raise ValueError(f"{path}: not a readable image{' (empty file)' if not head else ''}")
    return int(im.shape[1]), int(im.shape[0])


def consensus_size(paths: Sequence, max_images: int = 64) -> tuple[int, int] | None:
    """The (width, height) most of ``paths`` have (header sizes, :func:`image_size`; at most
    ``max_images`` of them, evenly spread), None when none is readable.  Unreadable files do
    not vote; a tie goes to the size of the earliest file."""
    paths = list(paths)
    if len(paths) > max_images:
        paths = [paths[i] for i in np.linspace(0, len(paths) - 1, max_images).round().astype(int)]
    votes: dict[tuple[int, int], int] = {}
    for p in paths:
        try:
            size = image_size(p)
        except (OSError, ValueError):
            continue
        votes[size] = votes.get(size, 0) + 1
    if not votes:
        return None
    return max(votes, key=lambda k: votes[k])  # dicts keep insertion order: ties go to the first seen


def scene_images(folder: Path, exts: Sequence[str]) -> dict[int, Path]:
    """``{im_id: path}`` of the ``{im_id:06d}{ext}`` files in ``folder`` (one listing; with
    several extensions for an id, the first of ``exts``); empty when there is no folder."""
    out: dict[int, Path] = {}
    rank: dict[int, int] = {}
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        ext = p.suffix.lower()
        if not p.stem.isdigit() or ext not in exts or not p.is_file():
            continue
        i, r = int(p.stem), exts.index(ext)
        if i not in out or r < rank[i]:
            out[i], rank[i] = p, r
    return out


def read_image(path, flags: int) -> np.ndarray:
    """``cv2.imread`` with FileNotFoundError for a missing file and ValueError naming an unreadable one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "image not found", str(path))
    im = cv2.imread(str(path), flags)
    if im is None:
        raise ValueError(f"{path}: not a readable image (corrupt or unknown format)")
    return im


def read_mask(path, shape: tuple[int, int]) -> np.ndarray:
    """A mask PNG (non-zero = object; multi-channel reduced by max) as (H, W) bool, checked against ``shape``."""
    m = read_image(path, cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m.max(axis=2)
    if m.shape != shape:
        raise ValueError(f"{path}: mask size {m.shape[1]}x{m.shape[0]} != image size {shape[1]}x{shape[0]}")
    return m > 0


def mask_filename(im_id: int, gt_index: int) -> str:
    """BOP mask file name ``{im_id:06d}_{gt_index:06d}.png``."""
    return f"{int(im_id):06d}_{int(gt_index):06d}.png"


def find_image(folder: Path, im_id: int, exts: Sequence[str]) -> Path | None:
    """``folder/{im_id:06d}{ext}`` for the first ext that exists, else None."""
    for ext in exts:
        p = folder / f"{im_id:06d}{ext}"
        if p.is_file():
            return p
    return None


# --------------------------------------------------------------------------- reader


class BopReader:
    """A BOP dataset split as a :class:`~hvnet.data.io.records.SampleSource`.

    root: dataset folder (holds ``models/`` and split folders).  split: the split
    folder name ("test", "train", "train_pbr", ...).  scenes: scene ids to read
    (None: every scene folder with a scene_gt.json).  obj_ids: object ids to keep
    (None: all).  min_visib_fract: keep instances with ``visib_fract >=`` this
    (from scene_gt_info.json; without it, computed from rendered masks, only when
    > 0).  image_ids: images to keep, ints (any scene) or ``(scene_id, im_id)``
    pairs.  split_file: a file for :func:`read_split_file` (a BOP targets file also
    restricts each image's instances to its target objects).  models_subdir:
    folder of the meshes under root.  keypoints: ``{obj_id: (K, 3) mm}`` overriding
    keypoints_3d.json / FPS.  mask_source: "files" (``mask/`` + ``mask_visib/``
    PNGs), "render" (always render), "auto" (files when the scene has them, else
    render).  render_backend: passed to :mod:`hvnet.data.render`.  visib_delta_mm: the
    tolerance of the depth test of rendered visible masks (images with a depth file;
    None: no depth test).

    ``.images``: list of :class:`BopImage` (all selected images, also those whose
    instances were all filtered out).  ``.samples``: list of ``(image index,
    annotation index)``.  ``len()`` = number of samples.
    """

    def __init__(
        self,
        root,
        split: str = "test",
        scenes: Iterable[int] | None = None,
        obj_ids: Iterable[int] | None = None,
        min_visib_fract: float = 0.0,
        image_ids: Iterable | None = None,
        split_file=None,
        models_subdir: str = "models",
        keypoints: Mapping[int, np.ndarray] | None = None,
        mask_source: str = "auto",
        render_backend: str = "auto",
        visib_delta_mm: float | None = VISIB_DELTA_MM,
    ):
        self.root = Path(root)
        self.split = str(split)
        self.split_root = self.root / self.split
        if not self.split_root.is_dir():
            raise FileNotFoundError(2, "BOP split folder not found", str(self.split_root))
        if mask_source not in _MASK_SOURCES:
            raise ValueError(f"mask_source: expected one of {_MASK_SOURCES}, got {mask_source!r}")
        min_visib_fract = float(min_visib_fract)
        if not (np.isfinite(min_visib_fract) and 0.0 <= min_visib_fract <= 1.0):
            raise ValueError(f"min_visib_fract: must be in [0, 1], got {min_visib_fract}")
        self.mask_source = mask_source
        self.render_backend = render_backend
        if visib_delta_mm is not None and not (np.isfinite(float(visib_delta_mm)) and float(visib_delta_mm) >= 0):
            raise ValueError(f"visib_delta_mm: must be a finite number >= 0 (mm) or None, got {visib_delta_mm}")
        self.visib_delta_mm = None if visib_delta_mm is None else float(visib_delta_mm)
        self.min_visib_fract = min_visib_fract
        self.models_dir = self.root / models_subdir
        self.obj_ids = None if obj_ids is None else {int(o) for o in obj_ids}
        self._keypoints_arg = {int(k): np.asarray(v, dtype=np.float64) for k, v in (keypoints or {}).items()}
        self._meshes: dict[int, Mesh] = {}
        self._keypoints: dict[int, np.ndarray] = {}
        self._keypoints_file: dict[int, np.ndarray] | None = None
        self._models_info: dict[int, dict] | None = None
        self._scene_render_cache: OrderedDict[int, tuple[np.ndarray, np.ndarray | None]] = OrderedDict()

        camera_json = self.root / "camera.json"
        self.camera = read_camera_json(camera_json) if camera_json.is_file() else None

        wanted = self._image_selection(image_ids, split_file)
        scene_ids = self._scene_ids(scenes, wanted)
        self.images: list[BopImage] = []
        self.scene_has_gt_info: dict[int, bool] = {}
        for scene_id in scene_ids:
            self._load_scene(scene_id, wanted)
        self._index_of = {id(im): i for i, im in enumerate(self.images)}
        self.samples: list[tuple[int, int]] = []
        for i, im in enumerate(self.images):
            for a, ann in enumerate(im.annotations):
                if self._keep(im, ann):
                    self.samples.append((i, a))

    # ------------------------------------------------------------------ selection

    def _image_selection(self, image_ids, split_file):
        """-> None (all images) or the set of wanted (scene_id or None, im_id); sets self._targets."""
        if image_ids is None and split_file is None:
            self._targets = None
            return None
        pairs: set = set()
        targets = None
        if split_file is not None:
            images, targets = read_split_file(split_file)
            pairs |= set(images)
        if image_ids is not None:
            ids = set()
            for x in image_ids:
                if isinstance(x, (tuple, list)):
                    ids.add((int(x[0]), int(x[1])))
                else:
                    ids.add((None, int(x)))
            pairs = ids if split_file is None else {p for p in pairs if p in ids or (None, p[1]) in ids}
        self._targets = targets
        return pairs

    def _scene_ids(self, scenes, wanted) -> list[int]:
        found = {}
        for d in self.split_root.iterdir():
            if d.is_dir() and d.name.isdigit() and (d / "scene_gt.json").is_file():
                found[int(d.name)] = d
        self._scene_dirs = found
        if scenes is not None:
            ids = [int(s) for s in scenes]
            missing = [s for s in ids if s not in found]
            if missing:
                raise FileNotFoundError(2, f"scene(s) {missing} not found (no scene_gt.json)", str(self.split_root))
            return sorted(set(ids))
        if wanted is not None and all(s is not None for s, _ in wanted):
            return sorted({s for s, _ in wanted} & set(found))
        return sorted(found)

    def _keep(self, im: BopImage, ann: BopAnnotation) -> bool:
        if self.obj_ids is not None and ann.obj_id not in self.obj_ids:
            return False
        if self._targets is not None:
            objs = self._targets.get((im.scene_id, im.im_id))
            if objs is not None and ann.obj_id not in objs:
                return False
        if self.min_visib_fract > 0:
            if ann.visib_fract is None:  # scene_gt_info.json present but without the field
                raise BopFormatError(
                    im.split_dir / "scene_gt_info.json",
                    f"image {im.im_id}, gt {ann.gt_index}, visib_fract",
                    "missing (needed for min_visib_fract)",
                )
            return ann.visib_fract >= self.min_visib_fract
        return True

    # ------------------------------------------------------------------ scene loading

    def _load_scene(self, scene_id: int, wanted) -> None:
        sdir = self._scene_dirs[scene_id]
        cams = read_scene_camera(sdir / "scene_camera.json")
        gts = read_scene_gt(sdir / "scene_gt.json")
        info_path = sdir / "scene_gt_info.json"
        infos = read_scene_gt_info(info_path) if info_path.is_file() else None
        self.scene_has_gt_info[scene_id] = infos is not None

        im_ids = sorted(gts)
        if wanted is not None:
            im_ids = [i for i in im_ids if (scene_id, i) in wanted or (None, i) in wanted]
        if not im_ids:
            return
        rgb_dir, depth_dir = sdir / "rgb", sdir / "depth"
        # One listing per folder (not a lookup per image); a missing file fails its own sample.
        rgb_files = scene_images(rgb_dir, RGB_EXTS)
        depth_files = scene_images(depth_dir, DEPTH_EXTS) if depth_dir.is_dir() else None
        width, height = self._scene_size(rgb_dir, [rgb_files[i] for i in im_ids if i in rgb_files])
        default_scale = self.camera["depth_scale"] if self.camera is not None else None

        n_before = len(self.images)
        for im_id in im_ids:
            if im_id not in cams:
                raise BopFormatError(
                    sdir / "scene_camera.json", f"image {im_id}", "missing (the image is in scene_gt.json)"
                )
            cam = cams[im_id]
            anns = []
            info_list = None
            if infos is not None:
                info_list = infos.get(im_id)
                if info_list is None or len(info_list) != len(gts[im_id]):
                    got = "no entry" if info_list is None else f"{len(info_list)} entries"
                    raise BopFormatError(info_path, f"image {im_id}", f"{got}, scene_gt.json has {len(gts[im_id])}")
            for g, gt in enumerate(gts[im_id]):
                inf = info_list[g] if info_list is not None else {}
                anns.append(
                    BopAnnotation(
                        obj_id=gt["obj_id"],
                        gt_index=g,
                        R_m2c=gt["R_m2c"],
                        t_m2c=gt["t_m2c"],
                        bbox_obj=inf.get("bbox_obj"),
                        bbox_visib=inf.get("bbox_visib"),
                        px_count_all=inf.get("px_count_all"),
                        px_count_visib=inf.get("px_count_visib"),
                        visib_fract=inf.get("visib_fract"),
                        px_count_valid=inf.get("px_count_valid"),
                    )
                )
            self.images.append(
                BopImage(
                    scene_id=scene_id,
                    im_id=im_id,
                    rgb_path=rgb_files.get(im_id, rgb_dir / f"{im_id:06d}.png"),
                    depth_path=None if depth_files is None else depth_files.get(im_id, depth_dir / f"{im_id:06d}.png"),
                    K=cam["K"],
                    depth_scale=cam["depth_scale"] if cam["depth_scale"] is not None else default_scale,
                    width=width,
                    height=height,
                    annotations=anns,
                    split_dir=sdir,
                    R_w2c=cam["R_w2c"],
                    t_w2c=cam["t_w2c"],
                    dist_coeffs=cam["dist_coeffs"],
                )
            )
        if self.min_visib_fract > 0 and infos is None:
            # No scene_gt_info.json: visib_fract from rendered masks (only for the kept objects' images).
            for idx in range(n_before, len(self.images)):
                im = self.images[idx]
                if self.obj_ids is not None and not any(a.obj_id in self.obj_ids for a in im.annotations):
                    continue
                for ann, inf in zip(im.annotations, self.rendered_gt_info(idx), strict=True):
                    ann.visib_fract = inf["visib_fract"]
                    ann.px_count_all = inf["px_count_all"]
                    ann.px_count_visib = inf["px_count_visib"]
                    ann.bbox_obj = np.asarray(inf["bbox_obj"], dtype=np.int64)
                    ann.bbox_visib = np.asarray(inf["bbox_visib"], dtype=np.int64)

    def _scene_size(self, rgb_dir: Path, paths: list[Path]) -> tuple[int, int]:
        """(width, height) of a scene's images: camera.json's when it has them, else the size
        most of the scene's images have (:func:`consensus_size`); an image of another size
        is a bad sample (:meth:`load_rgb` raises naming it), not the scene's size."""
        if self.camera is not None and self.camera["width"] and self.camera["height"]:
            return self.camera["width"], self.camera["height"]
        size = consensus_size(paths)
        if size is None and paths:
            raise ValueError(f"{rgb_dir}: no readable rgb image and no camera.json width/height for the scene's size")
        if size is None:
            raise FileNotFoundError(
                2, "no rgb image and no camera.json width/height for the scene's size", str(rgb_dir)
            )
        return size

    # ------------------------------------------------------------------ SampleSource

    def __len__(self) -> int:
        return len(self.samples)

    def get_sample(self, index: int) -> Sample:
        """Sample ``index``: rgb (H, W, 3) uint8, visible mask, full mask, pose, K, depth (mm) if any."""
        n = len(self.samples)
        if not -n <= index < n:
            raise IndexError(f"index {index} out of range for {n} samples")
        i, a = self.samples[index]
        im, ann = self.images[i], self.images[i].annotations[a]
        rgb = self.load_rgb(im)
        depth = self.load_depth(im) if im.depth_path is not None else None
        mask_full, mask_visib = self.masks(im, ann)
        return Sample(
            rgb=rgb,
            mask=mask_visib,
            K=im.K,
            R_m2c=ann.R_m2c,
            t_m2c=ann.t_m2c,
            obj_id=ann.obj_id,
            depth=depth,
            mask_full=mask_full,
            source=f"{im.rgb_path} gt {ann.gt_index}",
            meta={
                "scene_id": im.scene_id,
                "im_id": im.im_id,
                "gt_index": ann.gt_index,
                "visib_fract": ann.visib_fract,
                "bbox_obj": ann.bbox_obj,
                "bbox_visib": ann.bbox_visib,
                **({} if im.dist_coeffs is None else {"dist_coeffs": im.dist_coeffs}),
            },
        )

    def load_rgb(self, image: BopImage) -> np.ndarray:
        """(H, W, 3) uint8 RGB (a grey image is expanded to 3 channels)."""
        bgr = read_image(image.rgb_path, cv2.IMREAD_COLOR)
        if bgr.shape[:2] != (image.height, image.width):
            raise ValueError(
                f"{image.rgb_path}: image size {bgr.shape[1]}x{bgr.shape[0]} != scene size {image.width}x{image.height}"
            )
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def load_depth(self, image: BopImage) -> np.ndarray:
        """(H, W) float32 mm (0 = no measurement): the stored values × depth_scale."""
        if image.depth_path is None:
            raise FileNotFoundError(2, "scene has no depth folder", str(image.split_dir / "depth"))
        if image.depth_scale is None:
            raise BopFormatError(
                image.split_dir / "scene_camera.json",
                f"image {image.im_id}, depth_scale",
                "missing (needed to read depth)",
            )
        d = read_image(image.depth_path, cv2.IMREAD_UNCHANGED)
        if d.ndim != 2:
            raise ValueError(f"{image.depth_path}: depth must be a single-channel image, got shape {d.shape}")
        if d.shape != (image.height, image.width):
            raise ValueError(
                f"{image.depth_path}: depth size {d.shape[1]}x{d.shape[0]} != image size {image.width}x{image.height}"
            )
        return d.astype(np.float32) * np.float32(image.depth_scale)

    def mask_paths(self, image: BopImage, ann: BopAnnotation) -> tuple[Path, Path]:
        name = mask_filename(image.im_id, ann.gt_index)
        return image.split_dir / "mask" / name, image.split_dir / "mask_visib" / name

    def masks(self, image: BopImage, ann: BopAnnotation) -> tuple[np.ndarray, np.ndarray]:
        """(mask_full, mask_visib): (H, W) bool each, from files or rendered (see ``mask_source``)."""
        full_p, visib_p = self.mask_paths(image, ann)
        use_files = self.mask_source == "files" or (
            self.mask_source == "auto" and full_p.is_file() and visib_p.is_file()
        )
        shape = (image.height, image.width)
        if use_files:
            return read_mask(full_p, shape), read_mask(visib_p, shape)
        return self.render_full_mask(image, ann), self.render_visible_mask(image, ann)

    # ------------------------------------------------------------------ rendering

    def render_full_mask(self, image: BopImage, ann: BopAnnotation) -> np.ndarray:
        """(H, W) bool silhouette of the object alone (pixel centres inside a projected triangle)."""
        out = render(
            self.mesh(ann.obj_id),
            image.K,
            ann.R_m2c,
            ann.t_m2c,
            image.width,
            image.height,
            light=False,
            backend=self.render_backend,
        )
        return np.asarray(out["mask"], dtype=bool)

    def _depth_for_test(self, image: BopImage) -> np.ndarray | None:
        """The image's recorded depth (mm) for the visibility test, None without one."""
        if self.visib_delta_mm is None or image.depth_path is None or image.depth_scale is None:
            return None
        return self.load_depth(image) if image.depth_path.is_file() else None

    def _instance_map(self, image_index: int) -> tuple[np.ndarray, np.ndarray | None]:
        """``(instance, depth)``: (H, W) index of the visible annotation (-1: none) — the
        nearest annotated object, where the recorded depth (when there is one) does not show
        something else in front — and that depth (mm) or None."""
        cache = self._scene_render_cache
        if image_index in cache:
            cache.move_to_end(image_index)
            return cache[image_index]
        im = self.images[image_index]
        objects = [(self.mesh(a.obj_id), a.R_m2c, a.t_m2c) for a in im.annotations]
        out = render_scene(objects, im.K, im.width, im.height, light=False, backend=self.render_backend)
        inst = np.array(out["instance"])
        depth = self._depth_for_test(im)
        if depth is not None:
            inst[~depth_visible(out["depth"], depth, im.K, self.visib_delta_mm)] = -1
        cache[image_index] = (inst, depth)
        while len(cache) > 2:
            cache.popitem(last=False)
        return inst, depth

    def _image_index(self, image: BopImage) -> int:
        i = self._index_of.get(id(image))
        if i is None or self.images[i] is not image:
            raise ValueError("image: not one of this reader's images")
        return i

    def render_visible_mask(self, image: BopImage, ann: BopAnnotation) -> np.ndarray:
        """(H, W) bool visible part: pixels where this instance is the nearest of the image's
        annotated objects and, when the image has a depth file, not behind the recorded depth
        by more than ``visib_delta_mm`` (BOP's test; a pixel without a measurement counts as
        visible).

        Without depth, only the annotated objects occlude: compared with BOP's depth-tested
        ``px_count_visib`` on LM-O's 1 162 test instances the rendered count is 1.047× at the
        median, from 0.42× to 10.95×.  Larger where an un-annotated object or clutter is in
        front (LM-O's benchvise is in the scene but not in ``scene_gt.json``); smaller where
        BOP's test, which renders each object alone, counts pixels of an annotated occluder
        within the tolerance of the object, or without a depth measurement, as visible.
        """
        return self._instance_map(self._image_index(image))[0] == ann.gt_index

    def rendered_gt_info(self, image_index: int) -> list[dict]:
        """scene_gt_info-style entries of one image from rendered masks (the visible mask of
        :meth:`render_visible_mask`: depth-tested when the image has a depth file).

        px_count_all and bbox_obj count the whole silhouette, also outside the image
        (rendered on a canvas enlarged to the model's projected bounding box, at most
        3× the image each way, as bop_toolkit's ``calc_gt_info``); px_count_visib /
        bbox_visib use the in-image visible mask; px_count_valid (in-image silhouette
        pixels with a depth measurement) only when there is depth."""
        im = self.images[image_index]
        inst, depth = self._instance_map(image_index)
        out = []
        for ann in im.annotations:
            n_all, box_all, full = silhouette_stats(
                self.mesh(ann.obj_id),
                im.K,
                ann.R_m2c,
                ann.t_m2c,
                im.width,
                im.height,
                backend=self.render_backend,
                return_mask=True,
            )
            visib = inst == ann.gt_index
            n_vis = int(visib.sum())
            box = box_all if n_vis > 0 and box_all is not None else [-1, -1, -1, -1]
            entry = {
                "bbox_obj": box,
                "bbox_visib": bbox_from_mask(visib),
                "px_count_all": n_all,
                "px_count_visib": n_vis,
                "visib_fract": n_vis / n_all if n_all > 0 else 0.0,
            }
            if depth is not None:
                entry["px_count_valid"] = int(np.count_nonzero(np.asarray(full) & (depth > 0)))
            out.append(entry)
        return out

    # ------------------------------------------------------------------ models

    def mesh(self, obj_id: int) -> Mesh:
        """The model ``models/obj_{obj_id:06d}.ply`` (mm), loaded once (see :func:`cached_mesh`)."""
        obj_id = int(obj_id)
        if obj_id not in self._meshes:
            self._meshes[obj_id] = cached_mesh(self.models_dir / f"obj_{obj_id:06d}.ply")
        return self._meshes[obj_id]

    @property
    def models_info(self) -> dict[int, dict]:
        """``models/models_info.json`` via :func:`hvnet.data.io.mesh.load_models_info`."""
        if self._models_info is None:
            self._models_info = load_models_info(self.models_dir / "models_info.json")
        return self._models_info

    def keypoints_3d(self, obj_id: int) -> np.ndarray:
        """(K, 3) mm model-frame keypoints, centre last.

        From the ``keypoints`` argument if it has ``obj_id``, else ``keypoints_3d.json``
        (in root, else in the models folder), else PVNet's default: 8 farthest-point
        samples of the model vertices + the 3D bbox centre (computed once).
        """
        obj_id = int(obj_id)
        if obj_id in self._keypoints_arg:
            return self._keypoints_arg[obj_id].copy()
        if self._keypoints_file is None:
            self._keypoints_file = {}
            for p in (self.root / "keypoints_3d.json", self.models_dir / "keypoints_3d.json"):
                if p.is_file():
                    self._keypoints_file = read_keypoints_json(p)
                    break
        if obj_id in self._keypoints_file:
            return self._keypoints_file[obj_id].copy()
        if obj_id not in self._keypoints:
            self._keypoints[obj_id] = fps_keypoints(self.mesh(obj_id).vertices)
        return self._keypoints[obj_id].copy()

    @property
    def object_ids(self) -> list[int]:
        """Sorted object ids of the selected samples."""
        return sorted({self.images[i].annotations[a].obj_id for i, a in self.samples})


_MESH_CACHE: OrderedDict[tuple, Mesh] = OrderedDict()
_MESH_CACHE_SIZE = 32


def cached_mesh(path) -> Mesh:
    """:func:`~hvnet.data.io.mesh.load_mesh` with a per-process cache of the last 32 files,
    keyed by (resolved path, size, mtime): readers of the same dataset share meshes
    (ASCII PLY models such as LM-O's take seconds to parse).  Do not modify the
    returned mesh in place."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise FileNotFoundError(2, "mesh file not found", str(path)) from None
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    mesh = _MESH_CACHE.get(key)
    if mesh is None:
        mesh = load_mesh(path)
        _MESH_CACHE[key] = mesh
        while len(_MESH_CACHE) > _MESH_CACHE_SIZE:
            _MESH_CACHE.popitem(last=False)
    else:
        _MESH_CACHE.move_to_end(key)
    return mesh
