"""Pass 1's output → the object's box in the frame (numpy + OpenCV; shared by eval and the runtime).

The localiser (:class:`hvnet.models.localizer.Localizer`) gives an object probability map at
its input size (h, w), a resized copy of the (H, W) frame.  The foreground ``prob ≥ threshold``
is grouped into objects by 8-connectivity *after* a dilation by :data:`MERGE_FRACTION` of the
map's longer side (a thin or hollow object — the docking ring is an annulus — or one cut by an
occluder falls apart into pieces a few pixels apart, which must stay one object); the group
with the largest summed probability wins — one object per frame, so stray blobs of clutter
lose to the object's body — if it has at least ``min_pixels`` foreground pixels.  The box is
the bounding box of the group's foreground pixels (not of the dilation), its score their mean
probability.  The
box goes back to frame pixels through the inverse of ``cv2.resize``'s map
(:func:`hvnet.geometry.zoom.box_to_frame`).  What the localiser sees is :func:`localizer_input`: THE one
resize of a frame to its input, for training, eval, the runtime and the L–V detector alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hvnet.geometry.zoom import box_to_frame, resize_affine

__all__ = [
    "LOCALIZER_THRESHOLD",
    "LOCALIZER_MIN_PIXELS",
    "MERGE_FRACTION",
    "Localization",
    "box_from_probability",
    "localize_frame",
    "localizer_input",
]


def localizer_input(frame_rgb: np.ndarray, input_size) -> np.ndarray:
    """The (H, W, 3) frame resized to the localiser's ``input_size`` (h, w) with pixel-area averaging
    (``cv2.INTER_AREA``); the frame itself when it has that size."""
    h, w = (int(v) for v in input_size)
    if frame_rgb.shape[:2] == (h, w):
        return frame_rgb
    return cv2.resize(np.ascontiguousarray(frame_rgb), (w, h), interpolation=cv2.INTER_AREA)


LOCALIZER_THRESHOLD = 0.5
#: Fewer object pixels than this at the localiser's resolution: "no object".
LOCALIZER_MIN_PIXELS = 4
#: Foreground pieces closer than this fraction of the map's longer side are one object.
MERGE_FRACTION = 0.04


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
    fg = p >= float(threshold)
    if not fg.any():
        return None
    r = max(1, int(round(MERGE_FRACTION * max(p.shape))))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    grown = cv2.dilate(fg.astype(np.uint8), kernel)
    n, labels = cv2.connectedComponents(grown, connectivity=8)
    lab = np.where(fg, labels, 0)  # each foreground pixel's group; dilation-only pixels are 0
    sums = np.bincount(lab.ravel(), weights=np.where(fg, p, 0.0).ravel(), minlength=n)[1:]
    best = int(np.argmax(sums)) + 1
    rows, cols = np.nonzero(lab == best)
    area = int(rows.size)
    if area < int(min_pixels):
        return None
    box = np.array([cols.min(), rows.min(), cols.max(), rows.max()], dtype=np.float64)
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
