"""Ours, after the L–V paper §6 ("Future Work"): the rotation ψ about ``X_C`` that L–V
ignores, from the change of the beacon's projected length.  The paper only
proposes it ("since there are no experiments, we are simply making
assumptions"); this module is our realisation and is labelled as such in
every table.

Pose model (:func:`hvnet.baselines.lv.sim.plug_rotation`):
``R = Rz(φ) Rx(ψ) Ry(θ)``; ψ tilts the plug's axis out of the image plane, so
the beacon (length ``L_b``) projects shorter, ≈ ``cos ψ``.  Two estimators:

* :func:`tilt_from_length` (§6's idea): the measured length ℓ of the segmented
  beacon along line L is matched with the exact projection of the beacon's ends
  under ``Rz(φ̂) Rx(ψ) Ry(θ̂)`` at the measured centre C, over a grid of ψ on
  each side of 0 (perspective makes ℓ(ψ) slightly asymmetric).  Length alone
  gives only |ψ| (cos ψ is even), and it is flat near ψ = 0: dℓ/ℓ = −tan ψ dψ,
  so a 1 px length error on a 120 px beacon is ±7° at ψ = 5° and ±1.3° at 20°.
  The sign comes from the depth image: the plug's lower half farther than its
  upper half → ψ > 0 (:func:`tilt_sign_from_depth`).
* :func:`tilt_from_depth` (ours, a depth camera makes it possible): the
  principal direction of the back-projected surface points of the target mask
  (its middle 60 % along L, leaving out an end cap turned towards the camera)
  is the plug's axis ``a = Rz(φ) (0, cos ψ, sin ψ)``, so
  ``ψ = atan2(a_z, ‖a_xy‖)`` with a pointing down the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hvnet.geometry.camera import backproject, project
from hvnet.geometry.rotations import rot_x, rot_y, rot_z

__all__ = ["TiltResult", "beacon_length_px", "tilt_from_length", "tilt_sign_from_depth", "tilt_from_depth"]


@dataclass(frozen=True)
class TiltResult:
    """psi_deg: ψ (NaN unless ok); status: ``"ok"`` | ``"at_zero"`` (the beacon is no
    shorter than at ψ = 0: ψ = 0 returned) | ``"clamped"`` (shorter than the grid
    allows) | ``"no_data"``."""

    psi_deg: float
    status: str

    @property
    def ok(self) -> bool:
        return self.status in ("ok", "at_zero", "clamped")


def beacon_length_px(beacon_mask, offset, line_start, line_end, band_px: float = 3.0) -> float:
    """Extent (pixels) of the segmented beacon along line L: pixels within
    ``band_px`` + half the band's width of L, projected on L's direction,
    max − min + 1 (pixel centres span one pixel less than the region)."""
    m = np.asarray(beacon_mask, dtype=bool)
    ys, xs = np.nonzero(m)
    if xs.size == 0 or line_start is None or line_end is None:
        return math.nan
    p = np.stack([xs, ys], axis=1).astype(np.float64) + np.asarray(offset, dtype=np.float64)
    S, E = np.asarray(line_start, np.float64), np.asarray(line_end, np.float64)
    d = (E - S) / np.linalg.norm(E - S)
    n = np.array([-d[1], d[0]])
    across = (p - S) @ n
    width = float(np.percentile(np.abs(across), 90))
    keep = np.abs(across) <= width + band_px
    along = (p[keep] - S) @ d
    return float(along.max() - along.min() + 1.0)


def _model_lengths(
    psi_deg: np.ndarray, theta_deg: float, phi_deg: float, center_cam, K, radius_mm: float, beacon_length_mm: float
) -> np.ndarray:
    ends = np.array([[0.0, -beacon_length_mm / 2, -radius_mm], [0.0, beacon_length_mm / 2, -radius_mm]])
    R = rot_z(phi_deg) @ rot_x(psi_deg) @ rot_y(theta_deg)  # (G, 3, 3)
    t = np.broadcast_to(np.asarray(center_cam, np.float64), (len(psi_deg), 3))
    uv = project(ends, K, R, t)  # (G, 2, 2)
    return np.linalg.norm(uv[:, 1] - uv[:, 0], axis=1)


def tilt_from_length(
    length_px: float,
    theta_deg: float,
    phi_deg: float,
    center_cam,
    K,
    radius_mm: float,
    beacon_length_mm: float,
    sign: int = 1,
    max_deg: float = 70.0,
    step_deg: float = 0.05,
) -> TiltResult:
    """ψ from the beacon's projected length (module docstring).

    length_px: measured ℓ; theta_deg, phi_deg: the L–V estimate; center_cam: (3,) mm;
    K: (3, 3); radius_mm: beacon radius; beacon_length_mm: L_b; sign: +1 / −1, the
    branch (from :func:`tilt_sign_from_depth`); max_deg, step_deg: the ψ grid.
    """
    c = np.asarray(center_cam, np.float64)
    if not (
        math.isfinite(length_px) and np.all(np.isfinite(c)) and math.isfinite(theta_deg) and math.isfinite(phi_deg)
    ):
        return TiltResult(math.nan, "no_data")
    sgn = 1.0 if sign >= 0 else -1.0
    grid = np.arange(0.0, max_deg + step_deg / 2, step_deg)
    lengths = _model_lengths(sgn * grid, theta_deg, phi_deg, c, K, radius_mm, beacon_length_mm)
    if length_px >= lengths[0]:
        return TiltResult(0.0, "at_zero")
    below = np.flatnonzero(lengths <= length_px)
    if below.size == 0:
        return TiltResult(sgn * float(grid[-1]), "clamped")
    i = int(below[0])  # first grid point at or under ℓ: interpolate on [i − 1, i]
    l0, l1 = lengths[i - 1], lengths[i]
    frac = (l0 - length_px) / (l0 - l1) if l0 != l1 else 0.0
    return TiltResult(sgn * float(grid[i - 1] + frac * step_deg), "ok")


def _axis_coordinate(mask: np.ndarray, line_start, line_end) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ys, xs = np.nonzero(mask)
    S, E = np.asarray(line_start, np.float64), np.asarray(line_end, np.float64)
    d = (E - S) / np.linalg.norm(E - S)
    return xs, ys, (np.stack([xs, ys], 1) - 0.5 * (S + E)) @ d


def tilt_sign_from_depth(depth_mm, mask, line_start, line_end) -> int:
    """+1 when the target's lower half (along L, downwards) is farther than its
    upper half (median valid depths), −1 when nearer, 0 when unknown."""
    if line_start is None or line_end is None:
        return 0
    depth = np.asarray(depth_mm, np.float64)
    xs, ys, s = _axis_coordinate(np.asarray(mask, bool), line_start, line_end)
    z = depth[ys, xs]
    ok = np.isfinite(z) & (z > 0)
    lower, upper = z[ok & (s > 0)], z[ok & (s < 0)]
    if lower.size == 0 or upper.size == 0:
        return 0
    diff = float(np.median(lower) - np.median(upper))
    return 0 if diff == 0 else (1 if diff > 0 else -1)


def tilt_from_depth(
    depth_mm, mask, K, line_start=None, line_end=None, min_points: int = 50, keep_frac: float = 0.6
) -> TiltResult:
    """ψ from the principal direction of the target's back-projected depth points
    (module docstring); the direction is oriented along L (downwards) when given,
    else towards +y.  With L given only the middle ``keep_frac`` of the target along
    L is used: an end cap turned towards the camera would tilt the direction."""
    depth = np.asarray(depth_mm, np.float64)
    m = np.asarray(mask, bool) & np.isfinite(depth) & (depth > 0)
    if line_start is not None and line_end is not None:
        xs, ys, s = _axis_coordinate(m, line_start, line_end)
        if xs.size:
            lo, hi = float(s.min()), float(s.max())
            mid, half = 0.5 * (lo + hi), 0.5 * keep_frac * (hi - lo)
            keep = np.abs(s - mid) <= half
            xs, ys = xs[keep], ys[keep]
    else:
        ys, xs = np.nonzero(m)
    if xs.size < min_points:
        return TiltResult(math.nan, "no_data")
    P = backproject(np.stack([xs, ys], 1).astype(np.float64), depth[ys, xs], K)
    P = P - P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P, full_matrices=False)
    a = Vt[0]
    if line_start is not None and line_end is not None:
        d = np.asarray(line_end, np.float64) - np.asarray(line_start, np.float64)
        if d[1] < 0:
            d = -d
        if a[:2] @ d < 0:
            a = -a
    elif a[1] < 0:
        a = -a
    return TiltResult(math.degrees(math.atan2(a[2], math.hypot(a[0], a[1]))), "ok")
