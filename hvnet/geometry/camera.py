"""Pinhole camera: projection and back-projection (conventions: README "Conventions").

OpenCV pinhole model, x right, y down, z forward; pixel (x, y) = (column, row)
with the centre of the top-left pixel at (0, 0); no distortion.
"""

from __future__ import annotations

import numpy as np

from hvnet.common.checks import (
    as_float_array,
    check_camera_matrix,
    check_finite,
    check_rotation,
    check_shape,
    check_translation,
)

__all__ = ["project", "project_cam", "backproject", "LINEMOD_K", "camera_matrix"]

#: The standard LINEMOD / LM-O intrinsics (640×480), as in BOP's LM camera.json.
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]], dtype=np.float64)

_Z_EPS = 1e-12


def camera_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Intrinsic matrix ``K`` (3, 3) from focal lengths and principal point (pixels)."""
    return check_camera_matrix([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def project_cam(points_cam, K) -> np.ndarray:
    """Project camera-frame points.

    points_cam: (..., N, 3) mm, camera frame.  K: (3, 3).
    Returns (..., N, 2) pixels [x, y].  A point with z = 0 is divided by 1e-12
    (huge but finite coordinates) instead of producing inf/NaN; points behind
    the camera (z < 0) project through the centre as the pinhole model says,
    so callers that care must test ``z > 0`` themselves.
    """
    K = check_camera_matrix(K)
    P = check_finite(check_shape(as_float_array(points_cam, "points_cam"), (..., None, 3), "points_cam"), "points_cam")
    z = P[..., 2:3]
    z = np.where(np.abs(z) < _Z_EPS, _Z_EPS, z)
    xy = P[..., :2] / z
    u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
    v = K[1, 1] * xy[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def project(points_3d, K, R, t) -> np.ndarray:
    """Project model points with a pose: ``x = π(K (R_m2c X + t_m2c))``.

    points_3d: (N, 3) mm, model frame.  K: (3, 3).
    R: (3, 3) ``R_m2c``, or (B, 3, 3) for a batch of poses.
    t: (3,) ``t_m2c`` mm, or (B, 3).
    Returns (N, 2) pixels [x, y], or (B, N, 2) for a batch.
    """
    X = check_finite(check_shape(as_float_array(points_3d, "points_3d"), (None, 3), "points_3d"), "points_3d")
    R = as_float_array(R, "R")
    batched = R.ndim == 3
    R = check_rotation(R, "R", batch=batched)
    t = check_translation(t, "t", batch=batched)
    if batched and t.shape != (R.shape[0], 3):
        raise ValueError(f"t: expected shape ({R.shape[0]}, 3) to match R, got {t.shape}")
    X_cam = X @ np.swapaxes(R, -1, -2) + t[..., None, :]
    return project_cam(X_cam, K)


def backproject(points_2d, depth_mm, K) -> np.ndarray:
    """Inverse of :func:`project_cam`: pixels (N, 2) [x, y] and depths (N,) mm (along z)
    to camera-frame points (N, 3) mm."""
    K = check_camera_matrix(K)
    uv = check_finite(check_shape(as_float_array(points_2d, "points_2d"), (None, 2), "points_2d"), "points_2d")
    z = check_finite(check_shape(as_float_array(depth_mm, "depth_mm"), (uv.shape[0],), "depth_mm"), "depth_mm")
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=-1)
