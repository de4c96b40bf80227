"""PVNet's RANSAC keypoint voting in numpy, for the onboard runtime (no torch).

The algorithm of :func:`hvnet.voting.ransac_voting` (PVNet, Peng et al. CVPR 2019
§3.1–3.2; read that module's docstring for the derivations), one image at a
time and one keypoint after the other, with the parameters and constants of
:mod:`hvnet.pose.postprocess` (:class:`~hvnet.pose.RansacParams`):

1. hypotheses = intersections of the lines of random pairs of object pixels
   (``num_hypotheses`` per round; near-parallel pairs ``|v_i × v_j| <`` :data:`PARALLEL_EPS`,
   a pair with a non-voting pixel or a pixel drawn twice are degenerate);
2. a pixel ``q`` with unit direction ``v`` is an inlier of ``h`` when
   ``|(h − q) × v| < tan θ · (h − q)·v`` (``cos θ = inlier_threshold``), counted
   over a random subsample of at most ``max_pixels`` object pixels;
3. rounds until ``1 − (1 − w²)^N ≥ confidence`` (``min_rounds`` ≤ rounds ≤ ``max_rounds``);
4. the winner's inliers among *all* object pixels give the least-squares
   intersection of their lines (``refine_iters`` passes);
5. ``covariance``: a separate set of ``uncertainty_hypotheses`` hypotheses drawn once the
   keypoint is known (from its own generator, so the keypoints do not depend on it; 0: the
   hypotheses of step 1), scored on ``uncertainty_pixels`` object pixels, weighted by their
   inlier counts (those more than
   ``weight_margin`` below the best ratio get 0), second moment about the keypoint.

The random numbers come from ``numpy.random.default_rng(seed)``, not from torch,
so the hypotheses differ from the torch layer's; on the same field both find the
same inlier set when the field is consistent (then the keypoints agree to float
precision: step 4 is deterministic) and the same error distribution otherwise —
``tests/runtime/test_runtime_ransac.py`` ties the two that way.  Degenerate input
(fewer than ``min_pixels`` voting pixels, a winner with fewer than
``min_inliers`` inliers) gives ``valid = False``, keypoint (0, 0), inlier ratio 0
and covariance ``INVALID_VARIANCE_PX2 · I`` (never NaN), as the torch layer.
"""

from __future__ import annotations

import math

import numpy as np

from hvnet.pose.postprocess import DET_EPS, INVALID_VARIANCE_PX2, PARALLEL_EPS, ZERO_VECTOR_EPS, RansacParams

__all__ = ["ransac_voting_np", "INVALID_VARIANCE_PX2"]

_UNCERTAINTY_STREAM = 1  # second entropy word of the uncertainty set's generator


def _check_fields(mask, vectors) -> tuple[np.ndarray, np.ndarray]:
    """mask (H, W) or (1, H, W), vectors (2K, H, W) → (mask (H, W), vectors)."""
    vectors = np.asarray(vectors)
    mask = np.asarray(mask)
    if vectors.ndim != 3 or vectors.shape[0] == 0 or vectors.shape[0] % 2:
        raise ValueError(f"vectors: expected shape (2K, H, W) with K ≥ 1, got {vectors.shape}")
    if mask.ndim == 3 and mask.shape[0] == 1:
        mask = mask[0]
    if mask.shape != vectors.shape[1:]:
        raise ValueError(f"mask: expected shape (H, W) = {vectors.shape[1:]} to match vectors, got {mask.shape}")
    return mask, vectors


def _invalid_result(K: int) -> dict:
    """Every keypoint invalid: zeros, covariance ``INVALID_VARIANCE_PX2 · I``."""
    return {
        "keypoints": np.zeros((K, 2)),
        "mean": np.zeros((K, 2)),
        "covariance": np.tile(INVALID_VARIANCE_PX2 * np.eye(2), (K, 1, 1)),
        "valid": np.zeros(K, dtype=bool),
        "inlier_ratio": np.zeros(K),
        "num_pixels": np.zeros(K, dtype=np.int64),
        "rounds": np.zeros(K, dtype=np.int64),
    }


def _unit_directions(vx, vy):
    """Per-pixel direction components (N,) → (unit vx, unit vy, votes (N,) bool); zero and
    non-finite vectors do not vote (and become 0)."""
    vx = vx.astype(np.float64)
    vy = vy.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.hypot(vx, vy)
        votes = np.isfinite(norm) & (norm > ZERO_VECTOR_EPS)
        vx = np.where(votes, vx / np.where(votes, norm, 1.0), 0.0)
        vy = np.where(votes, vy / np.where(votes, norm, 1.0), 0.0)
    return vx, vy, votes


class _Lines:
    """One keypoint's voting lines: object pixels ``q = (x, y)`` px (centred) with unit
    directions ``v``, ``votes`` (N,) bool, and the per-pixel ``q·v`` and ``q × v`` of the inlier test."""

    def __init__(self, xs, ys, vx, vy, votes, tan_theta: float):
        self.xs, self.ys, self.vx, self.vy, self.votes = xs, ys, vx, vy, votes
        self.qv = xs * vx + ys * vy
        self.qxv = xs * vy - ys * vx
        self.tan_theta = tan_theta

    def subset(self, idx) -> _Lines:
        return _Lines(self.xs[idx], self.ys[idx], self.vx[idx], self.vy[idx], self.votes[idx], self.tan_theta)

    def inliers(self, h: np.ndarray) -> np.ndarray:
        """(n, 2) hypotheses → (n, M) bool: the pixel's direction points at h."""
        hx, hy = h[:, :1], h[:, 1:]
        dv = hx * self.vx + hy * self.vy - self.qv  # (h − q)·v
        dxv = hx * self.vy - hy * self.vx - self.qxv  # (h − q) × v
        return np.abs(dxv) < self.tan_theta * dv

    def count_inliers(self, h: np.ndarray, chunk: int = 1024) -> np.ndarray:
        """(n, 2) hypotheses → (n,) inlier counts of :meth:`inliers` in float32, ``chunk`` hypotheses
        at a time (the uncertainty set's thousands: its weights need the counts, not the last bit)."""
        f4 = np.float32
        vx, vy, qv, qxv = (a.astype(f4) for a in (self.vx, self.vy, self.qv, self.qxv))
        t = f4(self.tan_theta)
        out = np.empty(len(h), dtype=np.int64)
        for s in range(0, len(h), chunk):
            hx, hy = h[s : s + chunk, :1].astype(f4), h[s : s + chunk, 1:].astype(f4)
            dv = hx * vx + hy * vy - qv  # (h − q)·v
            dxv = hx * vy - hy * vx - qxv  # (h − q) × v
            out[s : s + chunk] = np.count_nonzero(np.abs(dxv) < t * dv, axis=1)
        return out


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
    if not (half_tr > 0 and det > DET_EPS * half_tr * half_tr):
        return np.zeros(2), False
    return np.array([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det]), True


def _hypotheses(rng: np.random.Generator, lines: _Lines, num: int):
    """``num`` random pixel pairs → their lines' intersections (num, 2) px and the
    degenerate flags (num,) (a non-voting pixel, parallel lines); degenerate ones are (0, 0)."""
    i, j = rng.integers(0, len(lines.xs), size=(2, num))
    xs, ys, vx, vy = lines.xs, lines.ys, lines.vx, lines.vy
    den = vx[i] * vy[j] - vy[i] * vx[j]  # v_i × v_j
    degenerate = ~(lines.votes[i] & lines.votes[j]) | (np.abs(den) < PARALLEL_EPS)
    den = np.where(degenerate, 1.0, den)
    s = ((xs[j] - xs[i]) * vy[j] - (ys[j] - ys[i]) * vx[j]) / den
    h = np.stack([xs[i] + s * vx[i], ys[i] + s * vy[i]], axis=1)
    h[degenerate] = 0.0
    return h, degenerate


def _rounds(rng, lines: _Lines, scorers: _Lines, n_sub: int, p: RansacParams):
    """Rounds of hypotheses scored on ``scorers`` until the RANSAC confidence or ``max_rounds``.

    Returns (best count, best hypothesis (2,), rounds run, every hypothesis (R·Hn, 2),
    their counts (R·Hn,), −1 for degenerate ones)."""
    best_count, best_h = -1, np.zeros(2)
    pool_h, pool_c = [], []
    rounds = 0
    for r in range(p.max_rounds):
        h, degenerate = _hypotheses(rng, lines, p.num_hypotheses)
        cnt = scorers.inliers(h).sum(axis=1)
        cnt[degenerate] = -1
        pool_h.append(h)
        pool_c.append(cnt)
        a = int(np.argmax(cnt))  # first maximum
        if cnt[a] > best_count:
            best_count, best_h = int(cnt[a]), h[a].copy()
        rounds = r + 1
        w = max(best_count, 0) / n_sub
        if 1.0 - (1.0 - w * w) ** (rounds * p.num_hypotheses) >= p.confidence and rounds >= p.min_rounds:
            break
    return best_count, best_h, rounds, np.concatenate(pool_h), np.concatenate(pool_c)


def _refine(kp: np.ndarray, lines: _Lines, iters: int) -> np.ndarray:
    """``iters`` least-squares passes over the inliers (among all pixels) of the current point."""
    for _ in range(iters):
        inl = lines.inliers(kp[None])[0]
        p, ok = _least_squares_point(lines.xs, lines.ys, lines.vx, lines.vy, inl.astype(np.float64))
        if ok:
            kp = p
    return kp


def _uncertainty_set(rng: np.random.Generator, lines: _Lines, scorers: _Lines, num: int):
    """PVNet's separate hypothesis set for the covariance: ``num`` fresh pixel pairs, scored on
    ``scorers`` → (hypotheses (num, 2), counts (num,), −1 for degenerate ones)."""
    h, degenerate = _hypotheses(rng, lines, num)
    cnt = scorers.count_inliers(h)
    cnt[degenerate] = -1
    return h, cnt


def _hypothesis_weights(pc: np.ndarray, n_sub: int, p: RansacParams) -> np.ndarray:
    """PVNet's voting distribution: weight = inlier count, 0 below ``min_inliers`` or more than
    ``weight_margin`` under the best inlier ratio."""
    pr = pc / n_sub
    keep = (pc >= p.min_inliers) & (pr >= pr.max() - p.weight_margin)
    return np.where(keep, pc, 0).astype(np.float64)


def ransac_voting_np(mask, vectors, params: RansacParams | None = None, **overrides) -> dict:
    """RANSAC voting on one image (module docstring); parameters as :func:`hvnet.voting.ransac_voting`.

    mask: (H, W) bool or probability (object where ``> mask_threshold``), or (1, H, W).
    vectors: (2K, H, W) channels ``[x_0, y_0, x_1, y_1, …]`` (any length; zero / non-finite
    vectors do not vote).  params: a :class:`~hvnet.pose.RansacParams` (None: its defaults);
    overrides: field values replacing ``params``' (``seed=3``, ``max_pixels=300``, …).
    Returns numpy arrays: ``keypoints`` (K, 2) px [x, y],
    ``covariance`` (K, 2, 2) px², ``mean`` (K, 2), ``valid`` (K,) bool, ``inlier_ratio`` (K,),
    ``num_pixels`` (K,) voting pixels, ``rounds`` (K,).
    """
    mask, vectors = _check_fields(mask, vectors)
    p = RansacParams.resolve(params, **overrides)
    K = vectors.shape[0] // 2
    W = vectors.shape[2]
    out = _invalid_result(K)
    fg = mask if mask.dtype == bool else mask > p.mask_threshold
    pix = np.flatnonzero(fg)  # raster order
    N = pix.size
    if N == 0:
        return out
    # object pixels centred on their mean (small numbers in the float products)
    cx, cy = float(np.mean(pix % W)), float(np.mean(pix // W))
    xs = (pix % W).astype(np.float64) - cx
    ys = (pix // W).astype(np.float64) - cy
    rng = np.random.default_rng(p.seed)
    sub = np.sort(rng.choice(N, p.max_pixels, replace=False)) if N > p.max_pixels else np.arange(N)
    rng_u = np.random.default_rng([p.seed, _UNCERTAINTY_STREAM])  # its own stream: the keypoints do not change
    n_u = p.uncertainty_pixels
    usub = np.sort(rng_u.choice(N, n_u, replace=False)) if N > n_u else np.arange(N)
    tan_theta = math.sqrt(1.0 - p.inlier_threshold**2) / p.inlier_threshold
    flat = vectors.reshape(2 * K, -1)
    centre = np.array([cx, cy])
    for k in range(K):
        vx, vy, votes = _unit_directions(flat[2 * k, pix], flat[2 * k + 1, pix])
        n_votes = int(votes.sum())
        out["num_pixels"][k] = n_votes
        if n_votes < max(p.min_pixels, 2):
            continue
        lines = _Lines(xs, ys, vx, vy, votes, tan_theta)
        scorers = lines.subset(sub)
        n_sub = max(int(scorers.votes.sum()), 1)
        best_count, best_h, out["rounds"][k], ph, pc = _rounds(rng, lines, scorers, n_sub, p)
        if best_count < p.min_inliers:
            continue
        kp = _refine(best_h, lines, p.refine_iters)
        ratio = float(lines.inliers(kp[None])[0].sum()) / n_votes
        wgt = _hypothesis_weights(pc, n_sub, p)
        if wgt.sum() <= 0:
            continue
        if p.uncertainty_hypotheses:
            uscorers = lines.subset(usub)
            uh, uc = _uncertainty_set(rng_u, lines, uscorers, p.uncertainty_hypotheses)
            uw = _hypothesis_weights(uc, max(int(uscorers.votes.sum()), 1), p)
            if uw.sum() > 0:  # else (no scored hypothesis in the set) the rounds' hypotheses
                ph, wgt = uh, uw
        wn = wgt / wgt.sum()
        d = ph - kp
        out["keypoints"][k] = kp + centre
        out["mean"][k] = wn @ ph + centre
        out["covariance"][k] = (wn[:, None] * d).T @ d
        out["inlier_ratio"][k] = ratio
        out["valid"][k] = True
    return out
