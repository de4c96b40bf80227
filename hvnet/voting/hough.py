"""Seed 001's Hough voting layer (§3.3): seeds by farthest point sampling, cosine
votes weighted by the confidence net's heatmaps, hard arg-max or a soft arg-max.

Conventions: DESIGN.md §1 — pixel ``(x, y)`` = (column, row) with the centre of
the top-left pixel at (0, 0); vector channels ``[x_0, y_0, x_1, y_1, …]``, the
vector at pixel ``p`` pointing from ``p`` toward keypoint ``k``.

The score (seed 001, §3.3)
--------------------------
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

Choosing M (measured, ``B = 1, K = 9, n = 10``, 1 CPU thread of a shared
2-core machine, ideal fields on a disc mask): at 480×640 the layer takes
≈ 15 ms for any M in 32…512 (top-k costs ≈ 6 ms and the seeds ≈ 7 ms —
both set by H·W, not M), ≈ 6 ms at 240×320; the full-map evaluation
(``candidates=None``) ≈ 580 ms / 110 ms and ≈ 230 MB / 35 MB of
temporaries, the candidate path a few MB (the (B, H, W) seed distances).
With 30–50 % random directions and uniform heatmap noise up to 0.2 on
160×120 maps, M ≥ 16 already returned the full-map arg-max for 99–100 % of
the keypoints (``exact`` true for ≥ 97 %).  M = 128 costs nothing extra and
leaves room for wide or multi-modal peaks, the soft window (radius 4 px ≈ 50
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
softmax over the log-score rather than the raw score is a measured choice:
with ``softmax(score / τ)`` every near-zero candidate keeps a weight floor
``exp(−peak/τ)`` and a narrow τ snaps to the pixel grid, whereas
``score^(1/τ)`` of a Gaussian peak is again a Gaussian (σ√τ wide), scale-free
(a peak of 0.3 behaves like a peak of 1) and without a floor.  Mean / max error
(px) of the soft keypoint on σ = 1 px heatmaps, 300 uniform sub-pixel
keypoints, window radius 4 px, clean and with uniform heatmap noise:

==========================  =========  ==========  ==========
weights                     clean      noise 0.02  noise 0.05
==========================  =========  ==========  ==========
softmax(score / 0.1)        0.14/0.20  0.14/0.25   0.16/0.38
softmax(score / 0.2)        0.09/0.13  0.10/0.16   0.11/0.29
softmax(log score / 0.25)   0.02/0.03  0.03/0.09   0.07/0.20
softmax(log score / 0.5)    0.00/0.00  0.02/0.05   0.06/0.14
softmax(log score / 1.0)    0.00/0.00  0.05/0.14   0.11/0.33
==========================  =========  ==========  ==========

so τ = 0.5 (:data:`DEFAULT_TEMPERATURE`); radius 4 px (3 px truncates σ = 2
px peaks: 0.10 px mean error there vs 0.03 px at 4 px).

Outputs
-------
``scores`` (B, K): the hard winner's normalised score (both modes).

``covariance`` (B, K, 2, 2) px², usable as PnP weights (its inverse): two
pieces of evidence fused in information form, ``Σ = (Σ_S⁻¹ + Σ_V⁻¹)⁻¹ + I/12``:
``Σ_S`` the spread (second moment about the keypoint) of the soft weights
above — the shape of the score peak; ``Σ_V = σ_θ² · (Σ_i n_i n_iᵀ / r_i²)⁻¹``
the least-squares covariance of the seed rays' intersection, with ``n_i`` the
unit normal of seed ray i, ``r_i`` its distance to the keypoint and
``σ_θ² = mean_i 2(1 − cos θ_i)`` (≈ θ² for small angles) the rays' angular
scatter about the keypoint.  Noisier directions → larger ``σ_θ²`` → larger
Σ; nearly parallel rays (a keypoint far from the object) → large along the
rays; a wide or weak heatmap peak → larger ``Σ_S``.  ``I/12`` px² (the
variance of a position uniform within one pixel) keeps it positive definite.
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

import torch
import torch.nn.functional as F

__all__ = ["hough_voting", "DEFAULT_CANDIDATES", "DEFAULT_TEMPERATURE", "DEFAULT_SOFT_RADIUS"]

#: Top-M heatmap candidates per keypoint (module docstring: "Choosing M").
DEFAULT_CANDIDATES = 128
#: Soft-argmax temperature: weights ∝ score^(1/τ) (softmax of log-score / τ).
DEFAULT_TEMPERATURE = 0.5
#: Radius (px) of the soft-argmax / covariance window around the hard winner.
DEFAULT_SOFT_RADIUS = 4.0

_EPS = 1e-6  # px: shorter vectors count as "no direction"
_TINY = 1e-30  # scores below this get (practically) no soft weight
_DELTA = 1e-6  # px²: keeps the 2×2 inversions finite
_VAR_THETA_MIN = 1e-8  # rad²: the seed rays' angular variance is at least this (0.1 mrad std)


def _inv2(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor):
    """Inverse of the symmetric 2×2 [[a, b], [b, c]] (positive definite) → (a', b', c')."""
    det = (a * c - b * b).clamp_min(1e-300)
    return c / det, -b / det, a / det


def _check_int(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return value


def _check_positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {value!r}") from None
    if not v > 0 or v == float("inf"):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _check_inputs(mask_prob, vectors, heatmaps):
    for name, t in (("mask_prob", mask_prob), ("vectors", vectors), ("heatmaps", heatmaps)):
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if heatmaps.ndim != 4 or not heatmaps.is_floating_point():
        raise ValueError(f"heatmaps: expected a float (B, K, H, W) tensor, got shape {tuple(heatmaps.shape)} dtype {heatmaps.dtype}")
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
        raise ValueError(f"mask_prob: expected shape (B, 1, H, W) or (B, H, W) with B, H, W = {(B, H, W)}, got {tuple(mask_prob.shape)}")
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
    """(x, y) / ‖(x, y)‖, zero where the norm is < _EPS (no NaN, finite gradients)."""
    n = torch.sqrt(x * x + y * y)
    inv = torch.where(n > _EPS, 1.0 / n.clamp_min(_EPS), torch.zeros_like(n))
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
    cx = 0.5 * (torch.where(col_any, xs, torch.full_like(xs, big)).amin(dim=1, keepdim=True)
                + torch.where(col_any, xs, torch.full_like(xs, -1.0)).amax(dim=1, keepdim=True))  # (B, 1)
    cy = 0.5 * (torch.where(row_any, ys, torch.full_like(ys, big)).amin(dim=1, keepdim=True)
                + torch.where(row_any, ys, torch.full_like(ys, -1.0)).amax(dim=1, keepdim=True))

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


def hough_voting(
    mask_prob: torch.Tensor,
    vectors: torch.Tensor,
    heatmaps: torch.Tensor,
    num_seeds: int = 10,
    mode: str = "hard",
    *,
    mask_threshold: float = 0.5,
    temperature: float = DEFAULT_TEMPERATURE,
    candidates: int | None = DEFAULT_CANDIDATES,
    border_margin: int = 0,
    soft_radius: float = DEFAULT_SOFT_RADIUS,
    inlier_radius: float = 2.0,
) -> dict[str, torch.Tensor]:
    """Seed 001's Hough voting layer (§3.3), batched over B and K.

    mask_prob: (B, 1, H, W) or (B, H, W) object probability (after sigmoid /
      softmax); object pixels are ``mask_prob > mask_threshold``.
    vectors: (B, 2K, H, W) directions toward the keypoints, channels
      ``[x_0, y_0, x_1, y_1, …]``; normalised here (any length > 1e-6 → unit,
      shorter → no vote).
    heatmaps: (B, K, H, W) ≥ 0, the confidence net's keypoint heatmaps.
    num_seeds: n, the farthest-point seeds (seed 001: 10).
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
    num_seeds = _check_int(num_seeds, "num_seeds", 1)
    if mode not in ("hard", "soft"):
        raise ValueError(f"mode: expected 'hard' or 'soft', got {mode!r}")
    if candidates is not None:
        candidates = _check_int(candidates, "candidates", 1)
    border_margin = _check_int(border_margin, "border_margin", 0)
    temperature = _check_positive(temperature, "temperature")
    soft_radius = _check_positive(soft_radius, "soft_radius")
    inlier_radius = _check_positive(inlier_radius, "inlier_radius")
    try:
        mask_threshold = float(mask_threshold)
    except (TypeError, ValueError):
        raise ValueError(f"mask_threshold: expected a number, got {mask_threshold!r}") from None

    dtype = heatmaps.dtype
    B, K, H, W = heatmaps.shape
    n = num_seeds
    m = border_margin

    # ---- seeds and their (unit) directions
    seed_idx, seed_pos, seed_w, count = _seeds(mask_prob, mask_threshold, n, dtype)
    vec = vectors.to(dtype).reshape(B, 2 * K, H * W)
    vs = torch.gather(vec, 2, seed_idx.unsqueeze(1).expand(B, 2 * K, n)).reshape(B, K, 2, n)
    vx, vy = _safe_unit(vs[:, :, 0], vs[:, :, 1])  # (B, K, n)
    n_eff = seed_w.sum(dim=1).clamp_min(1.0)  # (B,)
    seed_wn = (seed_w / n_eff.unsqueeze(1)).view(B, 1, 1, n)  # (B, 1, 1, n)
    sx = seed_pos[..., 0].view(B, 1, 1, n)
    sy = seed_pos[..., 1].view(B, 1, 1, n)

    # ---- candidates: positions (B, K, C) and heatmap values (B, K, C)
    flat, Hp, Wp = _candidate_grid(heatmaps, m)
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
    cx = cix.to(dtype) - float(m)
    cy = ciy.to(dtype) - float(m)

    # ---- votes at the candidates: (B, K, C)
    if candidates is None:
        vote = torch.zeros_like(vals)
        for i in range(n):  # chunk over seeds: O(B·K·N) memory
            ux = cx - sx[..., i]
            uy = cy - sy[..., i]
            ux, uy = _safe_unit(ux, uy)
            vote = vote + (ux * vx[..., i : i + 1] + uy * vy[..., i : i + 1]) * seed_wn[..., i]
    else:
        ux, uy = _safe_unit(cx.unsqueeze(-1) - sx, cy.unsqueeze(-1) - sy)  # (B, K, C, n)
        vote = ((ux * vx.unsqueeze(2) + uy * vy.unsqueeze(2)) * seed_wn).sum(dim=-1)
    score = vals * vote  # (B, K, C)

    # ---- hard winner
    best, a = score.max(dim=2)  # (B, K), first index on ties
    a1 = a.unsqueeze(-1)
    hx = torch.gather(cx, 2, a1).squeeze(-1)
    hy = torch.gather(cy, 2, a1).squeeze(-1)
    h_best = torch.gather(vals, 2, a1).squeeze(-1)

    # ---- local soft-argmax window around the winner: weights ∝ score^(1/τ)
    dxw = cx - hx.unsqueeze(-1)
    dyw = cy - hy.unsqueeze(-1)
    near = dxw * dxw + dyw * dyw <= soft_radius * soft_radius
    log_score = torch.log(score.clamp_min(_TINY))
    logits = torch.where(near, log_score / temperature, torch.full_like(score, -1e30))
    wsm = torch.softmax(logits, dim=2)  # (B, K, C)
    if mode == "soft":
        kx = (wsm * cx).sum(dim=2)
        ky = (wsm * cy).sum(dim=2)
    else:
        kx, ky = hx, hy
    keypoints = torch.stack([kx, ky], dim=-1)

    # ---- covariance: score spread (Σ_S) fused with the seed-ray intersection (Σ_V).
    # Small (B, K, C) / (B, K, n) tensors, computed in float64: the fused 2×2
    # information can be ill-conditioned (nearly parallel rays), float32 is not enough.
    f8 = torch.float64
    w8 = wsm.to(f8)
    ex = cx.to(f8) - kx.to(f8).unsqueeze(-1)
    ey = cy.to(f8) - ky.to(f8).unsqueeze(-1)
    s_xx = (w8 * ex * ex).sum(dim=2) + _DELTA
    s_yy = (w8 * ey * ey).sum(dim=2) + _DELTA
    s_xy = (w8 * ex * ey).sum(dim=2)
    i_xx, i_xy, i_yy = _inv2(s_xx, s_xy, s_yy)  # information of the score spread
    rx = kx.unsqueeze(-1) - sx.view(B, 1, n)  # (B, K, n): seed → keypoint
    ry = ky.unsqueeze(-1) - sy.view(B, 1, n)
    rx8, ry8, vx8, vy8 = rx.to(f8), ry.to(f8), vx.to(f8), vy.to(f8)
    r2 = rx8 * rx8 + ry8 * ry8
    has_dir = (vx8 * vx8 + vy8 * vy8 > 0.25).to(f8)  # unit vs zero direction
    om = seed_w.to(f8).view(B, 1, n) * has_dir  # (B, K, n) seeds that vote
    along8 = rx8 * vx8 + ry8 * vy8
    cos_r = along8 / torch.sqrt(r2).clamp_min(_EPS)
    var_theta = (om * 2.0 * (1.0 - cos_r)).sum(dim=-1) / om.sum(dim=-1).clamp_min(1.0)  # rad²
    # normal n_i = (−vy, vx); lateral std at the keypoint = r_i · σ_θ
    g_w = om / r2.clamp_min(1.0)
    g_xx = (g_w * vy8 * vy8).sum(dim=-1)
    g_yy = (g_w * vx8 * vx8).sum(dim=-1)
    g_xy = -(g_w * vx8 * vy8).sum(dim=-1)
    inv_var = 1.0 / var_theta.clamp_min(_VAR_THETA_MIN)
    c_xx, c_xy, c_yy = _inv2(i_xx + g_xx * inv_var, i_xy + g_xy * inv_var, i_yy + g_yy * inv_var)
    floor = 1.0 / 12.0
    covariance = torch.stack(
        [torch.stack([c_xx + floor, c_xy], -1), torch.stack([c_xy, c_yy + floor], -1)], -2
    ).to(dtype)

    # ---- confidence: heatmap at the winner × fraction of seed rays through the keypoint
    with torch.no_grad():
        perp = torch.abs(rx * vy - ry * vx)
        along = rx * vx + ry * vy
        inlier = ((along > 0) & (perp <= inlier_radius)).to(dtype)
        frac = (inlier * seed_w.view(B, 1, n)).sum(dim=-1) / n_eff.view(B, 1)
        confidence = h_best.clamp(0.0, 1.0) * frac
        finite = torch.isfinite(best) & torch.isfinite(kx) & torch.isfinite(ky)
        valid = (count >= 2).view(B, 1) & (best > 0) & finite
        if exact_bound is None:
            exact = torch.ones_like(valid)
        else:
            # every grid position is a candidate when H'·W' <= M (a tensor, so that
            # an export with dynamic shapes keeps the test)
            n_grid = _size_tensor(Hp, heatmaps.device) * _size_tensor(Wp, heatmaps.device)
            exact = (best > exact_bound) | (n_grid <= candidates)
        confidence = torch.where(valid, confidence, torch.zeros_like(confidence))

    return {
        "keypoints": keypoints,
        "scores": best,
        "confidence": confidence,
        "covariance": covariance,
        "valid": valid,
        "exact": exact,
        "seeds": seed_pos,
        "seed_weights": seed_w,
    }
