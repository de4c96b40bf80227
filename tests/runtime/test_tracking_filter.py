"""The tracker's pose filter (hvnet.runtime.tracking.PoseFilter): the Kalman update's closed form, its gain on a
static object measured with known noise, the gate, and its place in PoseEstimator.track."""

from __future__ import annotations

import numpy as np
import pytest
from zoom_dot_model import R1, T1, write_zoom_dot_model, zoom_frame

from hvnet.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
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
    f = PoseFilter(1.0, 5.0)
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
