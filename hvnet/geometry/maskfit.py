"""A pose fitted to the keypoints and to the network's object mask: what the keypoints alone cannot tell.

The keypoints fix a pose only as well as the network places them.  **Coplanar keypoints** (the docking ring's
eight circle points and its centre) image almost alike under two poses — the pose and its planar mirror
(:func:`hvnet.geometry.pnp.planar_mirror_pose`; a single circle's two-fold ambiguity, Zhang, Xiao, Li,
Information 2022, §2.1).  They part by a few pixels of perspective, less than a network's keypoint error, so
PnP lands on either, and the tilt itself rests on those few pixels of foreshortening.  An object that is not
flat tells the two apart by its silhouette: the ring's 40 mm wall projects to one side of the circle under the
pose and to the other under its mirror.

:func:`fit_pose_to_mask` minimises, over the pose (the left perturbation ``R ← exp([δr]×) R``, ``t ← t + δt``
of :func:`hvnet.geometry.pose_covariance`), the robust sum

``Σ_k ρ(e_k²) + Σ_j ρ(m_j²) [+ Σ_i ρ(‖b_i‖²)]``,  ``e = Lᵀ (π(X_k) − x_k)`` (the keypoints' whitened
reprojection residuals, ``W = Σ⁻¹ = L Lᵀ``: the uncertainty-weighted PnP's cost, PVNet §3.2),
``m_j = (λ/√N) · D(A π(P_j))`` (the bracket: the coverage term below)

where ``P_j`` are N model points (mesh points spread over the object: a zoom-in file's tracking points),
``A`` maps frame pixels to the mask's, and ``D`` is the distance (mask pixels) to the nearest pixel the
network calls the object's (:func:`mask_distance`; bilinear, and beyond the mask's border its border value).
Every model point projects inside the object's silhouette, so a pose whose projection leaves the mask pays
for it; the √N makes λ weigh the mean over the points, whatever N.  The keypoints' loss is soft L1,
``ρ(s) = 2c² (√(1 + s/c²) − 1)``; the mask's is Geman–McClure, ``ρ(s) = c² s / (c² + s)``, bounded: a point
far outside the mask — hidden by an occluder, so the visible mask lacks it — costs a constant and stops
pulling, while the few pixels by which a wrong tilt or the planar mirror moves the silhouette still count
(scale ``c`` = ``robust`` for both).  That term pays only for leaving the mask (the visible mask may be smaller
than the silhouette).  It suits a thin object seen through its hole, such as the ring, whose points leave the
mask whichever way the pose errs; a solid object's points stay inside its mask when the pose moves away and
shrinks, so on its own it is biased there (measured on LM-O's driller: docs/RESULTS.md §0b).

The **coverage** term (``coverage_weight`` μ > 0) closes that gap: every pixel of the mask's outline
(:attr:`MaskEvidence.outline`, at most :data:`OUTLINE_POINTS` of them, spread along it) must lie near the
projection of some model point, ``b_i = (μ/√M) · (A π(P_j(i)) − q_i)`` with ``j(i)`` the projected point nearest
``q_i`` (recomputed at every pose, as ICP does; Geman–McClure on ``‖b_i‖²``, scale ``c``).  A pose too far
away leaves the outline uncovered, one too near leaves the mask; with both the silhouette fits the mask from
either side.  An occluder makes the visible mask smaller than the silhouette: its outline pixels then lie
inside the silhouette and stay covered, so occlusion costs the coverage term nothing, and the first term's
far, hidden points are bounded.  The coverage term has no planar ambiguity to resolve and no coplanarity to
ask for: :func:`hvnet.pose.keypoints_to_pose` runs the one-sided fit (``coverage_weight`` 0) for coplanar
keypoints only, the two-sided one for any.  Its bias is the model points' spacing: an outline pixel's nearest
projected point lies up to half a spacing inside, so the points should be dense against the object's size in
the mask.

Minimised by Levenberg–Marquardt on iteratively reweighted least squares (the weights ``ρ'(e²)``),
with the analytic Jacobian (the projection's, times the bilinear interpolant's gradient).
:func:`fit_pose_to_mask` starts from each pose it is given (the PnP pose and, for coplanar keypoints, its
planar mirror) and keeps the lowest cost.  Pixel convention: docs/ARCHITECTURE.md §1 (a pixel's centre at
integer ``(x, y)``; ``D[i, j]`` is at ``x = j``, ``y = i``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix, check_points, check_rotation, check_translation
from hvnet.geometry.pnp import _information_matrices, _pose_jacobian, _whitening

__all__ = [
    "MASK_FIT_ROBUST",
    "OUTLINE_POINTS",
    "MaskEvidence",
    "MaskFit",
    "mask_distance",
    "mask_evidence",
    "sample_distance",
    "mask_fit_cost",
    "fit_pose_to_mask",
]

#: Scale ``c`` of the robust losses (whitened keypoint units and weighted mask-distance units alike): residuals
#: beyond it count less than squared.
MASK_FIT_ROBUST = 3.0
#: At most this many outline pixels of a mask (evenly spaced along its contours) enter the coverage term.
OUTLINE_POINTS = 256


@dataclass(frozen=True, eq=False)
class MaskEvidence:
    """The network's mask as :func:`fit_pose_to_mask` reads it.

    distance: (h, w) float64, each mask pixel's distance (mask pixels) to the nearest object pixel (0 on
    them: :func:`mask_distance`).  to_mask: (2, 3) the affine map from the frame's pixels (those the
    keypoints and ``K`` are in) to the mask's.  points_3d: (N, 3) mm model points spread over the
    object's surface, each of which projects inside its silhouette.
    """

    distance: np.ndarray
    to_mask: np.ndarray
    points_3d: np.ndarray

    def __post_init__(self):
        d = np.asarray(self.distance, dtype=np.float64)
        if d.ndim != 2 or min(d.shape) < 2 or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise ValueError(f"distance: expected a finite (h, w) field ≥ 0 with h, w ≥ 2, got shape {d.shape}")
        A = np.asarray(self.to_mask, dtype=np.float64)
        if A.shape != (2, 3) or not np.all(np.isfinite(A)) or abs(np.linalg.det(A[:, :2])) < 1e-12:
            raise ValueError(f"to_mask: expected a finite, invertible (2, 3) affine map, got {A.tolist()}")
        P = check_points(self.points_3d, 3, "points_3d", min_count=1)
        object.__setattr__(self, "distance", d)
        object.__setattr__(self, "to_mask", A)
        object.__setattr__(self, "points_3d", P)

    @cached_property
    def outline(self) -> np.ndarray:
        """(M, 2) float64: the mask pixels ``(x, y)`` on the contours of its object pixels (those at distance 0),
        at most :data:`OUTLINE_POINTS` evenly spaced along them (the coverage term's ``q_i``; computed on first
        use, so a one-sided fit does not pay for it)."""
        return _outline(self.distance == 0)


@dataclass(frozen=True)
class MaskFit:
    """What :func:`fit_pose_to_mask` returns: ``R`` (3, 3), ``t`` (3,) mm; ``cost`` the robust total there,
    ``keypoint_cost`` / ``mask_cost`` its two parts (the mask's with the coverage term's); ``start`` the index of
    the start it came from; ``iterations`` its LM iterations."""

    R: np.ndarray
    t: np.ndarray
    cost: float
    keypoint_cost: float
    mask_cost: float
    start: int
    iterations: int


def _outline(inside: np.ndarray) -> np.ndarray:
    """(M, 2) float64 pixels ``(x, y)`` on the contours of ``inside`` (its outer outlines and its holes'), at
    most :data:`OUTLINE_POINTS` evenly spaced along them; (0, 2) when ``inside`` is empty."""
    contours, _ = cv2.findContours(inside.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    q = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    if len(q) > OUTLINE_POINTS:
        q = q[np.linspace(0, len(q) - 1, OUTLINE_POINTS).round().astype(np.intp)]
    return q


def mask_distance(mask, threshold: float = 0.5) -> np.ndarray | None:
    """(h, w) float64: each pixel's Euclidean distance (pixels) to the nearest pixel of ``mask > threshold``
    (0 on those), or None when no pixel is above ``threshold``.  mask: (h, w) probabilities or a bool mask."""
    m = np.asarray(mask)
    if m.ndim != 2 or min(m.shape) < 2:
        raise ValueError(f"mask: expected an (h, w) array with h, w ≥ 2, got shape {m.shape}")
    inside = m.astype(bool) if m.dtype == bool else np.asarray(m, np.float64) > float(threshold)
    if not inside.any():
        return None
    return cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)


def mask_evidence(mask, to_mask, points_3d, threshold: float = 0.5) -> MaskEvidence | None:
    """:class:`MaskEvidence` of a network's mask (``mask > threshold``: the object's pixels), or None when it
    has none.  to_mask: (2, 3) frame pixels → mask pixels.  points_3d: (N, 3) mm model points."""
    d = mask_distance(mask, threshold)
    return None if d is None else MaskEvidence(d, to_mask, points_3d)


def sample_distance(distance, uv) -> tuple[np.ndarray, np.ndarray]:
    """The distance field at points ``uv`` (N, 2) of its pixels, bilinear; a point beyond the border takes the
    nearest border point's value (the mask says nothing about what lies outside it: an object the crop or the
    frame cuts is not pushed back in).  Returns ``(values (N,), gradients (N, 2))`` (∂/∂x, ∂/∂y of that
    interpolant, 0 across the border; a point on a cell edge takes the gradient of the cell that starts there)."""
    D = np.asarray(distance, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = D.shape
    cx, cy = np.clip(uv[:, 0], 0.0, w - 1.0), np.clip(uv[:, 1], 0.0, h - 1.0)
    x0 = np.minimum(np.floor(cx).astype(np.intp), w - 2)
    y0 = np.minimum(np.floor(cy).astype(np.intp), h - 2)
    fx, fy = cx - x0, cy - y0
    d00, d01, d10, d11 = D[y0, x0], D[y0, x0 + 1], D[y0 + 1, x0], D[y0 + 1, x0 + 1]
    val = (1 - fy) * ((1 - fx) * d00 + fx * d01) + fy * ((1 - fx) * d10 + fx * d11)
    gx = np.where(cx != uv[:, 0], 0.0, (1 - fy) * (d01 - d00) + fy * (d11 - d10))
    gy = np.where(cy != uv[:, 1], 0.0, (1 - fx) * (d10 - d00) + fx * (d11 - d01))
    return val, np.stack([gx, gy], axis=1)


def _soft_l1(s: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """ρ(s) = 2c² (√(1 + s/c²) − 1) and ρ'(s) of squared residuals s."""
    r = np.sqrt(1.0 + s / (c * c))
    return 2.0 * c * c * (r - 1.0), 1.0 / r


def _geman_mcclure(s: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """ρ(s) = c² s / (c² + s) and ρ'(s) of squared residuals s: bounded by c², so a far residual (an
    occluded point) costs a constant and stops pulling."""
    q = c * c + s
    return c * c * s / q, (c * c / q) ** 2


class _Problem:
    """The residuals of the module docstring's cost and their Jacobian at a pose: ``e`` the keypoints' (2K,),
    ``m`` the mask's — the N points' distances, then the M outline pixels' coverage vectors (2M,) when
    ``coverage_weight`` > 0."""

    def __init__(self, X, x, K, W, evidence: MaskEvidence, mask_weight: float, robust: float, coverage_weight=0.0):
        self.X, self.x, self.K = X, x, K
        self.Lt = _whitening(W)
        self.ev = evidence
        self.P = evidence.points_3d
        self.w = float(mask_weight) / math.sqrt(self.P.shape[0])
        self.c = float(robust)
        self.A2, self.a = evidence.to_mask[:, :2], evidence.to_mask[:, 2]
        self.Q, self.k = np.vstack([X, self.P]), X.shape[0]
        self.q = evidence.outline if coverage_weight > 0 else np.zeros((0, 2))
        self.wb = float(coverage_weight) / math.sqrt(max(len(self.q), 1))
        # The nearest-point search's (M, N) table, written in place at every pose: a fresh table of that size
        # for each of the fit's few hundred evaluations cost more in allocation than in arithmetic.
        self._q2 = -2.0 * self.q
        self._nn = np.empty((len(self.q), self.P.shape[0]))

    def residuals(self, R, t, jacobian: bool = False):
        """(e, m) and, with ``jacobian``, their (·, 6) Jacobians; None when a point is behind the camera."""
        Qc = self.Q @ R.T + t  # the keypoints, then the surface points: one projection for both
        z = Qc[:, 2]
        if z.min() <= 0:
            return None
        K, k = self.K, self.k
        uv = np.empty((len(z), 2))
        uv[:, 0] = (K[0, 0] * Qc[:, 0] + K[0, 1] * Qc[:, 1]) / z + K[0, 2]
        uv[:, 1] = K[1, 1] * Qc[:, 1] / z + K[1, 2]
        e = np.einsum("nij,nj->ni", self.Lt, uv[:k] - self.x).reshape(-1)
        um = uv[k:] @ self.A2.T + self.a  # the surface points in mask pixels
        d, g = sample_distance(self.ev.distance, um)
        m = self.w * d
        if len(self.q):  # each outline pixel to its nearest projected point (‖u‖² − 2 q·u: ‖q‖² is the row's own)
            d2 = np.matmul(self._q2, um.T, out=self._nn)
            d2 += (um * um).sum(1)
            j = d2.argmin(1)
            m = np.concatenate([m, (self.wb * (um[j] - self.q)).reshape(-1)])
        if not jacobian:
            return e, m
        J = _pose_jacobian(Qc, Qc - t, K)
        Je = (self.Lt @ J[:k]).reshape(-1, 6)
        Ju = self.A2 @ J[k:]  # the surface points' Jacobian in mask pixels, (N, 2, 6)
        Jm = self.w * (g[:, :1] * Ju[:, 0] + g[:, 1:] * Ju[:, 1])
        if len(self.q):
            Jm = np.vstack([Jm, self.wb * Ju[j].reshape(-1, 6)])
        return e, m, Je, Jm

    def _mask_terms(self, m) -> tuple[np.ndarray, np.ndarray]:
        """The squared residuals of the mask's two terms: (N,) distances, (M,) coverage vectors."""
        n = self.P.shape[0]
        return m[:n] ** 2, (m[n:].reshape(-1, 2) ** 2).sum(1)

    def cost(self, e, m) -> tuple[float, float, np.ndarray]:
        """(keypoint cost, mask cost, the IRLS weights ρ'(r²) of the stacked residuals [e, m]) at residuals
        (e, m) (a coverage vector's two rows share one weight): both from the same robust-loss evaluations."""
        sa, sb = self._mask_terms(m)
        rk, wk = _soft_l1(e * e, self.c)
        ra, wa = _geman_mcclure(sa, self.c)
        rb, wb = _geman_mcclure(sb, self.c)
        return float(rk.sum()), float(ra.sum() + rb.sum()), np.concatenate([wk, wa, np.repeat(wb, 2)])


def _check_problem(points_3d, points_2d, K, weights, evidence, mask_weight, robust, coverage_weight):
    X = check_points(points_3d, 3, "points_3d", min_count=4)
    x = check_points(points_2d, 2, "points_2d")
    if x.shape[0] != X.shape[0]:
        raise ValueError(f"points_2d: expected {X.shape[0]} points to match points_3d, got {x.shape[0]}")
    if not isinstance(evidence, MaskEvidence):
        raise ValueError(f"evidence: expected a MaskEvidence, got {type(evidence).__name__}")
    for name, v in (("mask_weight", mask_weight), ("robust", robust)):
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: expected a positive number, got {v!r}")
    v = coverage_weight
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"coverage_weight: expected a number ≥ 0, got {v!r}")
    W = _information_matrices(weights, X.shape[0])
    return _Problem(X, x, check_camera_matrix(K), W, evidence, mask_weight, robust, float(coverage_weight))


def mask_fit_cost(
    points_3d,
    points_2d,
    K,
    R,
    t,
    weights,
    evidence,
    mask_weight,
    robust: float = MASK_FIT_ROBUST,
    *,
    coverage_weight: float = 0.0,
):
    """``(total, keypoint part, mask part)`` of the module docstring's cost at pose ``(R, t)`` (the mask part with
    the coverage term when ``coverage_weight`` > 0); inf when a point is behind the camera.  weights: (N,)
    confidences or (N, 2, 2) keypoint covariances (px²)."""
    prob = _check_problem(points_3d, points_2d, K, weights, evidence, mask_weight, robust, coverage_weight)
    res = prob.residuals(check_rotation(R, "R"), check_translation(t, "t"))
    if res is None:
        return math.inf, math.inf, math.inf
    ck, cm, _ = prob.cost(*res)
    return ck + cm, ck, cm


def _lm(prob: _Problem, R, t, max_iters: int, tol: float = 1e-5):
    """IRLS Levenberg–Marquardt from (R, t): (R, t, keypoint cost, mask cost, iterations) or None."""
    res = prob.residuals(R, t, jacobian=True)
    if res is None:
        return None
    e, m, Je, Jm = res
    ck, cm, wts = prob.cost(e, m)
    lam, iters = 1e-3, 0
    while iters < max_iters:
        iters += 1
        r = np.concatenate([e, m])
        J = np.vstack([Je, Jm])
        H = J.T @ (wts[:, None] * J)
        g = J.T @ (wts * r)
        improved = False
        while lam < 1e10:
            step = -np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-12)), g)
            R_new = cv2.Rodrigues(step[:3])[0] @ R
            t_new = t + step[3:]
            new = prob.residuals(R_new, t_new, jacobian=True)  # the Jacobian with it: most trial steps are taken
            if new is not None:
                ck_new, cm_new, w_new = prob.cost(*new[:2])
                if ck_new + cm_new < ck + cm:
                    rel = (ck + cm - ck_new - cm_new) / max(ck + cm, 1e-300)
                    R, t, ck, cm, wts = R_new, t_new, ck_new, cm_new, w_new
                    e, m, Je, Jm = new
                    lam = max(lam / 10.0, 1e-12)
                    improved = True
                    break
            lam *= 10.0
        if not improved or rel < tol:
            break
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt, t, ck, cm, iters


def fit_pose_to_mask(
    points_3d,
    points_2d,
    K,
    starts,
    weights,
    evidence: MaskEvidence,
    mask_weight: float,
    *,
    robust: float = MASK_FIT_ROBUST,
    coverage_weight: float = 0.0,
    max_iters: int = 50,
) -> MaskFit | None:
    """The pose that fits keypoints and mask best (module docstring), from each start.

    points_3d: (N, 3) mm keypoints, N ≥ 4; points_2d: (N, 2) their pixels (the frame's: ``evidence.to_mask``
    maps them to the mask's).  K: (3, 3).  starts: ``[(R, t), …]`` initial poses (e.g. the PnP pose and its
    :func:`~hvnet.geometry.pnp.planar_mirror_pose`).  weights: (N,) confidences or (N, 2, 2) covariances px².
    mask_weight: λ > 0.  robust: the robust losses' scale c.  coverage_weight: μ ≥ 0, the coverage term's weight
    (0: none, the one-sided fit).  Returns the :class:`MaskFit` of the lowest cost, or None when no start keeps
    every point in front of the camera.
    """
    prob = _check_problem(points_3d, points_2d, K, weights, evidence, mask_weight, robust, coverage_weight)
    if int(max_iters) < 1:
        raise ValueError(f"max_iters: expected ≥ 1, got {max_iters}")
    best = None
    for i, (R0, t0) in enumerate(starts):
        out = _lm(prob, check_rotation(R0, "starts: R"), check_translation(t0, "starts: t"), int(max_iters))
        if out is None:
            continue
        R, t, ck, cm, it = out
        if best is None or ck + cm < best.cost:
            best = MaskFit(R, t, ck + cm, ck, cm, i, it)
    return best
