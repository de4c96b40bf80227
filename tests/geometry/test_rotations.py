"""Rotations: round trips, OpenCV cross-checks, Euler order of the HVNet paper, gimbal lock."""

import cv2
import numpy as np
import pytest

from hvnet.geometry import (
    axis_angle_to_matrix,
    axis_angle_to_quaternion,
    euler_to_matrix,
    matrix_to_axis_angle,
    matrix_to_euler,
    matrix_to_quaternion,
    orthonormalize,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
    rot_x,
    rot_y,
    rot_z,
)


def _random_rotvecs(n, rng, max_angle=np.pi):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


def test_elementary_rotations_are_right_handed():
    # Rz(90°) maps x to y, Ry(90°) maps z to x, Rx(90°) maps y to z.
    np.testing.assert_allclose(rot_z(90) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot_y(90) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(90) @ [0, 1, 0], [0, 0, 1], atol=1e-15)


def test_axis_angle_matches_opencv_rodrigues():
    rng = np.random.default_rng(0)
    w = _random_rotvecs(200, rng)
    R = axis_angle_to_matrix(w)
    for wi, Ri in zip(w, R, strict=True):
        np.testing.assert_allclose(Ri, cv2.Rodrigues(wi)[0], atol=1e-12)
        np.testing.assert_allclose(matrix_to_axis_angle(Ri), cv2.Rodrigues(Ri)[0].ravel(), atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-5, 1.0, np.pi - 1e-7, np.pi])
def test_axis_angle_round_trip_edge_angles(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w = axis * angle
    back = matrix_to_axis_angle(axis_angle_to_matrix(w))
    # At exactly π, ω and −ω are the same rotation.
    if angle == np.pi:
        assert min(np.abs(back - w).max(), np.abs(back + w).max()) < 1e-9
    else:
        np.testing.assert_allclose(back, w, atol=1e-9)


def test_quaternion_round_trips_and_canonical_sign():
    rng = np.random.default_rng(1)
    w = _random_rotvecs(500, rng)
    R = axis_angle_to_matrix(w)
    q = matrix_to_quaternion(R)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(-q), R, atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_quaternion(w), q, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_axis_angle(q), w, atol=1e-9)


def test_quaternion_of_known_rotation():
    # 90° about z: q = (cos 45°, 0, 0, sin 45°).
    np.testing.assert_allclose(matrix_to_quaternion(rot_z(90)), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    with pytest.raises(ValueError, match="zero-norm"):
        quaternion_to_matrix([0, 0, 0, 0])


def test_euler_order_is_the_hvnet_papers_zyx():
    a, b, g = 12.0, -34.0, 56.0
    np.testing.assert_allclose(euler_to_matrix([a, b, g]), rot_z(g) @ rot_y(b) @ rot_x(a), atol=1e-15)


def test_lv_papers_rz_ry_is_the_alpha_zero_case():
    theta, phi = 30.0, -20.0
    R = rot_z(phi) @ rot_y(theta)
    np.testing.assert_allclose(matrix_to_euler(R), [0.0, theta, phi], atol=1e-12)


def test_euler_round_trip_away_from_gimbal_lock():
    rng = np.random.default_rng(2)
    e = np.column_stack([rng.uniform(-180, 180, 2000), rng.uniform(-89.9, 89.9, 2000), rng.uniform(-180, 180, 2000)])
    np.testing.assert_allclose(matrix_to_euler(euler_to_matrix(e)), e, atol=1e-9)


@pytest.mark.parametrize("beta", [90.0, -90.0])
def test_euler_at_gimbal_lock_keeps_the_matrix(beta):
    alpha, gamma = 25.0, 40.0
    R = euler_to_matrix([alpha, beta, gamma])
    e = matrix_to_euler(R)
    assert e[0] == 0.0 and e[1] == beta
    # Only α − γ (β = +90°) or α + γ (β = −90°) is observable; γ carries it.
    expected_gamma = gamma - alpha if beta > 0 else gamma + alpha
    assert e[2] == pytest.approx(expected_gamma, abs=1e-9)
    np.testing.assert_allclose(euler_to_matrix(e), R, atol=1e-12)


def test_euler_range_convention():
    e = matrix_to_euler(euler_to_matrix([180.0, 0.0, -180.0]))
    np.testing.assert_allclose(e, [180.0, 0.0, 180.0], atol=1e-9)


def test_orthonormalize_recovers_rotation():
    rng = np.random.default_rng(3)
    R = axis_angle_to_matrix(_random_rotvecs(10, rng))
    noisy = R + rng.normal(0, 1e-4, R.shape)
    Rn = orthonormalize(noisy)
    np.testing.assert_allclose(np.swapaxes(Rn, 1, 2) @ Rn, np.broadcast_to(np.eye(3), Rn.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rn), 1.0, atol=1e-12)
    assert np.abs(Rn - R).max() < 1e-3


def test_bad_rotation_inputs_raise():
    with pytest.raises(ValueError, match="R: not a rotation"):
        matrix_to_euler(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="R: not a rotation"):
        matrix_to_quaternion(2 * np.eye(3))
    with pytest.raises(ValueError, match=r"R: expected shape \(\.\.\., 3, 3\)"):
        matrix_to_axis_angle(np.eye(4))
    with pytest.raises(ValueError, match="angles_deg: must be finite"):
        euler_to_matrix([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="rotvec"):
        axis_angle_to_matrix([1.0, 2.0])
