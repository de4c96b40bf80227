"""Training targets: 2D keypoints, their visibility, PVNet vector fields, Gaussian heatmaps.

numpy only (batched torch versions live in :mod:`hvnet.data.samples.dataset`).
Conventions: README "Conventions" (docs/ARCHITECTURE.md §1): pixels ``(x, y)`` with the
centre of the top-left pixel at (0, 0), so pixel ``(col, row)`` *is* the point
``p = (col, row)``; vector channels ``[x_0, y_0, x_1, y_1, …]``.

Default heatmap width
---------------------
The HVNet paper (Information 2022) §3.2 trains its confidence net on ``H_k(p) = exp(−‖p − x_k‖² / (2σ²))``
with σ = 0.3 px.  At σ = 0.3 the target is essentially one hot pixel (the
4-neighbours of a keypoint on a pixel centre get exp(−1/0.18) = 0.004), so
(a) the pixel grid cannot encode where inside the pixel the keypoint is, and
(b) almost no pixel carries supervision; worse, the highest on-grid value is
only exp(−0.5/0.18) = 0.06 when the keypoint sits on a pixel corner.
:func:`hvnet.benchmarks.dataloader.heatmap_sigma_study` (400 uniform
sub-pixel keypoints per cell, 256×256 maps, seed 0) decodes each target with
the arg-max and with :func:`soft_argmax` (centroid of the (2⌈3σ⌉+1)² window
around the arg-max), clean and with i.i.d. N(0, std) noise added (clipped at
0) as a stand-in for an imperfect prediction.  Mean errors in px:

=====  ===========  ==========  ==========  ==========  =============  ==============
σ px   argmax clean soft clean  soft n=.02  soft n=.1   >3 px at n=.1  pixels > 0.01
=====  ===========  ==========  ==========  ==========  =============  ==============
0.3    0.38         0.19        1.18        50.6        46 %           2.6
0.5    0.39         0.022       0.085       3.1         2.5 %          7.3
1.0    0.39         0.002       0.047       0.20        0 %            29
1.5    0.37         0.001       0.052       0.22        0 %            65
2.0    0.38         0.005       0.046       0.22        0 %            116
3.0    0.39         0.006       0.048       0.24        0 %            261
=====  ===========  ==========  ==========  ==========  =============  ==============

The arg-max is stuck at the ~0.38 px rounding error whatever σ; the
soft-arg-max recovers sub-pixel positions from σ ≈ 1 px on (σ = 0.3 keeps a
0.19 px bias, its neighbours carry no signal), and under noise σ ≤ 0.5 breaks
down (the corner-case peak drowns) while wide kernels slowly lose accuracy
(more noisy pixels in the window).  σ = 1 px has the lowest noisy error and
11× the supervised pixels of σ = 0.3, so :data:`DEFAULT_SIGMA_PX` = 1.0;
the paper's value stays one setting away (``sigma_px=HVNET_PAPER_SIGMA_PX``;
``SEED001_SIGMA_PX`` is the same value under its older name).
"""

from __future__ import annotations

import numpy as np

from hvnet.common.checks import as_float_array, check_finite, check_shape
from hvnet.geometry import project

__all__ = [
    "DEFAULT_SIGMA_PX",
    "HVNET_PAPER_SIGMA_PX",
    "SEED001_SIGMA_PX",
    "keypoints_2d",
    "visibility",
    "vector_field",
    "heatmaps",
    "soft_argmax",
]

#: The HVNet paper's (Information 2022) §3.2 heatmap standard deviation (pixels).
HVNET_PAPER_SIGMA_PX = 0.3
#: :data:`HVNET_PAPER_SIGMA_PX` under its older name (kept: it is a public key).
SEED001_SIGMA_PX = HVNET_PAPER_SIGMA_PX
#: The recommended heatmap standard deviation (pixels; see the module docstring): what
#: configs/data/bop.yaml's ``sigma_px`` sets (tests/data/test_targets.py keeps them equal).
DEFAULT_SIGMA_PX = 1.0

# Norms below this (px) count as "the pixel is the keypoint": zero vector.
_NORM_EPS = 1e-6


def _check_kp2d(kp_2d, name: str = "kp_2d") -> np.ndarray:
    return check_finite(check_shape(as_float_array(kp_2d, name), (None, 2), name), name)


def _check_mask(mask, name: str = "mask") -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"{name}: expected shape (H, W), got shape {m.shape} dtype {m.dtype}")
    return m.astype(bool, copy=False)


def keypoints_2d(keypoints_3d, K, R_m2c, t_m2c) -> np.ndarray:
    """Project model keypoints: (K, 3) mm model frame → (K, 2) px [x, y].

    K: (3, 3) intrinsics; R_m2c (3, 3), t_m2c (3,) mm.  Raises ``ValueError``
    when a keypoint lies at or behind the camera plane (z ≤ 0), where the
    projection is meaningless.
    """
    X = check_finite(
        check_shape(as_float_array(keypoints_3d, "keypoints_3d"), (None, 3), "keypoints_3d"), "keypoints_3d"
    )
    R = as_float_array(R_m2c, "R_m2c")
    t = as_float_array(t_m2c, "t_m2c").reshape(-1)
    z = X @ R[2] + t[2] if R.shape == (3, 3) and t.shape == (3,) else None
    if z is not None and np.any(z <= 0):
        raise ValueError(f"keypoints_3d: {int(np.sum(z <= 0))} keypoint(s) at or behind the camera (z ≤ 0 mm)")
    return project(X, K, R_m2c, t_m2c)


def visibility(kp_2d, width: int, height: int, mask=None, margin: float = 0.0) -> np.ndarray:
    """Which keypoints count as visible: (K,) bool.

    kp_2d: (K, 2) px.  A keypoint is *in the image* when its nearest pixel is:
    ``−0.5 + margin ≤ x < width − 0.5 − margin`` and the same for y (pixel
    centres are integers, so pixel i covers [i − 0.5, i + 0.5)).  ``margin`` px
    shrinks the rectangle (negative grows it).  With ``mask`` (H, W) bool, the
    nearest pixel must also lie on the mask (e.g. the visible mask: "not
    occluded") — note that keypoints that are not on the object's surface (a
    bounding-box or ring centre) are then never visible.
    Visibility does not remove keypoints from the targets: vector fields vote
    for all of them; only losses that need a visible peak (the HVNet paper's
    heatmap loss, λ_k) use it.
    """
    kp = _check_kp2d(kp_2d)
    lo = -0.5 + margin
    inside = (
        (kp[:, 0] >= lo) & (kp[:, 0] < width - 0.5 - margin) & (kp[:, 1] >= lo) & (kp[:, 1] < height - 0.5 - margin)
    )
    if mask is not None:
        m = check_shape(_check_mask(mask), (height, width), "mask")
        ij = np.rint(kp[inside]).astype(np.int64)
        on = np.zeros(len(kp), dtype=bool)
        on[inside] = m[np.clip(ij[:, 1], 0, height - 1), np.clip(ij[:, 0], 0, width - 1)]
        inside &= on
    return inside


def vector_field(mask, kp_2d) -> np.ndarray:
    """PVNet's unit-vector field: (2K, H, W) float32.

    mask: (H, W) bool object pixels.  kp_2d: (K, 2) px.
    At each object pixel p = (col, row): ``(x_k − p) / ‖x_k − p‖`` in channels
    ``2k`` (x) and ``2k + 1`` (y); zero off the mask.  A pixel that *is* the
    keypoint (‖x_k − p‖ < 1e-6 px) has no direction and gets the zero vector
    (never NaN).  Computed in float64, stored as float32.
    """
    m = _check_mask(mask)
    kp = _check_kp2d(kp_2d)
    h, w = m.shape
    out = np.zeros((2 * len(kp), h, w), dtype=np.float32)
    rows, cols = np.nonzero(m)
    if rows.size == 0 or len(kp) == 0:
        return out
    d = kp[:, None, :] - np.stack([cols, rows], axis=-1)[None].astype(np.float64)  # (K, N, 2)
    n = np.sqrt(np.sum(d * d, axis=-1, keepdims=True))
    d = np.where(n < _NORM_EPS, 0.0, d / np.maximum(n, _NORM_EPS))
    out[:, rows, cols] = d.transpose(0, 2, 1).reshape(2 * len(kp), -1)
    return out


def heatmaps(kp_2d, height: int, width: int, sigma_px: float, support=None) -> np.ndarray:
    """Gaussian keypoint heatmaps: (K, H, W) float32.

    ``H_k(p) = exp(−‖p − x_k‖² / (2σ²))``, peak 1 at the keypoint (< 1 on the
    grid when x_k is between pixel centres).  Separable, so it costs K·(H + W)
    exponentials plus one outer product.  A keypoint outside the image gives
    its tail inside (or an all-zero map far away).  ``support`` (H, W) bool, if
    given, zeroes the maps outside it (e.g. the dilated object mask; a
    keypoint off that region loses its peak — use it knowingly).
    sigma_px > 0; see the module docstring for the default.
    """
    kp = _check_kp2d(kp_2d)
    sigma = float(sigma_px)
    if not np.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"sigma_px: must be a positive number, got {sigma_px}")
    if int(height) <= 0 or int(width) <= 0:
        raise ValueError(f"height, width: must be positive, got {height}, {width}")
    inv = -0.5 / (sigma * sigma)
    gx = np.exp(inv * (np.arange(width, dtype=np.float64)[None, :] - kp[:, 0:1]) ** 2)  # (K, W)
    gy = np.exp(inv * (np.arange(height, dtype=np.float64)[None, :] - kp[:, 1:2]) ** 2)  # (K, H)
    out = gy.astype(np.float32)[:, :, None] * gx.astype(np.float32)[:, None, :]
    if support is not None:
        s = check_shape(_check_mask(support), (height, width), "support")
        out *= s[None]
    return out


def soft_argmax(heatmap, radius: int) -> tuple[np.ndarray, float]:
    """Sub-pixel peak of one heatmap (H, W): the arg-max refined by the centroid of
    the ``(2·radius + 1)²`` window around it (negative values clipped to 0).

    Returns ``(xy (2,) px, peak value)``.  An all-zero window returns the
    arg-max pixel itself.
    """
    hm = np.asarray(heatmap, dtype=np.float64)
    if hm.ndim != 2 or hm.size == 0:
        raise ValueError(f"heatmap: expected a non-empty (H, W) array, got shape {hm.shape}")
    r, c = np.unravel_index(int(np.argmax(hm)), hm.shape)
    r0, r1 = max(r - radius, 0), min(r + radius + 1, hm.shape[0])
    c0, c1 = max(c - radius, 0), min(c + radius + 1, hm.shape[1])
    win = np.clip(hm[r0:r1, c0:c1], 0.0, None)
    s = win.sum()
    if s <= 0:
        return np.array([float(c), float(r)]), float(hm[r, c])
    yy, xx = np.mgrid[r0:r1, c0:c1]
    return np.array([(win * xx).sum() / s, (win * yy).sum() / s]), float(hm[r, c])
