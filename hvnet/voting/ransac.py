"""PVNet's RANSAC keypoint voting (Peng et al., "PVNet: Pixel-wise Voting Network
for 6DoF Pose Estimation", CVPR 2019, §3.1–3.2), batched torch, any device.

Every object pixel ``q`` predicts a unit direction ``v_k(q)`` towards keypoint
``k``; each (pixel, direction) pair is a line.  Per image and keypoint:

1. **Hypotheses**: ``num_hypotheses`` random pairs of object pixels
   ``(p_i, v_i), (p_j, v_j)``; a hypothesis is the intersection of their lines,
   ``h = p_i + s·v_i`` with ``s = ((p_j − p_i) × v_j) / (v_i × v_j)`` (2D cross
   product).  Near-parallel pairs (``|v_i × v_j| < 1e-3``, i.e. < 0.06°), a pair
   with a zero vector and a pixel drawn twice are degenerate and score −1.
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
   system is singular (all inlier lines parallel: ``det < 1e-6·(tr/2)²``) the
   winning hypothesis itself is returned.
5. **Uncertainty** (PVNet's ``estimate_voting_distribution_with_mean``): the
   hypotheses scored in steps 1–3 weighted by their inlier counts, those whose
   inlier ratio is more than ``weight_margin`` (0.1, as PVNet) below the best
   getting weight 0.  ``mean`` is their weighted mean; ``covariance`` is their
   weighted second moment about ``keypoints`` (as PVNet: about the RANSAC
   keypoint, so it also carries any offset between mean and keypoint).  More
   hypotheses give a steadier estimate: ``min_rounds`` forces extra rounds
   (PVNet draws 4096 hypotheses for it, ``min_rounds=32`` at 128 per round).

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
this function to 0.01 px, so it is the estimator, not the sampling.  PVNet's refinement shares it; iterating the refinement does
not remove it (at 5° the error grows with more iterations), hence
``refine_iters=1``.

Degenerate input: an image/keypoint with fewer than ``min_pixels`` object
pixels with a finite, non-zero vector (NaN / inf / zero vectors do not vote), or whose best hypothesis has fewer than
``min_inliers`` inliers, is ``valid = False`` with keypoint and mean (0, 0),
inlier ratio 0 and covariance :data:`INVALID_VARIANCE_PX2` · I (never NaN).
"""

from __future__ import annotations

import math

import torch

__all__ = ["ransac_voting", "INVALID_VARIANCE_PX2"]

#: Variance (px²) on the diagonal of an invalid keypoint's covariance: large
#: enough that an uncertainty-weighted solver ignores it, finite so nothing NaNs.
INVALID_VARIANCE_PX2 = 1e8

_PARALLEL_EPS = 1e-3  # |v_i × v_j| below this: the pair's lines are parallel (sin of the angle)
_ZERO_VECTOR_EPS = 1e-6  # a predicted vector shorter than this has no direction
_DET_EPS = 1e-6  # relative singularity guard of the 2×2 normal equations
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
            f"mask: expected shape (B, H, W) = {(B, H, W)} or (B, 1, H, W) to match vectors, got shape {tuple(mask.shape)}"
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
    return torch.cat([_inliers(h[r:r + rows], cols[r:r + rows]).sum(-1) for r in range(0, R, rows)], 0)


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
    ok = (det > _DET_EPS * half_tr * half_tr) & (half_tr > 0)
    det = torch.where(ok, det, torch.ones_like(det))
    p = torch.stack([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det], dim=-1)
    return p, ok


@torch.no_grad()
def ransac_voting(
    mask: torch.Tensor,
    vectors: torch.Tensor,
    num_hypotheses: int = 128,
    inlier_threshold: float = 0.99,
    seed: int = 0,
    *,
    max_rounds: int = 20,
    min_rounds: int = 1,
    confidence: float = 0.99,
    max_pixels: int = 2048,
    min_pixels: int = 5,
    min_inliers: int = 3,
    refine_iters: int = 1,
    mask_threshold: float = 0.5,
    weight_margin: float = 0.1,
) -> dict:
    """PVNet RANSAC voting: keypoints from a vector field (algorithm: module docstring).

    mask: (B, H, W) or (B, 1, H, W) object pixels — bool, or a probability /
    0-1 float (object where ``> mask_threshold``).  vectors: (B, 2K, H, W)
    channels ``[x_0, y_0, x_1, y_1, …]`` pointing from each pixel towards the
    keypoints (any length; normalised here, zero vectors do not vote).  Pixel
    (col, row) is the point (x, y) = (col, row) (DESIGN.md §1).

    num_hypotheses: hypotheses per keypoint and round.  inlier_threshold: cosine
    in (0, 1).  seed: seeds a ``torch.Generator`` on the input's device; same
    seed, same input, same device → identical output.  max_rounds / min_rounds:
    bounds on the rounds per keypoint; confidence: RANSAC stopping confidence.
    max_pixels: object pixels (random subsample) that score hypotheses.
    min_pixels: fewest voting pixels for a valid keypoint; min_inliers: fewest
    inliers of the winning hypothesis.  refine_iters: least-squares passes.
    weight_margin: hypotheses whose inlier ratio is more than this below the
    best get no weight in ``mean`` / ``covariance``.

    Returns a dict of tensors on the input's device (no gradient):
    ``keypoints`` (B, K, 2) px [x, y]; ``covariance`` (B, K, 2, 2) px² (weighted
    hypotheses about the keypoint); ``mean`` (B, K, 2) px, the weighted
    hypothesis mean; ``valid`` (B, K) bool; ``inlier_ratio`` (B, K), fraction of
    voting object pixels whose direction points at the keypoint;
    ``num_pixels`` (B, K) int64 voting pixels; ``rounds`` (B, K) int64 rounds run.
    """
    mask, vectors = _check_inputs(mask, vectors)
    if int(num_hypotheses) < 1:
        raise ValueError(f"num_hypotheses: must be ≥ 1, got {num_hypotheses}")
    if not 0.0 < float(inlier_threshold) < 1.0:
        raise ValueError(f"inlier_threshold: must be a cosine in (0, 1), got {inlier_threshold}")
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence}")
    if int(max_rounds) < 1 or not 1 <= int(min_rounds) <= int(max_rounds):
        raise ValueError(f"max_rounds, min_rounds: need 1 ≤ min_rounds ≤ max_rounds, got {max_rounds}, {min_rounds}")
    if int(max_pixels) < 2:
        raise ValueError(f"max_pixels: must be ≥ 2, got {max_pixels}")
    if int(refine_iters) < 0:
        raise ValueError(f"refine_iters: must be ≥ 0, got {refine_iters}")
    Hn = int(num_hypotheses)
    device = vectors.device
    dt = torch.float64 if vectors.dtype == torch.float64 else torch.float32
    B, K2, H, W = vectors.shape
    K = K2 // 2

    fg = mask if mask.dtype == torch.bool else mask > mask_threshold
    flat = fg.reshape(B, H * W)
    counts = flat.sum(1)  # (B,)
    N = int(counts.max()) if B else 0

    out = {
        "keypoints": torch.zeros(B, K, 2, dtype=dt, device=device),
        "mean": torch.zeros(B, K, 2, dtype=dt, device=device),
        "covariance": INVALID_VARIANCE_PX2 * torch.eye(2, dtype=dt, device=device).expand(B, K, 2, 2).clone(),
        "valid": torch.zeros(B, K, dtype=torch.bool, device=device),
        "inlier_ratio": torch.zeros(B, K, dtype=dt, device=device),
        "num_pixels": torch.zeros(B, K, dtype=torch.int64, device=device),
        "rounds": torch.zeros(B, K, dtype=torch.int64, device=device),
    }
    if N == 0:
        return out

    # --- object pixels of every image in raster order, padded to N: pix (B, N) flat indices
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
    votes = (norm > _ZERO_VECTOR_EPS).logical_and_(on[:, None]).logical_and_(torch.isfinite(norm))  # (B, K, N)
    inv = votes.to(dt).div_(norm.clamp_min_(_ZERO_VECTOR_EPS))  # 1/‖v‖, 0 where no vote
    vx = torch.where(votes, vx * inv, 0.0)
    vy = torch.where(votes, vy * inv, 0.0)
    n_votes = votes.sum(-1)  # (B, K)
    out["num_pixels"] = n_votes
    tan_theta = math.sqrt(1.0 - inlier_threshold**2) / inlier_threshold
    all_cols = _voting_columns(xs, ys, vx, vy, tan_theta)  # (B·K, 3, 2N)

    # two streams from one seed: the subsample's (drawn only when needed) and the hypotheses'
    gen = torch.Generator(device=device)
    gen.manual_seed(int(seed) % (1 << 63))
    gen_sub = torch.Generator(device=device)
    gen_sub.manual_seed((int(seed) * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) % (1 << 63))

    # --- the pixels that count inliers: a random subsample, one random key per image
    # position (shared by the batch, so an image's subsample does not depend on the others)
    if N > max_pixels:
        key = torch.rand(H * W, generator=gen_sub, device=device, dtype=torch.float64)[pix]  # (B, N)
        key = torch.where(on, key, torch.full_like(key, 2.0))
        sel = torch.topk(key, int(max_pixels), dim=1, largest=False).indices  # (B, M)
        sel_k = sel[:, None].expand(B, K, -1)
        s_votes = votes.gather(2, sel_k)
        sub_cols = _voting_columns(xs.gather(1, sel), ys.gather(1, sel), vx.gather(2, sel_k), vy.gather(2, sel_k), tan_theta)
    else:
        s_votes, sub_cols = votes, all_cols
    n_sub = s_votes.sum(-1).clamp_min(1).to(dt)  # (B, K)

    active = n_votes >= max(int(min_pixels), 2)  # (B, K) still drawing hypotheses
    possible = active.clone()
    best_count = torch.full((B, K), -1, dtype=torch.int64, device=device)
    best_h = torch.zeros(B, K, 2, dtype=dt, device=device)
    rounds = torch.zeros(B, K, dtype=torch.int64, device=device)
    pool_h, pool_c = [], []
    n_pix = counts.clamp_min(1).view(B, 1, 1, 1)
    for r in range(int(max_rounds)):
        if not bool(active.any()):
            break
        u = torch.rand(K, Hn, 2, generator=gen, device=device, dtype=torch.float64)
        idx = torch.minimum((u[None] * n_pix).long(), n_pix - 1).view(B, K, Hn * 2)  # (B, K, 2Hn)
        px = xs.gather(1, idx.view(B, -1)).view(B, K, Hn, 2)
        py = ys.gather(1, idx.view(B, -1)).view(B, K, Hn, 2)
        pvx = vx.gather(2, idx).view(B, K, Hn, 2)
        pvy = vy.gather(2, idx).view(B, K, Hn, 2)
        pok = votes.gather(2, idx).view(B, K, Hn, 2).all(-1)
        den = pvx[..., 0] * pvy[..., 1] - pvy[..., 0] * pvx[..., 1]  # v_i × v_j
        degenerate = ~pok | (den.abs() < _PARALLEL_EPS)
        den = torch.where(degenerate, torch.ones_like(den), den)
        dxij, dyij = px[..., 1] - px[..., 0], py[..., 1] - py[..., 0]
        s = (dxij * pvy[..., 1] - dyij * pvx[..., 1]) / den
        h = torch.stack([px[..., 0] + s * pvx[..., 0], py[..., 0] + s * pvy[..., 0]], dim=-1)  # (B, K, Hn, 2)
        h = torch.where(degenerate[..., None], torch.zeros_like(h), h)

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
        active = active & ~((conf >= confidence) & (rounds >= int(min_rounds)))
    out["rounds"] = rounds

    valid = possible & (best_count >= int(min_inliers))
    # --- refinement: least-squares intersection of the winner's inliers among all pixels
    kp = best_h
    terms = _normal_terms(xs, ys, vx, vy) if int(refine_iters) else None
    for _ in range(int(refine_iters)):
        inl = _inliers(kp.reshape(B * K, 1, 2), all_cols).view(B, K, N)
        p, ok = _solve_lines(terms, inl.to(dt))
        kp = torch.where(ok[..., None], p, kp)
    final = _inliers(kp.reshape(B * K, 1, 2), all_cols).view(B, K, N).sum(-1)
    ratio = final.to(dt) / n_votes.clamp_min(1).to(dt)

    # --- uncertainty: hypotheses weighted by inlier count (PVNet's voting distribution)
    ph = torch.cat(pool_h, 2) if pool_h else torch.zeros(B, K, 0, 2, dtype=dt, device=device)
    pc = torch.cat(pool_c, 2) if pool_c else torch.zeros(B, K, 0, dtype=torch.int64, device=device)
    pr = pc.to(dt) / n_sub[..., None]
    top = pr.max(-1, keepdim=True).values if pr.shape[-1] else torch.zeros(B, K, 1, dtype=dt, device=device)
    wgt = torch.where((pc >= int(min_inliers)) & (pr >= top - weight_margin), pc.to(dt), torch.zeros_like(pr))
    wsum = wgt.sum(-1)  # (B, K)
    valid = valid & (wsum > 0)
    wn = wgt / wsum.clamp_min(1e-12)[..., None]
    mean = (wn[..., None] * ph).sum(2)
    d = ph - kp[:, :, None]
    cov = torch.einsum("bkn,bkni,bknj->bkij", wn, d, d)

    centre = torch.stack([cx, cy], -1)[:, None]  # (B, 1, 2)
    v2 = valid[..., None]
    out["keypoints"] = torch.where(v2, kp + centre, out["keypoints"])
    out["mean"] = torch.where(v2, mean + centre, out["mean"])
    out["covariance"] = torch.where(v2[..., None], cov, out["covariance"])
    out["inlier_ratio"] = torch.where(valid, ratio, out["inlier_ratio"])
    out["valid"] = valid
    return out
