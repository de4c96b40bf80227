"""The tracker's pose filter (hvnet.runtime.tracking.PoseFilter): the Kalman update's closed form, its gain on a
static object measured with known noise, the gate, and its place in PoseEstimator.track."""

from __future__ import annotations

import numpy as np
import pytest
from zoom_dot_model import R1, T1, write_zoom_dot_model, zoom_frame

from hvnet.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from hvnet.pose import PNP_VARIANTS
from hvnet.runtime import PoseEstimator
from hvnet.runtime.tracking import FILTER_GATE, PoseFilter


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.linalg.norm(matrix_to_axis_angle(Ra @ Rb.T))))


def test_two_measurements_fuse_as_the_scalar_kalman_update():
    """Diagonal covariances: each coordinate is a scalar Kalman update, t = t2 + c / (c + q + c) · (t1 − t2)."""
    c_r, c_t, q_r_deg, q_t = 1e-4, 25.0, 0.5, 3.0
    f = PoseFilter(q_r_deg, q_t)
    cov = np.diag([c_r] * 3 + [c_t] * 3)
    t1, t2 = np.array([1.0, -2.0, 1000.0]), np.array([3.0, 1.0, 1006.0])
    r1, r2 = np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.004, 0.0])
    R1_, R2_ = axis_angle_to_matrix(r1), axis_angle_to_matrix(r2)
    R, t, cv, info = f.update(R1_, t1, cov)
    assert info == {"fused": False, "d2": None} and np.array_equal(t, t1)  # the first measurement starts it
    R, t, cv, info = f.update(R2_, t2, cov)
    assert info["fused"]
    gain_t = c_t / (c_t + q_t**2 + c_t)
    np.testing.assert_allclose(t, t2 + gain_t * (t1 - t2), atol=1e-9)
    q_r = np.radians(q_r_deg) ** 2
    gain_r = c_r / (c_r + q_r + c_r)
    expected = axis_angle_to_matrix(gain_r * matrix_to_axis_angle(R1_ @ R2_.T)) @ R2_
    assert _angle_deg(R, expected) < 1e-6
    np.testing.assert_allclose(
        np.diag(cv), [1 / (1 / (c_r + q_r) + 1 / c_r)] * 3 + [1 / (1 / (c_t + q_t**2) + 1 / c_t)] * 3
    )
    d = np.concatenate([matrix_to_axis_angle(R1_ @ R2_.T), t1 - t2])
    expected_d2 = float(np.sum(d**2 / np.array([2 * c_r + q_r] * 3 + [2 * c_t + q_t**2] * 3)))
    assert info["d2"] == pytest.approx(expected_d2)


def test_a_static_object_is_measured_better_than_each_frame():
    """60 frames of a still object measured with known Gaussian noise: the filtered pose's error is well below
    one measurement's (the walk is small against the noise), and the filter never restarts."""
    rng = np.random.default_rng(3)
    R0, t0 = axis_angle_to_matrix([0.3, -0.2, 0.1]), np.array([10.0, -5.0, 900.0])
    sr, st = np.radians(2.0), 8.0
    cov = np.diag([sr**2] * 3 + [st**2] * 3)
    f = PoseFilter(0.05, 0.2)
    raw_r, raw_t, got_r, got_t = [], [], [], []
    for i in range(60):
        Rm = axis_angle_to_matrix(rng.normal(0, sr, 3)) @ R0
        tm = t0 + rng.normal(0, st, 3)
        R, t, _, info = f.update(Rm, tm, cov)
        assert i == 0 or info["fused"]
        if i >= 20:  # after the filter has settled
            raw_r.append(_angle_deg(Rm, R0))
            raw_t.append(np.linalg.norm(tm - t0))
            got_r.append(_angle_deg(R, R0))
            got_t.append(np.linalg.norm(t - t0))
    assert np.mean(got_r) < 0.5 * np.mean(raw_r)
    assert np.mean(got_t) < 0.5 * np.mean(raw_t)


def test_a_measurement_beyond_the_gate_restarts_the_filter_and_none_without_a_covariance():
    f = PoseFilter(1.0, 5.0, max_rejects=0)
    cov = np.diag([1e-4] * 3 + [4.0] * 3)
    I3 = np.eye(3)
    f.update(I3, np.array([0.0, 0.0, 1000.0]), cov)
    far = np.array([0.0, 0.0, 1200.0])  # 200 mm from a prediction good to a few mm
    R, t, cv, info = f.update(I3, far, cov)
    assert not info["fused"] and info["d2"] > FILTER_GATE
    assert np.array_equal(t, far) and np.array_equal(cv, cov)
    # it restarted there: the next close measurement fuses with the far one
    _, t, _, info = f.update(I3, far + 1.0, cov)
    assert info["fused"] and np.all((t > far) & (t < far + 1.0))
    # without a covariance there is nothing to weigh: passed through, and the next one starts again
    R, t, cv, info = f.update(I3, far + 50.0, None)
    assert cv is None and not info["fused"] and np.array_equal(t, far + 50.0)
    assert f.state is None
    for bad in ({"rotation_noise_deg": 0.0}, {"translation_noise_mm": -1.0}, {"gate": float("nan")}):
        args = {"rotation_noise_deg": 1.0, "translation_noise_mm": 1.0, **bad}
        with pytest.raises(ValueError, match=next(iter(bad))):
            PoseFilter(**args)


def test_a_gated_measurement_is_rejected_up_to_max_rejects_times_then_restarts_the_filter():
    """max_rejects=2: two measurements beyond the gate in a row leave the prediction standing (its covariance
    grown by the walk each time), the third restarts the filter there; a good one in between resets the count."""
    cov = np.diag([1e-4] * 3 + [4.0] * 3)
    I3, t0 = np.eye(3), np.array([0.0, 0.0, 1000.0])
    f = PoseFilter(1.0, 5.0, max_rejects=2)
    f.update(I3, t0, cov)
    far = t0 + np.array([0.0, 0.0, 200.0])
    traces = []
    for _ in range(2):
        R, t, cv, info = f.update(I3, far, cov)
        assert info["rejected"] and not info["fused"] and info["d2"] > FILTER_GATE
        assert np.array_equal(t, t0) and np.array_equal(R, I3)  # the prediction of a random walk: the last pose
        traces.append(np.trace(cv))
    assert traces[1] > traces[0] > np.trace(cov)  # each rejected frame adds one step of the walk
    R, t, cv, info = f.update(I3, far, cov)  # the third in a row: the target did move
    assert "rejected" not in info and not info["fused"] and np.array_equal(t, far)
    # the count starts again after a measurement that passes the gate
    f.update(I3, far + 1.0, cov)
    assert f.rejected == 0
    assert f.update(I3, far + 300.0, cov)[3].get("rejected")
    with pytest.raises(ValueError, match="max_rejects"):
        PoseFilter(1.0, 5.0, max_rejects=-1)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_zoom_dot_model(tmp_path_factory.mktemp("filter") / "zoom.onnx")


def test_track_returns_the_filtered_pose_and_the_setting_turns_it_off(model):
    """The same frame three times: with the filter, the third result is the fusion of three measurements of one
    pose (covariance below one frame's, the pose unchanged within the measurement's own accuracy); without it,
    each result is the frame's own PnP pose."""
    frame = zoom_frame()
    on = PoseEstimator(model, threads=1)
    off = PoseEstimator(model, threads=1, track_filter=False)
    own = on.estimate(frame)
    res_on = [on.track(frame) for _ in range(3)]
    res_off = [off.track(frame) for _ in range(3)]
    assert [r.extra["filter"]["fused"] for r in res_on] == [False, True, True]
    assert all("filter" not in r.extra for r in res_off)
    assert res_on[2].pose_covariance is not None and own.pose_covariance is not None
    assert np.trace(res_on[2].pose_covariance) < 0.6 * np.trace(own.pose_covariance)
    assert _angle_deg(res_on[2].R, R1) < 2.0 and np.linalg.norm(res_on[2].t - T1) < 0.01 * T1[2]
    for r in res_off[1:]:  # a tracked crop of the same frame: that crop's own pose
        tracked_own = off.estimate(frame, box=r.box)
        np.testing.assert_allclose(r.t, tracked_own.t, atol=1e-9)
    with pytest.raises(ValueError, match="filter_poses"):
        PoseEstimator(model, threads=1, track_filter="yes")
    with pytest.raises(ValueError, match="translation_noise"):
        PoseEstimator(model, threads=1, track_translation_noise=0.0)


# ---------------------------------------------------------------- the temporal prior for the PnP

RING_R = 234.5  # mm: the docking ring's radius (469 mm diameter, HVNet paper)
K_RING = np.array([[143.0, 0.0, 79.5], [0.0, 143.0, 63.5], [0.0, 0.0, 1.0]])  # a 160×128 ring camera


def _ring_points() -> np.ndarray:
    a = np.radians(np.arange(8) * 45.0 + 10.0)
    return np.vstack([np.stack([RING_R * np.cos(a), RING_R * np.sin(a), np.zeros(8)], 1), np.zeros((1, 3))])


class _RingEstimator:
    """What the Tracker needs of an estimator for the prior: ``info`` and the real
    :meth:`PoseEstimator.pose_near` (which reads only ``info.keypoints_3d`` and whether the PnP is calibrated)."""

    pose_near = PoseEstimator.pose_near
    pnp_spec = PNP_VARIANTS["weighted"]  # the voting covariances, not a calibration

    def __init__(self):
        from types import SimpleNamespace

        pts = _ring_points()
        self.info = SimpleNamespace(keypoints_3d=pts, track_points_3d=pts, diameter_mm=2 * RING_R, zoom=None)


def _result(R, t, keypoints, sigma_px):
    from hvnet.runtime import PoseResult

    n = len(keypoints)
    return PoseResult(
        R=R,
        t=t,
        keypoints=keypoints,
        confidences=np.ones(n),
        status="ok",
        timings={},
        covariances=np.tile(np.eye(2) * sigma_px**2, (n, 1, 1)),
        valid=np.ones(n, bool),
        used=np.ones(n, bool),
        reprojection_error=0.0,
    )


def _ring_ambiguity():
    """A ring tilted 8° about 1.5 m away seen by the demo's camera, its keypoints with 0.4 px of noise: IPPE's
    two poses (near the true one, and its out-of-plane mirror image 20° off) fit them about equally well."""
    import cv2

    from hvnet.geometry import project

    X = _ring_points()
    R_true, t_true = axis_angle_to_matrix([np.radians(8.0), np.radians(-4.8), 0.3]), np.array([30.0, -15.0, 1500.0])
    x = project(X, K_RING, R_true, t_true) + np.random.default_rng(5).normal(0.0, 0.4, (9, 2))
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, x, K_RING, None, flags=cv2.SOLVEPNP_IPPE)
    poses = [(cv2.Rodrigues(rvecs[i])[0], tvecs[i].reshape(3)) for i in range(n)]
    mirror = max(poses, key=lambda p: _angle_deg(p[0], R_true))
    return X, x, R_true, t_true, mirror


def test_the_weighted_cost_is_the_one_the_refinement_minimises():
    """weighted_reprojection_cost at refine_pnp_weighted's minimum is the cost it returns; by hand it is
    Σ |r|² / σ² for isotropic covariances; a pose with a point behind the camera costs inf."""
    from hvnet.geometry import project, refine_pnp_weighted, weighted_reprojection_cost

    X, x, R_true, t_true, _ = _ring_ambiguity()
    C = np.tile(np.eye(2) * 0.16, (9, 1, 1))
    R, t, cost, _ = refine_pnp_weighted(X, x, K_RING, R_true, t_true, C)
    assert weighted_reprojection_cost(X, x, K_RING, R, t, C) == pytest.approx(cost, rel=1e-9)
    by_hand = float(np.sum((project(X, K_RING, R_true, t_true) - x) ** 2) / 0.16)
    assert weighted_reprojection_cost(X, x, K_RING, R_true, t_true, C) == pytest.approx(by_hand, rel=1e-9)
    assert weighted_reprojection_cost(X, x, K_RING, R_true, np.array([0.0, 0.0, 20.0]), C) == float("inf")
    with pytest.raises(ValueError, match="points_2d"):
        weighted_reprojection_cost(X, x[:5], K_RING, R_true, t_true, C)


def test_the_prior_turns_a_mirrored_ring_pose_back_and_lets_a_real_move_stand():
    """The frame's own pose is the mirror image of the truth (both fit the keypoints within a few tenths of a
    pixel): with the filter's prediction at the previous (true) pose the tracker's prior takes the PnP minimum
    near the prediction — the truth, to the keypoints' noise — and says so in ``extra["prior"]``.  When the
    object really moved (keypoints of a pose 150 mm and 30° from the prediction, exact), the frame's own pose stands."""
    from hvnet.geometry import project, reprojection_errors
    from hvnet.runtime.tracking import Tracker

    X, x, R_true, t_true, (R_m, t_m) = _ring_ambiguity()
    assert _angle_deg(R_m, R_true) > 15.0  # a real ambiguity: the mirror is far off ...
    assert reprojection_errors(X, x, K_RING, R_m, t_m).mean() < 1.0  # ... and fits the keypoints all the same
    tracker = Tracker(_RingEstimator(), min_iou=0.0, relocalize_every=0)
    small = np.diag([np.radians(0.5) ** 2] * 3 + [4.0] * 3)
    tracker.pose_filter.update(R_true, t_true, small)
    got = tracker._with_prior(_result(R_m, t_m, x, 0.4), K_RING)
    assert got.extra["prior"]["chose"] == "near" and got.extra["prior"]["near"] < got.extra["prior"]["own"]
    assert _angle_deg(got.R, R_true) < 5.0 and np.linalg.norm(got.t - t_true) < 30.0
    assert got.pose_covariance is not None and got.pose_covariance.shape == (6, 6)
    # without the prior's filter state nothing changes, and the setting turns it off
    off = Tracker(_RingEstimator(), prior=False)
    assert off.prior is False and off.pose_filter is not None
    with pytest.raises(ValueError, match="prior"):
        Tracker(_RingEstimator(), prior="yes")
    # a real move: the keypoints of another pose, far from the prediction
    R_new = axis_angle_to_matrix([np.radians(-20.0), np.radians(15.0), 0.6])
    t_new = t_true + np.array([150.0, 20.0, -60.0])
    x_new = project(X, K_RING, R_new, t_new)
    moved = tracker._with_prior(_result(R_new, t_new, x_new, 0.4), K_RING)
    assert moved.extra["prior"]["chose"] == "own"
    assert np.array_equal(moved.R, R_new) and np.array_equal(moved.t, t_new)


def test_track_applies_the_prior_from_the_second_frame_and_the_setting_turns_it_off(model):
    """On a stream the prior runs once the filter has a pose (frame 2 on) and reports its choice; on the same
    frame again the minimum near the prediction is the frame's own pose (the choice makes no difference);
    track_prior=False never runs it; a non-boolean setting is refused."""
    frame = zoom_frame()
    on = PoseEstimator(model, threads=1)
    res = [on.track(frame) for _ in range(3)]
    assert "prior" not in res[0].extra and all("prior" in r.extra for r in res[1:])
    assert all(r.extra["prior"]["rotation_deg"] < 0.5 for r in res[1:])
    off = PoseEstimator(model, threads=1, track_prior=False)
    assert all("prior" not in off.track(frame).extra for _ in range(3))
    with pytest.raises(ValueError, match="prior"):
        PoseEstimator(model, threads=1, track_prior="yes")


def test_mcnemar_exact_p_is_the_two_sided_binomial_tail():
    """McNemar's exact test on the discordant pairs: 2 · P(X ≤ min) under Binomial(b + c, 1/2), capped at 1."""
    from math import comb

    from hvnet.benchmarks.tracking import mcnemar_exact_p

    assert mcnemar_exact_p(0, 0) == 1.0 and mcnemar_exact_p(5, 5) == 1.0
    assert mcnemar_exact_p(10, 2) == pytest.approx(2 * sum(comb(12, i) for i in range(3)) / 2**12)
    assert mcnemar_exact_p(2, 10) == mcnemar_exact_p(10, 2)
    assert mcnemar_exact_p(6, 0) == pytest.approx(2 / 64)
    with pytest.raises(ValueError, match="only_a"):
        mcnemar_exact_p(-1, 3)


# ---------------------------------------------------------------- the constant-velocity model


def _turning_target(n: int = 60, seed: int = 4):
    """A target turning 1° a frame about a tilted axis and approaching 10 mm a frame, measured with known
    Gaussian noise (1.5°, 6 mm per axis): (truth, measurements, their covariance)."""
    rng = np.random.default_rng(seed)
    axis = np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1])
    R0, t0 = axis_angle_to_matrix([0.3, -0.2, 0.1]), np.array([20.0, -10.0, 1500.0])
    sr, st = np.radians(1.5), 6.0
    truth, meas = [], []
    for i in range(n):
        R = axis_angle_to_matrix(axis * np.radians(1.0) * i) @ R0
        t = t0 + np.array([0.5, 0.0, -10.0]) * i
        truth.append((R, t))
        meas.append((axis_angle_to_matrix(rng.normal(0, sr, 3)) @ R, t + rng.normal(0, st, 3)))
    return truth, meas, np.diag([sr**2] * 3 + [st**2] * 3)


def test_the_constant_velocity_filter_follows_a_turning_target_that_a_small_walk_lags():
    """On a target turning at a constant rate the velocity filter learns the rate (1° and 10 mm a frame) and its
    poses beat the measurements; a random walk as small lags behind the turn (its error grows above the
    measurements'), which is what the velocity state removes."""
    from hvnet.runtime.tracking import VelocityPoseFilter

    truth, meas, cov = _turning_target()
    vel = VelocityPoseFilter(0.05, 0.5, gate=1e9, velocity_sd_deg=2.0, velocity_sd_mm=20.0)
    walk = PoseFilter(0.05, 0.5, gate=1e9)
    err = {"raw": [], "vel": [], "walk": []}
    for i, ((Rt, _), (Rm, tm)) in enumerate(zip(truth, meas, strict=True)):
        Rv, _, cv, info = vel.update(Rm, tm, cov)
        Rw, _, _, _ = walk.update(Rm, tm, cov)
        assert cv.shape == (6, 6) and (i == 0 or info["fused"])
        if i >= 30:
            err["raw"].append(_angle_deg(Rm, Rt))
            err["vel"].append(_angle_deg(Rv, Rt))
            err["walk"].append(_angle_deg(Rw, Rt))
    assert np.degrees(np.linalg.norm(vel.velocity[:3])) == pytest.approx(1.0, abs=0.15)
    np.testing.assert_allclose(vel.velocity[3:], [0.5, 0.0, -10.0], atol=1.0)
    assert np.mean(err["vel"]) < 0.7 * np.mean(err["raw"])
    assert np.mean(err["walk"]) > np.mean(err["raw"]) > np.mean(err["vel"])


def test_a_rejected_measurement_coasts_on_the_velocity_and_the_tracker_takes_the_model_by_name():
    from hvnet.runtime.tracking import Tracker, VelocityPoseFilter

    cov = np.diag([1e-4] * 3 + [4.0] * 3)
    f = VelocityPoseFilter(0.1, 1.0, max_rejects=1, velocity_sd_deg=1.0, velocity_sd_mm=20.0)
    for i in range(20):
        f.update(np.eye(3), np.array([0.0, 0.0, 1000.0 - 10.0 * i]), cov)
    R, t, _, info = f.update(np.eye(3), np.array([0.0, 0.0, 2000.0]), cov)  # a wild pose
    assert info["rejected"] and np.allclose(t, [0.0, 0.0, 800.0], atol=0.5)  # coasted one frame on −10 mm
    R, t, _, info = f.update(np.eye(3), np.array([0.0, 0.0, 790.0]), cov)  # back on track: fused
    assert info["fused"] and abs(t[2] - 790.0) < 1.0
    assert isinstance(Tracker(_RingEstimator(), motion="velocity").pose_filter, VelocityPoseFilter)
    assert type(Tracker(_RingEstimator()).pose_filter) is PoseFilter
    with pytest.raises(ValueError, match="motion"):
        Tracker(_RingEstimator(), motion="spline")
    with pytest.raises(ValueError, match="velocity_sd_deg"):
        VelocityPoseFilter(0.1, 1.0, velocity_sd_deg=0.0, velocity_sd_mm=1.0)


def test_the_prior_of_a_calibrated_pnp_weighs_by_the_calibration_not_the_voting_covariances():
    """With ``ransac_weighted`` the prior's PnP from the prediction uses the result's calibrated covariances: the
    same minimum as the voting covariances give when the two are equal, no prior without a calibration, and a
    calibration that all but ignores one keypoint moves the minimum to the other keypoints' fit."""
    from dataclasses import replace

    from hvnet.geometry import refine_pnp_weighted

    X, x, R_true, t_true, (R_m, t_m) = _ring_ambiguity()
    plain, cal = _RingEstimator(), _RingEstimator()
    cal.pnp_spec = PNP_VARIANTS["ransac_weighted"]
    res = _result(R_m, t_m, x, 0.4)
    assert cal.pose_near(res, K_RING, R_true, t_true) is None  # no calibrated covariances on the result
    same = cal.pose_near(replace(res, calibrated_covariances=res.covariances.copy()), K_RING, R_true, t_true)
    ref = plain.pose_near(res, K_RING, R_true, t_true)
    np.testing.assert_allclose(same["R"], ref["R"], atol=1e-12)
    np.testing.assert_allclose(same["t"], ref["t"], atol=1e-9)
    x_off = x.copy()
    x_off[3] += [6.0, -4.0]  # one keypoint off, which the calibration all but ignores
    sig = np.full(9, 0.4)
    sig[3] = 400.0
    lopsided = replace(_result(R_m, t_m, x_off, 0.4), calibrated_covariances=sig[:, None, None] ** 2 * np.eye(2))
    got = cal.pose_near(lopsided, K_RING, R_true, t_true)
    keep = np.arange(9) != 3
    R8, t8, _, _ = refine_pnp_weighted(
        X[keep], x_off[keep], K_RING, R_true, t_true, np.tile(np.eye(2) * 0.16, (8, 1, 1))
    )
    assert _angle_deg(got["R"], R8) < 0.05 and np.linalg.norm(got["t"] - t8) < 0.5
