"""Projection against cv2.projectPoints and analytic pinhole cases."""

import cv2
import numpy as np
import pytest

from hvnet.geometry import LINEMOD_K, axis_angle_to_matrix, backproject, camera_matrix, project, project_cam


def test_project_matches_opencv():
    rng = np.random.default_rng(0)
    X = rng.uniform(-80, 80, size=(100, 3))
    rvec = rng.normal(size=3)
    t = np.array([30.0, -40.0, 900.0])
    ref, _ = cv2.projectPoints(X, rvec, t, LINEMOD_K, None)
    np.testing.assert_allclose(project(X, LINEMOD_K, axis_angle_to_matrix(rvec), t), ref[:, 0], atol=1e-9)


def test_principal_point_and_pixel_centre_convention():
    # A point on the optical axis lands on (cx, cy); one focal length right of it, +fx pixels.
    K = camera_matrix(500.0, 400.0, 320.0, 240.0)
    uv = project_cam([[0.0, 0.0, 1000.0], [1000.0, 0.0, 1000.0], [0.0, 1000.0, 1000.0]], K)
    np.testing.assert_allclose(uv, [[320, 240], [820, 240], [320, 640]])


def test_batched_project_and_backproject_round_trip():
    rng = np.random.default_rng(1)
    X = rng.uniform(-50, 50, size=(20, 3))
    R = axis_angle_to_matrix(rng.normal(size=(4, 3)))
    t = np.array([[0, 0, 500.0]] * 4) + rng.normal(size=(4, 3))
    uv = project(X, LINEMOD_K, R, t)
    assert uv.shape == (4, 20, 2)
    for b in range(4):
        np.testing.assert_allclose(uv[b], project(X, LINEMOD_K, R[b], t[b]))
    Xc = X @ R[0].T + t[0]
    np.testing.assert_allclose(backproject(uv[0], Xc[:, 2], LINEMOD_K), Xc, atol=1e-9)


def test_project_bad_inputs():
    with pytest.raises(ValueError, match="K: expected shape"):
        project(np.zeros((3, 3)), np.eye(4), np.eye(3), [0, 0, 1])
    with pytest.raises(ValueError, match="K: focal lengths"):
        project(np.zeros((3, 3)), np.diag([0.0, 1.0, 1.0]), np.eye(3), [0, 0, 1])
    with pytest.raises(ValueError, match="points_3d: must be finite"):
        project([[0, 0, np.nan]], LINEMOD_K, np.eye(3), [0, 0, 1])
    with pytest.raises(ValueError, match="R: not a rotation"):
        project(np.ones((3, 3)), LINEMOD_K, np.ones((3, 3)), [0, 0, 1])
    # z = 0 gives a large finite value rather than inf/NaN.
    assert np.all(np.isfinite(project_cam([[1.0, 1.0, 0.0]], LINEMOD_K)))
