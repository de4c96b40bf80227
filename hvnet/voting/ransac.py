"""PVNet's RANSAC keypoint voting (Peng et al., "PVNet: Pixel-wise Voting Network
for 6DoF Pose Estimation", CVPR 2019, §3.1–3.2), batched torch, any device.

Every object pixel ``q`` predicts a unit direction ``v_k(q)`` towards keypoint
``k``; each (pixel, direction) pair is a line.  The parameters are the fields of
:class:`hvnet.pose.RansacParams` (their defaults live there only) and the numerical
guards the constants of :mod:`hvnet.pose.postprocess`, shared with the runtime's numpy
version :func:`hvnet.runtime.ransac.ransac_voting_np`.  Per image and keypoint:

1. **Hypotheses**: ``num_hypotheses`` random pairs of object pixels
   ``(p_i, v_i), (p_j, v_j)``; a hypothesis is the intersection of their lines,
   ``h = p_i + s·v_i`` with ``s = ((p_j − p_i) × v_j) / (v_i × v_j)`` (2D cross
   product).  Near-parallel pairs (``|v_i × v_j| <`` :data:`~hvnet.pose.postprocess.PARALLEL_EPS`
   = 1e-3, i.e. < 0.06°), a pair with a zero vector and a pixel drawn twice are
   degenerate and score −1.
2. **Voting**: pixel ``q`` is an inlier of ``h`` when its direction points at
   ``h``: ``cos∠(h − q, v_q) > inlier_threshold``.  It is evaluated without a
   square root or a division as ``|(h − q) × v_q| < tan θ · (h − q)·v_q`` with
   ``cos θ = inlier_threshold``; both terms are affine in ``h``, so one batched
   matrix product scores every hypothesis against every pixel.  The score is the
   inlier count; the best hypothesis so far is kept.
3. **Rounds** of fresh hypotheses until the RANSAC confidence
   ``1 − (1 − w²)^N ≥ confidence`` (``w`` the best inlier ratio, ``N`` the
   hypotheses drawn so far, both per keypoint) or ``max_rounds``.  Each keypoint
   stops on its own; the loop ends when all have stopped.
4. **Refinement**: the inliers of the winner among *all* object pixels give the
   least-squares intersection of their lines,
   ``Σ (I − v vᵀ) x = Σ (I − v vᵀ) q``, a 2×2 system solved in closed form
   (``refine_iters`` times, re-testing the inliers at each new point).  When the
   system is singular (all inlier lines parallel: ``det <``
   :data:`~hvnet.pose.postprocess.DET_EPS` ``·(tr/2)²``) the winning hypothesis itself
   is returned.
5. **Uncertainty** (PVNet's ``estimate_voting_distribution_with_mean``): once the
   keypoint is known, a separate set of ``uncertainty_hypotheses`` (4096, as PVNet)
   fresh hypotheses, drawn from their own generator (so the keypoints of steps 1–4 do
   not depend on it) and scored like those of step 2 but on a subsample of their own of
   ``uncertainty_pixels`` (512) object pixels (the weights need inlier ratios to ±0.02,
   not the winner's precision), weighted by their inlier counts,
   those whose inlier ratio is more than ``weight_margin`` (0.1, as PVNet) below the
   set's best getting weight 0.  ``mean`` is their weighted mean; ``covariance`` is
   their weighted second moment about ``keypoints`` (as PVNet: about the RANSAC
   keypoint, so it also carries any offset between mean and keypoint).  A set of its
   own because the rounds' hypotheses are too few for a steady spread (with
   ``configs/model/pvnet.yaml`` a keypoint usually stops after one round of 128);
   ``uncertainty_hypotheses=0`` uses them anyway (cheaper: the set costs
   ``B · K · uncertainty_hypotheses · uncertainty_pixels`` inlier tests, 8 rounds' worth).
   A keypoint whose set has no weighted hypothesis keeps the rounds' spread.

Differences from PVNet's reference ``ransac_voting_layer_v3`` (a custom CUDA
extension, hence GPU only): pure tensor ops on any device; fresh pixel pairs
every round (the reference re-uses one draw); pairs are drawn from all object
pixels and the refinement uses all of them, only the inlier *counting* uses a
random subsample of ``max_pixels`` object pixels (the reference subsamples to
30000 for everything).  ``max_pixels`` trades time for the precision of the
winner's score: counting costs ``B · K · num_hypotheses · max_pixels`` per
round, and the final keypoint comes from the least squares over all pixels, so
the default 2048 loses no accuracy in the tests (ideal fields with 30 % outliers
stay well under 1 px).  Memory: about 12 floats per (image, keypoint, object
pixel) for the refinement plus the counting temporaries, chunked to ≤ 2²⁴
elements (64 MB).  The loop over rounds and the pixel gathering synchronise
with the device a few times per call (data-dependent sizes: not traceable,
not exportable — PVNet's voting runs outside the network).

Determinism and batching: one ``torch.Generator`` on the input's device, seeded
with ``seed``, draws everything; the random numbers do not depend on the batch
size (the subsample keeps the object pixels with the smallest of one random key
per H·W grid position, shared by all images; pair indices are uniform numbers
shared by all images and scaled by each image's pixel count), and a keypoint
that has converged stops changing.  So
each image of a batch gets the result it would get alone (up to float summation
order in the refinement, ~1e-5 px).

Accuracy note: with angular noise σ (rad) on the directions, the least-squares
intersection of lines is biased (errors in variables: the rotated lines'
normals correlate with their residuals) by about ``σ² · r / spread²`` along the
mean viewing direction (``r`` the typical pixel–keypoint distance, ``spread``
the angular extent of the object seen from the keypoint).  Measured on a
320×244 px elliptical object at 480×640 with 9 keypoints inside and beside it,
30 % outliers: mean / max error 0.06 / 0.15 px without noise, 0.65 / 1.4 px
at 2°, 2.3 / 5.9 px at 5°; on the 2° field without outliers the plain least
squares over all pixels (numpy, no RANSAC) has the same per-keypoint errors as
this function to 0.01 px, so it is the estimator, not the sampling.  PVNet's refinement shares it;
iterating the refinement does
not remove it (at 5° the error grows with more iterations), hence
``refine_iters=1``.

Degenerate input: an image/keypoint with fewer than ``min_pixels`` object
pixels with a finite, non-zero vector (NaN / inf / zero vectors do not vote), or whose best hypothesis has fewer than
``min_inliers`` inliers, is ``valid = False`` with keypoint and mean (0, 0),
inlier ratio 0 and covariance :data:`INVALID_VARIANCE_PX2` · I (never NaN).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from hvnet.pose.postprocess import DET_EPS, INVALID_VARIANCE_PX2, PARALLEL_EPS, ZERO_VECTOR_EPS, RansacParams

__all__ = ["ransac_voting", "INVALID_VARIANCE_PX2"]

_CHUNK_ELEMENTS = 1 << 24  # bound on the hypothesis × pixel temporaries (64 MB of float32)


def _check_inputs(mask, vectors) -> tuple[torch.Tensor, torch.Tensor]:
    if not isinstance(vectors, torch.Tensor):
        raise ValueError(f"vectors: expected a torch.Tensor (B, 2K, H, W), got {type(vectors).__name__}")
    if not isinstance(mask, torch.Tensor):
        raise ValueError(f"mask: expected a torch.Tensor (B, H, W) or (B, 1, H, W), got {type(mask).__name__}")
    if vectors.ndim != 4 or vectors.shape[1] == 0 or vectors.shape[1] % 2:
        raise ValueError(f"vectors: expected shape (B, 2K, H, W) with K ≥ 1, got shape {tuple(vectors.shape)}")
    if not vectors.is_floating_point():
        raise ValueError(f"vectors: expected a floating-point tensor, got dtype {vectors.dtype}")
    if mask.ndim == 4 and mask.shape[1] == 1:
        mask = mask[:, 0]
    B, _, H, W = vectors.shape
    if mask.ndim != 3 or tuple(mask.shape) != (B, H, W):
        raise ValueError(
            f"mask: expected shape (B, H, W) = {(B, H, W)} or (B, 1, H, W) to match vectors, "
            f"got shape {tuple(mask.shape)}"
        )
    if mask.device != vectors.device:
        raise ValueError(f"mask: on {mask.device}, vectors on {vectors.device}; expected the same device")
    return mask, vectors


def _inliers(h: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """Which pixels vote for which hypothesis.

    h: (R, Hn, 2) hypotheses px; cols: (R, 3, 2M) from :func:`_voting_columns`.
    Returns (R, Hn, M) bool.
    """
    M = cols.shape[-1] // 2
    hom = torch.cat([h, torch.ones_like(h[..., :1])], dim=-1)  # (R, Hn, 3) [hx, hy, 1]
    f = torch.bmm(hom, cols)  # (R, Hn, 2M): tanθ·(d·v) − d×v | tanθ·(d·v) + d×v
    return torch.minimum(f[..., :M], f[..., M:]).gt_(0)


def _count_inliers(h: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """Inlier counts (R, Hn) int64 of :func:`_inliers`, in row chunks that keep the
    (rows, Hn, 2M) temporaries under ~``_CHUNK_ELEMENTS``."""
    R, Hn, _ = h.shape
    rows = max(1, _CHUNK_ELEMENTS // max(1, Hn * cols.shape[-1]))
    return torch.cat([_inliers(h[r : r + rows], cols[r : r + rows]).sum(-1) for r in range(0, R, rows)], 0)


def _voting_columns(x, y, vx, vy, tan_theta: float) -> torch.Tensor:
    """The inlier test as two affine functions of the hypothesis h.

    Pixel q with unit direction v is an inlier of h iff ``|d × v| < tanθ · d·v``
    with ``d = h − q``, i.e. iff both ``tanθ·(d·v) − d×v`` and ``tanθ·(d·v) + d×v``
    are > 0, where ``d·v = hx vx + hy vy − q·v`` and ``d×v = hx vy − hy vx − q×v``.
    x, y: (B, M) px; vx, vy: (B, K, M) unit (0 = no vote: both functions are 0,
    never an inlier) → (B·K, 3, 2M) coefficients of ``[hx, hy, 1]``.
    """
    B, K, M = vx.shape
    x = x[:, None]
    y = y[:, None]
    t = tan_theta
    tqv = torch.addcmul(x * vx, y, vy).mul_(t)  # tanθ · q·v
    qxv = torch.addcmul(x * vy, y, vx, value=-1.0)  # q × v
    cols = torch.empty(B, K, 3, 2, M, dtype=vx.dtype, device=vx.device)
    torch.add(vy, vx, alpha=t, out=cols[:, :, 0, 1])  # + : tanθ·(d·v) + d×v
    torch.sub(cols[:, :, 0, 1], vy, alpha=2.0, out=cols[:, :, 0, 0])  # − : tanθ·(d·v) − d×v
    torch.sub(vx, vy, alpha=-t, out=cols[:, :, 1, 0])
    torch.sub(cols[:, :, 1, 0], vx, alpha=2.0, out=cols[:, :, 1, 1])
    torch.sub(qxv, tqv, out=cols[:, :, 2, 0])
    torch.add(qxv, tqv, out=cols[:, :, 2, 1]).neg_()
    return cols.view(B * K, 3, 2 * M)


def _normal_terms(x, y, vx, vy) -> torch.Tensor:
    """Per-pixel terms of the line normal equations ``Σ (I − v vᵀ) p = Σ (I − v vᵀ) q``.

    For unit v, ``I − v vᵀ = [[vy², −vx vy], [−vx vy, vx²]]``.  x, y: (B, N);
    vx, vy: (B, K, N) → (B·K, 5, N): a, b, c of the matrix and the two right-hand sides.
    """
    B, K, N = vx.shape
    x = x[:, None]
    y = y[:, None]
    out = torch.empty(B, K, 5, N, dtype=vx.dtype, device=vx.device)
    a, b, c, r0, r1 = out.unbind(2)
    torch.mul(vy, vy, out=a)
    torch.mul(vx, vy, out=b).neg_()
    torch.mul(vx, vx, out=c)
    torch.addcmul(a * x, b, y, out=r0)
    torch.addcmul(c * y, b, x, out=r1)
    return out.view(B * K, 5, N)


def _solve_lines(terms: torch.Tensor, w: torch.Tensor):
    """Least-squares intersection of the lines weighted by w (B, K, N), terms from
    :func:`_normal_terms`; the 2×2 system is inverted in closed form.
    Returns (p (B, K, 2), ok (B, K) bool: the system was not singular)."""
    B, K, N = w.shape
    a, b, c, r0, r1 = torch.bmm(terms, w.reshape(B * K, N, 1)).view(B, K, 5).unbind(-1)
    det = a * c - b * b
    half_tr = 0.5 * (a + c)
    ok = (det > DET_EPS * half_tr * half_tr) & (half_tr > 0)
    det = torch.where(ok, det, torch.ones_like(det))
    p = torch.stack([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det], dim=-1)
    return p, ok


class _Lines(NamedTuple):
    """The voting lines of every image and keypoint, object pixels padded to N.

    xs, ys: (B, N) px, centred on each image's object (``cx``, ``cy`` (B,)); vx, vy: (B, K, N)
    unit directions (0 where the pixel does not vote); votes: (B, K, N) bool, a real object
    pixel with a finite, non-zero vector; counts: (B,) object pixels; pix: (B, N) flat indices;
    on: (B, N) real pixels (not padding)."""

    xs: torch.Tensor
    ys: torch.Tensor
    vx: torch.Tensor
    vy: torch.Tensor
    votes: torch.Tensor
    cx: torch.Tensor
    cy: torch.Tensor
    counts: torch.Tensor
    pix: torch.Tensor
    on: torch.Tensor


def _invalid_result(B: int, K: int, dt: torch.dtype, device) -> dict:
    """Every keypoint invalid: zeros, covariance ``INVALID_VARIANCE_PX2 · I``."""
    return {
        "keypoints": torch.zeros(B, K, 2, dtype=dt, device=device),
        "mean": torch.zeros(B, K, 2, dtype=dt, device=device),
        "covariance": INVALID_VARIANCE_PX2 * torch.eye(2, dtype=dt, device=device).expand(B, K, 2, 2).clone(),
        "valid": torch.zeros(B, K, dtype=torch.bool, device=device),
        "inlier_ratio": torch.zeros(B, K, dtype=dt, device=device),
        "num_pixels": torch.zeros(B, K, dtype=torch.int64, device=device),
        "rounds": torch.zeros(B, K, dtype=torch.int64, device=device),
    }


def _lines(flat: torch.Tensor, counts: torch.Tensor, vectors: torch.Tensor, dt: torch.dtype) -> _Lines:
    """Object pixels ``flat`` (B, H·W) bool, ``counts`` (B,) of them (at least one > 0) and the
    field (B, 2K, H, W) → :class:`_Lines`."""
    B, K2, H, W = vectors.shape
    K = K2 // 2
    device = vectors.device
    N = int(counts.max())
    # object pixels of every image in raster order, padded to N: pix (B, N) flat indices
    nz = flat.nonzero()  # (T, 2) [b, flat index], sorted by b then index
    starts = torch.cumsum(counts, 0) - counts
    pix = torch.zeros(B, N, dtype=torch.int64, device=device)
    pix[nz[:, 0], torch.arange(nz.shape[0], device=device) - starts[nz[:, 0]]] = nz[:, 1]
    on = torch.arange(N, device=device)[None] < counts[:, None]  # (B, N) real (not padding)
    xs = (pix % W).to(dt)
    ys = torch.div(pix, W, rounding_mode="floor").to(dt)
    # centre the coordinates on each image's object (keeps the float32 products small)
    n_on = counts.clamp_min(1).to(dt)
    cx = torch.where(on, xs, 0).sum(1) / n_on
    cy = torch.where(on, ys, 0).sum(1) / n_on
    xs = xs - cx[:, None]
    ys = ys - cy[:, None]

    vec = vectors.reshape(B, K2, H * W).gather(2, pix[:, None].expand(B, K2, N)).to(dt).view(B, K, 2, N)
    vx, vy = vec[:, :, 0], vec[:, :, 1]  # (B, K, N)
    norm = torch.addcmul(vx * vx, vy, vy).sqrt_()
    # a pixel votes when it is a real object pixel with a finite, non-zero vector
    votes = (norm > ZERO_VECTOR_EPS).logical_and_(on[:, None]).logical_and_(torch.isfinite(norm))  # (B, K, N)
    inv = votes.to(dt).div_(norm.clamp_min_(ZERO_VECTOR_EPS))  # 1/‖v‖, 0 where no vote
    vx = torch.where(votes, vx * inv, 0.0)
    vy = torch.where(votes, vy * inv, 0.0)
    return _Lines(xs, ys, vx, vy, votes, cx, cy, counts, pix, on)


def _generators(seed: int, device) -> tuple[torch.Generator, torch.Generator, torch.Generator]:
    """Three streams from one seed: the hypotheses', the subsample's (drawn only when needed) and
    the uncertainty set's (drawn after the keypoints, which therefore do not depend on it)."""
    gen = torch.Generator(device=device)
    gen.manual_seed(seed % (1 << 63))
    gen_sub = torch.Generator(device=device)
    gen_sub.manual_seed((seed * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) % (1 << 63))
    gen_unc = torch.Generator(device=device)
    gen_unc.manual_seed((seed * 0xBF58476D1CE4E5B9 + 0x94D049BB133111EB) % (1 << 63))
    return gen, gen_sub, gen_unc


def _scoring_columns(
    lines: _Lines, all_cols: torch.Tensor, max_pixels: int, tan_theta: float, hw: int, gen_sub: torch.Generator
):
    """The pixels that count inliers: all object pixels, or a random subsample of
    ``max_pixels`` of them — one random key per image position, shared by the batch, so an
    image's subsample does not depend on the others.  Returns (columns (B·K, 3, 2M) of
    :func:`_voting_columns`, voting pixels among them (B, K) ≥ 1)."""
    B, K, N = lines.vx.shape
    if N > max_pixels:
        key = torch.rand(hw, generator=gen_sub, device=lines.xs.device, dtype=torch.float64)[lines.pix]  # (B, N)
        key = torch.where(lines.on, key, torch.full_like(key, 2.0))
        sel = torch.topk(key, max_pixels, dim=1, largest=False).indices  # (B, M)
        sel_k = sel[:, None].expand(B, K, -1)
        s_votes = lines.votes.gather(2, sel_k)
        sub_cols = _voting_columns(
            lines.xs.gather(1, sel),
            lines.ys.gather(1, sel),
            lines.vx.gather(2, sel_k),
            lines.vy.gather(2, sel_k),
            tan_theta,
        )
    else:
        s_votes, sub_cols = lines.votes, all_cols
    return sub_cols, s_votes.sum(-1).clamp_min(1).to(lines.vx.dtype)


def _hypotheses(lines: _Lines, u: torch.Tensor):
    """Pixel pairs from uniform numbers ``u`` (K, Hn, 2) in [0, 1) (shared by the batch, scaled
    by each image's pixel count) → the intersections of their lines (B, K, Hn, 2) px and the
    degenerate flags (B, K, Hn) (a non-voting pixel, parallel lines); degenerate ones are (0, 0)."""
    B, K, _ = lines.vx.shape
    Hn = u.shape[1]
    n_pix = lines.counts.clamp_min(1).view(B, 1, 1, 1)
    idx = torch.minimum((u[None] * n_pix).long(), n_pix - 1).view(B, K, Hn * 2)  # (B, K, 2Hn)
    px = lines.xs.gather(1, idx.view(B, -1)).view(B, K, Hn, 2)
    py = lines.ys.gather(1, idx.view(B, -1)).view(B, K, Hn, 2)
    pvx = lines.vx.gather(2, idx).view(B, K, Hn, 2)
    pvy = lines.vy.gather(2, idx).view(B, K, Hn, 2)
    pok = lines.votes.gather(2, idx).view(B, K, Hn, 2).all(-1)
    den = pvx[..., 0] * pvy[..., 1] - pvy[..., 0] * pvx[..., 1]  # v_i × v_j
    degenerate = ~pok | (den.abs() < PARALLEL_EPS)
    den = torch.where(degenerate, torch.ones_like(den), den)
    dxij, dyij = px[..., 1] - px[..., 0], py[..., 1] - py[..., 0]
    s = (dxij * pvy[..., 1] - dyij * pvx[..., 1]) / den
    h = torch.stack([px[..., 0] + s * pvx[..., 0], py[..., 0] + s * pvy[..., 0]], dim=-1)  # (B, K, Hn, 2)
    return torch.where(degenerate[..., None], torch.zeros_like(h), h), degenerate


def _rounds(
    lines: _Lines,
    sub_cols: torch.Tensor,
    n_sub: torch.Tensor,
    active: torch.Tensor,
    p: RansacParams,
    gen: torch.Generator,
):
    """Rounds of hypotheses until each keypoint's RANSAC confidence (after ``min_rounds``)
    or ``max_rounds``; ``active`` (B, K): the keypoints that draw at all.

    Returns (best count (B, K) int64, −1: none; best hypothesis (B, K, 2); rounds (B, K);
    every hypothesis (B, K, R·Hn, 2) and its count (B, K, R·Hn), −1 for degenerate or
    stopped ones)."""
    B, K, _ = lines.vx.shape
    Hn = p.num_hypotheses
    device = lines.xs.device
    best_count = torch.full((B, K), -1, dtype=torch.int64, device=device)
    best_h = torch.zeros(B, K, 2, dtype=lines.xs.dtype, device=device)
    rounds = torch.zeros(B, K, dtype=torch.int64, device=device)
    pool_h, pool_c = [], []
    for r in range(p.max_rounds):
        if not bool(active.any()):
            break
        u = torch.rand(K, Hn, 2, generator=gen, device=device, dtype=torch.float64)
        h, degenerate = _hypotheses(lines, u)
        cnt = _count_inliers(h.reshape(B * K, Hn, 2), sub_cols).view(B, K, Hn)
        cnt = torch.where(degenerate | ~active[..., None], torch.full_like(cnt, -1), cnt)
        pool_h.append(h)
        pool_c.append(cnt)
        rc, ri = cnt.max(-1)  # first maximum
        better = active & (rc > best_count)
        best_count = torch.where(better, rc, best_count)
        best_h = torch.where(better[..., None], h.gather(2, ri[..., None, None].expand(B, K, 1, 2))[:, :, 0], best_h)
        rounds = rounds + active.long()
        w = best_count.clamp_min(0).to(torch.float64) / n_sub.to(torch.float64)
        conf = 1.0 - torch.pow(1.0 - w * w, float((r + 1) * Hn))
        active = active & ~((conf >= p.confidence) & (rounds >= p.min_rounds))
    dt = lines.xs.dtype
    ph = torch.cat(pool_h, 2) if pool_h else torch.zeros(B, K, 0, 2, dtype=dt, device=device)
    pc = torch.cat(pool_c, 2) if pool_c else torch.zeros(B, K, 0, dtype=torch.int64, device=device)
    return best_count, best_h, rounds, ph, pc


def _uncertainty_set(lines: _Lines, sub_cols: torch.Tensor, active: torch.Tensor, num: int, gen: torch.Generator):
    """PVNet's separate hypothesis set for the covariance: ``num`` fresh pixel pairs per keypoint
    (uniform numbers shared by the batch, as in :func:`_rounds`), scored on ``sub_cols``.
    Returns (hypotheses (B, K, num, 2), counts (B, K, num), −1 for degenerate or inactive ones)."""
    B, K, _ = lines.vx.shape
    u = torch.rand(K, num, 2, generator=gen, device=lines.xs.device, dtype=torch.float64)
    h, degenerate = _hypotheses(lines, u)
    cnt = _count_inliers(h.reshape(B * K, num, 2), sub_cols).view(B, K, num)
    return h, torch.where(degenerate | ~active[..., None], torch.full_like(cnt, -1), cnt)


def _refine(kp: torch.Tensor, lines: _Lines, all_cols: torch.Tensor, iters: int):
    """``iters`` least-squares passes over the inliers (among all pixels) of the current point
    (B, K, 2); where the system is singular the point stays.  Returns (keypoints (B, K, 2),
    their inlier counts among all pixels (B, K))."""
    B, K, N = lines.vx.shape
    terms = _normal_terms(lines.xs, lines.ys, lines.vx, lines.vy) if iters else None
    for _ in range(iters):
        inl = _inliers(kp.reshape(B * K, 1, 2), all_cols).view(B, K, N)
        pt, ok = _solve_lines(terms, inl.to(kp.dtype))
        kp = torch.where(ok[..., None], pt, kp)
    return kp, _inliers(kp.reshape(B * K, 1, 2), all_cols).view(B, K, N).sum(-1)


def _voting_distribution(ph: torch.Tensor, pc: torch.Tensor, n_sub: torch.Tensor, kp: torch.Tensor, p: RansacParams):
    """PVNet's voting distribution: the hypotheses ``ph`` (B, K, R, 2) weighted by their inlier
    counts ``pc`` (0 below ``min_inliers`` or more than ``weight_margin`` under the best ratio).
    Returns (weighted mean (B, K, 2), second moment about ``kp`` (B, K, 2, 2), weight sum (B, K))."""
    pr = pc.to(kp.dtype) / n_sub[..., None]
    top = (
        pr.max(-1, keepdim=True).values
        if pr.shape[-1]
        else torch.zeros(*pr.shape[:2], 1, dtype=kp.dtype, device=kp.device)
    )
    wgt = torch.where((pc >= p.min_inliers) & (pr >= top - p.weight_margin), pc.to(kp.dtype), torch.zeros_like(pr))
    wsum = wgt.sum(-1)  # (B, K)
    wn = wgt / wsum.clamp_min(1e-12)[..., None]
    mean = (wn[..., None] * ph).sum(2)
    d = ph - kp[:, :, None]
    return mean, torch.einsum("bkn,bkni,bknj->bkij", wn, d, d), wsum


@torch.no_grad()
def ransac_voting(mask: torch.Tensor, vectors: torch.Tensor, params: RansacParams | None = None, **overrides) -> dict:
    """PVNet RANSAC voting: keypoints from a vector field (algorithm: module docstring).

    mask: (B, H, W) or (B, 1, H, W) object pixels — bool, or a probability /
    0-1 float (object where ``> mask_threshold``).  vectors: (B, 2K, H, W)
    channels ``[x_0, y_0, x_1, y_1, …]`` pointing from each pixel towards the
    keypoints (any length; normalised here, zero vectors do not vote).  Pixel
    (col, row) is the point (x, y) = (col, row) (docs/ARCHITECTURE.md §1).

    params: a :class:`~hvnet.pose.RansacParams` (None: its defaults — the one place they
    live; fields documented there); overrides: field values replacing ``params``'
    (``ransac_voting(m, v, num_hypotheses=64, seed=1)``).  ``seed`` seeds a
    ``torch.Generator`` on the input's device; same seed, same input, same device →
    identical output.  Invalid values raise ``ValueError`` naming the field.

    Returns a dict of tensors on the input's device (no gradient):
    ``keypoints`` (B, K, 2) px [x, y]; ``covariance`` (B, K, 2, 2) px² (weighted
    hypotheses about the keypoint); ``mean`` (B, K, 2) px, the weighted
    hypothesis mean; ``valid`` (B, K) bool; ``inlier_ratio`` (B, K), fraction of
    voting object pixels whose direction points at the keypoint;
    ``num_pixels`` (B, K) int64 voting pixels; ``rounds`` (B, K) int64 rounds run.
    """
    mask, vectors = _check_inputs(mask, vectors)
    p = RansacParams.resolve(params, **overrides)
    dt = torch.float64 if vectors.dtype == torch.float64 else torch.float32
    B, K2, H, W = vectors.shape
    K = K2 // 2
    out = _invalid_result(B, K, dt, vectors.device)
    fg = mask if mask.dtype == torch.bool else mask > p.mask_threshold
    flat = fg.reshape(B, H * W)
    counts = flat.sum(1)  # (B,) object pixels
    if not B or int(counts.max()) == 0:
        return out

    lines = _lines(flat, counts, vectors, dt)
    n_votes = lines.votes.sum(-1)  # (B, K)
    out["num_pixels"] = n_votes
    tan_theta = math.sqrt(1.0 - p.inlier_threshold**2) / p.inlier_threshold
    all_cols = _voting_columns(lines.xs, lines.ys, lines.vx, lines.vy, tan_theta)  # (B·K, 3, 2N)
    gen, gen_sub, gen_unc = _generators(p.seed, vectors.device)
    sub_cols, n_sub = _scoring_columns(lines, all_cols, p.max_pixels, tan_theta, H * W, gen_sub)

    possible = n_votes >= max(p.min_pixels, 2)  # (B, K) draws hypotheses at all
    best_count, best_h, out["rounds"], ph, pc = _rounds(lines, sub_cols, n_sub, possible.clone(), p, gen)
    kp, final = _refine(best_h, lines, all_cols, p.refine_iters)
    ratio = final.to(dt) / n_votes.clamp_min(1).to(dt)
    mean, cov, wsum = _voting_distribution(ph, pc, n_sub, kp, p)
    valid = possible & (best_count >= p.min_inliers) & (wsum > 0)
    if p.uncertainty_hypotheses:
        unc_cols, n_usub = _scoring_columns(lines, all_cols, p.uncertainty_pixels, tan_theta, H * W, gen_unc)
        uh, uc = _uncertainty_set(lines, unc_cols, valid, p.uncertainty_hypotheses, gen_unc)
        u_mean, u_cov, u_wsum = _voting_distribution(uh, uc, n_usub, kp, p)
        use = (u_wsum > 0)[..., None]  # else (no scored hypothesis in the set) the rounds' hypotheses
        mean = torch.where(use, u_mean, mean)
        cov = torch.where(use[..., None], u_cov, cov)

    centre = torch.stack([lines.cx, lines.cy], -1)[:, None]  # (B, 1, 2)
    v2 = valid[..., None]
    out["keypoints"] = torch.where(v2, kp + centre, out["keypoints"])
    out["mean"] = torch.where(v2, mean + centre, out["mean"])
    out["covariance"] = torch.where(v2[..., None], cov, out["covariance"])
    out["inlier_ratio"] = torch.where(valid, ratio, out["inlier_ratio"])
    out["valid"] = valid
    return out
