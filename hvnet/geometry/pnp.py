"""Perspective-n-Point on OpenCV, plus PVNet's uncertainty-weighted refinement.

``solve_pnp`` wraps ``cv2.solvePnP`` / ``cv2.solvePnPRansac`` /
``cv2.solvePnPRefineLM`` with boundary checks and a result that never carries
NaN.  ``weights`` adds the uncertainty-driven PnP of PVNet (Peng et al., CVPR
2019, §3.2): per-keypoint 2×2 covariances Σ_k (or scalar confidences w_k) and
a Levenberg–Marquardt minimisation of the Mahalanobis reprojection error
``Σ_k r_kᵀ Σ_k⁻¹ r_k`` over the 6 pose parameters, started from the chosen
solver's (EPnP by default) unweighted solution.

Which solver: ``"epnp"`` with ``refine=True`` or ``"sqpnp"`` (equally accurate
under noise, docs/BENCHMARKS.md).  OpenCV's ``"iterative"`` starts from a DLT
that fails on a fraction of small, distant objects (its mean error is several
times EPnP's there); ``"ippe"`` is for coplanar points.

Degenerate cases (documented, not silent):
* fewer than 4 correspondences, non-finite input, a bad ``K`` → ``ValueError``;
* collinear (or coincident) ``points_3d`` → ``ValueError`` (the pose is not observable);
* ``method="ippe"`` with non-coplanar ``points_3d`` → ``ValueError``;
* 4–5 non-coplanar points: OpenCV's EPnP is off by degrees at N = 4 even on
  exact data, SQPnP misses the global minimum in ~2 % of exact 4-point problems
  and the iterative solver's DLT start needs 6 points; so the chosen solver's
  pose is compared with SQPnP's and (N = 4) AP3P's solutions and the one with
  the lowest reprojection error is kept (``iterative`` then iterates from it);
* coplanar ``points_3d`` with ``"epnp"`` (the docking ring's keypoints): OpenCV's
  EPnP gets the rotation but not the translation (metres off on exact data), so
  its pose is compared with IPPE's two planar solutions and the lowest
  reprojection error is kept (also after RANSAC, on the inliers);
* a solver that fails, RANSAC that finds no consensus, a pose putting points
  behind the camera, or a pose "at infinity" (``"degenerate_far"``: it projects the
  points onto less than :data:`MIN_PROJECTED_SPREAD` of the spread the 2D points have —
  seen with noisy keypoints of the coplanar ring: a "best" fit 10³⁰ mm away, 86 px off)
  → ``success=False`` with a ``status`` saying which, identity ``R``, zero ``t`` and
  ``reprojection_error = inf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from hvnet.common.checks import (
    as_float_array,
    check_camera_matrix,
    check_finite,
    check_points,
    check_rotation,
    check_translation,
)
from hvnet.geometry.camera import project
from hvnet.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = [
    "PnPResult",
    "solve_pnp",
    "refine_pnp_weighted",
    "weighted_reprojection_cost",
    "reprojection_errors",
    "pose_jacobian",
    "pose_covariance",
    "pose_perturbation",
    "PNP_METHODS",
    "is_coplanar",
    "planar_mirror_pose",
]

PNP_METHODS = {
    "epnp": cv2.SOLVEPNP_EPNP,
    "sqpnp": cv2.SOLVEPNP_SQPNP,
    "iterative": cv2.SOLVEPNP_ITERATIVE,
    "ippe": cv2.SOLVEPNP_IPPE,
}


@dataclass(frozen=True)
class PnPResult:
    """Outcome of :func:`solve_pnp`.

    R: (3, 3) ``R_m2c``.  t: (3,) ``t_m2c`` mm.
    success: the pose is usable.  status: ``"ok"`` or why not.
    reprojection_error: mean pixel distance over the inliers (all points without RANSAC).
    inliers: (N,) bool.
    """

    R: np.ndarray
    t: np.ndarray
    success: bool
    reprojection_error: float
    inliers: np.ndarray
    method: str
    status: str = "ok"
    iterations: int = 0
    extra: dict = field(default_factory=dict)


#: A pose whose projection of the points spreads less than this fraction of the 2D points' own
#: spread (median distance from their median) is a degenerate fit at infinity, not an estimate.
MIN_PROJECTED_SPREAD = 0.05


def _spread(points) -> float:
    """Median distance (px) of 2D points from their coordinate-wise median (a few wild points do not move it)."""
    return float(np.median(np.linalg.norm(points - np.median(points, axis=0), axis=1)))


def _failure(n: int, method: str, status: str) -> PnPResult:
    return PnPResult(
        R=np.eye(3),
        t=np.zeros(3),
        success=False,
        reprojection_error=float("inf"),
        inliers=np.zeros(n, dtype=bool),
        method=method,
        status=status,
    )


def reprojection_errors(points_3d, points_2d, K, R, t) -> np.ndarray:
    """Per-point pixel distance ``‖π(K(R X + t)) − x‖`` (N,)."""
    return np.linalg.norm(project(points_3d, K, R, t) - np.asarray(points_2d, np.float64), axis=-1)


def _information_matrices(weights, n: int) -> np.ndarray:
    """(N,) confidences or (N, 2, 2) covariances → (N, 2, 2) information matrices."""
    w = check_finite(as_float_array(weights, "weights"), "weights")
    if w.shape == (n,):
        if np.any(w < 0):
            raise ValueError(f"weights: confidences must be >= 0, got min {w.min()}")
        return w[:, None, None] * np.eye(2)
    if w.shape == (n, 2, 2):
        if not np.allclose(w, np.swapaxes(w, 1, 2), atol=1e-9 * max(1.0, np.abs(w).max())):
            raise ValueError("weights: covariance matrices must be symmetric")
        eig = np.linalg.eigvalsh(w)
        if np.any(eig[:, 0] <= 0):
            k = int(np.argmax(eig[:, 0] <= 0))
            raise ValueError(f"weights: covariance {k} is not positive definite (eigenvalues {eig[k].tolist()})")
        return np.linalg.inv(w)
    raise ValueError(f"weights: expected shape ({n},) confidences or ({n}, 2, 2) covariances, got {w.shape}")


def _sym3_eigvals_desc(A) -> list[float]:
    """Eigenvalues of a symmetric 3×3 matrix (nested lists), descending (Smith 1961)."""
    a00, a01, a02 = A[0]
    a11, a12, a22 = A[1][1], A[1][2], A[2][2]
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-300 * max(1.0, q * q):
        return sorted([a00, a11, a22], reverse=True)
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    r = max(-1.0, min(1.0, det / (2.0 * p**3)))
    phi = math.acos(r) / 3.0
    e0 = q + 2.0 * p * math.cos(phi)
    e2 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return [e0, 3.0 * q - e0 - e2, e2]


def _check_geometry(X: np.ndarray, method: str) -> bool:
    """Raise on collinear points (or non-coplanar ones for IPPE); return whether coplanar."""
    centred = X - np.add.reduce(X, axis=0) / X.shape[0]
    # Singular values of the centred points = sqrt of the 3×3 scatter's eigenvalues
    # (closed form: this runs on every solve and LAPACK's call overhead dominates).
    s = np.sqrt(np.maximum(_sym3_eigvals_desc((centred.T @ centred).tolist()), 0.0))
    if min(s[1], s[2]) < 1e-2 * s[0]:  # near-degenerate: the closed form loses digits, use the SVD
        s = np.linalg.svd(centred, compute_uv=False)
    scale = max(s[0], 1e-12)
    if s[0] < 1e-9 or s[1] / scale < 1e-6:
        raise ValueError("points_3d: points are coincident or collinear; the pose is not observable")
    if method == "ippe" and s[2] / scale > 1e-6:
        raise ValueError(
            f"points_3d: method='ippe' needs coplanar points (out-of-plane spread {s[2] / scale:.2e} "
            "of the in-plane one)"
        )
    return bool(s[2] / scale < 1e-6)


def is_coplanar(points_3d) -> bool:
    """Whether (N, 3) points, N ≥ 3, lie in one plane: the test :func:`solve_pnp` uses for its planar solvers.

    ValueError naming ``points_3d`` when they are coincident or collinear (no plane)."""
    return _check_geometry(check_points(points_3d, 3, "points_3d", min_count=3), "epnp")


def planar_mirror_pose(R, t, points_3d, K) -> tuple[np.ndarray, np.ndarray] | None:
    """The other pose that a coplanar point set's image allows: the mirror ambiguity.

    A plane seen through a camera has two poses whose projections of its points nearly agree; they part
    only by perspective, so the less perspective (a far or small target) the closer they come.  For a
    single spatial circle this is its false solution (Zhang, Xiao, Li, Information 2022, §2.1: the
    cutting planes of the elliptic cone), which the HVNet paper's asymmetric points are meant to remove.
    Here it is IPPE's other solution (Collins & Bartoli 2014; OpenCV ``SOLVEPNP_IPPE``) from the exact
    projections of ``points_3d`` under ``(R, t)``: of its two poses the one farther in rotation from
    ``R`` (the other is ``(R, t)`` itself).  ``hvnet eval`` takes it of the ground truth (which misses
    land on it); the mask fit of :mod:`hvnet.geometry.maskfit` starts from it of an estimate.

    R: (3, 3) ``R_m2c``; t: (3,) mm; points_3d: (N, 3) mm, N ≥ 4, coplanar (:func:`is_coplanar`);
    K: (3, 3).  Returns ``(R, t)`` ((3, 3), (3,) mm), or None when a point lies behind the camera or
    IPPE gives one pose.
    """
    R, t = check_rotation(R, "R"), check_translation(t, "t")
    X = check_points(points_3d, 3, "points_3d", min_count=4)
    K = check_camera_matrix(K, "K")
    if not is_coplanar(X):
        raise ValueError("points_3d: the mirror pose is defined for coplanar points only")
    if np.any((X @ R.T + t)[:, 2] <= 0.0):
        return None
    x = project(X, K, R, t)
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        X.reshape(-1, 1, 3), x.reshape(-1, 1, 2).astype(np.float64), K, None, flags=cv2.SOLVEPNP_IPPE
    )
    if n < 2:
        return None
    poses = [
        (cv2.Rodrigues(r)[0], np.asarray(v, np.float64).reshape(3)) for r, v in zip(rvecs[:n], tvecs[:n], strict=True)
    ]
    # the rotation farther from R: the smaller trace of R^T R' (angle = arccos((tr - 1) / 2))
    return min(poses, key=lambda p: float(np.trace(R.T @ p[0])))


def _pose_jacobian(Xc, RX, K) -> np.ndarray:
    """(N, 2, 6) Jacobian of the pixel projections of the camera points ``Xc = R X + t`` (``RX = R X``)
    w.r.t. the pose perturbation ``[δr, δt]`` of :func:`pose_covariance` (``R ← exp([δr]×) R``, ``t ← t + δt``)."""
    fx, fy, s = K[0, 0], K[1, 1], K[0, 1]
    iz = 1.0 / Xc[:, 2]
    # The projection's Jacobian wrt the camera point, one row per pixel axis: (a, b, c) for x, (0, d, e) for y;
    # d(exp(δω) R X)/dδω = −[R X]×, so each row r gives the rotation block r (−[RX]×) = RX × r, written out
    # (np.cross and strided writes cost more than the products on these small arrays).
    a, b, d = fx * iz, s * iz, fy * iz
    c = -(fx * Xc[:, 0] + s * Xc[:, 1]) * iz * iz
    e = -fy * Xc[:, 1] * iz * iz
    X, Y, Z = RX[:, 0], RX[:, 1], RX[:, 2]
    row_x = (Y * c - Z * b, Z * a - X * c, X * b - Y * a, a, b, c)
    row_y = (Y * e - Z * d, -(X * e), X * d, np.zeros_like(iz), d, e)
    return np.stack(row_x + row_y, axis=1).reshape(-1, 2, 6)


def _whitening(W) -> np.ndarray:
    """(N, 2, 2) ``Lᵀ`` with ``W = L Lᵀ`` per point (Cholesky; zero or semi-definite weights: the symmetric
    square root, zero-weight points zero rows), so that ``rᵀ W r = ‖Lᵀ r‖²``."""
    n = W.shape[0]
    Lt = np.zeros((n, 2, 2))
    pos = np.linalg.eigvalsh(W)[:, 0] > 0
    Lt[pos] = np.swapaxes(np.linalg.cholesky(W[pos]), 1, 2)
    semi = ~pos & (np.abs(W).sum(axis=(1, 2)) > 0)
    if np.any(semi):
        ev, V = np.linalg.eigh(W[semi])
        Lt[semi] = (V * np.sqrt(np.maximum(ev, 0))[:, None, :]) @ np.swapaxes(V, 1, 2)
    return Lt


def _lm_weighted(X, x, K, W, R0, t0, max_iters=50, tol=1e-12):
    """LM on 6 DoF (left-perturbation of R, additive t) of Σ r_kᵀ W_k r_k. Returns R, t, cost, iters."""
    # Whitening: e_k = Lᵀ r_k.
    Lt = _whitening(W)

    fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]

    def residuals(R, t):
        Xc = X @ R.T + t
        z = Xc[:, 2]
        u = fx * Xc[:, 0] / z + s * Xc[:, 1] / z + cx
        v = fy * Xc[:, 1] / z + cy
        r = np.stack([u, v], -1) - x
        return Xc, z, np.einsum("nij,nj->ni", Lt, r)

    R, t = R0.copy(), t0.copy()
    Xc, _, e = residuals(R, t)
    cost = float(np.sum(e * e))
    lam = 1e-3
    it = 0
    for it in range(1, max_iters + 1):
        J = Lt @ _pose_jacobian(Xc, Xc - t, K)
        J2 = J.reshape(-1, 6)
        e2 = e.reshape(-1)
        H = J2.T @ J2
        g = J2.T @ e2
        improved = False
        while lam < 1e10:
            A = H + lam * np.diag(np.maximum(np.diag(H), 1e-12))
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            R_new = axis_angle_to_matrix(delta[:3]) @ R
            t_new = t + delta[3:]
            Xc_new, z_new, e_new = residuals(R_new, t_new)
            cost_new = float(np.sum(e_new * e_new)) if np.all(z_new > 0) else np.inf
            if cost_new < cost:
                step_small = np.linalg.norm(delta) < 1e-12 * (1 + np.linalg.norm(t))
                rel = (cost - cost_new) / max(cost, 1e-300)
                R, t, Xc, e, cost = R_new, t_new, Xc_new, e_new, cost_new
                lam = max(lam / 10, 1e-12)
                improved = True
                if step_small or rel < tol:
                    return R, t, cost, it
                break
            lam *= 10
        if not improved:
            break
    # Re-orthonormalise the accumulated product (drift is ~1e-15, but keep it exact).
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt, t, cost, it


def refine_pnp_weighted(points_3d, points_2d, K, R_init, t_init, weights, max_iters: int = 50):
    """Minimise ``Σ_k r_kᵀ W_k r_k`` (W_k = Σ_k⁻¹, or w_k·I) from an initial pose.

    Returns ``(R_m2c, t_m2c, cost, iterations)``.
    """
    X, x, K, W, R0, t0 = _weighted_problem(points_3d, points_2d, K, R_init, t_init, weights, 4, "_init")
    return _lm_weighted(X, x, K, W, R0, t0, max_iters=max_iters)


def _weighted_problem(points_3d, points_2d, K, R, t, weights, min_count: int, suffix: str = ""):
    """The checked ``(X, x, K, W, R, t)`` of a weighted reprojection problem (W: information matrices);
    ``suffix`` names the pose arguments (``R_init`` …)."""
    X = check_points(points_3d, 3, "points_3d", min_count=min_count)
    x = check_points(points_2d, 2, "points_2d")
    if x.shape[0] != X.shape[0]:
        raise ValueError(f"points_2d: expected {X.shape[0]} points to match points_3d, got {x.shape[0]}")
    W = _information_matrices(weights, X.shape[0])
    return X, x, check_camera_matrix(K), W, check_rotation(R, f"R{suffix}"), check_translation(t, f"t{suffix}")


def weighted_reprojection_cost(points_3d, points_2d, K, R, t, weights) -> float:
    """``Σ_k r_kᵀ W_k r_k`` at a pose (W_k = Σ_k⁻¹ of (N, 2, 2) covariances, or w_k·I of (N,)
    confidences): the cost :func:`refine_pnp_weighted` minimises; inf when a point is behind the camera."""
    X, x, K, W, R, t = _weighted_problem(points_3d, points_2d, K, R, t, weights, 1)
    if np.any((X @ R.T + t)[:, 2] <= 0):
        return math.inf
    r = project(X, K, R, t) - x
    return float(np.einsum("ni,nij,nj->", r, W, r))


def pose_jacobian(points_3d, K, R, t) -> np.ndarray:
    """(N, 2, 6) Jacobian of the projections ``π(K(R X + t))`` (px) w.r.t. the pose perturbation
    ``[δr, δt]`` at ``(R, t)``: ``R ← exp([δr]×) R`` (δr a rotation vector in the camera frame, rad),
    ``t ← t + δt`` (mm), the parameterisation of :func:`pose_covariance` (docs/ARCHITECTURE.md §1)."""
    X = check_points(points_3d, 3, "points_3d")
    K = check_camera_matrix(K)
    R = check_rotation(R, "R")
    t = check_translation(t, "t")
    RX = X @ R.T
    return _pose_jacobian(RX + t, RX, K)


def pose_covariance(points_3d, K, R, t, covariances, weighted: bool = True) -> np.ndarray | None:
    """First-order 6×6 covariance of a PnP pose from its 2D points' (N, 2, 2) covariances (px²).

    Order and frame: ``[rx, ry, rz, tx, ty, tz]``, rad and mm, the error of the estimate as the
    perturbation ``R = exp([δr]×) · R̂``, ``t = t̂ + δt`` (δr in the camera frame: the left
    perturbation the weighted refinement steps in).  ``J`` (:func:`pose_jacobian`) at the solution:
    ``weighted`` (the pose minimises ``Σ rᵀ Σ⁻¹ r``): ``(Jᵀ W J)⁻¹`` with ``W = Σ⁻¹``; else (the pose
    minimises the plain reprojection error, or nearly, as EPnP): the sandwich
    ``(JᵀJ)⁻¹ Jᵀ Σ J (JᵀJ)⁻¹``.  None when the normal matrix is singular (the pose is not observable
    from these points) or the result is not finite."""
    X = check_points(points_3d, 3, "points_3d")
    C = check_finite(as_float_array(covariances, "covariances"), "covariances")
    if C.shape != (X.shape[0], 2, 2):
        raise ValueError(f"covariances: expected ({X.shape[0]}, 2, 2) px², got shape {C.shape}")
    J = pose_jacobian(X, K, R, t).reshape(-1, 6)
    # Block-diagonal (2N, 2N) keypoint covariance, applied per keypoint.
    try:
        if weighted:
            WJ = (np.linalg.inv(C) @ J.reshape(-1, 2, 6)).reshape(-1, 6)
            out = np.linalg.inv(J.T @ WJ)
        else:
            Hinv = np.linalg.inv(J.T @ J)
            CJ = (C @ J.reshape(-1, 2, 6)).reshape(-1, 6)
            out = Hinv @ (J.T @ CJ) @ Hinv
    except np.linalg.LinAlgError:
        return None
    out = 0.5 * (out + out.T)
    return out if np.all(np.isfinite(out)) else None


def pose_perturbation(R_ref, t_ref, R, t) -> np.ndarray:
    """(6,) ``[δr, δt]`` with ``R = exp([δr]×) · R_ref`` and ``t = t_ref + δt`` (rad, mm): the
    parameterisation of :func:`pose_covariance`, e.g. an estimate's error against the ground truth
    (``R_ref, t_ref`` the estimate, ``R, t`` the truth)."""
    R_ref = check_rotation(R_ref, "R_ref")
    R = check_rotation(R, "R")
    dr = matrix_to_axis_angle(R @ R_ref.T)
    return np.concatenate([dr, check_translation(t, "t") - check_translation(t_ref, "t_ref")])


def _best_candidate(X, x, K, candidates):
    """The finite (rvec, tvec) with every point in front of the camera and the lowest
    mean squared reprojection error, or None."""
    best, best_err = None, np.inf
    for rvec, tvec in candidates:
        rvec, tvec = np.asarray(rvec, np.float64).reshape(3), np.asarray(tvec, np.float64).reshape(3)
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            continue
        R = axis_angle_to_matrix(rvec)
        if np.any((X @ R.T + tvec)[:, 2] <= 0):
            continue
        err = float(np.mean(reprojection_errors(X, x, K, R, tvec) ** 2))
        if err < best_err:
            best, best_err = (rvec, tvec), err
    return best


def _solve_small_n(X, x, K, flag):
    """4–5 non-coplanar points: OpenCV's solvers are fragile here (EPnP is off by
    degrees at N = 4, SQPnP misses the global minimum in ~2 % of exact 4-point
    problems, the iterative DLT start needs 6).  Collect the chosen solver's pose
    plus SQPnP's and (N = 4) every AP3P solution, keep the lowest reprojection
    error, and for ``iterative`` run OpenCV's LM from it."""
    iterative = flag == cv2.SOLVEPNP_ITERATIVE
    candidates = []
    for f in {cv2.SOLVEPNP_SQPNP, flag} - {cv2.SOLVEPNP_ITERATIVE}:
        ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=f)
        if ok:
            candidates.append((rvec, tvec))
    if X.shape[0] == 4:
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, x, K, None, flags=cv2.SOLVEPNP_AP3P)
        candidates += list(zip(rvecs, tvecs, strict=True))
    best = _best_candidate(X, x, K, candidates)
    if best is None:
        return False, None, None
    rvec, tvec = best
    if iterative:
        return cv2.solvePnP(X, x, K, None, rvec.copy(), tvec.copy(), useExtrinsicGuess=True, flags=flag)
    return True, rvec, tvec


def _solve_planar_epnp(X, x, K):
    """Coplanar points (the docking ring: 8 circle points + its centre): OpenCV's EPnP
    can return an exact rotation with a translation off by metres on exact data (the
    docking ring's ground-truth keypoints: docs/NOTEBOOK.md, RESULTS §2, "The planar-EPnP bug"), so its
    pose is compared with IPPE's two planar solutions and the lowest reprojection error is kept."""
    candidates = []
    ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=cv2.SOLVEPNP_EPNP)
    if ok:
        candidates.append((rvec, tvec))
    n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, x, K, None, flags=cv2.SOLVEPNP_IPPE)
    candidates += list(zip(rvecs[:n_sol], tvecs[:n_sol], strict=True))
    best = _best_candidate(X, x, K, candidates)
    if best is None:
        return False, None, None
    return True, best[0], best[1]


def solve_pnp(
    points_3d,
    points_2d,
    K,
    method: str = "epnp",
    ransac: bool = False,
    refine: bool = False,
    weights=None,
    *,
    ransac_threshold_px: float = 8.0,
    ransac_iterations: int = 100,
    ransac_confidence: float = 0.99,
    planar_guard: bool = True,
) -> PnPResult:
    """Pose from 2D–3D correspondences.

    points_3d: (N, 3) mm, model frame.  points_2d: (N, 2) pixels [x, y].  K: (3, 3).
    method: "epnp" | "sqpnp" | "iterative" | "ippe" (coplanar points).
    ransac: ``cv2.solvePnPRansac`` (threshold ``ransac_threshold_px``) then the
        chosen solver on the inliers.
    refine: ``cv2.solvePnPRefineLM`` on the inliers (unweighted).
    weights: optional (N,) confidences or (N, 2, 2) covariances (pixels²): the
        pose is then refined by minimising the Mahalanobis reprojection error on
        the inliers (this replaces ``refine``; zero-confidence points are ignored).
    planar_guard: coplanar points with ``"epnp"``: keep the best of EPnP's and IPPE's
        poses (module docstring); False gives OpenCV's EPnP as it is (a baseline
        that reproduces a paper's "EPnP", e.g. the L–V paper's C–EPnP).
    Returns a :class:`PnPResult`; degenerate cases in the module docstring.
    """
    X, x, K, planar, W = _check_pnp_inputs(
        points_3d, points_2d, K, method, weights, ransac_threshold_px, ransac_iterations, ransac_confidence
    )
    n = X.shape[0]
    try:
        initial = _initial_pose(
            X,
            x,
            K,
            method,
            planar=planar,
            planar_guard=planar_guard,
            ransac=ransac,
            ransac_params=(ransac_threshold_px, ransac_iterations, ransac_confidence),
            refine=refine and W is None,
        )
    except cv2.error as exc:  # OpenCV rejects a configuration we did not foresee
        return PnPResult(**{**_failure(n, method, "solver_error").__dict__, "extra": {"opencv": str(exc)}})
    if isinstance(initial, PnPResult):
        return initial
    rvec, tvec, inliers = initial
    return _finish_pose(X, x, K, W, rvec, tvec, inliers, method, ransac)


def _check_pnp_inputs(points_3d, points_2d, K, method, weights, threshold_px, iterations, confidence):
    """solve_pnp's argument checks: (X, x, K, planar, W) with W the (N, 2, 2) information
    matrices from ``weights`` or None."""
    if method not in PNP_METHODS:
        raise ValueError(f"method: expected one of {sorted(PNP_METHODS)}, got {method!r}")
    X = check_points(points_3d, 3, "points_3d")
    x = check_points(points_2d, 2, "points_2d")
    if x.shape[0] != X.shape[0]:
        raise ValueError(f"points_2d: expected {X.shape[0]} points to match points_3d, got {x.shape[0]}")
    n = X.shape[0]
    if n < 4:
        raise ValueError(f"points_3d: PnP needs at least 4 correspondences, got {n}")
    K = check_camera_matrix(K)
    planar = _check_geometry(X, method)
    W = _information_matrices(weights, n) if weights is not None else None
    if W is not None and int(np.sum(np.abs(W).sum(axis=(1, 2)) > 0)) < 4:
        raise ValueError("weights: fewer than 4 correspondences have non-zero weight")
    if threshold_px <= 0 or not 0 < confidence < 1 or iterations < 1:
        raise ValueError(
            "ransac_*: need threshold > 0, 0 < confidence < 1, iterations >= 1, got "
            f"{threshold_px}, {confidence}, {iterations}"
        )
    return X, x, K, planar, W


def _initial_pose(X, x, K, method, *, planar, planar_guard, ransac, ransac_params, refine):
    """OpenCV's pose (RANSAC or not, optionally LM-refined on the inliers): (rvec, tvec,
    inliers) or a failed :class:`PnPResult`.  May raise ``cv2.error``."""
    n = X.shape[0]
    flag = PNP_METHODS[method]
    epnp_guard = planar and planar_guard and flag == cv2.SOLVEPNP_EPNP
    inliers = np.ones(n, dtype=bool)
    if ransac:
        threshold_px, iterations, confidence = ransac_params
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            X,
            x,
            K,
            None,
            iterationsCount=int(iterations),
            reprojectionError=float(threshold_px),
            confidence=float(confidence),
            flags=flag,
        )
        if not ok or idx is None or len(idx) < 4:
            return _failure(n, method, "ransac_no_consensus")
        inliers = np.zeros(n, dtype=bool)
        inliers[idx.ravel()] = True
        if epnp_guard:  # OpenCV's final EPnP on the inliers: see _solve_planar_epnp
            ok, rvec, tvec = _solve_planar_epnp(X[inliers], x[inliers], K)
    elif epnp_guard:
        ok, rvec, tvec = _solve_planar_epnp(X, x, K)
    elif n <= 5 and not planar:
        ok, rvec, tvec = _solve_small_n(X, x, K, flag)
    else:
        ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=flag)
    if not ok:
        return _failure(n, method, "solver_failed")
    if refine:
        rvec, tvec = cv2.solvePnPRefineLM(X[inliers], x[inliers], K, None, rvec, tvec)
    return rvec, tvec, inliers


def _finish_pose(X, x, K, W, rvec, tvec, inliers, method, ransac) -> PnPResult:
    """The weighted refinement (when ``W``), the cheirality check and the mean
    reprojection error (on the inliers after RANSAC)."""
    n = X.shape[0]
    rvec = np.asarray(rvec, np.float64).reshape(3)
    t = np.asarray(tvec, np.float64).reshape(3)
    if not math.isfinite(float(rvec.sum() + t.sum())):
        return _failure(n, method, "solver_failed")
    R = cv2.Rodrigues(rvec)[0]
    iters = 0
    if W is not None:
        W_in = np.where(inliers[:, None, None], W, 0.0)
        R, t, _, iters = _lm_weighted(X, x, K, W_in, R, t)

    X_in, x_in = (X, x) if not ransac else (X[inliers], x[inliers])
    # The pose is ours (orthonormal by construction): project without re-checking it.
    h = (X_in @ R.T + t) @ K.T
    if float(h[:, 2].min()) <= 0:
        return _failure(n, method, "behind_camera")
    uv = h[:, :2] / h[:, 2:3]
    if _spread(uv) < MIN_PROJECTED_SPREAD * _spread(x_in):
        return _failure(n, method, "degenerate_far")
    d = uv - x_in
    err = float(np.add.reduce(np.sqrt(np.add.reduce(d * d, axis=1)))) / X_in.shape[0]
    return PnPResult(
        R=R,
        t=t,
        success=True,
        reprojection_error=err,
        inliers=inliers,
        method=method,
        status="ok",
        iterations=iters,
    )
