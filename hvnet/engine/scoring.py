"""Validation scoring of the training loop: voted keypoints → EPnP → pose errors → the validation numbers.

:func:`score_batch` adds one batch's per-sample errors to a :class:`PoseErrors` (EPnP through the
one keypoints → pose policy, :func:`hvnet.pose.keypoints_to_pose`); :meth:`PoseErrors.summary` turns
them into ``kp_err_px``, ``kp_sigma_px`` (each keypoint's error spread: :func:`keypoint_sigma`), the ADD(-S)
and 2D-projection recalls (the thresholds of
:mod:`hvnet.eval.metrics`: :data:`~hvnet.eval.metrics.ADD_RECALL_FRACTION`,
:data:`~hvnet.eval.metrics.PROJ2D_RECALL_PX`), median rotation / translation errors and the PnP
failures, with the reason of every undefined (None) number in ``"nulls"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from hvnet.eval.metrics import add, add_recall, adds, proj2d, proj2d_recall, rotation_error_deg, translation_error
from hvnet.geometry.zoom import box_from_mask, box_iou
from hvnet.pose import ObjectInfo, keypoints_to_pose
from hvnet.pose.localize import box_from_probability

__all__ = ["BOX_IOU_HIT", "RAYLEIGH_MEDIAN", "PoseErrors", "box_hits", "keypoint_sigma", "score_batch"]

#: A localised box counts as found at IoU ≥ this with the ground-truth visible-mask box (the detection standard).
BOX_IOU_HIT = 0.5

#: The median of the length of an isotropic 2D Gaussian error of σ per axis, in units of σ: the Rayleigh
#: distribution's median √(2 ln 2).
RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))


def keypoint_sigma(errors) -> list[float | None]:
    """Each keypoint's error spread σ_k (px per axis) from per-sample keypoint errors ``errors`` (N, K) px
    (NaN: not scored on that sample): the median error / :data:`RAYLEIGH_MEDIAN`, the σ of the isotropic
    Gaussian with that median, robust to the few far-off votes; None for a keypoint never scored.

    This is the calibration the ``ransac_weighted`` PnP weighs keypoints by (:data:`hvnet.pose.PNP_VARIANTS`):
    the voting's own covariances rank keypoints within one frame but are far too tight on real frames."""
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 2:
        raise ValueError(f"errors: expected (N, K) px, got shape {e.shape}")
    out: list[float | None] = []
    for k in range(e.shape[1]):
        col = e[:, k][np.isfinite(e[:, k])]
        out.append(float(np.median(col)) / RAYLEIGH_MEDIAN if col.size else None)
    return out


@dataclass
class PoseErrors:
    """Per-sample validation errors (a failed PnP counts as infinitely wrong)."""

    kp: list = field(default_factory=list)
    kp_each: list = field(default_factory=list)  # (K,) per sample: each keypoint's error, NaN where not scored
    add: list = field(default_factory=list)
    proj: list = field(default_factory=list)
    rot: list = field(default_factory=list)
    trans: list = field(default_factory=list)
    failures: int = 0
    n: int = 0

    def fail(self) -> None:
        self.failures += 1
        self.add.append(np.inf)
        self.proj.append(np.inf)
        self.rot.append(180.0)
        self.trans.append(np.inf)

    def summary(self, diameter_mm: float) -> dict:
        """The validation numbers; an undefined one is None, its reason in ``"nulls"`` (only when one is)."""
        add_err, proj_err = np.asarray(self.add), np.asarray(self.proj)
        n = self.n
        trans = float(np.median(self.trans)) if n else None
        m = dict(
            kp_err_px=float(np.mean(self.kp)) if self.kp else None,
            kp_sigma_px=keypoint_sigma(np.stack(self.kp_each)) if self.kp_each else None,
            add_s_recall=add_recall(add_err, diameter_mm) if n else 0.0,
            proj2d_recall=proj2d_recall(proj_err) if n else 0.0,
            rot_err_deg_median=float(np.median(self.rot)) if n else None,
            trans_err_mm_median=trans if trans is None or math.isfinite(trans) else None,
            pnp_failures=self.failures,
            num_samples=n,
        )
        nulls = self._null_reasons(m)
        return m | {"nulls": nulls} if nulls else m

    def _null_reasons(self, m: dict) -> dict:
        """``{key: why}`` for each None of :meth:`summary`'s numbers."""
        if not self.n:
            return {k: "no validation sample was scored" for k, v in m.items() if v is None}
        out = {}
        if m["kp_err_px"] is None:
            out["kp_err_px"] = f"no valid voted keypoint that is in the image on any of the {self.n} samples"
        if m["kp_sigma_px"] is None or None in m["kp_sigma_px"]:
            out["kp_sigma_px"] = "a keypoint was not valid and in the image on any validation sample"
        if m["trans_err_mm_median"] is None:
            out["trans_err_mm_median"] = (
                f"{self.failures} of {self.n} PnP solves failed (a failure counts as an "
                "infinite error, so the median is infinite)"
            )
        return out


def score_batch(errors: PoseErrors, voted: dict, batch: dict, obj: ObjectInfo) -> None:
    """Keypoint error, then EPnP (:func:`hvnet.pose.keypoints_to_pose`) → ADD(-S), 2D projection,
    rotation and translation errors of every sample of a batch."""
    metric = adds if obj.symmetric else add
    kp = voted["keypoints"].cpu().double().numpy()
    valid = voted["valid"].cpu().numpy()
    gt = batch["keypoints_2d"].cpu().double().numpy()
    vis = batch["visibility"].cpu().numpy()
    for b in range(kp.shape[0]):
        errors.n += 1
        Kb = batch["K"][b].cpu().double().numpy()
        R_gt = batch["R_m2c"][b].cpu().double().numpy()
        t_gt = batch["t_m2c"][b].cpu().double().numpy()
        ok = valid[b] & vis[b]
        each = np.linalg.norm(kp[b] - gt[b], axis=1)
        errors.kp_each.append(np.where(ok, each, np.nan))
        if ok.any():
            errors.kp.append(float(each[ok].mean()))
        pose = keypoints_to_pose(kp[b], obj.keypoints_3d, Kb, valid=valid[b], spec="epnp")
        if not pose.success:
            errors.fail()
            continue
        errors.add.append(metric(pose.R, pose.t, R_gt, t_gt, obj.model_points))
        errors.proj.append(proj2d(pose.R, pose.t, R_gt, t_gt, obj.model_points, Kb))
        errors.rot.append(float(rotation_error_deg(pose.R, R_gt)))
        errors.trans.append(float(translation_error(pose.t, t_gt)))


def box_hits(loc_logits, loc_mask) -> list[bool]:
    """Per image of a validation batch: does the localiser's box (:func:`hvnet.pose.localize.box_from_probability`
    on sigmoid(logits), at the localiser's resolution) reach IoU ≥ :data:`BOX_IOU_HIT` with the
    box of the ground-truth visible mask?  No box → False."""
    probs = torch.sigmoid(loc_logits.detach().float())[:, 0].cpu().numpy()
    masks = loc_mask.detach().cpu().numpy() > 0.5
    hits = []
    for p, m in zip(probs, masks, strict=True):
        gt = box_from_mask(m)
        loc = box_from_probability(p)
        hits.append(gt is not None and loc is not None and box_iou(loc.box, gt) >= BOX_IOU_HIT)
    return hits
