"""Beacon line extraction (the L–V paper §2): HSV segmentation → Zhang–Suen thinning →
progressive probabilistic Hough transform → segments of similar slope → least
squares line L through their 2n endpoints.

Everything runs inside the target's region (the paper's YOLOv3 box; here a box
``(x0, y0, x1, y1)`` in pixels, end-exclusive, or the whole image).  Pixel
coordinates returned are full-image OpenCV pixels (docs/ARCHITECTURE.md §1).

Steps and their parameters (:class:`ExtractionParams`, ``configs/beacon.yaml``
``extraction``):

1. segmentation, eq. (1): ``B = 255`` where ``T₁ ≤ H ≤ T₂`` on OpenCV's hue
   channel (0 … 179; T₁ > T₂ wraps through red), plus saturation and value
   limits (the paper segments "on the hue channel"; dark or grey pixels have a
   meaningless hue, so S and V bounds are needed in practice).
2. ours, ``fill_holes``: fill the holes enclosed by beacon pixels (sensor noise
   knocks single pixels out of a dim beacon; thinning preserves topology, so
   every pinhole becomes a loop in the skeleton and the PPHT finds no straight
   run; with ``max_offset_frac`` below it is worth 2 points of Table 1 at 480 mm),
   then :func:`~hvnet.baselines.lv.thinning.zhang_suen_thinning`.
3. ``cv2.HoughLinesP`` (PPHT, Matas et al. 2000) with ``rho_px``, ``theta_deg``,
   minimum votes, minimum segment length and maximum gap; minimum votes and
   length scale with the box (a fraction of its longer side, with a floor in
   pixels), so one setting serves 480 … 1100 mm.
4. keep the segments within ``slope_tol_deg`` of the longest one's direction
   (the paper's "similar slope") and — ours, ``max_offset_frac`` — whose
   midpoints lie within that fraction of the box's longer side from the longest
   segment's line: a beacon-coloured background edge parallel to the beacon is
   otherwise averaged into L (null: slope only, as the paper).
5. fit the 2n endpoints with orthogonal least squares (``cv2.fitLine``, L2:
   exact for any orientation, unlike a y-on-x regression) and return the
   line's extent over those endpoints as S (upper end) and E (lower end).

``fit="band"`` (ours, not the paper's) replaces step 5's input by the
segmented pixels within the band's width (+ 2 px) of that line: their
orthogonal least-squares line is the band's centre line.  Zhang–Suen is not
symmetric (its first sub-iteration peels the south-east boundary), so the
skeleton of an even-width band sits half a pixel up-left of the centre; on
rendered frames at 550–850 mm that biases L–V's θ by up to +0.8° (Table 4's
θ = 0 row), which the band fit removes.

No beacon pixels, no segment, or too few pixels → a status, never an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from hvnet.baselines.lv._util import yaml_default
from hvnet.baselines.lv.thinning import zhang_suen_thinning
from hvnet.common.checks import dataclass_from_mapping

FIT_MODES = ("endpoints", "band")

__all__ = [
    "FIT_MODES",
    "ExtractionParams",
    "BeaconLine",
    "segment_beacon",
    "fill_holes",
    "detect_segments",
    "fit_line",
    "extract_beacon_line",
]


def _tuple(v):
    """YAML lists as tuples (the dataclasses are frozen and hashable)."""
    return tuple(v) if isinstance(v, (list, tuple)) else v


@dataclass(frozen=True)
class ExtractionParams:
    """Parameters of :func:`extract_beacon_line` (module docstring); a field not given is
    ``configs/beacon.yaml``'s ``extraction`` value.

    hue: (T₁, T₂) OpenCV hue 0 … 179, inclusive; saturation, value: (min, max) 0 … 255.
    min_pixels: fewer segmented pixels than this → ``"no_beacon_pixels"``.
    rho_px, theta_deg: Hough accumulator resolution.
    min_votes_frac / min_votes_px: votes threshold = max(px, frac × box long side).
    min_length_frac / min_length_px: minimum segment length, likewise.
    max_gap_px: largest gap bridged inside one segment.
    slope_tol_deg: segments kept when within this angle of the longest one.
    max_offset_frac: … and within this × the box's longer side of its line (None: no limit).
    fill_holes: fill enclosed holes of the segmentation before thinning (ours; False: the paper as described).
    fit: ``"endpoints"`` (the paper: the kept segments' 2n endpoints) | ``"band"``
      (ours: the segmented band's centre line, module docstring).
    """

    hue: tuple = yaml_default("extraction", "hue", _tuple)
    saturation: tuple = yaml_default("extraction", "saturation", _tuple)
    value: tuple = yaml_default("extraction", "value", _tuple)
    min_pixels: int = yaml_default("extraction", "min_pixels")
    rho_px: float = yaml_default("extraction", "rho_px")
    theta_deg: float = yaml_default("extraction", "theta_deg")
    min_votes_frac: float = yaml_default("extraction", "min_votes_frac")
    min_votes_px: int = yaml_default("extraction", "min_votes_px")
    min_length_frac: float = yaml_default("extraction", "min_length_frac")
    min_length_px: float = yaml_default("extraction", "min_length_px")
    max_gap_px: float = yaml_default("extraction", "max_gap_px")
    slope_tol_deg: float = yaml_default("extraction", "slope_tol_deg")
    max_offset_frac: float | None = yaml_default("extraction", "max_offset_frac")
    fill_holes: bool = yaml_default("extraction", "fill_holes")
    fit: str = yaml_default("extraction", "fit")

    def __post_init__(self) -> None:
        if self.fit not in FIT_MODES:
            raise ValueError(f"extraction.fit: expected one of {FIT_MODES}, got {self.fit!r}")
        for name, hi in (("hue", 179), ("saturation", 255), ("value", 255)):
            lo_hi = tuple(int(v) for v in getattr(self, name))
            if len(lo_hi) != 2 or not all(0 <= v <= hi for v in lo_hi):
                raise ValueError(f"extraction.{name}: expected two integers in 0 … {hi}, got {getattr(self, name)!r}")
            if name != "hue" and lo_hi[0] > lo_hi[1]:
                raise ValueError(f"extraction.{name}: expected (min, max) with min <= max, got {lo_hi}")
            object.__setattr__(self, name, lo_hi)
        for name in ("rho_px", "theta_deg", "max_gap_px", "slope_tol_deg"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"extraction.{name}: must be > 0, got {getattr(self, name)!r}")
        if self.max_offset_frac is not None and not float(self.max_offset_frac) > 0:
            raise ValueError(f"extraction.max_offset_frac: must be > 0 or null, got {self.max_offset_frac!r}")
        for name in ("min_votes_frac", "min_length_frac", "min_votes_px", "min_length_px", "min_pixels"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"extraction.{name}: must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def from_config(cls, cfg) -> ExtractionParams:
        """From a plain mapping (the ``extraction`` node of ``configs/beacon.yaml``); unknown and missing keys raise."""
        return dataclass_from_mapping(cls, cfg, "extraction", source="configs/beacon.yaml", convert=_tuple)


@dataclass
class BeaconLine:
    """Result of :func:`extract_beacon_line`.

    status: ``"ok"`` | ``"empty_region"`` | ``"no_beacon_pixels"`` | ``"no_segments"``.
    start, end: (2,) pixels, S (upper, smaller y) and E of line L; None unless ok.
    segments: (n, 4) the kept PPHT segments ``x1, y1, x2, y2`` (full-image pixels).
    all_segments: (m, 4) every PPHT segment.
    roi: (x0, y0, x1, y1) the region searched.
    beacon_mask, skeleton: (h, w) bool crops of the region (segmentation B, thinning T).
    """

    status: str
    start: np.ndarray | None = None
    end: np.ndarray | None = None
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    all_segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    roi: tuple = (0, 0, 0, 0)
    beacon_mask: np.ndarray | None = None
    skeleton: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def angle_deg(self) -> float:
        """Direction of S → E against the image's +y axis, degrees (nan unless ok)."""
        if not self.ok:
            return math.nan
        d = self.end - self.start
        return math.degrees(math.atan2(-d[0], d[1]))


def _roi(shape, roi) -> tuple[int, int, int, int]:
    h, w = shape[:2]
    if roi is None:
        return 0, 0, w, h
    vals = np.asarray(roi, dtype=np.float64).reshape(-1)
    if vals.shape != (4,) or not np.all(np.isfinite(vals)):
        raise ValueError(f"roi: expected (x0, y0, x1, y1) finite pixels, got {roi!r}")
    x0, y0, x1, y1 = (int(round(v)) for v in vals)
    return max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)


def segment_beacon(rgb_crop: np.ndarray, params: ExtractionParams) -> np.ndarray:
    """Eq. (1) on an RGB uint8 crop: bool mask of hue in [T₁, T₂] (wrapping when
    T₁ > T₂) and saturation / value within their limits."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb_crop), cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    t1, t2 = params.hue
    hue_ok = (h >= t1) & (h <= t2) if t1 <= t2 else (h >= t1) | (h <= t2)
    return (
        hue_ok
        & (s >= params.saturation[0])
        & (s <= params.saturation[1])
        & (v >= params.value[0])
        & (v <= params.value[1])
    )


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with every background region not connected (4-neighbourhood) to the
    border set: the holes enclosed by foreground."""
    m = np.asarray(mask, dtype=bool)
    outside = np.pad(~m, 1, constant_values=True).astype(np.uint8)
    ff = np.zeros((outside.shape[0] + 2, outside.shape[1] + 2), np.uint8)
    cv2.floodFill(outside, ff, (0, 0), 2, flags=4)
    return m | (outside[1:-1, 1:-1] == 1)


def detect_segments(skeleton: np.ndarray, params: ExtractionParams, long_side_px: float) -> np.ndarray:
    """PPHT on a skeleton: (m, 4) float segments ``x1, y1, x2, y2`` (crop pixels), possibly empty."""
    votes = int(max(params.min_votes_px, round(params.min_votes_frac * long_side_px)))
    min_len = float(max(params.min_length_px, params.min_length_frac * long_side_px))
    lines = cv2.HoughLinesP(
        skeleton.astype(np.uint8) * 255,
        rho=float(params.rho_px),
        theta=math.radians(params.theta_deg),
        threshold=max(votes, 1),
        minLineLength=min_len,
        maxLineGap=float(params.max_gap_px),
    )
    if lines is None:  # OpenCV returns None when it finds nothing
        return np.zeros((0, 4))
    return lines.reshape(-1, 4).astype(np.float64)


def _undirected_angle_diff(a: np.ndarray, b: float) -> np.ndarray:
    d = np.abs((a - b) % math.pi)
    return np.minimum(d, math.pi - d)


def select_similar_slope(segments: np.ndarray, tol_deg: float, max_offset_px: float | None = None) -> np.ndarray:
    """The segments within ``tol_deg`` (undirected) of the longest segment's direction
    and, when ``max_offset_px`` is given, with midpoints within that distance of its line."""
    if len(segments) == 0:
        return segments
    d = segments[:, 2:4] - segments[:, 0:2]
    ang = np.arctan2(d[:, 1], d[:, 0])
    i = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    keep = _undirected_angle_diff(ang, ang[i]) <= math.radians(tol_deg)
    if max_offset_px is not None:
        u = d[i] / np.linalg.norm(d[i])
        mid = 0.5 * (segments[:, 0:2] + segments[:, 2:4])
        keep &= np.abs((mid - segments[i, 0:2]) @ np.array([-u[1], u[0]])) <= max_offset_px
    return segments[keep]


def fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthogonal least-squares line through points (segments (n, 4) are read as their
    2n endpoints); returns (S, E), the extreme points projected onto it, S the upper
    one (smaller y; for an exactly horizontal line the left one)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2).astype(np.float32)
    vx, vy, x0, y0 = cv2.fitLine(pts, cv2.DIST_L2, 0, 1e-6, 1e-6).reshape(4).astype(np.float64)
    d = np.array([vx, vy])
    if d[1] < 0 or (d[1] == 0 and d[0] < 0):
        d = -d
    p0 = np.array([x0, y0])
    s = (pts.astype(np.float64) - p0) @ d
    return p0 + s.min() * d, p0 + s.max() * d


def extract_beacon_line(rgb, roi=None, params: ExtractionParams | None = None, region_mask=None) -> BeaconLine:
    """Beacon line L in an RGB image (module docstring).

    rgb: (H, W, 3) uint8 RGB.  roi: (x0, y0, x1, y1) pixels, end-exclusive (the
    detector box), or None for the whole image.  params: :class:`ExtractionParams`.
    region_mask: optional (H, W) bool, the target's mask: segmentation is then
    restricted to it as well (an instance mask instead of the paper's box).
    Returns a :class:`BeaconLine` (``.status`` says what failed, if anything).
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got shape {img.shape} dtype {img.dtype}")
    params = params or ExtractionParams()
    x0, y0, x1, y1 = _roi(img.shape, roi)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return BeaconLine(status="empty_region", roi=(x0, y0, x1, y1))
    crop = img[y0:y1, x0:x1]
    mask = segment_beacon(crop, params)
    if region_mask is not None:
        rm = np.asarray(region_mask, dtype=bool)
        if rm.shape != img.shape[:2]:
            raise ValueError(f"region_mask: expected shape {img.shape[:2]} to match rgb, got {rm.shape}")
        mask &= rm[y0:y1, x0:x1]
    res = BeaconLine(status="no_beacon_pixels", roi=(x0, y0, x1, y1), beacon_mask=mask)
    if int(mask.sum()) < max(int(params.min_pixels), 1):
        return res
    skel = zhang_suen_thinning(fill_holes(mask) if params.fill_holes else mask)
    res.skeleton = skel
    offset = np.array([x0, y0, x0, y0], dtype=np.float64)
    segs = detect_segments(skel, params, max(x1 - x0, y1 - y0))
    res.all_segments = segs + offset
    long_side = max(x1 - x0, y1 - y0)
    max_off = None if params.max_offset_frac is None else float(params.max_offset_frac) * long_side
    kept = select_similar_slope(segs, params.slope_tol_deg, max_off)
    if len(kept) == 0:
        res.status = "no_segments"
        return res
    res.segments = kept + offset
    s, e = fit_line(res.segments)
    if params.fit == "band":
        s, e = _band_line(mask, (x0, y0), s, e)
    res.start, res.end, res.status = s, e, "ok"
    return res


def _band_line(mask: np.ndarray, origin, S: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The centre line of the segmented band around the line SE (``fit="band"``)."""
    ys, xs = np.nonzero(mask)
    p = np.stack([xs, ys], axis=1).astype(np.float64) + np.asarray(origin, np.float64)
    d = (E - S) / np.linalg.norm(E - S)
    n = np.array([-d[1], d[0]])
    across = (p - S) @ n
    along = (p - S) @ d
    near = np.abs(across) <= 2.0 * float(np.median(np.abs(across))) + 2.0
    near &= (along >= -2.0) & (along <= float(np.linalg.norm(E - S)) + 2.0)
    if int(near.sum()) < 3:
        return S, E
    return fit_line(p[near])
