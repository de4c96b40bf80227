"""The onboard runtime: numpy + OpenCV + onnxruntime only (no torch, hydra or tensorboard import).

An ``hvnet export`` file carries everything (keypoints, object, camera, normalisation,
voting parameters) in its metadata::

    from hvnet.runtime import PoseEstimator
    est = PoseEstimator("model.onnx", threads=2)
    res = est.estimate(image_rgb)          # (H, W, 3) uint8; K=None: the exported camera
    if res.status == "ok":
        R_m2c, t_m2c = res.R, res.t        # X_cam = R_m2c @ X_model + t_m2c, mm

A zoom-in export (``est.info.is_zoom``) takes the same whole frame: the localiser finds the
object's box, the keypoint network sees its crop (``res.box``); for a stream
``est.track(frame)`` reuses the previous pose's box and localises only when lost
(``res.tracked``), ``est.reset()`` starts over.

Runtime-only install (no torch): ``pip install -r requirements-runtime.txt`` then
``pip install --no-deps hvnet`` (or the source tree); see README.
"""

from hvnet.runtime.estimator import COVARIANCE_FLOOR_PX2, STATUSES, PoseEstimator, PoseResult, floor_covariance
from hvnet.runtime.metadata import (
    LocalizerInfo,
    ModelInfo,
    ZoomInfo,
    camera_image_size,
    parse_metadata,
    read_metadata,
)
from hvnet.runtime.overlay import draw_pose_overlay
from hvnet.runtime.ransac import ransac_voting_np
from hvnet.runtime.scaling import FrameScale
from hvnet.runtime.tracking import Tracker
from hvnet.runtime.zoom import crop_frame, localizer_input

__all__ = [
    "PoseEstimator",
    "PoseResult",
    "STATUSES",
    "COVARIANCE_FLOOR_PX2",
    "floor_covariance",
    "ModelInfo",
    "ZoomInfo",
    "LocalizerInfo",
    "Tracker",
    "crop_frame",
    "localizer_input",
    "parse_metadata",
    "read_metadata",
    "camera_image_size",
    "draw_pose_overlay",
    "ransac_voting_np",
    "FrameScale",
]
