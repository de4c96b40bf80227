"""The target's centre point C (the L–V paper §4): its pixel from the target's mask or box,
its camera coordinates from the depth image.

The paper takes C from a YOLOv3 box and "the depth camera" for
``(x_C, y_C, z_C)``; it does not say how the depth is read.  Here: the median of
the valid depths (finite, > 0; a depth camera reports 0 where it has no
measurement) in a ``(2w + 1)²`` window around C, back-projected through K.  A
depth camera sees the target's *front surface*, while the L–V model's C is on
the symmetry axis: ``axis_offset_mm`` (default in ``configs/beacon.yaml``: the
plug's radius, 43 mm) moves the point that far along its viewing ray, so it
stays on C's ray (what :func:`~hvnet.baselines.lv.solver.solve_lv` needs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix
from hvnet.geometry.camera import backproject

__all__ = ["CenterPoint", "center_pixel", "center_from_mask", "mask_box"]

CENTER_PIXEL_MODES = ("centroid", "box")


@dataclass(frozen=True)
class CenterPoint:
    """pixel: (2,) C in the image; cam: (3,) mm camera frame (NaN unless ok);
    depth_mm: the median depth read (surface, before the axis offset);
    status: ``"ok"`` | ``"empty_mask"`` | ``"no_depth"`` (no valid depth in the window)."""

    pixel: np.ndarray
    cam: np.ndarray
    depth_mm: float
    status: str

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def mask_box(mask) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) end-exclusive bounding box of a bool mask, None if empty."""
    m = np.asarray(mask, dtype=bool)
    rows, cols = np.any(m, axis=1), np.any(m, axis=0)
    if not rows.any():
        return None
    y0, y1 = np.flatnonzero(rows)[[0, -1]]
    x0, x1 = np.flatnonzero(cols)[[0, -1]]
    return int(x0), int(y0), int(x1) + 1, int(y1) + 1


def center_pixel(mask, mode: str = "centroid") -> np.ndarray | None:
    """C from a mask: ``"centroid"`` (mean of its pixels) or ``"box"`` (the centre of
    its bounding box, as from a detector box); None for an empty mask."""
    if mode not in CENTER_PIXEL_MODES:
        raise ValueError(f"mode: expected one of {CENTER_PIXEL_MODES}, got {mode!r}")
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask: expected a 2-D bool image, got shape {m.shape}")
    if mode == "box":
        box = mask_box(m)
        return None if box is None else np.array([(box[0] + box[2] - 1) / 2, (box[1] + box[3] - 1) / 2])
    mom = cv2.moments(m.astype(np.uint8), binaryImage=True)
    if mom["m00"] == 0:
        return None
    return np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]])


def center_from_mask(
    mask, depth_mm, K, window: int = 3, mode: str = "centroid", axis_offset_mm: float = 0.0
) -> CenterPoint:
    """C in the image and the camera frame (module docstring).

    mask: (H, W) bool target mask.  depth_mm: (H, W) depth (mm along z; 0 / NaN = none).
    K: (3, 3).  window: w, the half-size of the depth window.  mode: see :func:`center_pixel`.
    axis_offset_mm: distance from the seen surface to the axis along the ray.
    """
    K = check_camera_matrix(K)
    depth = np.asarray(depth_mm, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if depth.shape != m.shape:
        raise ValueError(f"depth_mm: expected shape {m.shape} to match mask, got {depth.shape}")
    if int(window) < 0 or not math.isfinite(float(axis_offset_mm)):
        raise ValueError(
            f"window / axis_offset_mm: need window >= 0 and a finite offset, got {window}, {axis_offset_mm}"
        )
    px = center_pixel(m, mode)
    nan3 = np.full(3, np.nan)
    if px is None:
        return CenterPoint(pixel=np.full(2, np.nan), cam=nan3, depth_mm=math.nan, status="empty_mask")
    h, w = m.shape
    cx, cy = int(round(px[0])), int(round(px[1]))
    win = depth[max(cy - window, 0) : min(cy + window + 1, h), max(cx - window, 0) : min(cx + window + 1, w)]
    valid = win[np.isfinite(win) & (win > 0)]
    if valid.size == 0:
        return CenterPoint(pixel=px, cam=nan3, depth_mm=math.nan, status="no_depth")
    z = float(np.median(valid))
    p = backproject(px[None], np.array([z]), K)[0]
    p = p * (1.0 + float(axis_offset_mm) / float(np.linalg.norm(p)))
    return CenterPoint(pixel=px, cam=p, depth_mm=z, status="ok")
