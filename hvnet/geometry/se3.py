"""Rigid transforms SE(3): compose, invert, apply, 4×4 packing.

Poses are ``(R_a2b, t_a2b)`` pairs with ``X_b = R_a2b @ X_a + t_a2b`` (mm);
names carry the frames (``R_m2c``: model to camera).  Functions accept a
single pose ``(3, 3), (3,)`` or a batch ``(B, 3, 3), (B, 3)``.
"""

from __future__ import annotations

import numpy as np

from hvnet.common.checks import as_float_array, check_finite, check_rotation, check_shape, check_translation

__all__ = ["to_matrix", "from_matrix", "compose", "invert", "transform_points", "relative_pose"]


def _pose(R, t, rname: str, tname: str) -> tuple[np.ndarray, np.ndarray]:
    R = as_float_array(R, rname)
    batched = R.ndim == 3
    R = check_rotation(R, rname, batch=batched)
    t = check_translation(t, tname, batch=batched)
    if R.shape[:-2] != t.shape[:-1]:
        raise ValueError(f"{tname}: batch shape {t.shape[:-1]} does not match {rname} {R.shape[:-2]}")
    return R, t


def to_matrix(R, t) -> np.ndarray:
    """``T`` (..., 4, 4) from ``R`` (..., 3, 3) and ``t`` (..., 3)."""
    R, t = _pose(R, t, "R", "t")
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def from_matrix(T) -> tuple[np.ndarray, np.ndarray]:
    """Split ``T`` (..., 4, 4) (or a (..., 3, 4) ``[R | t]``) into ``R``, ``t``; R is checked."""
    T = check_finite(as_float_array(T, "T"), "T")
    if T.shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"T: expected shape (..., 4, 4) or (..., 3, 4), got {T.shape}")
    if T.shape[-2:] == (4, 4) and not np.allclose(T[..., 3, :], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"T: last row must be [0, 0, 0, 1], got {T[..., 3, :].tolist()}")
    R = check_rotation(T[..., :3, :3], "T[:3, :3]", batch=True)
    return R.copy(), T[..., :3, 3].copy()


def compose(R_b2c, t_b2c, R_a2b, t_a2b) -> tuple[np.ndarray, np.ndarray]:
    """``T_a2c = T_b2c ∘ T_a2b``: ``R_a2c = R_b2c R_a2b``, ``t_a2c = R_b2c t_a2b + t_b2c``."""
    R_b2c, t_b2c = _pose(R_b2c, t_b2c, "R_b2c", "t_b2c")
    R_a2b, t_a2b = _pose(R_a2b, t_a2b, "R_a2b", "t_a2b")
    R_a2c = R_b2c @ R_a2b
    t_a2c = (R_b2c @ t_a2b[..., None])[..., 0] + t_b2c
    return R_a2c, t_a2c


def invert(R_a2b, t_a2b) -> tuple[np.ndarray, np.ndarray]:
    """``T_b2a = T_a2b⁻¹``: ``R_b2a = R_a2bᵀ``, ``t_b2a = −R_a2bᵀ t_a2b``."""
    R_a2b, t_a2b = _pose(R_a2b, t_a2b, "R_a2b", "t_a2b")
    R_b2a = np.swapaxes(R_a2b, -1, -2)
    return R_b2a, -(R_b2a @ t_a2b[..., None])[..., 0]


def transform_points(R_a2b, t_a2b, points_a) -> np.ndarray:
    """``X_b = R_a2b X_a + t_a2b`` for points (N, 3) (batched pose → (B, N, 3))."""
    R_a2b, t_a2b = _pose(R_a2b, t_a2b, "R_a2b", "t_a2b")
    X = check_finite(check_shape(as_float_array(points_a, "points_a"), (None, 3), "points_a"), "points_a")
    return X @ np.swapaxes(R_a2b, -1, -2) + t_a2b[..., None, :]


def relative_pose(R_a2c, t_a2c, R_b2c, t_b2c) -> tuple[np.ndarray, np.ndarray]:
    """``T_a2b = T_b2c⁻¹ ∘ T_a2c`` (e.g. the motion of an object between two frames)."""
    R_c2b, t_c2b = invert(R_b2c, t_b2c)
    return compose(R_c2b, t_c2b, R_a2c, t_a2c)
