"""What the torch side and the onboard side share after the network: numpy + OpenCV only.

* :class:`ObjectInfo` (:mod:`hvnet.pose.object`): the one description of an object
  (id, name, diameter, symmetry, keypoints, model points) that travels from the
  dataset to the checkpoint, to the ONNX metadata and back; its :class:`Symmetries`
  (:mod:`hvnet.pose.symmetry`) pick the canonical pose of a symmetric object's training labels;
* :mod:`hvnet.pose.postprocess`: the RANSAC voting parameters
  (:class:`RansacParams`), the PnP vocabulary (:class:`PnPSpec`,
  :data:`PNP_VARIANTS`) and the one keypoints → pose policy
  (:func:`keypoints_to_pose`) that ``hvnet eval`` and
  :class:`hvnet.runtime.PoseEstimator` both call;
* :mod:`hvnet.pose.contract`: the output contracts of a network (:data:`KEYPOINTS`: the graph
  votes; :data:`VECTOR_FIELD`: the consumer runs RANSAC voting), which export and the runtime read.

No torch, no hydra (docs/ARCHITECTURE.md §2: this layer sits on geometry).
"""

from hvnet.pose.contract import (
    KEYPOINTS,
    LEGACY_NAMES,
    OUTPUT_CONTRACTS,
    REQUIRED_OUTPUTS,
    VECTOR_FIELD,
    VOTE_OUTPUTS,
    output_contract,
)
from hvnet.pose.object import ObjectInfo
from hvnet.pose.postprocess import (
    COVARIANCE_FLOOR_PX2,
    DEFAULT_PNP_VARIANT,
    DEGENERATE_VARIANCE_PX2,
    INVALID_VARIANCE_PX2,
    MASK_COVERAGE_WEIGHT,
    MASK_FIT_COPLANAR,
    MASK_FIT_WEIGHT,
    MASK_THRESHOLD,
    MIN_MASK_PIXELS,
    PNP_VARIANTS,
    STATUSES,
    PnPSpec,
    PoseEstimate,
    RansacParams,
    calibrated_covariances,
    check_keypoint_sigma,
    count_mask_pixels,
    floor_covariance,
    keypoints_to_pose,
    mask_threshold,
    pnp_covariances,
    pnp_spec,
    recommended_pnp,
    require_calibration,
)
from hvnet.pose.symmetry import Symmetries

__all__ = [
    "KEYPOINTS",
    "LEGACY_NAMES",
    "OUTPUT_CONTRACTS",
    "REQUIRED_OUTPUTS",
    "VECTOR_FIELD",
    "VOTE_OUTPUTS",
    "output_contract",
    "ObjectInfo",
    "Symmetries",
    "COVARIANCE_FLOOR_PX2",
    "DEFAULT_PNP_VARIANT",
    "recommended_pnp",
    "DEGENERATE_VARIANCE_PX2",
    "INVALID_VARIANCE_PX2",
    "MASK_FIT_COPLANAR",
    "MASK_FIT_WEIGHT",
    "MASK_COVERAGE_WEIGHT",
    "MASK_THRESHOLD",
    "MIN_MASK_PIXELS",
    "PNP_VARIANTS",
    "STATUSES",
    "PnPSpec",
    "PoseEstimate",
    "RansacParams",
    "count_mask_pixels",
    "floor_covariance",
    "keypoints_to_pose",
    "mask_threshold",
    "pnp_covariances",
    "pnp_spec",
    "calibrated_covariances",
    "check_keypoint_sigma",
    "require_calibration",
]
