"""Geometry core: camera projection, SE(3), rotations/Euler angles, PnP.

numpy + OpenCV only (no torch).  Conventions: README "Conventions" (docs/ARCHITECTURE.md §1).
"""

from hvnet.geometry.camera import LINEMOD_K, backproject, camera_matrix, project, project_cam
from hvnet.geometry.pnp import (
    PNP_METHODS,
    PnPResult,
    pose_covariance,
    pose_jacobian,
    pose_perturbation,
    refine_pnp_weighted,
    reprojection_errors,
    solve_pnp,
    weighted_reprojection_cost,
)
from hvnet.geometry.rotations import (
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
from hvnet.geometry.se3 import compose, from_matrix, invert, relative_pose, to_matrix, transform_points

__all__ = [
    "LINEMOD_K",
    "PNP_METHODS",
    "PnPResult",
    "axis_angle_to_matrix",
    "axis_angle_to_quaternion",
    "backproject",
    "camera_matrix",
    "compose",
    "euler_to_matrix",
    "from_matrix",
    "invert",
    "matrix_to_axis_angle",
    "matrix_to_euler",
    "matrix_to_quaternion",
    "orthonormalize",
    "pose_covariance",
    "pose_jacobian",
    "pose_perturbation",
    "project",
    "project_cam",
    "quaternion_to_axis_angle",
    "quaternion_to_matrix",
    "refine_pnp_weighted",
    "relative_pose",
    "reprojection_errors",
    "rot_x",
    "rot_y",
    "rot_z",
    "solve_pnp",
    "to_matrix",
    "transform_points",
    "weighted_reprojection_cost",
]
