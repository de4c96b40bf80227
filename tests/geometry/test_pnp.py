"""PnP: exact round trips per method, RANSAC, refinement, the noise study,
uncertainty-weighted PnP against a brute-force optimum, and bad input."""

import zlib

import numpy as np
import pytest
from scipy.optimize import least_squares

from hvnet.geometry import (
    LINEMOD_K,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    project,
    refine_pnp_weighted,
    reprojection_errors,
    solve_pnp,
)
from hvnet.geometry.pnp import is_coplanar, planar_mirror_pose

K = LINEMOD_K


def rot_err_rad(Ra, Rb):
    return float(np.linalg.norm(matrix_to_axis_angle(Ra @ Rb.T)))


def random_problem(rng, n, planar=False, sigma=0.0):
    X = rng.uniform(-60, 60, size=(n, 3))
    if planar:
        X[:, 2] = 0.0
    R = axis_angle_to_matrix(rng.normal(size=3))
    if planar:  # keep the plane facing the camera (IPPE's two-fold ambiguity needs a clear view)
        R = axis_angle_to_matrix(rng.uniform(-0.6, 0.6, size=3))
    t = np.array([rng.uniform(-100, 100), rng.uniform(-80, 80), rng.uniform(500, 1500)])
    x = project(X, K, R, t) + rng.normal(0, sigma, size=(n, 2)) * (sigma > 0)
    return X, x, R, t


CASES = [
    ("epnp", 4, False),
    ("epnp", 5, False),
    ("epnp", 9, False),
    ("epnp", 30, False),
    ("sqpnp", 4, False),
    ("sqpnp", 9, False),
    ("iterative", 4, False),
    ("iterative", 5, False),
    ("iterative", 6, False),
    ("iterative", 9, False),
    ("ippe", 4, True),
    ("ippe", 9, True),
    ("epnp", 4, True),
    ("epnp", 9, True),
    ("sqpnp", 9, True),
]


@pytest.mark.parametrize("method,n,planar", CASES)
@pytest.mark.parametrize("refine", [False, True])
def test_exact_points_recover_pose(method, n, planar, refine):
    rng = np.random.default_rng(zlib.crc32(f"{method}{n}".encode()))
    for _ in range(20):
        X, x, R, t = random_problem(rng, n, planar)
        res = solve_pnp(X, x, K, method=method, refine=refine)
        assert res.success and res.status == "ok"
        assert rot_err_rad(res.R, R) < 1e-6
        assert np.abs(res.t - t).max() < 1e-3
        assert res.reprojection_error < 1e-6
        assert res.inliers.all()


def test_ransac_rejects_outliers():
    rng = np.random.default_rng(5)
    X, x, R, t = random_problem(rng, 20, sigma=0.3)
    x[[2, 7, 11]] += [[40.0, -35.0], [-60.0, 20.0], [25.0, 70.0]]
    plain = solve_pnp(X, x, K)
    res = solve_pnp(X, x, K, ransac=True, ransac_threshold_px=3.0)
    assert res.success
    expected = np.ones(20, dtype=bool)
    expected[[2, 7, 11]] = False
    np.testing.assert_array_equal(res.inliers, expected)
    assert rot_err_rad(res.R, R) < rot_err_rad(plain.R, R)
    assert np.degrees(rot_err_rad(res.R, R)) < 1.0
    assert res.reprojection_error < 1.0


def test_ransac_without_consensus_is_a_status():
    rng = np.random.default_rng(6)
    X = rng.uniform(-50, 50, size=(12, 3))
    x = rng.uniform(0, 640, size=(12, 2))
    res = solve_pnp(X, x, K, ransac=True, ransac_threshold_px=0.01, ransac_iterations=20)
    assert not res.success and res.status == "ransac_no_consensus"
    assert np.isinf(res.reprojection_error) and np.all(np.isfinite(res.R))


def test_noise_study_refinement_and_sqpnp_beat_epnp():
    """9 keypoints, σ = 2 px: LM refinement lowers every problem's reprojection error
    and, on average, the rotation error; SQPnP is as good as EPnP+LM."""
    rng = np.random.default_rng(7)
    err = {"epnp": [], "epnp+lm": [], "sqpnp": []}
    for _ in range(150):
        X, x, R, t = random_problem(rng, 9, sigma=2.0)
        e = solve_pnp(X, x, K, method="epnp")
        r = solve_pnp(X, x, K, method="epnp", refine=True)
        s = solve_pnp(X, x, K, method="sqpnp")
        # LM minimises the sum of squared residuals (not their mean length).
        assert (
            np.sum(reprojection_errors(X, x, K, r.R, r.t) ** 2)
            <= np.sum(reprojection_errors(X, x, K, e.R, e.t) ** 2) + 1e-9
        )
        err["epnp"].append(rot_err_rad(e.R, R))
        err["epnp+lm"].append(rot_err_rad(r.R, R))
        err["sqpnp"].append(rot_err_rad(s.R, R))
    mean = {k: np.degrees(np.mean(v)) for k, v in err.items()}
    assert mean["epnp+lm"] < 0.95 * mean["epnp"]
    assert mean["sqpnp"] < 0.95 * mean["epnp"]


def test_uncertainty_weighted_pnp_beats_unweighted_when_one_keypoint_is_noisy():
    rng = np.random.default_rng(8)
    rot_w, rot_u, tr_w, tr_u = [], [], [], []
    for _ in range(150):
        X, x_clean, R, t = random_problem(rng, 9)
        sigma = np.full(9, 1.0)
        sigma[4] = 10.0
        x = x_clean + rng.normal(size=(9, 2)) * sigma[:, None]
        cov = sigma[:, None, None] ** 2 * np.eye(2)
        u = solve_pnp(X, x, K, refine=True)
        w = solve_pnp(X, x, K, weights=cov)
        assert w.success and w.iterations > 0
        rot_u.append(rot_err_rad(u.R, R))
        rot_w.append(rot_err_rad(w.R, R))
        tr_u.append(np.linalg.norm(u.t - t))
        tr_w.append(np.linalg.norm(w.t - t))
    assert np.mean(rot_w) < 0.6 * np.mean(rot_u)
    assert np.mean(tr_w) < 0.8 * np.mean(tr_u)
    # Scalar confidences (1/σ²) are the isotropic special case and agree with it.
    w_scalar = solve_pnp(X, x, K, weights=1.0 / sigma**2)
    np.testing.assert_allclose(w_scalar.R, w.R, atol=1e-8)
    np.testing.assert_allclose(w_scalar.t, w.t, atol=1e-5)


def test_weighted_pnp_reaches_the_brute_force_optimum():
    """Anisotropic covariances: our LM's Mahalanobis cost equals the best of many
    independent scipy least-squares runs (trust-region reflective, tight tolerances)."""
    rng = np.random.default_rng(9)
    X, x_clean, R, t = random_problem(rng, 9)
    A = rng.normal(size=(9, 2, 2))
    cov = A @ np.swapaxes(A, 1, 2) * 4.0 + 0.25 * np.eye(2)
    L = np.linalg.cholesky(cov)
    x = x_clean + np.einsum("nij,nj->ni", L, rng.normal(size=(9, 2)))
    info_sqrt = np.swapaxes(np.linalg.cholesky(np.linalg.inv(cov)), 1, 2)

    def whitened(p):
        r = project(X, K, axis_angle_to_matrix(p[:3]), p[3:]) - x
        return np.einsum("nij,nj->ni", info_sqrt, r).ravel()

    best = np.inf
    p_true = np.concatenate([matrix_to_axis_angle(R), t])
    for k in range(12):
        p0 = p_true + (0 if k == 0 else 1) * np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 15, 3)])
        sol = least_squares(whitened, p0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=5000)
        best = min(best, float(np.sum(sol.fun**2)))
        if k == 0:
            p_best = sol.x
    res = solve_pnp(X, x, K, weights=cov)
    ours = float(np.sum(whitened(np.concatenate([matrix_to_axis_angle(res.R), res.t])) ** 2))
    assert ours <= best * (1 + 1e-6) + 1e-9
    assert rot_err_rad(res.R, axis_angle_to_matrix(p_best[:3])) < 1e-5
    assert np.abs(res.t - p_best[3:]).max() < 1e-2
    # The public refinement entry point gives the same optimum from EPnP's start.
    e = solve_pnp(X, x, K)
    R2, t2, cost, _ = refine_pnp_weighted(X, x, K, e.R, e.t, cov)
    assert cost == pytest.approx(ours, rel=1e-6)


def test_zero_confidence_points_are_ignored():
    rng = np.random.default_rng(10)
    X, x, R, t = random_problem(rng, 9)
    x[0] += [200.0, -150.0]  # a gross outlier with zero confidence
    conf = np.ones(9)
    conf[0] = 0.0
    res = solve_pnp(X, x, K, method="sqpnp", weights=conf)
    assert rot_err_rad(res.R, R) < 1e-6 and np.abs(res.t - t).max() < 1e-3


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(points_3d=np.zeros((3, 3)), points_2d=np.zeros((3, 2))), "at least 4"),
        (dict(K=np.eye(2)), r"K: expected shape \(3, 3\)"),
        (dict(points_2d="nan"), "points_2d"),
        (dict(method="p3p"), "method: expected one of"),
        (dict(points_2d=np.zeros((5, 2))), "points_2d: expected 6 points"),
        (dict(weights=np.ones(5)), "weights: expected shape"),
        (dict(weights=-np.ones(6)), "weights: confidences must be >= 0"),
        (dict(weights=np.zeros((6, 2, 2))), "not positive definite"),
        (dict(weights=np.array([0, 0, 0, 1, 1, 1.0])), "fewer than 4"),
        (dict(method="ippe"), "coplanar"),
        (dict(ransac=True, ransac_confidence=1.5), "ransac_"),
    ],
)
def test_bad_input_raises(kwargs, match):
    rng = np.random.default_rng(11)
    X, x, _, _ = random_problem(rng, 6)
    args = dict(points_3d=X, points_2d=x, K=K)
    args.update(kwargs)
    if isinstance(args["points_2d"], str):
        args["points_2d"] = x.copy()
        args["points_2d"][2, 1] = np.nan
    with pytest.raises(ValueError, match=match):
        solve_pnp(**args)


def test_collinear_model_points_raise():
    X = np.outer(np.arange(6.0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="collinear"):
        solve_pnp(X, np.random.default_rng(0).uniform(0, 400, (6, 2)), K)


@pytest.mark.parametrize("ransac", [False, True])
def test_epnp_on_the_docking_ring_keypoints_is_exact(ransac):
    """The ring's 9 keypoints are coplanar (8 on the circle + its centre); OpenCV's EPnP alone
    returned the exact rotation with t several metres off here (hvnet.geometry.pnp docstring)."""
    import cv2

    from hvnet.data.synth.scenes import sample_euler_pose
    from hvnet.keypoints import docking_ring_keypoints

    X = docking_ring_keypoints()
    Kq = np.array([[143.0, 0.0, 79.5], [0.0, 143.0, 63.5], [0.0, 0.0, 1.0]])  # 160×128
    rng = np.random.default_rng(7)
    opencv_wrong = 0
    for _ in range(40):
        R, t = sample_euler_pose(rng, Kq, 160, 128, np.zeros(3), (700, 1600), roll_deg=(15, 45))
        x = project(X, Kq, R, t)
        res = solve_pnp(X, x, Kq, method="epnp", ransac=ransac)
        assert res.success and rot_err_rad(res.R, R) < 1e-6 and np.abs(res.t - t).max() < 1e-3
        _, _, tv = cv2.solvePnP(X, x, Kq, None, flags=cv2.SOLVEPNP_EPNP)
        opencv_wrong += np.abs(tv.ravel() - t).max() > 1.0
        if not ransac:  # planar_guard=False is OpenCV's EPnP as it is (the L-V baseline's C-EPnP)
            np.testing.assert_allclose(solve_pnp(X, x, Kq, method="epnp", planar_guard=False).t, tv.ravel(), atol=1e-9)
    assert opencv_wrong > 0  # the failure this guards against is real on these poses


def test_a_pose_at_infinity_is_degenerate_not_ok():
    """A fit that shrinks the object to a point (seen: the coplanar ring's noisy keypoints solved 10³⁰ mm
    away, 86 px off) fails as "degenerate_far"; the same points at their true pose pass, also with one
    wild keypoint (the spread is a median)."""
    from hvnet.geometry import rot_x
    from hvnet.geometry.pnp import _finish_pose

    rng = np.random.default_rng(0)
    X = rng.uniform(-100, 100, size=(9, 3))
    R, t = rot_x(20.0), np.array([10.0, -20.0, 900.0])
    x = project(X, K, R, t)
    rvec = matrix_to_axis_angle(R)
    inl = np.ones(9, bool)
    ok = _finish_pose(X, x, K, None, rvec, t, inl, "epnp", False)
    assert ok.success and ok.reprojection_error < 1e-9
    wild = x.copy()
    wild[0] += 2000.0
    assert _finish_pose(X, wild, K, None, rvec, t, inl, "epnp", False).success
    far = _finish_pose(X, x, K, None, rvec, t * 1e6, inl, "epnp", False)
    assert not far.success and far.status == "degenerate_far" and far.reprojection_error == np.inf


def rot_err_deg(Ra, Rb):
    return float(np.degrees(rot_err_rad(Ra, Rb)))


# --------------------------------------------------------------------------- the planar mirror pose


def _ring_pose(z_mm):
    from hvnet.geometry.rotations import euler_to_matrix

    return euler_to_matrix((20.0, -12.0, 30.0)), np.array([40.0, -25.0, z_mm])


@pytest.mark.parametrize("z_mm", [1400.0, 50000.0])
def test_planar_mirror_is_the_ring_normal_reflected_about_the_line_of_sight(z_mm):
    """A coplanar set's two poses: in the affine limit (far away) the plane's normal reflected about the line of
    sight, with the same image; nearer, perspective parts them, yet both still image the points alike."""
    from hvnet.geometry.camera import project
    from hvnet.keypoints import docking_ring_keypoints

    X = docking_ring_keypoints()
    R, t = _ring_pose(z_mm)
    R_m, t_m = planar_mirror_pose(R, t, X, LINEMOD_K)
    ray = t / np.linalg.norm(t)
    n = R[:, 2]
    reflected = 2.0 * (n @ ray) * ray - n
    gap = np.degrees(np.arccos(np.clip(R_m[:, 2] @ reflected, -1.0, 1.0)))
    assert gap < (0.2 if z_mm > 10000 else 5.0)
    assert rot_err_deg(R_m, R) > 30.0  # the tilt is about 23°: the mirror is twice that away
    image_gap = np.abs(project(X, LINEMOD_K, R_m, t_m) - project(X, LINEMOD_K, R, t)).max()
    if z_mm > 10000:
        assert image_gap < 0.01  # the same image: no keypoint detector can tell them apart
    else:
        assert 1.0 < image_gap < 20.0  # a few pixels of perspective: what keeps the truth apart


def test_planar_mirror_of_a_face_on_plane_is_the_pose_itself():
    from hvnet.keypoints import docking_ring_keypoints

    R, t = np.eye(3), np.array([0.0, 0.0, 1200.0])
    K = np.array([[572.0, 0.0, 320.0], [0.0, 572.0, 240.0], [0.0, 0.0, 1.0]])
    R_m, _ = planar_mirror_pose(R, t, docking_ring_keypoints(), K)
    assert rot_err_deg(R_m, R) < 5.0  # twice the (zero) tilt, up to perspective


def test_planar_mirror_refuses_what_has_none():
    from hvnet.keypoints import docking_ring_keypoints

    X = docking_ring_keypoints()
    R, t = _ring_pose(1400.0)
    lifted = np.vstack([X, [[0.0, 0.0, 40.0]]])  # the ring's wall top: 40 mm off the plane
    assert is_coplanar(X) and not is_coplanar(lifted)
    with pytest.raises(ValueError, match="points_3d: the mirror pose is defined for coplanar points only"):
        planar_mirror_pose(R, t, lifted, LINEMOD_K)
    with pytest.raises(ValueError, match="points_3d"):
        planar_mirror_pose(R, t, X[:3], LINEMOD_K)
    with pytest.raises(ValueError, match="collinear"):
        is_coplanar([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    assert planar_mirror_pose(R, np.array([0.0, 0.0, 30.0]), X, LINEMOD_K) is None  # part of it behind the camera
