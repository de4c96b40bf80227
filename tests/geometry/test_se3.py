"""SE(3) compose / invert / transform: identities and 4×4 matrix agreement."""

import numpy as np
import pytest

from hvnet.geometry import (
    axis_angle_to_matrix,
    compose,
    from_matrix,
    invert,
    relative_pose,
    to_matrix,
    transform_points,
)


@pytest.fixture
def poses():
    rng = np.random.default_rng(0)
    R = axis_angle_to_matrix(rng.normal(size=(5, 3)))
    t = rng.uniform(-500, 500, size=(5, 3))
    return R, t


def test_compose_matches_matrix_product(poses):
    R, t = poses
    R_ac, t_ac = compose(R[0], t[0], R[1], t[1])
    np.testing.assert_allclose(to_matrix(R_ac, t_ac), to_matrix(R[0], t[0]) @ to_matrix(R[1], t[1]), atol=1e-9)


def test_invert_gives_identity(poses):
    R, t = poses
    R_inv, t_inv = invert(R, t)
    R_id, t_id = compose(R_inv, t_inv, R, t)
    np.testing.assert_allclose(R_id, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(t_id, 0.0, atol=1e-9)
    np.testing.assert_allclose(to_matrix(R_inv, t_inv), np.linalg.inv(to_matrix(R, t)), atol=1e-9)


def test_transform_points_and_relative_pose(poses):
    R, t = poses
    X = np.random.default_rng(1).normal(size=(7, 3)) * 100
    Xb = transform_points(R[2], t[2], X)
    np.testing.assert_allclose(Xb, (R[2] @ X.T).T + t[2], atol=1e-9)
    # Batched poses give (B, N, 3).
    assert transform_points(R, t, X).shape == (5, 7, 3)
    # relative_pose(a->c, b->c) maps a-frame points to the b frame.
    R_ab, t_ab = relative_pose(R[0], t[0], R[1], t[1])
    X_c = transform_points(R[0], t[0], X)
    np.testing.assert_allclose(transform_points(R[1], t[1], transform_points(R_ab, t_ab, X)), X_c, atol=1e-9)


def test_from_matrix_round_trip_and_errors(poses):
    R, t = poses
    R2, t2 = from_matrix(to_matrix(R[0], t[0]))
    np.testing.assert_allclose(R2, R[0])
    np.testing.assert_allclose(t2, t[0])
    R3, t3 = from_matrix(np.hstack([R[0], t[0][:, None]]))  # PVNet-style 3×4
    np.testing.assert_allclose(t3, t[0])
    bad = to_matrix(R[0], t[0])
    bad[3, 0] = 1.0
    with pytest.raises(ValueError, match="last row"):
        from_matrix(bad)
    with pytest.raises(ValueError, match="t_a2b: expected shape"):
        invert(R[0], [1.0, 2.0])
    with pytest.raises(ValueError, match="R_b2c: not a rotation"):
        compose(R[0] * 1.1, t[0], R[1], t[1])
