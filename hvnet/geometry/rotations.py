"""Rotations: matrix ↔ axis-angle ↔ quaternion, and Euler angles in the HVNet paper's order.

All functions are vectorised over leading batch dimensions ``(...)``.

Conventions
-----------
* Axis-angle is a rotation vector ``ω = θ·n`` (radians), as ``cv2.Rodrigues``.
* Quaternions are scalar-first ``(w, x, y, z)``, unit norm, returned with
  ``w ≥ 0`` (q and −q are the same rotation).
* Euler angles (the HVNet paper, eq. 11; docs/ARCHITECTURE.md
  names the papers): ``R = Rz(γ) · Ry(β) · Rx(α)`` with pitch α about X, yaw β
  about Y, roll γ about Z, passed as ``(α, β, γ)`` = ``(pitch, yaw, roll)`` in
  **degrees**.  The L–V paper's ``R = Rz(φ) · Ry(θ)`` is
  the case α = 0, β = θ, γ = φ.

Gimbal lock
-----------
At β = ±90° (``|R[2, 0]| = 1``) only α − γ (β = +90°) or α + γ (β = −90°) is
observable.  :func:`matrix_to_euler` then returns α = 0 and puts the whole
in-plane angle into γ, so that ``euler_to_matrix(matrix_to_euler(R)) == R``
still holds exactly while the individual angles differ from the ones that
produced R.  The round trip of the *angles* holds for |β| < 90°; near the
lock (|β| within ~1e-4° of 90°) α and γ become ill-conditioned.
"""

from __future__ import annotations

import numpy as np

from hvnet.common.checks import as_float_array, check_finite, check_rotation, check_shape

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "euler_to_matrix",
    "matrix_to_euler",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "quaternion_to_axis_angle",
    "axis_angle_to_quaternion",
    "orthonormalize",
]

# |R[2, 0]| above this counts as gimbal lock (β within ~0.008° of ±90°).
_GIMBAL_EPS = 1e-8


def _elementary(angle_rad: np.ndarray, axis: int) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.zeros(np.shape(angle_rad) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rot_x(angle_deg) -> np.ndarray:
    """Rotation about X by ``angle_deg`` degrees (right-handed), (..., 3, 3)."""
    return _elementary(np.deg2rad(as_float_array(angle_deg, "angle_deg")), 0)


def rot_y(angle_deg) -> np.ndarray:
    """Rotation about Y by ``angle_deg`` degrees (right-handed), (..., 3, 3)."""
    return _elementary(np.deg2rad(as_float_array(angle_deg, "angle_deg")), 1)


def rot_z(angle_deg) -> np.ndarray:
    """Rotation about Z by ``angle_deg`` degrees (right-handed), (..., 3, 3)."""
    return _elementary(np.deg2rad(as_float_array(angle_deg, "angle_deg")), 2)


def euler_to_matrix(angles_deg) -> np.ndarray:
    """The HVNet paper's Euler angles to a rotation matrix: ``R = Rz(γ) · Ry(β) · Rx(α)``.

    angles_deg: (..., 3) ``(pitch α, yaw β, roll γ)`` in degrees.
    Returns (..., 3, 3).
    """
    a = check_finite(check_shape(as_float_array(angles_deg, "angles_deg"), (..., 3), "angles_deg"), "angles_deg")
    r = np.deg2rad(a)
    return _elementary(r[..., 2], 2) @ _elementary(r[..., 1], 1) @ _elementary(r[..., 0], 0)


def matrix_to_euler(R) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix`: (..., 3, 3) → (..., 3) ``(α, β, γ)`` degrees.

    Ranges: α, γ ∈ (−180°, 180°], β ∈ [−90°, 90°].  At gimbal lock (β = ±90°)
    α = 0 is returned and γ carries the observable in-plane angle (module docstring).
    """
    R = check_rotation(R, "R", batch=True)
    s_beta = np.clip(-R[..., 2, 0], -1.0, 1.0)
    beta = np.arcsin(s_beta)
    # Off the lock: α from row 2, γ from column 0 (both scaled by cos β > 0).
    alpha = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    gamma = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    locked = np.abs(R[..., 2, 0]) > 1.0 - _GIMBAL_EPS
    if np.any(locked):
        # With cos β = 0: R[0,1] = ∓sin(γ ∓ α), R[1,1] = cos(γ ∓ α); α := 0.
        gamma_locked = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
        alpha = np.where(locked, 0.0, alpha)
        gamma = np.where(locked, gamma_locked, gamma)
        beta = np.where(locked, np.sign(s_beta) * np.pi / 2, beta)
    out = np.rad2deg(np.stack([alpha, beta, gamma], axis=-1))
    # Map −180 to +180 so the range is (−180, 180].
    out[..., [0, 2]] = np.where(out[..., [0, 2]] <= -180.0, out[..., [0, 2]] + 360.0, out[..., [0, 2]])
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def axis_angle_to_matrix(rotvec) -> np.ndarray:
    """Rodrigues' formula: rotation vector (..., 3) radians → (..., 3, 3)."""
    w = check_finite(check_shape(as_float_array(rotvec, "rotvec"), (..., 3), "rotvec"), "rotvec")
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    W = _skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * W + b * (W @ W)


def matrix_to_quaternion(R) -> np.ndarray:
    """Rotation matrix (..., 3, 3) → unit quaternion (..., 4) ``(w, x, y, z)``, w ≥ 0.

    Uses the numerically stable branch (largest of w², x², y², z²) per element.
    """
    R = check_rotation(R, "R", batch=True)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # 4·(w², x², y², z²) from the diagonal.
    sq = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    best = np.argmax(sq, axis=-1)
    # sq[best] = 4·c² for the largest component c; denom = 4|c|.
    denom = 2.0 * np.sqrt(np.maximum(np.take_along_axis(sq, best[..., None], -1)[..., 0], 1e-300))
    c = denom / 4.0
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s21, s02, s10 = R[..., 2, 1] + R[..., 1, 2], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 0] + R[..., 0, 1]
    cand = np.stack(
        [
            np.stack([c, d21 / denom, d02 / denom, d10 / denom], -1),
            np.stack([d21 / denom, c, s10 / denom, s02 / denom], -1),
            np.stack([d02 / denom, s10 / denom, c, s21 / denom], -1),
            np.stack([d10 / denom, s02 / denom, s21 / denom, c], -1),
        ],
        axis=-2,
    )
    q = np.take_along_axis(cand, best[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q) -> np.ndarray:
    """Quaternion (..., 4) ``(w, x, y, z)`` → (..., 3, 3); normalised first.

    A zero quaternion raises ``ValueError``.
    """
    q = check_finite(check_shape(as_float_array(q, "q"), (..., 4), "q"), "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("q: zero-norm quaternion cannot represent a rotation")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quaternion_to_axis_angle(q) -> np.ndarray:
    """Quaternion (..., 4) ``(w, x, y, z)`` → rotation vector (..., 3), angle in [0, π]."""
    q = check_finite(check_shape(as_float_array(q, "q"), (..., 4), "q"), "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("q: zero-norm quaternion cannot represent a rotation")
    q = q / n
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    theta = 2.0 * np.arctan2(s, q[..., :1])
    # theta / s → 2 / w as s → 0 (small angles).
    scale = np.where(s < 1e-12, 2.0 / np.maximum(q[..., :1], 1e-12), theta / np.where(s < 1e-12, 1.0, s))
    return v * scale


def axis_angle_to_quaternion(rotvec) -> np.ndarray:
    """Rotation vector (..., 3) → quaternion (..., 4) ``(w, x, y, z)``, w ≥ 0."""
    w = check_finite(check_shape(as_float_array(rotvec, "rotvec"), (..., 3), "rotvec"), "rotvec")
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    half = theta / 2.0
    small = theta < 1e-8
    k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    q = np.concatenate([np.cos(half), w * k], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(R) -> np.ndarray:
    """Rotation matrix (..., 3, 3) → rotation vector (..., 3), angle in [0, π].

    Goes through the quaternion, which is stable near θ = π (where the
    antisymmetric part of R vanishes and the usual log formula breaks down).
    """
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


def orthonormalize(M) -> np.ndarray:
    """Nearest rotation matrix (Frobenius norm) to (..., 3, 3) ``M`` via SVD, det +1."""
    M = check_finite(check_shape(as_float_array(M, "M"), (..., 3, 3), "M"), "M")
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(M.shape[:-2] + (3, 3))
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    return U @ D @ Vt
