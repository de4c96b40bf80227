"""Tests for hvnet.eval.metrics: hand-computed values, twin-implementation parity, the papers' table statistics."""

from __future__ import annotations

import tracemalloc

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hvnet.eval import metrics as M
from hvnet.eval.metrics import (
    ModelPointIndex,
    add,
    add_or_adds,
    add_recall,
    adds,
    cm_degree_recall,
    euler_sequence_errors,
    is_symmetric,
    mape,
    proj2d,
    proj2d_recall,
    relative_error_percent,
    rotation_error_deg,
    translation_error,
    translation_sequence_errors,
)
from hvnet.geometry.camera import LINEMOD_K
from hvnet.geometry.rotations import matrix_to_euler

I3 = np.eye(3)
Z3 = np.zeros(3)


def rot_x(deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def euler(alpha, beta, gamma):
    """The HVNet paper's order R = Rz(γ) Ry(β) Rx(α), degrees."""
    return rot_z(gamma) @ rot_y(beta) @ rot_x(alpha)


def box_points(a=30.0, b=20.0, c=10.0, n=6):
    """Grid over the surface-ish volume of a box centred at the origin (symmetric under Rz(180))."""
    g = np.stack(np.meshgrid(np.linspace(-a, a, n), np.linspace(-b, b, n), np.linspace(-c, c, n)), -1)
    return g.reshape(-1, 3)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


# --------------------------------------------------------------------------- ADD


def test_add_pure_translation_10mm(rng):
    pts = rng.normal(size=(100, 3)) * 50
    assert add(I3, [0, 0, 10], I3, Z3, pts) == pytest.approx(10.0, abs=1e-12)
    assert add(I3, [6, 8, 0], I3, [0, 0, 0], pts) == pytest.approx(10.0, abs=1e-12)


def test_add_rotation_about_z_closed_form():
    # points at radius r in the xy plane (any z): rotating by θ about z moves each by 2 r sin(θ/2)
    r = np.array([10.0, 20.0, 30.0, 40.0])
    phi = np.array([0.0, 1.0, 2.0, 3.0])
    pts = np.stack([r * np.cos(phi), r * np.sin(phi), [5.0, -5.0, 0.0, 7.0]], axis=1)
    theta = 30.0
    expected = np.mean(2 * r * np.sin(np.radians(theta) / 2))
    assert add(rot_z(theta), [1, 2, 3], I3, [1, 2, 3], pts) == pytest.approx(expected, rel=1e-12)


def test_add_zero_for_identical_pose(rng):
    R = Rotation.random(random_state=1).as_matrix()
    pts = rng.normal(size=(50, 3))
    assert add(R, [1, 2, 300], R, [1, 2, 300], pts) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- ADD-S


def test_adds_box_symmetry_zero_but_add_large():
    pts = box_points()
    R_gt = rot_x(20.0)
    t = np.array([10.0, -5.0, 500.0])
    R_est = R_gt @ rot_z(180.0)  # the box's 180° symmetry about its z axis
    e_add = add(R_est, t, R_gt, t, pts)
    assert e_add > 10.0
    assert adds(R_est, t, R_gt, t, pts) == pytest.approx(0.0, abs=1e-9)
    assert adds(R_est, t, R_gt, t, pts, method="brute") == pytest.approx(0.0, abs=1e-6)


def test_adds_translation_is_distance_for_far_shift():
    # two points 1000 mm apart, shift by 1 mm along their axis: nearest neighbour is the point itself
    pts = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    assert adds(I3, [1, 0, 0], I3, Z3, pts) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(5))
def test_adds_le_add_and_kdtree_equals_brute(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(1500, 3)) * [40.0, 30.0, 20.0]
    R_est, R_gt = Rotation.random(2, random_state=seed).as_matrix()
    t_est = rng.normal(size=3) * 20 + [0, 0, 600]
    t_gt = rng.normal(size=3) * 20 + [0, 0, 600]
    e_kd = adds(R_est, t_est, R_gt, t_gt, pts)
    e_bf = adds(R_est, t_est, R_gt, t_gt, pts, method="brute")
    assert abs(e_kd - e_bf) < 1e-9
    assert e_kd <= add(R_est, t_est, R_gt, t_gt, pts) + 1e-12


def test_brute_tiling_matches_single_block(rng):
    q = rng.normal(size=(65, 3))
    p = rng.normal(size=(203, 3))
    ref = np.sqrt(((q[:, None] - p[None]) ** 2).sum(-1).min(1))
    # tiny blocks force both row and column tiling
    for block in (8, 8 * 50, 8 * 1000, 8 * 10**7):  # 1×1, 1×50, 4×203, one block
        np.testing.assert_allclose(M.nearest_distances(q, p, block_bytes=block), ref, rtol=0, atol=1e-12)


def test_model_point_index_reuse_and_batch(rng):
    pts = rng.normal(size=(800, 3)) * 30
    index = ModelPointIndex(pts)
    n = 7
    R_est = Rotation.random(n, random_state=3).as_matrix()
    R_gt = Rotation.random(n, random_state=4).as_matrix()
    t_est = rng.normal(size=(n, 3)) * 10 + [0, 0, 500]
    t_gt = rng.normal(size=(n, 3)) * 10 + [0, 0, 500]
    loop = np.array([index.adds(R_est[i], t_est[i], R_gt[i], t_gt[i]) for i in range(n)])
    batch = index.adds_batch(R_est, t_est, R_gt, t_gt)
    assert batch.shape == (n,)
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-12)
    # adds() accepts the index and gives the same numbers as raw points
    assert adds(R_est[0], t_est[0], R_gt[0], t_gt[0], index) == pytest.approx(loop[0], abs=1e-12)
    assert adds(R_est[0], t_est[0], R_gt[0], t_gt[0], pts) == pytest.approx(loop[0], abs=1e-12)
    assert adds(R_est[0], t_est[0], R_gt[0], t_gt[0], index, method="brute") == pytest.approx(loop[0], abs=1e-9)
    # one shared GT pose broadcast over the batch
    shared = index.adds_batch(R_est, t_est, R_gt[0], t_gt[0])
    loop_shared = [index.adds(R_est[i], t_est[i], R_gt[0], t_gt[0]) for i in range(n)]
    np.testing.assert_allclose(shared, loop_shared, rtol=0, atol=1e-12)


def test_model_point_index_batch_chunks(rng, monkeypatch):
    pts = rng.normal(size=(300, 3))
    index = ModelPointIndex(pts)
    R = Rotation.random(5, random_state=5).as_matrix()
    t = rng.normal(size=(5, 3))
    full = index.adds_batch(R, t, I3, Z3)
    monkeypatch.setattr(M, "_BATCH_QUERY_BYTES", 300 * 3 * 8 * 2)  # two poses per chunk
    np.testing.assert_array_equal(index.adds_batch(R, t, I3, Z3), full)


def test_add_or_adds_and_is_symmetric():
    pts = box_points()
    R_est, t = rot_z(180.0), np.array([0.0, 0.0, 400.0])
    sym = {"diameter": 75.0, "symmetries_discrete": [np.eye(4).ravel().tolist()]}
    sym_c = {"diameter": 75.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    asym = {"diameter": 75.0}
    empty = {"diameter": 75.0, "symmetries_discrete": [], "symmetries_continuous": []}
    assert is_symmetric(sym) and is_symmetric(sym_c)
    assert not is_symmetric(asym) and not is_symmetric(empty)
    assert add_or_adds(R_est, t, I3, t, pts, sym) == pytest.approx(0.0, abs=1e-9)
    assert add_or_adds(R_est, t, I3, t, pts, asym) == pytest.approx(add(R_est, t, I3, t, pts))
    assert add_or_adds(R_est, t, I3, t, ModelPointIndex(pts), asym) == pytest.approx(add(R_est, t, I3, t, pts))
    with pytest.raises(ValueError, match="model_info"):
        is_symmetric([1, 2])


# --------------------------------------------------------------------------- proj2d, R, t


def test_proj2d_matches_cv2(rng):
    pts = rng.normal(size=(200, 3)) * 40
    R_est, R_gt = Rotation.random(2, random_state=7).as_matrix()
    t_est, t_gt = np.array([5.0, -10.0, 700.0]), np.array([0.0, 0.0, 680.0])
    K = LINEMOD_K
    uv_e = cv2.projectPoints(pts, cv2.Rodrigues(R_est)[0], t_est, K, None)[0].reshape(-1, 2)
    uv_g = cv2.projectPoints(pts, cv2.Rodrigues(R_gt)[0], t_gt, K, None)[0].reshape(-1, 2)
    expected = np.linalg.norm(uv_e - uv_g, axis=1).mean()
    assert proj2d(R_est, t_est, R_gt, t_gt, pts, K) == pytest.approx(expected, rel=1e-9)


def test_proj2d_lateral_shift_hand_value():
    # a shift of dx at depth Z moves every projection by fx * dx / Z
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    assert proj2d(I3, [2, 0, 1000], I3, [0, 0, 1000], pts, K) == pytest.approx(1.0)


@pytest.mark.parametrize("theta", [0.0, 1e-4, 0.5, 10.0, 45.0, 90.0, 135.0, 179.9, 180.0])
def test_rotation_error_of_rz(theta):
    assert rotation_error_deg(rot_z(theta), I3) == pytest.approx(theta, abs=1e-9)
    R = Rotation.random(random_state=2).as_matrix()
    assert rotation_error_deg(rot_x(theta) @ R, R) == pytest.approx(theta, abs=1e-9)


def test_rotation_and_translation_error_batched():
    R_est = np.stack([rot_z(10), rot_y(20), rot_x(30)])
    np.testing.assert_allclose(rotation_error_deg(R_est, np.stack([I3] * 3)), [10, 20, 30], atol=1e-9)
    assert translation_error([3, 4, 0], [0, 0, 0]) == pytest.approx(5.0)
    assert translation_error(np.array([[3.0], [4.0], [12.0]]), Z3) == pytest.approx(13.0)
    np.testing.assert_allclose(translation_error([[0, 0, 10], [1, 0, 0]], [[0, 0, 0], [0, 0, 0]]), [10, 1])


# --------------------------------------------------------------------------- recalls


def test_recalls_hand_made():
    assert add_recall([1.0, 9.9, 10.0, 50.0], 100.0) == pytest.approx(0.5)  # strict <
    assert add_recall([1.0, 9.9, np.inf, 50.0], 100.0, threshold=0.6) == pytest.approx(0.75)
    assert add_recall([5.0, 5.0], [100.0, 40.0]) == pytest.approx(0.5)  # per-sample diameters
    assert proj2d_recall([0.0, 4.99, 5.0, 7.0, np.inf]) == pytest.approx(0.4)
    assert proj2d_recall([1.0, 2.0], threshold_px=1.5) == pytest.approx(0.5)
    assert cm_degree_recall([1.0, 4.0, 6.0, 1.0], [10.0, 60.0, 10.0, 49.0]) == pytest.approx(0.5)
    assert cm_degree_recall([1.0], [1.0]) == 1.0


def test_recalls_bad_input():
    with pytest.raises(ValueError, match="errors_mm"):
        add_recall([], 100.0)
    with pytest.raises(ValueError, match="errors_mm"):
        add_recall([1.0, np.nan], 100.0)
    with pytest.raises(ValueError, match="diameter_mm"):
        add_recall([1.0], 0.0)
    with pytest.raises(ValueError, match="diameter_mm"):
        add_recall([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="errors_px"):
        proj2d_recall(np.zeros((0,)))
    with pytest.raises(ValueError, match="threshold_px"):
        proj2d_recall([1.0], threshold_px=-1)
    with pytest.raises(ValueError, match="trans_err_mm"):
        cm_degree_recall([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="rot_err_deg"):
        cm_degree_recall([], [])


# --------------------------------------------------------------------------- the L–V paper (Sensors 2021), §4.2


THETA_TRUE = [10, -10, 20, -20, 30, -30, 40, -40, 50, -50]
THETA_LV = [10.837, -10.220, 19.126, -20.287, 29.521, -31.774, 41.549, -37.445, 48.585, -49.933]
E_LV_PAPER = [8.37, 2.20, -4.37, 1.44, -1.60, 5.91, 3.87, -6.39, -2.83, -0.13]


def test_seed000_table2_relative_errors_and_mape():
    assert relative_error_percent(10.837, 10) == pytest.approx(8.37)
    assert relative_error_percent(-10.220, -10) == pytest.approx(2.20)
    e = relative_error_percent(THETA_LV, THETA_TRUE)
    # the paper rounds to 2 decimals (−20.287 vs −20 is exactly 1.435 → printed 1.44)
    np.testing.assert_allclose(e, E_LV_PAPER, atol=0.005 + 1e-9)
    assert round(mape(THETA_LV, THETA_TRUE), 3) == 3.711


def test_seed000_zero_true_value():
    with pytest.raises(ValueError, match=r"true.*index \(2,\)"):
        relative_error_percent([1.0, 2.0, 3.0], [1.0, 2.0, 0.0])
    with pytest.raises(ValueError, match="true"):
        mape([1.0], [0.0])
    with pytest.raises(ValueError, match="true"):
        relative_error_percent([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="est"):
        mape([np.nan], [1.0])
    with pytest.raises(ValueError, match="empty"):
        mape([], [])


# --------------------------------------------------------------------------- the HVNet paper (Information 2022), §4.2


def test_translation_sequence_known_errors():
    n = 41  # start + 40 moves of 10 mm, as in the HVNet paper's §4.2
    i = np.arange(n)
    offsets = np.stack([np.zeros(n), np.zeros(n), -10.0 * i], axis=1)  # camera +Z → object −Z
    t0 = np.array([20.0, -15.0, 800.0])
    err = np.stack([0.5 * np.sin(i), np.where(i % 2 == 0, 1.0, -1.0), 0.2 * i], axis=1)
    err[0] = [0.1, 1.0, 0.3]  # an error at the start position shifts every Δ_i
    t_est = t0 + offsets + err
    out = translation_sequence_errors(t_est, offsets)
    d = np.abs(err[1:] - err[0])
    for k, axis in enumerate("xyz"):
        np.testing.assert_allclose(out[axis]["delta"], d[:, k], atol=1e-9)
        assert out[axis]["delta_max"] == pytest.approx(d[:, k].max())
        assert out[axis]["delta_mean"] == pytest.approx(d[:, k].mean())
        assert out[axis]["delta_std"] == pytest.approx(d[:, k].std())
    assert out["x"]["rel_max"] is None and out["y"]["rel_mean"] is None and out["x"]["rel_std"] is None
    rel = d[:, 2] / (10.0 * i[1:]) * 100.0
    assert out["z"]["rel_max"] == pytest.approx(rel.max())
    assert out["z"]["rel_mean"] == pytest.approx(rel.mean())
    assert out["z"]["rel_std"] == pytest.approx(rel.std())
    # hand value at i = 1: Δ_z = |0.2 − 0.3| = 0.1 mm of 10 mm → 1 %
    assert rel[0] == pytest.approx(1.0)


def test_translation_sequence_hand_table():
    t_est = [[0, 0, 100], [0, 1, 89], [0, 0, 82]]
    offsets = [[0, 0, 0], [0, 0, -10], [0, 0, -20]]
    out = translation_sequence_errors(t_est, offsets)
    assert out["y"]["delta_max"] == 1.0 and out["y"]["delta_mean"] == 0.5 and out["y"]["rel_max"] is None
    assert out["z"]["delta_max"] == pytest.approx(2.0) and out["z"]["delta_mean"] == pytest.approx(1.5)
    assert out["z"]["rel_max"] == pytest.approx(10.0)  # 1/10 and 2/20 → both 10 %
    assert out["z"]["rel_std"] == pytest.approx(0.0)
    # a nonzero offsets_real[0] (absolute positions) gives the same answer
    out2 = translation_sequence_errors(t_est, np.asarray(offsets) + [5, 5, 5])
    assert out2["z"]["delta_mean"] == pytest.approx(1.5)


def test_translation_sequence_bad_input():
    with pytest.raises(ValueError, match="t_est"):
        translation_sequence_errors([[0, 0, 1]], [[0, 0, 0]])
    with pytest.raises(ValueError, match="offsets_real"):
        translation_sequence_errors(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="t_est"):
        translation_sequence_errors([[0, 0, np.nan], [0, 0, 1]], np.zeros((2, 3)))


def test_matrix_to_euler_matches_scipy_built_matrices():
    rng = np.random.default_rng(11)
    ang = np.stack([rng.uniform(-179, 179, 50), rng.uniform(-89, 89, 50), rng.uniform(-179, 179, 50)], 1)
    R = np.stack([euler(*a) for a in ang])
    np.testing.assert_allclose(matrix_to_euler(R), ang, atol=1e-9)


def test_euler_sequence_constant_truth():
    base = np.array([5.0, -10.0, 30.0])
    offs = np.array([[0, 0, 0], [1.0, -0.5, 0.2], [-2.0, 0.3, 0.0], [0.5, 1.0, -3.0]])
    R_est = np.stack([euler(*(base + o)) for o in offs])
    out = euler_sequence_errors(R_est)
    d = np.abs(offs[1:])
    for k, name in enumerate(["pitch", "yaw", "roll"]):
        np.testing.assert_allclose(out[name]["delta"], d[:, k], atol=1e-9)
        assert out[name]["max"] == pytest.approx(d[:, k].max())
        assert out[name]["mean"] == pytest.approx(d[:, k].mean())
        assert out[name]["std"] == pytest.approx(d[:, k].std())


def test_euler_sequence_with_truth_and_wraparound():
    # pitch 179° then −179°: the change is 2°, not 358°
    out = euler_sequence_errors(np.stack([euler(179, 0, 0), euler(-179, 0, 0)]))
    assert out["pitch"]["max"] == pytest.approx(2.0)
    assert out["yaw"]["max"] == pytest.approx(0.0, abs=1e-9)
    out = euler_sequence_errors(np.stack([euler(0, 0, -179.5), euler(0, 0, 179.5)]))
    assert out["roll"]["max"] == pytest.approx(1.0)
    # a known true motion is subtracted
    true = np.array([[0, 0, 0], [10, 5, -20], [20, 10, 170]])
    est = true + np.array([[0, 0, 0], [1.0, 0.0, -0.5], [0.0, 2.0, 15.0]])  # roll 185° wraps to −175°
    out = euler_sequence_errors(np.stack([euler(*a) for a in est]), np.stack([euler(*a) for a in true]))
    np.testing.assert_allclose(out["pitch"]["delta"], [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(out["yaw"]["delta"], [0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(out["roll"]["delta"], [0.5, 15.0], atol=1e-9)


def test_euler_sequence_bad_input():
    with pytest.raises(ValueError, match="R_est"):
        euler_sequence_errors(np.stack([I3]))
    with pytest.raises(ValueError, match="R_est"):
        euler_sequence_errors(np.stack([I3, 2 * I3]))
    with pytest.raises(ValueError, match="R_real"):
        euler_sequence_errors(np.stack([I3, I3]), np.stack([I3]))


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(R_est=np.full((3, 3), np.nan)), "R_est"),
        (dict(R_est=2 * I3), "R_est"),
        (dict(R_gt=np.diag([1.0, 1.0, -1.0])), "R_gt"),  # reflection
        (dict(R_gt=np.eye(4)), "R_gt"),
        (dict(t_est=[0.0, 0.0]), "t_est"),
        (dict(t_gt=[0.0, np.inf, 0.0]), "t_gt"),
        (dict(pts=np.zeros((0, 3))), "pts"),
        (dict(pts=np.zeros((5, 2))), "pts"),
        (dict(pts=[[0.0, np.nan, 0.0]]), "pts"),
    ],
)
@pytest.mark.parametrize("fn", ["add", "adds", "adds_brute", "proj2d"])
def test_pose_metrics_bad_input(fn, kwargs, name):
    args = dict(R_est=I3, t_est=[0, 0, 500], R_gt=I3, t_gt=[0, 0, 500], pts=box_points())
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        if fn == "add":
            add(**args)
        elif fn == "adds":
            adds(**args)
        elif fn == "adds_brute":
            adds(**args, method="brute")
        else:
            proj2d(**args, K=LINEMOD_K)


def test_other_bad_input():
    pts = box_points()
    with pytest.raises(ValueError, match="method"):
        adds(I3, Z3, I3, Z3, pts, method="ball")
    with pytest.raises(ValueError, match="K"):
        proj2d(I3, [0, 0, 1], I3, [0, 0, 1], pts, np.eye(4))
    with pytest.raises(ValueError, match="R_gt"):
        rotation_error_deg(I3, np.ones((3, 3)))
    with pytest.raises(ValueError, match="R_gt"):
        rotation_error_deg(np.stack([I3, I3]), I3)
    with pytest.raises(ValueError, match="t_gt"):
        translation_error([0, 0, 0], [0, 0])
    index = ModelPointIndex(pts)
    with pytest.raises(ValueError, match="t_est"):
        index.adds_batch(np.stack([I3, I3]), np.zeros((3, 3)), I3, Z3)
    with pytest.raises(ValueError, match="R_gt"):
        index.adds_batch(np.stack([I3, I3]), np.zeros((2, 3)), np.stack([I3] * 3), Z3)
    with pytest.raises(ValueError, match="R_est"):
        index.adds_batch(np.zeros((0, 3, 3)), np.zeros((0, 3)), I3, Z3)
    with pytest.raises(ValueError, match="pts"):
        ModelPointIndex(np.zeros((0, 3)))


# --------------------------------------------------------------------------- memory


def _peak_bytes(fn):
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_brute_kernel_memory_bounded_for_1e5_model_points():
    """The brute-force kernel against 10^5 model points stays far under 1 GB: a full
    (Q, 10^5) matrix for these 1000 queries would be 800 MB, a 10^5 × 10^5 one 80 GB.
    (The whole 10^5 × 10^5 ADD-S takes ~30 s on 2 cores; see the HVNET_SLOW_TESTS test below.)"""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(100_000, 3)) * 50
    q = rng.normal(size=(1000, 3)) * 50
    peak = _peak_bytes(lambda: M.nearest_distances(q, pts))
    assert peak < 1 * 2**30
    assert peak < 2 * M._BRUTE_BLOCK_BYTES + 10 * 2**20


def test_adds_brute_memory_bounded():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(10_000, 3)) * 50
    R = Rotation.random(random_state=9).as_matrix()
    peak = _peak_bytes(lambda: adds(R, [0, 0, 5], I3, Z3, pts, method="brute"))
    assert peak < 1 * 2**30
    assert peak < 2 * M._BRUTE_BLOCK_BYTES + 10 * 2**20  # the unchunked matrix would be 800 MB


def test_adds_averages_over_gt_points_like_bop_toolkit():
    """ADD-S is mean over GT-posed points of the nearest estimated point (bop_toolkit
    ``adi``): checked against an explicit O(N²) formula on a case where the
    opposite direction gives a different number."""
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [30, 0, 0], [0, 40, 0]])
    R_est = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    t_est = np.array([3.0, -2.0, 1.0])
    gt = pts  # identity GT pose
    est = pts @ R_est.T + t_est
    d = np.linalg.norm(gt[:, None] - est[None], axis=-1)
    bop_direction, other_direction = d.min(axis=1).mean(), d.min(axis=0).mean()
    assert abs(bop_direction - other_direction) > 1.0
    for method in ("kdtree", "brute"):
        assert adds(R_est, t_est, I3, Z3, pts, method=method) == pytest.approx(bop_direction, abs=1e-12)
    assert ModelPointIndex(pts).adds_batch(R_est[None], t_est[None], I3, Z3)[0] == pytest.approx(bop_direction)
