"""Pass 1's output → the object's box in the frame (numpy + OpenCV; shared by eval and the runtime).

The localiser (:class:`hvnet.models.localizer.Localizer`) gives an object probability map at
its input size (h, w), a resized copy of the (H, W) frame.  The box is the bounding box of
the connected component (8-connectivity) of ``prob ≥ threshold`` with the largest summed
probability — one object per frame, so stray blobs of clutter lose to the object's body — if
it has at least ``min_pixels`` pixels; its score is the component's mean probability.  The
box goes back to frame pixels through the inverse of ``cv2.resize``'s map
(:func:`hvnet.geometry.zoom.box_to_frame`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hvnet.geometry.zoom import box_to_frame, resize_affine

__all__ = ["LOCALIZER_THRESHOLD", "LOCALIZER_MIN_PIXELS", "Localization", "box_from_probability", "localize_frame"]

LOCALIZER_THRESHOLD = 0.5
#: Fewer object pixels than this at the localiser's resolution: "no object".
LOCALIZER_MIN_PIXELS = 4


@dataclass(frozen=True)
class Localization:
    """box (4,) ``(x0, y0, x1, y1)`` frame px (inclusive pixel centres); score: mean probability
    of the chosen component; pixels: its size at the localiser's resolution."""

    box: np.ndarray
    score: float
    pixels: int


def box_from_probability(
    prob, threshold: float = LOCALIZER_THRESHOLD, min_pixels: int = LOCALIZER_MIN_PIXELS
) -> Localization | None:
    """The best component's box in ``prob``'s own pixels, or None (module docstring)."""
    p = np.asarray(prob, dtype=np.float32)
    if p.ndim != 2:
        raise ValueError(f"prob: expected shape (h, w), got {p.shape}")
    fg = (p >= float(threshold)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    if n <= 1:
        return None
    sums = np.bincount(labels.ravel(), weights=p.ravel(), minlength=n)[1:]
    best = int(np.argmax(sums)) + 1
    x, y, w, h, area = (int(v) for v in stats[best])
    if area < int(min_pixels):
        return None
    box = np.array([x, y, x + w - 1, y + h - 1], dtype=np.float64)
    return Localization(box, float(sums[best - 1] / area), area)


def localize_frame(
    prob, frame_size, threshold: float = LOCALIZER_THRESHOLD, min_pixels: int = LOCALIZER_MIN_PIXELS
) -> Localization | None:
    """:func:`box_from_probability` on a localiser map of a resized frame, box in frame pixels.
    frame_size: the frame's (H, W)."""
    loc = box_from_probability(prob, threshold, min_pixels)
    if loc is None:
        return None
    A = resize_affine(frame_size, np.shape(prob))
    H, W = (int(v) for v in frame_size)
    box = box_to_frame(loc.box, A)
    box = np.clip(box, [0.0, 0.0, 0.0, 0.0], [W - 1.0, H - 1.0, W - 1.0, H - 1.0])
    return Localization(box, loc.score, loc.pixels)
