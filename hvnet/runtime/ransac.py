"""PVNet's RANSAC keypoint voting in numpy, for the onboard runtime (no torch).

The algorithm of :func:`hvnet.voting.ransac_voting` (PVNet, Peng et al. CVPR 2019
§3.1–3.2; read that module's docstring for the derivations), one image at a
time and one keypoint after the other:

1. hypotheses = intersections of the lines of random pairs of object pixels
   (``num_hypotheses`` per round; near-parallel pairs ``|v_i × v_j| < 1e-3``, a
   pair with a non-voting pixel or a pixel drawn twice are degenerate);
2. a pixel ``q`` with unit direction ``v`` is an inlier of ``h`` when
   ``|(h − q) × v| < tan θ · (h − q)·v`` (``cos θ = inlier_threshold``), counted
   over a random subsample of at most ``max_pixels`` object pixels;
3. rounds until ``1 − (1 − w²)^N ≥ confidence`` (``min_rounds`` ≤ rounds ≤ ``max_rounds``);
4. the winner's inliers among *all* object pixels give the least-squares
   intersection of their lines (``refine_iters`` passes);
5. ``covariance``: the hypotheses weighted by their inlier counts (those more than
   ``weight_margin`` below the best ratio get 0), second moment about the keypoint.

The random numbers come from ``numpy.random.default_rng(seed)``, not from torch,
so the hypotheses differ from the torch layer's; on the same field both find the
same inlier set when the field is consistent (then the keypoints agree to float
precision: step 4 is deterministic) and the same error distribution otherwise —
``tests/runtime/test_ransac.py`` ties the two that way.  Degenerate input
(fewer than ``min_pixels`` voting pixels, a winner with fewer than
``min_inliers`` inliers) gives ``valid = False``, keypoint (0, 0), inlier ratio 0
and covariance ``INVALID_VARIANCE_PX2 · I`` (never NaN), as the torch layer.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ransac_voting_np", "INVALID_VARIANCE_PX2"]

#: As hvnet.voting.ransac.INVALID_VARIANCE_PX2 (the runtime may not import it: it imports torch).
INVALID_VARIANCE_PX2 = 1e8
_PARALLEL_EPS = 1e-3
_ZERO_VECTOR_EPS = 1e-6
_DET_EPS = 1e-6


def _inlier_mask(h: np.ndarray, qx, qy, vx, vy, qv, qxv, tan_theta: float) -> np.ndarray:
    """(n, 2) hypotheses × (M,) pixels → (n, M) bool: the pixel's direction points at h.
    ``qv = q·v`` and ``qxv = q × v`` are precomputed per pixel."""
    hx, hy = h[:, :1], h[:, 1:]
    dv = hx * vx + hy * vy - qv  # (h − q)·v
    dxv = hx * vy - hy * vx - qxv  # (h − q) × v
    return np.abs(dxv) < tan_theta * dv


def _least_squares_point(x, y, vx, vy, w):
    """Weighted least-squares intersection of the lines (q, v): Σ w (I − v vᵀ)(p − q) = 0.
    Returns (p (2,), ok: the 2×2 system is not singular)."""
    a = float(np.sum(w * vy * vy))
    b = -float(np.sum(w * vx * vy))
    c = float(np.sum(w * vx * vx))
    r0 = float(np.sum(w * (vy * vy * x - vx * vy * y)))
    r1 = float(np.sum(w * (vx * vx * y - vx * vy * x)))
    det = a * c - b * b
    half_tr = 0.5 * (a + c)
    if not (half_tr > 0 and det > _DET_EPS * half_tr * half_tr):
        return np.zeros(2), False
    return np.array([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det]), True


def ransac_voting_np(mask, vectors, num_hypotheses: int = 128, inlier_threshold: float = 0.99, seed: int = 0, *,
                     max_rounds: int = 20, min_rounds: int = 1, confidence: float = 0.99, max_pixels: int = 2048,
                     min_pixels: int = 5, min_inliers: int = 3, refine_iters: int = 1, mask_threshold: float = 0.5,
                     weight_margin: float = 0.1) -> dict:
    """RANSAC voting on one image (module docstring); arguments as :func:`hvnet.voting.ransac_voting`.

    mask: (H, W) bool or probability (object where ``> mask_threshold``), or (1, H, W).
    vectors: (2K, H, W) channels ``[x_0, y_0, x_1, y_1, …]`` (any length; zero / non-finite
    vectors do not vote).  Returns numpy arrays: ``keypoints`` (K, 2) px [x, y],
    ``covariance`` (K, 2, 2) px², ``mean`` (K, 2), ``valid`` (K,) bool, ``inlier_ratio`` (K,),
    ``num_pixels`` (K,) voting pixels, ``rounds`` (K,).
    """
    vectors = np.asarray(vectors)
    mask = np.asarray(mask)
    if vectors.ndim != 3 or vectors.shape[0] == 0 or vectors.shape[0] % 2:
        raise ValueError(f"vectors: expected shape (2K, H, W) with K ≥ 1, got {vectors.shape}")
    if mask.ndim == 3 and mask.shape[0] == 1:
        mask = mask[0]
    if mask.shape != vectors.shape[1:]:
        raise ValueError(f"mask: expected shape (H, W) = {vectors.shape[1:]} to match vectors, got {mask.shape}")
    if not 0.0 < float(inlier_threshold) < 1.0:
        raise ValueError(f"inlier_threshold: must be a cosine in (0, 1), got {inlier_threshold}")
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence}")
    if int(num_hypotheses) < 1 or int(max_rounds) < 1 or not 1 <= int(min_rounds) <= int(max_rounds):
        raise ValueError(f"num_hypotheses ≥ 1 and 1 ≤ min_rounds ≤ max_rounds required, got "
                         f"{num_hypotheses}, {min_rounds}, {max_rounds}")
    if int(max_pixels) < 2:
        raise ValueError(f"max_pixels: must be ≥ 2, got {max_pixels}")
    K = vectors.shape[0] // 2
    W = vectors.shape[2]
    out = {
        "keypoints": np.zeros((K, 2)), "mean": np.zeros((K, 2)),
        "covariance": np.tile(INVALID_VARIANCE_PX2 * np.eye(2), (K, 1, 1)),
        "valid": np.zeros(K, dtype=bool), "inlier_ratio": np.zeros(K),
        "num_pixels": np.zeros(K, dtype=np.int64), "rounds": np.zeros(K, dtype=np.int64),
    }
    fg = mask if mask.dtype == bool else mask > mask_threshold
    pix = np.flatnonzero(fg)  # raster order
    N = pix.size
    if N == 0:
        return out
    # object pixels centred on their mean (small numbers in the float products)
    cx, cy = float(np.mean(pix % W)), float(np.mean(pix // W))
    xs = (pix % W).astype(np.float64) - cx
    ys = (pix // W).astype(np.float64) - cy
    rng = np.random.default_rng(int(seed))
    sub = np.sort(rng.choice(N, int(max_pixels), replace=False)) if N > int(max_pixels) else np.arange(N)
    tan_theta = math.sqrt(1.0 - float(inlier_threshold) ** 2) / float(inlier_threshold)
    flat = vectors.reshape(2 * K, -1)
    Hn = int(num_hypotheses)
    for k in range(K):
        vx = flat[2 * k, pix].astype(np.float64)
        vy = flat[2 * k + 1, pix].astype(np.float64)
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.hypot(vx, vy)
            votes = np.isfinite(norm) & (norm > _ZERO_VECTOR_EPS)
            vx = np.where(votes, vx / np.where(votes, norm, 1.0), 0.0)
            vy = np.where(votes, vy / np.where(votes, norm, 1.0), 0.0)
        n_votes = int(votes.sum())
        out["num_pixels"][k] = n_votes
        if n_votes < max(int(min_pixels), 2):
            continue
        qv = xs * vx + ys * vy
        qxv = xs * vy - ys * vx
        s_args = (xs[sub], ys[sub], vx[sub], vy[sub], qv[sub], qxv[sub], tan_theta)
        n_sub = max(int(votes[sub].sum()), 1)

        best_count, best_h = -1, np.zeros(2)
        pool_h, pool_c = [], []
        rounds = 0
        for r in range(int(max_rounds)):
            i, j = rng.integers(0, N, size=(2, Hn))
            den = vx[i] * vy[j] - vy[i] * vx[j]  # v_i × v_j
            degenerate = ~(votes[i] & votes[j]) | (np.abs(den) < _PARALLEL_EPS)
            den = np.where(degenerate, 1.0, den)
            s = ((xs[j] - xs[i]) * vy[j] - (ys[j] - ys[i]) * vx[j]) / den
            h = np.stack([xs[i] + s * vx[i], ys[i] + s * vy[i]], axis=1)
            h[degenerate] = 0.0
            cnt = _inlier_mask(h, *s_args).sum(axis=1)
            cnt[degenerate] = -1
            pool_h.append(h)
            pool_c.append(cnt)
            a = int(np.argmax(cnt))  # first maximum
            if cnt[a] > best_count:
                best_count, best_h = int(cnt[a]), h[a].copy()
            rounds = r + 1
            w = max(best_count, 0) / n_sub
            if 1.0 - (1.0 - w * w) ** (rounds * Hn) >= float(confidence) and rounds >= int(min_rounds):
                break
        out["rounds"][k] = rounds
        if best_count < int(min_inliers):
            continue

        kp = best_h
        all_args = (xs, ys, vx, vy, qv, qxv, tan_theta)
        for _ in range(int(refine_iters)):
            inl = _inlier_mask(kp[None], *all_args)[0]
            p, ok = _least_squares_point(xs, ys, vx, vy, inl.astype(np.float64))
            if ok:
                kp = p
        ratio = float(_inlier_mask(kp[None], *all_args)[0].sum()) / n_votes

        ph = np.concatenate(pool_h)
        pc = np.concatenate(pool_c)
        pr = pc / n_sub
        wgt = np.where((pc >= int(min_inliers)) & (pr >= pr.max() - float(weight_margin)), pc, 0).astype(np.float64)
        if wgt.sum() <= 0:
            continue
        wn = wgt / wgt.sum()
        d = ph - kp
        centre = np.array([cx, cy])
        out["keypoints"][k] = kp + centre
        out["mean"][k] = wn @ ph + centre
        out["covariance"][k] = (wn[:, None] * d).T @ d
        out["inlier_ratio"][k] = ratio
        out["valid"][k] = True
    return out
