"""Overlay of a runtime result: detected keypoints, and the estimated pose's 3D bounding box (OpenCV, numpy)."""

from __future__ import annotations

import itertools

import cv2
import numpy as np

__all__ = ["box_corners", "box_edges", "draw_pose_overlay"]


def box_corners(bbox_3d) -> np.ndarray:
    """``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` → (8, 3); corner i takes max along axis a iff bit a of i is set."""
    lo, hi = np.asarray(bbox_3d, dtype=np.float64).reshape(2, 3)
    return np.array([[hi[a] if (i >> a) & 1 else lo[a] for a in range(3)] for i in range(8)])


def box_edges() -> list[tuple[int, int]]:
    """The 12 edges of :func:`box_corners`: corner pairs that differ in exactly one bit."""
    return [(i, j) for i, j in itertools.combinations(range(8), 2) if bin(i ^ j).count("1") == 1]


def _px(p) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _draw_box(img: np.ndarray, box, source, thick: int) -> None:
    """The zoom-in box: a rectangle (localised / given), or only its corners (tracked)."""
    if box is None:
        return
    x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    color = (0, 200, 255)
    if source != "track":
        cv2.rectangle(img, (x0, y0), (x1, y1), color, thick, cv2.LINE_AA)
        return
    arm = max(3, min(x1 - x0, y1 - y0) // 4)
    for cx, cy, dx, dy in ((x0, y0, 1, 1), (x1, y0, -1, 1), (x0, y1, 1, -1), (x1, y1, -1, -1)):
        cv2.line(img, (cx, cy), (cx + dx * arm, cy), color, thick, cv2.LINE_AA)
        cv2.line(img, (cx, cy), (cx, cy + dy * arm), color, thick, cv2.LINE_AA)


def draw_pose_overlay(image_rgb, result, K, bbox_3d=None, keypoints_3d=None) -> np.ndarray:
    """A copy of ``image_rgb`` (H, W, 3) uint8 with ``result`` (a :class:`~hvnet.runtime.PoseResult`) drawn:

    * the detected 2D keypoints: filled discs for those PnP used, rings for the others,
      colour from red (confidence 0) to green (1);
    * with a pose: the projected ``bbox_3d`` (green box) and the projected ``keypoints_3d``
      (small white crosses: their offset from the discs is the reprojection error);
    * a zoom-in result's frame box (``result.box``, the crop's source; cyan, dashed corners
      when it came from tracking);
    * the status (and the translation in mm with a pose) written top-left.
    """
    img = np.ascontiguousarray(image_rgb).copy()
    h, w = img.shape[:2]
    thick = max(1, round(min(h, w) / 240))
    _draw_box(img, getattr(result, "box", None), getattr(result, "box_source", None), thick)
    if result.R is not None and result.t is not None:
        from hvnet.geometry import project

        if bbox_3d is not None:
            corners = project(box_corners(bbox_3d), K, result.R, result.t)
            for i, j in box_edges():
                cv2.line(img, _px(corners[i]), _px(corners[j]), (40, 230, 40), thick, cv2.LINE_AA)
        if keypoints_3d is not None:
            for p in project(np.asarray(keypoints_3d, dtype=np.float64), K, result.R, result.t):
                cv2.drawMarker(img, _px(p), (255, 255, 255), cv2.MARKER_CROSS, 4 * thick + 4, thick, cv2.LINE_AA)
    used = result.used if result.used is not None else np.ones(len(result.keypoints), bool)
    for p, c, u in zip(result.keypoints, result.confidences, used, strict=True):
        if not np.all(np.isfinite(p)):
            continue
        c = float(np.clip(c, 0.0, 1.0))
        color = (int(255 * (1 - c)), int(255 * c), 40)
        cv2.circle(img, _px(p), 2 * thick + 2, color, -1 if u else thick, cv2.LINE_AA)
    label = result.status if result.t is None else f"ok  t = ({', '.join(f'{v:.0f}' for v in result.t)}) mm"
    scale = 0.4 * thick
    cv2.putText(img, label, (4, int(14 * thick)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3 * thick, cv2.LINE_AA)
    cv2.putText(img, label, (4, int(14 * thick)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return img
