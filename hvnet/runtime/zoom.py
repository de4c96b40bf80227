"""The onboard side of the zoom-in: the localiser's input, the crop of a box, the crop's keypoints
back in the frame (numpy + OpenCV only; the maps are :mod:`hvnet.geometry.zoom`'s).

Exactly what training does (``hvnet.data``): the localiser sees the whole frame resized with
``cv2.resize(..., INTER_AREA)`` to its ``input_size``; the keypoint network sees the S×S crop
``cv2.warpAffine(frame, A, (S, S), INTER_LINEAR, BORDER_CONSTANT, 0)`` with
``A = zoom_affine(box, S, padding)`` (frame → crop).  Keypoints found in the crop go back with
``A⁻¹`` and their covariances with ``L Σ Lᵀ`` (:func:`hvnet.geometry.zoom.covariance_to_frame`),
so PnP runs on frame pixels with the frame's own camera.
"""

from __future__ import annotations

import cv2
import numpy as np

from hvnet.geometry.zoom import check_box, crop_to_frame, zoom_affine
from hvnet.pose.localize import localizer_input

__all__ = ["crop_frame", "localizer_input", "sigmoid", "crop_to_frame", "clip_box"]


def crop_frame(
    frame_rgb: np.ndarray, box, size: int, padding: float, K=None, theta_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """``(crop (S, S, 3), A (2, 3))``: the zoom-in crop of ``box`` (x0, y0, x1, y1) frame px and its
    frame → crop map, the camera rolled by ``theta_deg`` about its optical axis (roll normalisation;
    needs the frame's ``K`` when not 0); outside the frame the crop is black (module docstring)."""
    A = zoom_affine(check_box(box), int(size), float(padding), K, theta_deg)
    S = int(size)
    img = np.ascontiguousarray(frame_rgb)
    crop = cv2.warpAffine(img, A, (S, S), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return crop, A


def sigmoid(logits: np.ndarray) -> np.ndarray:
    """Logistic function, float32, without overflow warnings for large |logits|."""
    x = np.asarray(logits, dtype=np.float32)
    return (0.5 * (1.0 + np.tanh(0.5 * x))).astype(np.float32)


def clip_box(box, frame_size) -> np.ndarray | None:
    """``box`` clipped to a frame of ``frame_size`` (H, W) (pixel centres 0 … W − 1, 0 … H − 1);
    None when no part of it lies inside the frame."""
    b = check_box(box)
    H, W = (int(v) for v in frame_size)
    if b[2] < 0.0 or b[3] < 0.0 or b[0] > W - 1.0 or b[1] > H - 1.0:
        return None
    return np.clip(b, 0.0, [W - 1.0, H - 1.0, W - 1.0, H - 1.0])
