"""Training images for TensorBoard: keypoints + 3D box over the input, mask, heatmaps, vector field.

All functions take numpy / CPU tensors of one item and return (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

from hvnet.data.io.mesh import model_bbox_corners
from hvnet.geometry import project

__all__ = ["vector_field_rgb", "heatmap_rgb", "mask_rgb", "keypoint_overlay", "panel"]

_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def vector_field_rgb(vectors, mask=None, k: int = 0) -> np.ndarray:
    """Keypoint ``k``'s field (2K, H, W) → colour wheel: hue = direction, value = |v| (0 off the mask)."""
    vx, vy = np.asarray(vectors[2 * k], np.float32), np.asarray(vectors[2 * k + 1], np.float32)
    angle = (np.degrees(np.arctan2(vy, vx)) % 360.0) / 2.0  # OpenCV hue in [0, 180)
    mag = np.clip(np.hypot(vx, vy), 0.0, 1.0)
    if mask is not None:
        mag = mag * (np.asarray(mask) > 0.5)
    hsv = np.stack([angle, np.full_like(angle, 255.0), mag * 255.0], -1).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def heatmap_rgb(heatmaps) -> np.ndarray:
    """(K, H, W) in [0, 1] → the maximum over keypoints, colour-mapped (inferno)."""
    h = np.clip(np.asarray(heatmaps, np.float32).max(axis=0), 0.0, 1.0)
    return cv2.cvtColor(cv2.applyColorMap((h * 255).astype(np.uint8), cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def mask_rgb(mask_prob) -> np.ndarray:
    m = (np.clip(np.asarray(mask_prob, np.float32), 0.0, 1.0) * 255).astype(np.uint8)
    return np.repeat(m[..., None], 3, axis=-1)


def keypoint_overlay(rgb, K, R_m2c, t_m2c, keypoints_3d, model_points, kp_pred=None) -> np.ndarray:
    """Ground truth (projected 3D box green, keypoints yellow) and predicted keypoints (magenta crosses)."""
    img = np.ascontiguousarray(rgb).copy()
    corners = project(model_bbox_corners(model_points), K, R_m2c, t_m2c)
    for a, b in _EDGES:
        cv2.line(
            img,
            tuple(int(round(v)) for v in corners[a]),
            tuple(int(round(v)) for v in corners[b]),
            (60, 255, 60),
            1,
            cv2.LINE_AA,
        )
    for p in project(keypoints_3d, K, R_m2c, t_m2c):
        cv2.circle(img, (int(round(p[0])), int(round(p[1]))), 2, (255, 230, 0), -1, cv2.LINE_AA)
    if kp_pred is not None:
        for p in np.asarray(kp_pred, np.float64):
            if np.all(np.isfinite(p)):
                cv2.drawMarker(img, (int(round(p[0])), int(round(p[1]))), (255, 0, 255), cv2.MARKER_CROSS, 6, 1)
    return img


def panel(rgb, item: dict, out: dict, keypoints_3d, model_points) -> np.ndarray:
    """One row: overlay | predicted mask | heatmaps (HVNet) | vector field of keypoint 0."""
    kp = out.get("keypoints")
    tiles = [
        keypoint_overlay(rgb, item["K"], item["R_m2c"], item["t_m2c"], keypoints_3d, model_points, kp),
        mask_rgb(out["mask"][0]),
    ]
    if out.get("heatmaps") is not None:
        tiles.append(heatmap_rgb(out["heatmaps"]))
    tiles.append(vector_field_rgb(out["vectors"], out["mask"][0]))
    return np.concatenate(tiles, axis=1)
