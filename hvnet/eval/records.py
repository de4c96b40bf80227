"""What ``hvnet eval`` measures: one :class:`PoseRecord` per (instance, method, PnP variant), gathered
in an :class:`EvalResult` (:func:`hvnet.eval.loop.evaluate_models` fills both).

Units and frames: docs/ARCHITECTURE.md §1 (mm, ``X_cam = R_m2c X_model + t_m2c``, pixels (x, y)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hvnet.pose import ObjectInfo

__all__ = ["ORACLE", "PoseRecord", "EvalResult"]

#: The pseudo-method whose 2D keypoints are the ground truth's projection (PnP and metrics check).
ORACLE = "oracle"


@dataclass
class PoseRecord:
    """One (instance, method, PnP variant).

    status: one of :data:`hvnet.pose.STATUSES` (``"ok"``, ``"too_few_keypoints"``,
    ``"pnp_failed"``, …); message: why, when not ok.
    R, t: the estimated ``R_m2c`` (3, 3) / ``t_m2c`` (3,) mm, None when PnP failed.
    add_s_err_mm: ADD-S for symmetric objects, ADD otherwise (inf on failure);
    proj2d_err_px, rot_err_deg, trans_err_mm likewise.  kp_err_px: mean over the
    K keypoints of the pixel distance to the projected ground truth (the same for
    every variant).  kp_valid: keypoints the voting marked valid.  reproj_err_px:
    PnP's reprojection error (inf on failure).  score: mean confidence of the valid
    keypoints.  time_*_s: seconds per image.

    Zoom-in runs (:mod:`hvnet.eval.crops`): crop: where the box came from (``"none"``: no box,
    whole frames or the oracle; ``"localizer"``, ``"gt"``, ``"track"``); box: (4,) frame px, the
    box pass 2 cropped (None: none); box_iou: its IoU with the ground-truth visible mask's box (0
    when no box was found, NaN without a ground-truth box or a box); time_localize_s (pass 1)
    and time_crop_s (the warp) count in :attr:`time_total_s`.

    pose_mahalanobis_sq: the error's squared Mahalanobis distance under the estimate's propagated
    6×6 pose covariance (:func:`hvnet.eval.metrics.pose_mahalanobis_sq`); NaN without one (no pose,
    no keypoint covariances, the oracle, a symmetric object whose error to one ground truth is not its
    error).

    mirror_err_deg: the estimate's rotation error to the ground truth's planar mirror pose
    (:func:`hvnet.geometry.pnp.planar_mirror_pose`: an object with coplanar keypoints, such as the docking
    ring's circle points); an estimate nearer the mirror than the truth fell for the plane's two-fold
    ambiguity.  NaN without a pose, for a symmetric object or non-coplanar keypoints.
    """

    index: int
    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    method: str
    pnp: str
    status: str
    R: np.ndarray | None
    t: np.ndarray | None
    add_s_err_mm: float
    proj2d_err_px: float
    rot_err_deg: float
    trans_err_mm: float
    kp_err_px: float
    kp_valid: int
    reproj_err_px: float
    score: float
    time_network_s: float
    time_voting_s: float
    time_pnp_s: float
    message: str = ""
    crop: str = "none"
    box: np.ndarray | None = None
    box_iou: float = math.nan
    time_localize_s: float = 0.0
    time_crop_s: float = 0.0
    pose_mahalanobis_sq: float = math.nan
    mirror_err_deg: float = math.nan

    @property
    def mirrored(self) -> bool:
        """The estimate is nearer the planar mirror pose than the truth (False when there is none)."""
        return bool(math.isfinite(self.mirror_err_deg) and self.mirror_err_deg < self.rot_err_deg)

    @property
    def success(self) -> bool:
        return self.status == "ok"

    @property
    def time_total_s(self) -> float:
        return self.time_localize_s + self.time_crop_s + self.time_network_s + self.time_voting_s + self.time_pnp_s


@dataclass
class EvalResult:
    """What :func:`hvnet.eval.loop.evaluate_models` returns.

    records: one :class:`PoseRecord` per (instance, method, variant).  methods,
    pnp: their names in order (``pnp[0]`` is the default variant, reported at the
    top level of metrics.json).  objects: ``{obj_id: ObjectInfo}`` of the evaluated
    objects.  skipped: ``[{"index", "source", "method", "reason"}]``.  summary:
    :func:`hvnet.eval.summary.summarize`'s output.  sequence:
    :func:`hvnet.eval.sequence.sequence_tables`'s or None.  examples: material for
    overlay images (image, K, ground truth and each method's keypoints and pose).
    info: dataset and run facts (``crop``: the crop mode, :mod:`hvnet.eval.crops`).
    tracking: the tracking pass of a zoom-in run (``track=True``): the same methods on the same
    frames, each frame's box from the method's previous estimate — an EvalResult of its own
    (records, summary, sequence), or None.
    """

    records: list[PoseRecord]
    methods: list[str]
    pnp: list[str]
    objects: dict[int, ObjectInfo]
    skipped: list[dict]
    summary: dict
    sequence: dict | None = None
    examples: list[dict] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    tracking: EvalResult | None = None

    @property
    def default_pnp(self) -> str:
        return self.pnp[0]

    def metrics(self, method: str, pnp: str | None = None, obj_id: int | None = None) -> dict:
        """The summary numbers of one method (default variant, all objects unless ``obj_id``)."""
        if method not in self.summary:
            raise KeyError(f"method: {method!r} not evaluated (have {self.methods})")
        by_variant = self.summary[method][pnp or self.default_pnp]
        return by_variant["overall"] if obj_id is None else by_variant["per_object"][int(obj_id)]
