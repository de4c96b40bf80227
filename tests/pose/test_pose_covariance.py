"""The pose's first-order 6×6 covariance (``PoseEstimate.covariance``, :func:`hvnet.geometry.pose_covariance`).

Truth: Monte-Carlo — keypoint noise drawn from the given 2×2 covariances, the PnP solved on every draw,
the empirical covariance of the pose errors in the same parameterisation
(``R = exp([δr]×) · R̂``, ``t = t̂ + δt``, camera frame, ``[rx, ry, rz, tx, ty, tz]``).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hvnet.geometry import pose_covariance, pose_jacobian, pose_perturbation, project
from hvnet.pose import keypoints_to_pose, pnp_covariances

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
DRAWS = 2000


def _scene(seed=3, n=9):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-60, 60, size=(n, 3))
    R = cv2.Rodrigues(np.array([1.2, -0.8, 0.5]))[0]  # ~85°: a frame mix-up changes the rotation block
    t = np.array([25.0, -30.0, 650.0])
    # anisotropic, differently oriented keypoint covariances, 0.3–4 px²
    angles = rng.uniform(0, np.pi, n)
    vals = rng.uniform(0.3, 4.0, size=(n, 2))
    c, s = np.cos(angles), np.sin(angles)
    V = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    cov = np.einsum("nij,nj,nkj->nik", V, vals, V)
    return X, R, t, cov


def _monte_carlo(X, R, t, cov, spec, draws=DRAWS, seed=0):
    """(draws, 6) errors ``[δr, δt]`` of the estimate w.r.t. the truth (``R_est = exp([δr]×) R``)."""
    rng = np.random.default_rng(seed)
    x0 = project(X, K, R, t)
    L = np.linalg.cholesky(cov)
    out = []
    for _ in range(draws):
        x = x0 + np.einsum("nij,nj->ni", L, rng.standard_normal(x0.shape))
        est = keypoints_to_pose(x, X, K, covariance=cov, spec=spec)
        assert est.success
        out.append(pose_perturbation(R, t, est.R, est.t))
    return np.array(out)


def _agrees(propagated, empirical, rel=0.15, corr=0.1) -> bool:
    """Each variance within ``rel``, each correlation within ``corr`` (absolute)."""
    dp, de = np.sqrt(np.diag(propagated)), np.sqrt(np.diag(empirical))
    var_ok = np.all(np.abs(np.diag(propagated) / np.diag(empirical) - 1) < rel)
    corr_ok = np.all(np.abs(propagated / np.outer(dp, dp) - empirical / np.outer(de, de)) < corr)
    return bool(var_ok and corr_ok)


def _model_frame(cov6, R):
    """The same covariance as a model-frame (right) perturbation ``R = R̂ · exp([δr']×)``: δr' = R̂ᵀ δr."""
    A = np.eye(6)
    A[:3, :3] = R.T
    return A @ cov6 @ A.T


@pytest.mark.parametrize("spec", ["weighted", "epnp_refine"])
def test_pose_covariance_matches_monte_carlo(spec):
    X, R, t, cov = _scene()
    exact = keypoints_to_pose(project(X, K, R, t), X, K, covariance=cov, spec=spec)
    assert exact.success and exact.covariance.shape == (6, 6)
    empirical = np.cov(_monte_carlo(X, R, t, cov, spec), rowvar=False)
    assert _agrees(exact.covariance, empirical)
    # the test can tell: the rotation taken in the model frame, or the other estimator's formula, fails it
    assert not _agrees(_model_frame(exact.covariance, R), empirical)
    other = pose_covariance(X, K, R, t, pnp_covariances(cov), weighted=spec != "weighted")
    assert not _agrees(other, empirical)


def test_pose_jacobian_is_the_derivative_of_the_projection():
    X, R, t, _ = _scene()
    J = pose_jacobian(X, K, R, t)
    h = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        Rp, Rm = cv2.Rodrigues(d[:3])[0] @ R, cv2.Rodrigues(-d[:3])[0] @ R
        num = (project(X, K, Rp, t + d[3:]) - project(X, K, Rm, t - d[3:])) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], num, rtol=1e-5, atol=1e-6)


def test_pose_perturbation_round_trip():
    _, R, t, _ = _scene()
    d = np.array([0.01, -0.02, 0.015, 3.0, -1.0, 8.0])
    R2 = cv2.Rodrigues(d[:3])[0] @ R
    np.testing.assert_allclose(pose_perturbation(R, t, R2, t + d[3:]), d, atol=1e-12)


def test_covariance_only_with_measured_keypoint_covariances():
    X, R, t, cov = _scene()
    x = project(X, K, R, t)
    assert keypoints_to_pose(x, X, K, spec="epnp").covariance is None  # none given
    nan = np.full_like(cov, np.nan)
    assert keypoints_to_pose(x, X, K, covariance=nan, spec="weighted").covariance is None  # none measured
    failed = keypoints_to_pose(x[:3], X[:3], K, covariance=cov[:3], spec="weighted")
    assert failed.status == "too_few_keypoints" and failed.covariance is None
    # a keypoint without spread has no weight: the weighted covariance is that of the others
    zero = cov.copy()
    zero[0] = 0.0
    with_zero = keypoints_to_pose(x, X, K, covariance=zero, spec="weighted").covariance
    without = pose_covariance(X[1:], K, R, t, pnp_covariances(cov[1:]))
    np.testing.assert_allclose(with_zero, without, rtol=1e-4)


def test_ransac_covariance_uses_its_inliers():
    X, R, t, cov = _scene(n=12)
    x = project(X, K, R, t)
    x[2] += 60.0  # an outlier RANSAC drops
    est = keypoints_to_pose(x, X, K, covariance=cov, spec="ransac")
    assert est.success
    keep = np.arange(12) != 2
    expected = pose_covariance(X[keep], K, est.R, est.t, pnp_covariances(cov[keep]), weighted=False)
    np.testing.assert_allclose(est.covariance, expected, rtol=1e-6)
