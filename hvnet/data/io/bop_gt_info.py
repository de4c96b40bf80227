"""BOP datasets, ground-truth info: the ``scene_gt_info.json`` entries (bbox, pixel counts,
``visib_fract``) as bop_toolkit's ``calc_gt_info`` computes them, and the three JSON
entries of one image (:func:`gt_entries_for_image`).

Boxes are BOP's ``[x, y, w, h]`` with ``w = x_max − x_min`` (not + 1) over the mask's
pixel coordinates, ``[-1, -1, -1, -1]`` when empty.  Pure functions (no files): safe in
worker processes.  numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hvnet.common.checks import check_camera_matrix, check_rotation

__all__ = [
    "bbox_from_mask",
    "gt_info_entry",
    "gt_entries_for_image",
    "as_mask",
    "json_floats",
    "check_depth_scale",
    "VISIB_DELTA_MM",
    "depth_visible",
]

#: Tolerance (mm) of the depth visibility test: bop_toolkit's ``calc_gt_info`` uses 15 mm.
VISIB_DELTA_MM = 15.0


def bbox_from_mask(mask) -> list[int]:
    """BOP box ``[x_min, y_min, x_max − x_min, y_max − y_min]`` of a (H, W) mask's pixels; [-1]*4 if empty."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask: expected (H, W), got shape {m.shape}")
    cols = np.flatnonzero(m.any(axis=0))
    if cols.size == 0:
        return [-1, -1, -1, -1]
    rows = np.flatnonzero(m.any(axis=1))
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0]), int(rows[-1] - rows[0])]


def as_mask(m, shape, name) -> np.ndarray:
    """``m`` as a bool mask of exactly ``shape`` (H, W); ValueError naming ``name`` otherwise."""
    arr = np.asarray(m)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr.astype(bool, copy=False)


def gt_info_entry(mask_full, mask_visib, depth=None, px_count_all: int | None = None, bbox_obj=None) -> dict:
    """scene_gt_info.json entry of one instance, as bop_toolkit's ``calc_gt_info``.

    mask_full: (H, W) bool full silhouette; mask_visib: (H, W) bool visible part (must
    lie inside mask_full).  depth: (H, W) mm (0 = no measurement) or None.
    px_count_all / bbox_obj: give them when the silhouette extends beyond the image
    (BOP counts the whole silhouette); by default from ``mask_full``.
    Fields: px_count_all; px_count_valid = silhouette pixels with depth > 0 (every
    silhouette pixel when depth is None); px_count_visib; visib_fract = visib / all
    (0 when all = 0); bbox_obj (``[-1]*4`` when nothing is visible, as BOP);
    bbox_visib.
    """
    full = np.asarray(mask_full)
    if full.ndim != 2:
        raise ValueError(f"mask_full: expected (H, W), got shape {full.shape}")
    full = full.astype(bool, copy=False)
    visib = as_mask(mask_visib, full.shape, "mask_visib")
    outside = int(np.count_nonzero(visib & ~full))
    if outside:
        raise ValueError(f"mask_visib: {outside} pixels lie outside mask_full")
    n_all = int(full.sum()) if px_count_all is None else int(px_count_all)
    if n_all < int(full.sum()):
        raise ValueError(f"px_count_all: {n_all} is less than the {int(full.sum())} pixels of mask_full")
    if depth is not None:
        d = np.asarray(depth)
        if d.shape != full.shape:
            raise ValueError(f"depth: expected shape {full.shape}, got {d.shape}")
        n_valid = int(np.count_nonzero(full & (d > 0)))
    else:
        n_valid = int(full.sum())
    n_vis = int(visib.sum())
    if n_vis > 0:
        box_obj = bbox_from_mask(full) if bbox_obj is None else [int(v) for v in bbox_obj]
    else:
        box_obj = [-1, -1, -1, -1]
    return {
        "bbox_obj": box_obj,
        "bbox_visib": bbox_from_mask(visib),
        "px_count_all": n_all,
        "px_count_valid": n_valid,
        "px_count_visib": n_vis,
        "visib_fract": float(n_vis / n_all) if n_all > 0 else 0.0,
    }


def _ray_scale(K, shape) -> np.ndarray:
    """(H, W) length of the pixel-centre ray per unit of camera z: distance = z · this."""
    h, w = shape
    x = (np.arange(w, dtype=np.float64) - K[0, 2]) / K[0, 0]
    y = (np.arange(h, dtype=np.float64) - K[1, 2]) / K[1, 1]
    return np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1.0)


def depth_visible(depth_model, depth_test, K, delta_mm: float = VISIB_DELTA_MM) -> np.ndarray:
    """Where a rendered surface is visible in a recorded depth image: BOP's visibility test
    (bop_toolkit ``visibility.py``, mode ``bop19``).

    depth_model: (H, W) mm rendered camera-frame z of the object(s) (0 = nothing);
    depth_test: (H, W) mm recorded depth (0 = no measurement); K: (3, 3).  Both become
    distances along the pixel rays; a pixel is visible where the model is rendered and its
    distance is at most ``delta_mm`` behind the recorded one, or where nothing was
    measured.  Returns (H, W) bool.
    """
    dm, dt = np.asarray(depth_model, np.float64), np.asarray(depth_test, np.float64)
    if dm.ndim != 2 or dm.shape != dt.shape:
        raise ValueError(f"depth_model, depth_test: expected the same (H, W), got {dm.shape} and {dt.shape}")
    delta = float(delta_mm)
    if not (np.isfinite(delta) and delta >= 0):
        raise ValueError(f"delta_mm: must be a finite number >= 0, got {delta_mm}")
    ray = _ray_scale(check_camera_matrix(K, "K"), dm.shape)
    behind = (dm - dt) * ray  # model distance - recorded distance
    return (dm > 0) & ((behind <= delta) | (dt == 0))


def json_floats(a) -> list[float]:
    """An array of numbers, flattened, as a list of Python floats (for JSON)."""
    return [float(x) for x in np.asarray(a, dtype=np.float64).reshape(-1)]


def check_depth_scale(depth_scale) -> float:
    """``depth_scale`` (mm per depth-PNG unit) as a float: finite and > 0."""
    s = float(depth_scale)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"depth_scale: must be a finite number > 0, got {depth_scale}")
    return s


def _translation(value, name: str) -> np.ndarray:
    """3 finite numbers (mm, any shape holding 3) as (3,) float64; ValueError naming ``name``."""
    try:
        t = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 finite numbers (mm), got {value!r}") from None
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: expected 3 finite numbers (mm), got {value!r}")
    return t


def gt_entries_for_image(
    K, objects: Sequence[Mapping], depth=None, depth_scale: float = 0.1, R_w2c=None, t_w2c=None
) -> tuple[dict, list[dict], list[dict]]:
    """The three JSON entries of one image: ``(scene_camera entry, scene_gt list, scene_gt_info list)``.

    K: (3, 3).  objects: dicts with ``obj_id``, ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm,
    ``mask_full``, ``mask_visib`` (H, W) bool, optional ``px_count_all`` / ``bbox_obj``
    (see :func:`gt_info_entry`).  depth: (H, W) mm or None.  depth_scale: mm per depth
    unit.  R_w2c, t_w2c: optional camera pose (mm).  Pure: safe in worker processes.
    """
    K = check_camera_matrix(K, "K")
    cam = {"cam_K": json_floats(K), "depth_scale": check_depth_scale(depth_scale)}
    if (R_w2c is None) != (t_w2c is None):
        raise ValueError("R_w2c, t_w2c: give both or neither")
    if R_w2c is not None:
        cam["cam_R_w2c"] = json_floats(check_rotation(R_w2c, "R_w2c"))
        cam["cam_t_w2c"] = json_floats(_translation(t_w2c, "t_w2c"))
    gt, info = [], []
    for i, o in enumerate(objects):
        for key in ("obj_id", "R_m2c", "t_m2c", "mask_full", "mask_visib"):
            if key not in o:
                raise ValueError(f"objects[{i}]: missing {key!r}")
        R = check_rotation(o["R_m2c"], f"objects[{i}].R_m2c")
        t = _translation(o["t_m2c"], f"objects[{i}].t_m2c")
        gt.append({"cam_R_m2c": json_floats(R), "cam_t_m2c": json_floats(t), "obj_id": int(o["obj_id"])})
        try:
            info.append(gt_info_entry(o["mask_full"], o["mask_visib"], depth, o.get("px_count_all"), o.get("bbox_obj")))
        except ValueError as exc:
            raise ValueError(f"objects[{i}]: {exc}") from None
    return cam, gt, info
