"""The Hough voting layer of the HVNet paper (Zhang, Xiao, Li, "Satellite Pose Estimation
via Only a Single Spatial Circle", Information 2022, §3.3): seeds by farthest point
sampling, cosine votes weighted by the confidence net's heatmaps, hard arg-max or a
soft arg-max.

Conventions: docs/ARCHITECTURE.md §1 — pixel ``(x, y)`` = (column, row) with the centre of
the top-left pixel at (0, 0); vector channels ``[x_0, y_0, x_1, y_1, …]``, the
vector at pixel ``p`` pointing from ``p`` toward keypoint ``k``.

The score (HVNet, §3.3)
-----------------------
For keypoint ``k`` and any image position ``p``::

    score_k(p) = H_k(p) · (1 / n_eff) · Σ_i w_i · cos(p − s_i, v_k(s_i))

``s_i`` are the seed pixels, ``v_k(s_i)`` the predicted direction at the seed
(it points from ``s_i`` toward the keypoint, so positions ``p`` on the ray in
front of ``s_i`` get cos ≈ 1, positions behind it cos ≈ −1), ``w_i`` ∈ {0, 1}
marks the distinct seeds and ``n_eff = Σ_i w_i``.  The paper sums the cosines;
dividing by ``n_eff`` only rescales each (b, k) map, so the arg-max is the
paper's, and the returned ``scores`` become interpretable: a perfect vote on a
heatmap peak of 1 scores 1, and always ``score_k(p) ≤ H_k(p)`` because every
cosine is ≤ 1 (negative heatmap values count as 0).  A zero direction (off-mask pixel, or a pixel that *is*
the keypoint) and a position that coincides with its seed contribute 0.

Seeds: farthest point sampling over the object pixels (``mask_prob >
mask_threshold``), the rule of :func:`hvnet.keypoints.farthest_point_sampling`
with ``init="center"``: the chosen set starts as the bounding-box centre of
the object pixels (not a seed), so the first seed is the object pixel
farthest from it and each further seed the object pixel farthest from all
earlier seeds; ties go to the lowest raster index (``y·W + x``).  It is a fixed loop of ``num_seeds``
steps over tensors.  With fewer object pixels than ``num_seeds`` the loop keeps
re-picking an already chosen pixel; such repeats get ``w_i = 0``, so they
change nothing (``n_eff`` counts the distinct seeds).

Candidates and the exactness argument
-------------------------------------
Evaluating the score at every pixel costs ``B·K·n·H·W`` (≈ 28 M cosines at
480×640, K = 9, n = 10).  Because the score is bounded by the heatmap,
``score_k(p) ≤ H_k(p)`` (heatmaps ≥ 0), it is evaluated only on each keypoint's
``candidates`` = M positions with the largest heatmap values.  Let ``h_M`` be
the M-th largest value.  Every position outside the candidates has
``H_k(p) ≤ h_M`` hence ``score_k(p) ≤ h_M``; so if the best candidate's score
is ``> h_M``, no outside position can beat it and the candidate arg-max *is*
the full-map arg-max.  ``exact[b, k]`` reports exactly that test (True as
well when the candidates are all positions).  On the fields of a trained
network the heatmap peak is narrow and the winner scores close to it, so the
test passes with small M; ``candidates=None`` evaluates every position (chunked
over seeds, memory O(B·K·H·W)) and is always exact.  Equal heatmap values at
the M-th place (e.g. the replicated border proxies below) may be cut
differently by another runtime's top-k (ONNX Runtime keeps the lower index);
results agree wherever ``exact`` holds and the winner is unique.

Choosing M (``B = 1, K = 9, n = 10``, ideal fields on a disc mask): the
layer's time hardly depends on M in 32…512 — the top-k and the seeds dominate,
both set by H·W, not M — while the full-map evaluation (``candidates=None``) is
much slower and needs O(B·K·H·W) temporaries, the candidate path a few MB (the
(B, H, W) seed distances; timings and memory: docs/BENCHMARKS.md, "Models and voting
layers").  On noisy fields a small M already returns the full-map arg-max for nearly
every keypoint (docs/NOTEBOOK.md, "Moved from the code"); M = 128 costs nothing extra
and leaves room for wide or multi-modal peaks, the soft window (radius 4 px ≈ 50
pixels) and the border proxies.

Keypoints outside the image (``border_margin``)
-----------------------------------------------
The heatmap exists only inside the image.  With ``border_margin = m > 0`` px
the candidate grid is extended by ``m`` px on every side, and a position
outside the image takes as its heatmap proxy the value at the *nearest
in-image pixel* (replicate padding, the corners take the corner pixel).  This
keeps ``score ≤ proxy heatmap`` (the exactness argument holds on the extended
grid) and lets the votes decide how far outside the keypoint lies along the
outward normal of a border pixel the confidence net lit up.  A keypoint far
outside whose heatmap tail never reaches the image cannot be found this way
(its score is ~0 everywhere) — that is a property of the paper's product
score, not of the grid.

Soft mode
---------
``mode="soft"``: a *local* soft-argmax over the candidates within
``soft_radius`` px of the hard winner ``c*``, with weights
``softmax(log(score) / temperature)`` = ``score^(1/τ) / Σ score^(1/τ)``
(scores ≤ 0 get weight 0) and the keypoint their weighted mean — sub-pixel,
differentiable w.r.t. ``vectors`` (through the seed directions) and
``heatmaps`` (the seed and candidate choices are piecewise constant).  The
softmax over the log-score rather than the raw score: with ``softmax(score / τ)``
every near-zero candidate keeps a weight floor ``exp(−peak/τ)`` and a narrow τ
snaps to the pixel grid, whereas ``score^(1/τ)`` of a Gaussian peak is again a
Gaussian (σ√τ wide), scale-free (a peak of 0.3 behaves like a peak of 1) and
without a floor.  τ = 0.5 (:data:`DEFAULT_TEMPERATURE`) and the 4 px radius (3 px
truncates σ = 2 px peaks) were chosen on synthetic sub-pixel keypoints, clean and
with heatmap noise (the comparison: docs/NOTEBOOK.md, "Moved from the code").

Outputs
-------
``scores`` (B, K): the hard winner's normalised score (both modes).

``covariance`` (B, K, 2, 2) px², PnP weights (its inverse) once floored by
:func:`hvnet.pose.pnp_covariances`: two pieces of evidence fused in information
form, ``Σ = (Σ_S⁻¹ + Σ_V⁻¹)⁻¹``:
``Σ_S`` the spread (second moment about the keypoint) of the soft weights
above — the shape of the score peak; ``Σ_V = σ_θ² · (Σ_i n_i n_iᵀ / r_i²)⁻¹``
the least-squares covariance of the seed rays' intersection, with ``n_i`` the
unit normal of seed ray i, ``r_i`` its distance to the keypoint and
``σ_θ² = mean_i 2(1 − cos θ_i)`` (≈ θ² for small angles) the rays' angular
scatter about the keypoint.  Noisier directions → larger ``σ_θ²`` → larger
Σ; nearly parallel rays (a keypoint far from the object) → large along the
rays; a wide or weak heatmap peak → larger ``Σ_S``.  It is not floored here:
a peak without spread stays (near) zero, so hvnet.pose's zero-spread rule
(:data:`~hvnet.pose.DEGENERATE_VARIANCE_PX2`) can give that keypoint no weight, and
every other covariance is floored once, at :data:`~hvnet.pose.COVARIANCE_FLOOR_PX2`
(the variance of a position uniform within one pixel); a small ``δ = 10⁻⁶`` px² on
``Σ_S``'s diagonal keeps it positive definite.
Computed in float64 (the fused 2×2 can be ill-conditioned), returned in the
input dtype.

``confidence`` (B, K) in [0, 1] (not differentiable): ``clamp(H_k(c*), 0, 1)``
× the fraction of the distinct seeds whose ray (from ``s_i`` along
``v_k(s_i)``) points toward the keypoint and passes within ``inlier_radius``
px of it.

``valid`` (B, K): False when the mask has fewer than 2 object pixels, when the
best score is not positive, or when anything came out non-finite.  Invalid
entries still hold finite numbers (the best candidate, which for an empty mask
is the heatmap peak), never NaN from the layer itself.  Negative heatmap
values count as 0.

Export: pure tensor ops (no Python branch on tensor values, no
``torch.linalg``), dynamic B/H/W; see ``tests/voting/test_hough.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from hvnet.common.checks import check_int, check_positive
from hvnet.pose.postprocess import MASK_THRESHOLD, ZERO_VECTOR_EPS

__all__ = ["hough_voting", "DEFAULT_CANDIDATES", "DEFAULT_TEMPERATURE", "DEFAULT_SOFT_RADIUS"]

#: Top-M heatmap candidates per keypoint (module docstring: "Choosing M").
DEFAULT_CANDIDATES = 128
#: Soft-argmax temperature: weights ∝ score^(1/τ) (softmax of log-score / τ).
DEFAULT_TEMPERATURE = 0.5
#: Radius (px) of the soft-argmax / covariance window around the hard winner.
DEFAULT_SOFT_RADIUS = 4.0

_TINY = 1e-30  # scores below this get (practically) no soft weight
_DELTA = 1e-6  # px²: keeps the 2×2 inversions finite
_VAR_THETA_MIN = 1e-8  # rad²: the seed rays' angular variance is at least this (0.1 mrad std)


def _inv2(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor):
    """Inverse of the symmetric 2×2 [[a, b], [b, c]] (positive definite) → (a', b', c')."""
    det = (a * c - b * b).clamp_min(1e-300)
    return c / det, -b / det, a / det


def _check_inputs(mask_prob, vectors, heatmaps):
    for name, t in (("mask_prob", mask_prob), ("vectors", vectors), ("heatmaps", heatmaps)):
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if heatmaps.ndim != 4 or not heatmaps.is_floating_point():
        raise ValueError(
            f"heatmaps: expected a float (B, K, H, W) tensor, got shape {tuple(heatmaps.shape)} dtype {heatmaps.dtype}"
        )
    B, K, H, W = heatmaps.shape
    if K < 1 or H < 1 or W < 1:
        raise ValueError(f"heatmaps: expected K, H, W >= 1, got shape {tuple(heatmaps.shape)}")
    if vectors.ndim != 4 or tuple(vectors.shape) != (B, 2 * K, H, W):
        raise ValueError(f"vectors: expected shape (B, 2K, H, W) = {(B, 2 * K, H, W)}, got {tuple(vectors.shape)}")
    if not vectors.is_floating_point():
        raise ValueError(f"vectors: expected a float tensor, got dtype {vectors.dtype}")
    if mask_prob.ndim == 4:
        if mask_prob.shape[1] != 1:
            raise ValueError(f"mask_prob: expected shape (B, 1, H, W) or (B, H, W), got {tuple(mask_prob.shape)}")
        mask_prob = mask_prob[:, 0]
    if mask_prob.ndim != 3 or tuple(mask_prob.shape) != (B, H, W):
        raise ValueError(
            f"mask_prob: expected shape (B, 1, H, W) or (B, H, W) with B, H, W = {(B, H, W)}, "
            f"got {tuple(mask_prob.shape)}"
        )
    return mask_prob


def _size_tensor(size, device) -> torch.Tensor:
    """A shape value as a 0-d int64 tensor, built from tensor ops so that an
    export with dynamic shapes keeps it symbolic (``% SymInt`` does not export)."""
    return torch.arange(size, device=device)[-1] + 1


def _unravel(flat_idx: torch.Tensor, width: torch.Tensor):
    """Raster index → (x, y) integer pixel coordinates for a row length ``width``."""
    y = torch.div(flat_idx, width, rounding_mode="floor")
    return flat_idx - y * width, y


def _safe_unit(x: torch.Tensor, y: torch.Tensor):
    """(x, y) / ‖(x, y)‖, zero (no direction) where the norm is < ZERO_VECTOR_EPS (no NaN, finite gradients)."""
    n = torch.sqrt(x * x + y * y)
    inv = torch.where(n > ZERO_VECTOR_EPS, 1.0 / n.clamp_min(ZERO_VECTOR_EPS), torch.zeros_like(n))
    return x * inv, y * inv


def _seeds(mask_prob: torch.Tensor, threshold: float, num_seeds: int, dtype: torch.dtype):
    """Farthest point sampling over ``mask_prob > threshold`` (module docstring).

    mask_prob: (B, H, W).  Returns seed raster indices (B, n) int64, seed
    positions (B, n, 2) px [x, y], distinct-seed weights (B, n) and the object
    pixel count (B,).
    """
    B, H, W = mask_prob.shape
    dev = mask_prob.device
    obj = mask_prob > threshold  # (B, H, W) bool
    objf = obj.to(dtype)
    count = objf.sum(dim=(1, 2))  # (B,)
    xs = torch.arange(W, device=dev, dtype=dtype).view(1, W)
    ys = torch.arange(H, device=dev, dtype=dtype).view(1, H)
    # bounding-box centre of the object pixels (as hvnet.keypoints.farthest_point_sampling)
    col_any = obj.any(dim=1)  # (B, W)
    row_any = obj.any(dim=2)  # (B, H)
    big = float(max(H, W))
    cx = 0.5 * (
        torch.where(col_any, xs, torch.full_like(xs, big)).amin(dim=1, keepdim=True)
        + torch.where(col_any, xs, torch.full_like(xs, -1.0)).amax(dim=1, keepdim=True)
    )  # (B, 1)
    cy = 0.5 * (
        torch.where(row_any, ys, torch.full_like(ys, big)).amin(dim=1, keepdim=True)
        + torch.where(row_any, ys, torch.full_like(ys, -1.0)).amax(dim=1, keepdim=True)
    )

    def dist2(px, py):  # (B, 1) each → (B, H, W), separable: one pass over the grid
        return ((ys - py) ** 2).unsqueeze(2) + ((xs - px) ** 2).unsqueeze(1)

    # Squared distance to the chosen set ({bbox centre} at first); -1 off the mask so
    # background is never chosen while an object pixel is left.
    d2 = torch.where(obj, dist2(cx, cy), torch.full_like(objf, -1.0))
    w_t = _size_tensor(W, dev)
    idx_list, w_list = [], []
    for _ in range(num_seeds):  # fixed number of steps: traceable / exportable
        best, j = d2.reshape(B, H * W).max(dim=1)  # first index on ties
        idx_list.append(j)
        w_list.append(best)
        jx, jy = _unravel(j, w_t)
        sx = jx.to(dtype).unsqueeze(1)
        sy = jy.to(dtype).unsqueeze(1)
        d2 = torch.minimum(d2, dist2(sx, sy))
    idx = torch.stack(idx_list, dim=1)  # (B, n)
    gap = torch.stack(w_list, dim=1)  # (B, n) distance² of each pick to the earlier set
    # distinct: the first pick iff there is an object pixel (it may sit on the
    # bbox centre, distance 0); a later pick iff it is > 0 from every earlier seed
    first = (count > 0).to(dtype).unsqueeze(1)
    later = (gap[:, 1:] > 0).to(dtype)
    weights = torch.cat([first, later], dim=1)
    ix, iy = _unravel(idx, w_t)
    pos = torch.stack([ix.to(dtype), iy.to(dtype)], dim=-1)
    return idx, pos, weights, count


def _candidate_grid(heatmaps: torch.Tensor, margin: int):
    """The heatmap on the candidate grid, flattened: (B, K, H'·W'), H', W'.

    The grid is the image extended by ``margin`` px on every side (its first
    column/row is at −margin px), outside values replicated from the border.
    """
    if margin > 0:
        # nearest in-image pixel as the heatmap proxy outside the image
        heatmaps = F.pad(heatmaps, (margin, margin, margin, margin), mode="replicate")
    B, K, Hp, Wp = heatmaps.shape
    return heatmaps.reshape(B, K, Hp * Wp), Hp, Wp


class _Settings(NamedTuple):
    """The checked keyword arguments of :func:`hough_voting`."""

    num_seeds: int
    mode: str
    mask_threshold: float
    temperature: float
    candidates: int | None
    border_margin: int
    soft_radius: float
    inlier_radius: float


def _check_settings(
    num_seeds, mode, mask_threshold, temperature, candidates, border_margin, soft_radius, inlier_radius
) -> _Settings:
    if mode not in ("hard", "soft"):
        raise ValueError(f"mode: expected 'hard' or 'soft', got {mode!r}")
    try:
        mask_threshold = float(mask_threshold)
    except (TypeError, ValueError):
        raise ValueError(f"mask_threshold: expected a number, got {mask_threshold!r}") from None
    return _Settings(
        num_seeds=check_int(num_seeds, "num_seeds", 1),
        mode=mode,
        mask_threshold=mask_threshold,
        temperature=check_positive(temperature, "temperature"),
        candidates=None if candidates is None else check_int(candidates, "candidates", 1),
        border_margin=check_int(border_margin, "border_margin", 0),
        soft_radius=check_positive(soft_radius, "soft_radius"),
        inlier_radius=check_positive(inlier_radius, "inlier_radius"),
    )


class _Seeds(NamedTuple):
    """The seeds and their directions.  pos: (B, n, 2) px [x, y]; weights: (B, n) 1 = distinct;
    count: (B,) object pixels; vx, vy: (B, K, n) unit directions at the seeds (0: none);
    n_eff: (B,) distinct seeds (≥ 1); x, y: (B, 1, 1, n) positions; wn: (B, 1, 1, n) weights / n_eff."""

    pos: torch.Tensor
    weights: torch.Tensor
    count: torch.Tensor
    vx: torch.Tensor
    vy: torch.Tensor
    n_eff: torch.Tensor
    x: torch.Tensor
    y: torch.Tensor
    wn: torch.Tensor


def _seed_directions(mask_prob, vectors, threshold: float, n: int, dtype: torch.dtype) -> _Seeds:
    """Farthest-point seeds of the object (:func:`_seeds`) and the unit directions there."""
    B, K2, H, W = vectors.shape
    K = K2 // 2
    seed_idx, seed_pos, seed_w, count = _seeds(mask_prob, threshold, n, dtype)
    vec = vectors.to(dtype).reshape(B, 2 * K, H * W)
    vs = torch.gather(vec, 2, seed_idx.unsqueeze(1).expand(B, 2 * K, n)).reshape(B, K, 2, n)
    vx, vy = _safe_unit(vs[:, :, 0], vs[:, :, 1])  # (B, K, n)
    n_eff = seed_w.sum(dim=1).clamp_min(1.0)  # (B,)
    seed_wn = (seed_w / n_eff.unsqueeze(1)).view(B, 1, 1, n)  # (B, 1, 1, n)
    sx = seed_pos[..., 0].view(B, 1, 1, n)
    sy = seed_pos[..., 1].view(B, 1, 1, n)
    return _Seeds(seed_pos, seed_w, count, vx, vy, n_eff, sx, sy, seed_wn)


def _candidates(heatmaps: torch.Tensor, margin: int, candidates: int | None):
    """Candidate positions and heatmap values (module docstring: "Candidates").

    Returns (values (B, K, C) ≥ 0, x (B, K, C) px, y (B, K, C) px, the exactness bound
    (B, K) — the C-th largest value, None when every grid position is a candidate —,
    grid height H', grid width W')."""
    B, K = heatmaps.shape[:2]
    dtype = heatmaps.dtype
    flat, Hp, Wp = _candidate_grid(heatmaps, margin)
    Np = Hp * Wp
    if candidates is None:
        vals = flat.clamp_min(0.0)
        cidx = torch.arange(Np, device=heatmaps.device).view(1, 1, Np).expand(B, K, Np)
        exact_bound = None
    else:
        k = min(candidates, Np)
        vals, cidx = torch.topk(flat, k, dim=2)  # sorted, largest first
        vals = vals.clamp_min(0.0)  # negative heatmap values count as 0
        exact_bound = vals[..., -1]
    cix, ciy = _unravel(cidx, _size_tensor(Wp, heatmaps.device))
    return vals, cix.to(dtype) - float(margin), ciy.to(dtype) - float(margin), exact_bound, Hp, Wp


def _votes(cx: torch.Tensor, cy: torch.Tensor, seeds: _Seeds, chunked: bool) -> torch.Tensor:
    """(1 / n_eff) Σ_i w_i cos(c − s_i, v_k(s_i)) at the candidates (B, K, C); ``chunked``:
    one seed at a time (O(B·K·C) memory, for the every-position grid)."""
    n = seeds.x.shape[-1]
    if chunked:
        vote = torch.zeros_like(cx)
        for i in range(n):  # chunk over seeds: O(B·K·N) memory
            ux = cx - seeds.x[..., i]
            uy = cy - seeds.y[..., i]
            ux, uy = _safe_unit(ux, uy)
            vote = vote + (ux * seeds.vx[..., i : i + 1] + uy * seeds.vy[..., i : i + 1]) * seeds.wn[..., i]
        return vote
    ux, uy = _safe_unit(cx.unsqueeze(-1) - seeds.x, cy.unsqueeze(-1) - seeds.y)  # (B, K, C, n)
    return ((ux * seeds.vx.unsqueeze(2) + uy * seeds.vy.unsqueeze(2)) * seeds.wn).sum(dim=-1)


def _soft_weights(score, cx, cy, hx, hy, soft_radius: float, temperature: float) -> torch.Tensor:
    """Local soft-argmax weights (B, K, C) ∝ score^(1/τ) within ``soft_radius`` of the hard winner."""
    dxw = cx - hx.unsqueeze(-1)
    dyw = cy - hy.unsqueeze(-1)
    near = dxw * dxw + dyw * dyw <= soft_radius * soft_radius
    log_score = torch.log(score.clamp_min(_TINY))
    logits = torch.where(near, log_score / temperature, torch.full_like(score, -1e30))
    return torch.softmax(logits, dim=2)


def _covariance(wsm, cx, cy, kx, ky, seeds: _Seeds, dtype: torch.dtype) -> torch.Tensor:
    """(B, K, 2, 2) px²: the score spread Σ_S fused with the seed-ray intersection Σ_V
    (module docstring: "Outputs"); not floored (hvnet.pose floors it for PnP).

    Small (B, K, C) / (B, K, n) tensors, computed in float64: the fused 2×2 information can
    be ill-conditioned (nearly parallel rays), float32 is not enough."""
    B, _, _, n = seeds.x.shape
    f8 = torch.float64
    w8 = wsm.to(f8)
    ex = cx.to(f8) - kx.to(f8).unsqueeze(-1)
    ey = cy.to(f8) - ky.to(f8).unsqueeze(-1)
    s_xx = (w8 * ex * ex).sum(dim=2) + _DELTA
    s_yy = (w8 * ey * ey).sum(dim=2) + _DELTA
    s_xy = (w8 * ex * ey).sum(dim=2)
    i_xx, i_xy, i_yy = _inv2(s_xx, s_xy, s_yy)  # information of the score spread
    rx = kx.unsqueeze(-1) - seeds.x.view(B, 1, n)  # (B, K, n): seed → keypoint
    ry = ky.unsqueeze(-1) - seeds.y.view(B, 1, n)
    rx8, ry8, vx8, vy8 = rx.to(f8), ry.to(f8), seeds.vx.to(f8), seeds.vy.to(f8)
    r2 = rx8 * rx8 + ry8 * ry8
    has_dir = (vx8 * vx8 + vy8 * vy8 > 0.25).to(f8)  # unit vs zero direction
    om = seeds.weights.to(f8).view(B, 1, n) * has_dir  # (B, K, n) seeds that vote
    along8 = rx8 * vx8 + ry8 * vy8
    cos_r = along8 / torch.sqrt(r2).clamp_min(ZERO_VECTOR_EPS)
    var_theta = (om * 2.0 * (1.0 - cos_r)).sum(dim=-1) / om.sum(dim=-1).clamp_min(1.0)  # rad²
    # normal n_i = (−vy, vx); lateral std at the keypoint = r_i · σ_θ
    g_w = om / r2.clamp_min(1.0)
    g_xx = (g_w * vy8 * vy8).sum(dim=-1)
    g_yy = (g_w * vx8 * vx8).sum(dim=-1)
    g_xy = -(g_w * vx8 * vy8).sum(dim=-1)
    inv_var = 1.0 / var_theta.clamp_min(_VAR_THETA_MIN)
    c_xx, c_xy, c_yy = _inv2(i_xx + g_xx * inv_var, i_xy + g_xy * inv_var, i_yy + g_yy * inv_var)
    return torch.stack([torch.stack([c_xx, c_xy], -1), torch.stack([c_xy, c_yy], -1)], -2).to(dtype)


@torch.no_grad()
def _confidence_and_validity(
    kx, ky, best, h_best, exact_bound, grid_hw, candidates, seeds: _Seeds, inlier_radius: float, dtype: torch.dtype
):
    """(confidence (B, K), valid (B, K), exact (B, K)): module docstring, "Outputs"."""
    B, _, _, n = seeds.x.shape
    rx = kx.unsqueeze(-1) - seeds.x.view(B, 1, n)  # (B, K, n): seed → keypoint
    ry = ky.unsqueeze(-1) - seeds.y.view(B, 1, n)
    perp = torch.abs(rx * seeds.vy - ry * seeds.vx)
    along = rx * seeds.vx + ry * seeds.vy
    inlier = ((along > 0) & (perp <= inlier_radius)).to(dtype)
    frac = (inlier * seeds.weights.view(B, 1, n)).sum(dim=-1) / seeds.n_eff.view(B, 1)
    confidence = h_best.clamp(0.0, 1.0) * frac
    finite = torch.isfinite(best) & torch.isfinite(kx) & torch.isfinite(ky)
    valid = (seeds.count >= 2).view(B, 1) & (best > 0) & finite
    if exact_bound is None:
        exact = torch.ones_like(valid)
    else:
        # every grid position is a candidate when H'·W' <= M (a tensor, so that
        # an export with dynamic shapes keeps the test)
        Hp, Wp = grid_hw
        n_grid = _size_tensor(Hp, kx.device) * _size_tensor(Wp, kx.device)
        exact = (best > exact_bound) | (n_grid <= candidates)
    confidence = torch.where(valid, confidence, torch.zeros_like(confidence))
    return confidence, valid, exact


def hough_voting(
    mask_prob: torch.Tensor,
    vectors: torch.Tensor,
    heatmaps: torch.Tensor,
    num_seeds: int = 10,
    mode: str = "hard",
    *,
    mask_threshold: float = MASK_THRESHOLD,
    temperature: float = DEFAULT_TEMPERATURE,
    candidates: int | None = DEFAULT_CANDIDATES,
    border_margin: int = 0,
    soft_radius: float = DEFAULT_SOFT_RADIUS,
    inlier_radius: float = 2.0,
) -> dict[str, torch.Tensor]:
    """The Hough voting layer of HVNet (Information 2022, §3.3), batched over B and K.

    mask_prob: (B, 1, H, W) or (B, H, W) object probability (after sigmoid /
      softmax); object pixels are ``mask_prob > mask_threshold``.
    vectors: (B, 2K, H, W) directions toward the keypoints, channels
      ``[x_0, y_0, x_1, y_1, …]``; normalised here (any length > 1e-6 → unit,
      shorter → no vote).
    heatmaps: (B, K, H, W) ≥ 0, the confidence net's keypoint heatmaps.
    num_seeds: n, the farthest-point seeds (the paper: 10).
    mode: ``"hard"`` (arg-max, the paper) or ``"soft"`` (local soft-argmax,
      differentiable, sub-pixel).
    temperature: τ > 0, soft weights ∝ score^(1/τ) (a softmax of log-score / τ).
    candidates: M, the top-M heatmap positions per keypoint where the score is
      evaluated (``None``: every position of the grid, exact, slower).
    border_margin: m ≥ 0 px; extends the candidate grid m px beyond every
      image border (heatmap proxy: the nearest in-image pixel).
    soft_radius: px, the soft-argmax / covariance window around the hard winner.
    inlier_radius: px, a seed ray passing this close to the keypoint counts
      toward ``confidence``.

    Returns a dict of tensors (dtype of ``heatmaps``):
      ``keypoints`` (B, K, 2) px [x, y]; ``scores`` (B, K) the hard winner's
      normalised score (≤ the heatmap value there); ``confidence`` (B, K) in
      [0, 1]; ``covariance`` (B, K, 2, 2) px²; ``valid`` (B, K) bool;
      ``exact`` (B, K) bool (the candidate arg-max is the full-grid arg-max);
      ``seeds`` (B, n, 2) px [x, y]; ``seed_weights`` (B, n) (1 = distinct seed).
    See the module docstring for the definitions and degenerate cases.
    """
    mask_prob = _check_inputs(mask_prob, vectors, heatmaps)
    st = _check_settings(
        num_seeds, mode, mask_threshold, temperature, candidates, border_margin, soft_radius, inlier_radius
    )
    dtype = heatmaps.dtype
    seeds = _seed_directions(mask_prob, vectors, st.mask_threshold, st.num_seeds, dtype)
    vals, cx, cy, exact_bound, Hp, Wp = _candidates(heatmaps, st.border_margin, st.candidates)
    score = vals * _votes(cx, cy, seeds, chunked=st.candidates is None)  # (B, K, C)

    # hard winner, first index on ties
    best, a = score.max(dim=2)  # (B, K)
    a1 = a.unsqueeze(-1)
    hx = torch.gather(cx, 2, a1).squeeze(-1)
    hy = torch.gather(cy, 2, a1).squeeze(-1)
    h_best = torch.gather(vals, 2, a1).squeeze(-1)
    wsm = _soft_weights(score, cx, cy, hx, hy, st.soft_radius, st.temperature)  # (B, K, C)
    if st.mode == "soft":
        kx = (wsm * cx).sum(dim=2)
        ky = (wsm * cy).sum(dim=2)
    else:
        kx, ky = hx, hy

    covariance = _covariance(wsm, cx, cy, kx, ky, seeds, dtype)
    confidence, valid, exact = _confidence_and_validity(
        kx, ky, best, h_best, exact_bound, (Hp, Wp), st.candidates, seeds, st.inlier_radius, dtype
    )
    return {
        "keypoints": torch.stack([kx, ky], dim=-1),
        "scores": best,
        "confidence": confidence,
        "covariance": covariance,
        "valid": valid,
        "exact": exact,
        "seeds": seeds.pos,
        "seed_weights": seeds.weights,
    }
