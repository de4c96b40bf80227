"""BOP datasets, writing: :class:`BopWriter` (one scene), the ``write_*`` functions of the
image files, the scene / camera JSON files and the models (``models/``, ``models_info.json``,
``keypoints_3d.json``).

Every file is written atomically (a temp file in the same folder + ``os.replace``), so an
interrupted run leaves no half-written file.  Layout: :mod:`hvnet.data.io.bop`.
numpy + OpenCV + json only (no torch).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix
from hvnet.common.io import atomic_write
from hvnet.data.io.bop_gt_info import as_mask, check_depth_scale, gt_entries_for_image, json_floats
from hvnet.data.io.bop_reader import mask_filename
from hvnet.data.io.mesh import Mesh, model_info_entry, save_mesh

__all__ = [
    "BopWriter",
    "write_image_files",
    "write_scene_json",
    "write_camera_json",
    "write_json_atomic",
    "write_models",
    "depth_scale_for",
]

#: The smallest depth scale :func:`depth_scale_for` offers (mm per depth-PNG unit; BOP's
#: T-LESS / YCB-V / ITODD use 0.1, LM 1.0).
MIN_AUTO_DEPTH_SCALE = 0.1


def depth_scale_for(depth, minimum: float = MIN_AUTO_DEPTH_SCALE) -> float:
    """The smallest round depth scale (mm per unit: ``minimum`` × 1, 2, 5, 10, 20, 50, …)
    at which ``depth`` (mm, any shape; 0 = no measurement) fits a uint16 PNG."""
    s0 = check_depth_scale(minimum)
    d = np.asarray(depth, dtype=np.float64)
    top = float(d.max()) if d.size else 0.0
    if not np.isfinite(top):
        raise ValueError("depth: must be finite")
    decade = 1.0
    while True:
        for step in (1.0, 2.0, 5.0):
            s = float(f"{s0 * decade * step:.12g}")
            if round(top / s) <= 65535:
                return s
        decade *= 10.0


def _imwrite(path: Path, image: np.ndarray) -> None:
    """cv2.imwrite to a temp file in the same folder + os.replace (no half-written images)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        if not cv2.imwrite(tmp, image):
            raise OSError(f"{path}: cv2.imwrite failed")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_image_files(
    scene_dir,
    im_id: int,
    rgb,
    objects: Sequence[Mapping] = (),
    depth=None,
    depth_scale: float = 0.1,
    rgb_ext: str = ".png",
) -> None:
    """Write one image's files into ``scene_dir``: ``rgb/``, ``depth/`` (when given),
    ``mask/`` and ``mask_visib/`` (one PNG 0/255 per object, in order).

    rgb: (H, W, 3) uint8 RGB.  depth: (H, W) mm, stored as uint16 ``round(depth /
    depth_scale)`` (ValueError when negative, non-finite or above 65535 units).
    Pure file output: safe in worker processes that each write their own images.
    """
    scene_dir = Path(scene_dir)
    im_id = int(im_id)
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got shape {rgb.shape} dtype {rgb.dtype}")
    h, w = rgb.shape[:2]
    for sub in ("rgb", "mask", "mask_visib") + (("depth",) if depth is not None else ()):
        (scene_dir / sub).mkdir(parents=True, exist_ok=True)
    _imwrite(scene_dir / "rgb" / f"{im_id:06d}{rgb_ext}", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if depth is not None:
        s = check_depth_scale(depth_scale)
        d = np.asarray(depth, dtype=np.float64)
        if d.shape != (h, w):
            raise ValueError(f"depth: expected shape {(h, w)}, got {d.shape}")
        if not np.all(np.isfinite(d)) or d.min() < 0:
            raise ValueError("depth: must be finite and >= 0 mm")
        q = np.round(d / s)
        if q.max() > 65535:
            raise ValueError(
                f"depth: {d.max()} mm / depth_scale {s} exceeds uint16 (65535); use a larger depth_scale "
                f"(at least {d.max() / 65535:.4g} mm per unit; hvnet synth: depth_scale=auto picks one)"
            )
        _imwrite(scene_dir / "depth" / f"{im_id:06d}.png", q.astype(np.uint16))
    for g, o in enumerate(objects):
        for key, sub in (("mask_full", "mask"), ("mask_visib", "mask_visib")):
            m = as_mask(o[key], (h, w), f"objects[{g}].{key}")
            _imwrite(scene_dir / sub / mask_filename(im_id, g), m.astype(np.uint8) * 255)


def _json_text(obj) -> str:
    """JSON with one top-level entry per line (BOP style), sorted by integer key when keys are ids."""
    if isinstance(obj, dict):

        def order(k):
            s = str(k)
            return (0, int(s), s) if s.lstrip("-").isdigit() else (1, 0, s)

        items = sorted(obj.items(), key=lambda kv: order(kv[0]))
        body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(v, allow_nan=False)}" for k, v in items)
        return "{\n" + body + "\n}\n" if items else "{}\n"
    return json.dumps(obj, indent=1, allow_nan=False) + "\n"


def write_json_atomic(path, obj) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (temp file in the same folder + os.replace).

    NaN / inf raise ValueError (JSON has no such numbers)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = _json_text(obj)
    atomic_write(path, lambda f: f.write(text), binary=False)


def write_scene_json(scene_dir, camera: Mapping, gt: Mapping, gt_info: Mapping) -> None:
    """Write ``scene_camera.json``, ``scene_gt.json``, ``scene_gt_info.json`` (atomically).

    camera / gt / gt_info: ``{im_id: entry}`` as returned by :func:`gt_entries_for_image`
    (the parent process collects them from the workers)."""
    if not (set(map(int, camera)) == set(map(int, gt)) == set(map(int, gt_info))):
        raise ValueError("camera, gt, gt_info: must have the same image ids")
    for im in gt:
        if len(gt[im]) != len(gt_info[im]):
            raise ValueError(f"gt, gt_info: image {im} has {len(gt[im])} vs {len(gt_info[im])} instances")
    scene_dir = Path(scene_dir)
    write_json_atomic(scene_dir / "scene_camera.json", {str(int(k)): v for k, v in camera.items()})
    write_json_atomic(scene_dir / "scene_gt.json", {str(int(k)): v for k, v in gt.items()})
    write_json_atomic(scene_dir / "scene_gt_info.json", {str(int(k)): v for k, v in gt_info.items()})


class BopWriter:
    """Writes one BOP scene ``root/split/{scene_id:06d}``; a context manager.

    ``write_image(...)`` writes the image files and collects the JSON entries;
    ``close()`` writes the three scene JSON files.  For several worker processes:
    each worker calls :func:`write_image_files` + :func:`gt_entries_for_image` for
    its own images and returns the entries; the parent calls :meth:`add_entries`
    (or :func:`write_scene_json`).
    """

    def __init__(self, root, split: str = "train", scene_id: int = 0):
        self.root = Path(root)
        self.split = str(split)
        self.scene_id = int(scene_id)
        self.scene_dir = self.root / self.split / f"{self.scene_id:06d}"
        self.scene_dir.mkdir(parents=True, exist_ok=True)
        self.camera: dict[int, dict] = {}
        self.gt: dict[int, list] = {}
        self.gt_info: dict[int, list] = {}
        self.closed = False

    def write_image(
        self,
        im_id: int,
        rgb,
        K,
        objects: Sequence[Mapping] = (),
        depth=None,
        depth_scale: float = 0.1,
        R_w2c=None,
        t_w2c=None,
    ) -> tuple[dict, list, list]:
        """Write one image (see :func:`write_image_files`) and collect its entries (returned too)."""
        entries = gt_entries_for_image(K, objects, depth, depth_scale, R_w2c, t_w2c)
        write_image_files(self.scene_dir, im_id, rgb, objects, depth, depth_scale)
        self.add_entries(im_id, *entries)
        return entries

    def add_entries(self, im_id: int, camera: dict, gt: list, gt_info: list) -> None:
        if self.closed:
            raise RuntimeError("BopWriter: already closed")
        im_id = int(im_id)
        if im_id in self.camera:
            raise ValueError(f"im_id: image {im_id} written twice")
        if len(gt) != len(gt_info):
            raise ValueError(f"gt, gt_info: {len(gt)} vs {len(gt_info)} instances")
        self.camera[im_id], self.gt[im_id], self.gt_info[im_id] = camera, list(gt), list(gt_info)

    def close(self) -> None:
        if not self.closed:
            write_scene_json(self.scene_dir, self.camera, self.gt, self.gt_info)
            self.closed = True

    def __enter__(self) -> BopWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()


def write_camera_json(root, K, width: int, height: int, depth_scale: float = 0.1) -> None:
    """Write the dataset's ``camera.json`` (BOP: fx, fy, cx, cy, width, height, depth_scale)."""
    K = check_camera_matrix(K, "K")
    w, h = int(width), int(height)
    if w <= 0 or h <= 0:
        raise ValueError(f"width, height: must be > 0, got {width}x{height}")
    write_json_atomic(
        Path(root) / "camera.json",
        {
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "depth_scale": check_depth_scale(depth_scale),
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "height": h,
            "width": w,
        },
    )


def write_models(
    root,
    meshes: Mapping[int, Mesh],
    keypoints: Mapping[int, np.ndarray] | None = None,
    symmetries: Mapping[int, Mapping] | None = None,
    merge: bool = False,
) -> None:
    """Write ``models/obj_{id:06d}.ply``, ``models/models_info.json`` and (when given)
    ``keypoints_3d.json`` at root.

    merge: keep the ``models_info.json`` entries already there for the ids not in
    ``meshes`` (``keypoints`` is written as given: merge it before).

    meshes: ``{obj_id: Mesh}`` (mm).  keypoints: ``{obj_id: (K, 3) mm}``.
    symmetries: ``{obj_id: {"symmetries_discrete": [(4, 4) ...], "symmetries_continuous":
    [{"axis": (3,), "offset": (3,) mm}, ...]}}`` copied into models_info.
    models_info fields: diameter (exact, :func:`mesh_diameter`), min_x/y/z, size_x/y/z (mm).
    """
    root = Path(root)
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    info_path = models / "models_info.json"
    info = json.loads(info_path.read_text()) if merge and info_path.is_file() else {}
    for obj_id, mesh in meshes.items():
        obj_id = int(obj_id)
        save_mesh(models / f"obj_{obj_id:06d}.ply", mesh)
        entry = model_info_entry(mesh.vertices)
        for key, val in (symmetries or {}).get(obj_id, {}).items():
            if key == "symmetries_discrete":
                entry[key] = [json_floats(np.asarray(s).reshape(16)) for s in val]
            elif key == "symmetries_continuous":
                entry[key] = [{"axis": json_floats(s["axis"]), "offset": json_floats(s["offset"])} for s in val]
            else:
                raise ValueError(f"symmetries[{obj_id}]: unknown key {key!r}")
        info[str(obj_id)] = entry
    write_json_atomic(info_path, info)
    if keypoints:
        kp = {}
        for obj_id, pts in keypoints.items():
            arr = np.asarray(pts, dtype=np.float64)
            if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
                raise ValueError(f"keypoints[{obj_id}]: expected finite (K, 3) mm, got shape {arr.shape}")
            kp[str(int(obj_id))] = arr.tolist()
        write_json_atomic(root / "keypoints_3d.json", kp)
