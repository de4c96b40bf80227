"""The summary numbers of ``hvnet eval``: per method, PnP variant, object and overall.

ADD(-S) < 0.1 d recall, 2D projection < 5 px recall, 5°/5 cm recall (failures count as
misses), mean / median rotation, translation, ADD(-S) and keypoint errors (over the
successful estimates; None when there are none), runtime per image (network, voting,
PnP, total, fps).  Zoom-in runs (``boxes=True``) add pass 1 and the crop: ``box_recall`` (the
box's IoU with the ground-truth visible-mask box ≥ :data:`~hvnet.eval.crops.BOX_IOU_THRESHOLD`,
no box a miss, instances without a ground-truth box left out), ``box_iou_mean`` (of the boxes
found), ``num_no_box``, ``num_tracked`` (boxes from the previous estimate),
``time_localize_ms`` and ``time_crop_ms`` (both in the total).  The pose covariance's calibration, over
the estimates with one (:attr:`~hvnet.eval.records.PoseRecord.pose_mahalanobis_sq`, the 6-dof error
against its propagated covariance): ``cov_num`` of them, ``cov_within_1sigma`` / ``_2sigma`` / ``_3sigma``
the fractions inside the χ²₆ ellipsoids of :data:`~hvnet.eval.metrics.CHI2_6DOF_SIGMA` (a calibrated
covariance: :data:`~hvnet.eval.metrics.SIGMA_PROBABILITIES`, 0.683 / 0.954 / 0.997) and
``cov_mahalanobis_sq_median`` (χ²₆'s median is 5.35).  An object with coplanar keypoints (the docking ring's
circle points) adds the planar mirror numbers, over the estimates with a mirror pose
(:attr:`~hvnet.eval.records.PoseRecord.mirror_err_deg`): ``mirror_num`` of them, ``mirror_fraction`` nearer
the mirror than the truth, ``mirror_failures`` of those that miss ADD(-S) < 0.1 d.  A number that is None has
its reason in the group's ``"nulls"`` map (``{key: why}``, present only when something is
None), so metrics.json says why a field is ``null``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from hvnet.eval.crops import BOX_IOU_THRESHOLD, BOX_TRACK, CROP_NONE
from hvnet.eval.metrics import (
    ADD_RECALL_FRACTION,
    CHI2_6DOF_SIGMA,
    PROJ2D_RECALL_PX,
    add_recall,
    cm_degree_recall,
    proj2d_recall,
)
from hvnet.eval.records import PoseRecord
from hvnet.pose import ObjectInfo

__all__ = ["CM_DEG", "NO_ESTIMATE", "summarize"]

#: The 5°, 5 cm recall's thresholds: (degrees, mm).
CM_DEG = (5.0, 50.0)
#: Why an error statistic is None.
NO_ESTIMATE = "no successful estimate"

#: The pose-error statistics (over successful estimates only).
_POSE_STATS = (
    "add_s_err_mm_mean",
    "add_s_err_mm_median",
    "add_s_err_rel_mean",
    "proj2d_err_px_mean",
    "proj2d_err_px_median",
    "rot_err_deg_mean",
    "rot_err_deg_median",
    "trans_err_mm_mean",
    "trans_err_mm_median",
)


def _stat(values: np.ndarray, fn) -> float | None:
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else None


def _metrics(recs: list[PoseRecord], diameters: np.ndarray, boxes: bool = False) -> dict:
    """The summary numbers of one group of records (one variant); diameters: (N,) mm per record.

    boxes: add the zoom-in numbers (:func:`_box_numbers`).  Adds ``"nulls"`` (:func:`_null_reasons`)
    when a number is None."""
    m = _numbers(recs, diameters) | _calibration(recs) | _mirror(recs, diameters)
    if boxes:
        m |= _box_numbers(recs)
    nulls = _null_reasons(m)
    return m | {"nulls": nulls} if nulls else m


def _numbers(recs: list[PoseRecord], diameters: np.ndarray) -> dict:
    col = lambda name: np.array([getattr(r, name) for r in recs], dtype=np.float64)  # noqa: E731
    add_e, p2d, rot, tr, kp = (
        col(n) for n in ("add_s_err_mm", "proj2d_err_px", "rot_err_deg", "trans_err_mm", "kp_err_px")
    )
    t_net, t_vote, t_pnp = (col(n) * 1e3 for n in ("time_network_s", "time_voting_s", "time_pnp_s"))
    t_zoom = (col("time_localize_s") + col("time_crop_s")) * 1e3  # 0 for whole frames
    total = float(np.mean(t_zoom + t_net + t_vote + t_pnp))
    return {
        "num_images": len({(r.scene_id, r.im_id) for r in recs}),
        "num_instances": len(recs),
        "num_failed": int(sum(not r.success for r in recs)),
        "add_s_recall": add_recall(add_e, diameters, ADD_RECALL_FRACTION),
        "proj2d_recall": proj2d_recall(p2d, PROJ2D_RECALL_PX),
        "deg5_cm5_recall": cm_degree_recall(rot, tr, *CM_DEG),
        "add_s_err_mm_mean": _stat(add_e, np.mean),
        "add_s_err_mm_median": _stat(add_e, np.median),
        "add_s_err_rel_mean": _stat(add_e / diameters, np.mean),
        "proj2d_err_px_mean": _stat(p2d, np.mean),
        "proj2d_err_px_median": _stat(p2d, np.median),
        "rot_err_deg_mean": _stat(rot, np.mean),
        "rot_err_deg_median": _stat(rot, np.median),
        "trans_err_mm_mean": _stat(tr, np.mean),
        "trans_err_mm_median": _stat(tr, np.median),
        "kp_err_px_mean": _stat(kp, np.mean),
        "kp_err_px_median": _stat(kp, np.median),
        "time_network_ms": float(np.mean(t_net)),
        "time_voting_ms": float(np.mean(t_vote)),
        "time_pnp_ms": float(np.mean(t_pnp)),
        "time_total_ms": total,
        "fps": 1e3 / total if total > 0 else None,
    }


def _mirror(recs: list[PoseRecord], diameters: np.ndarray) -> dict:
    """The planar mirror numbers (module docstring) over the records that have a mirror pose; none without one."""
    has = np.array([math.isfinite(r.mirror_err_deg) for r in recs], dtype=bool)
    if not has.any():
        return {}
    nearer = np.array([r.mirrored for r in recs], dtype=bool)[has]
    add_e = np.array([r.add_s_err_mm for r in recs], dtype=np.float64)[has]
    failed = ~(add_e < ADD_RECALL_FRACTION * diameters[has])
    return {
        "mirror_num": int(has.sum()),
        "mirror_fraction": float(nearer.mean()),
        "mirror_failures": int((nearer & failed).sum()),
    }


def _calibration(recs: list[PoseRecord]) -> dict:
    """The pose covariance's calibration over the records that have one (module docstring)."""
    d2 = np.array([r.pose_mahalanobis_sq for r in recs], dtype=np.float64)
    d2 = d2[np.isfinite(d2)]
    inside = {
        f"cov_within_{k}sigma": float(np.mean(d2 <= q)) if d2.size else None
        for k, q in enumerate(CHI2_6DOF_SIGMA, start=1)
    }
    return {"cov_num": int(d2.size), **inside, "cov_mahalanobis_sq_median": _stat(d2, np.median)}


def _box_numbers(recs: list[PoseRecord]) -> dict:
    """Pass 1 and the crop of one group (module docstring); box numbers over the records that had a box
    to find (``crop != "none"``: not the oracle's)."""
    boxed = [r for r in recs if r.crop != CROP_NONE]
    ious = np.array([r.box_iou for r in boxed], dtype=np.float64)
    judged = ious[np.isfinite(ious)]
    found = np.array([r.box_iou for r in boxed if r.box is not None], dtype=np.float64)
    found = found[np.isfinite(found)]
    return {
        "box_recall": float(np.mean(judged >= BOX_IOU_THRESHOLD)) if judged.size else None,
        "box_iou_mean": float(np.mean(found)) if found.size else None,
        "num_no_box": int(sum(r.box is None for r in boxed)),
        "num_tracked": int(sum(r.crop == BOX_TRACK for r in boxed)),
        "time_localize_ms": float(np.mean([r.time_localize_s for r in recs]) * 1e3),
        "time_crop_ms": float(np.mean([r.time_crop_s for r in recs]) * 1e3),
    }


def _null_reasons(m: dict) -> dict:
    """``{key: why}`` for every None of the group's numbers ``m``."""
    n, failed = m["num_instances"], m["num_failed"]
    no_box = int(m.get("num_no_box") or 0)
    reasons = {}
    for key, value in m.items():
        if value is not None:
            continue
        if key in _POSE_STATS:
            why = f"{failed} of {n} PnP failed" if not no_box else f"{failed} of {n} failed, {no_box} without a box"
            reasons[key] = f"{NO_ESTIMATE} ({why})" if failed == n else "no finite error among the successful estimates"
        elif key.startswith("kp_err_px") and no_box == n:
            reasons[key] = f"no keypoints: none of the {n} instances had a box (no_object)"
        elif key.startswith("kp_err_px"):
            reasons[key] = f"no finite keypoint error (the method gave non-finite keypoints on all {n} instances)"
        elif key.startswith("cov_"):
            reasons[key] = (
                "no estimate with a pose covariance (no keypoint covariances, no ok pose, the oracle, or only "
                "symmetric objects)"
            )
        elif key == "fps":
            reasons[key] = "no measured time (0 ms per image)"
        elif key.startswith("box_"):
            reasons[key] = (
                "no box to score: this method crops nothing (the oracle) or no instance has a ground-truth "
                "visible-mask box"
                if key == "box_recall"
                else "no box was found (or none could be scored against a ground-truth box)"
            )
        else:
            reasons[key] = "not defined for this group"
    return reasons


def summarize(
    records: Sequence[PoseRecord],
    objects: Mapping[int, ObjectInfo],
    methods: Sequence[str],
    pnp: Sequence[str],
    *,
    boxes: bool = False,
) -> dict:
    """``{method: {variant: {"overall": metrics, "per_object": {obj_id: metrics}}}}``.

    objects: ``{obj_id: ObjectInfo}`` of every record's object (its ``diameter_mm``).
    A (method, variant) without records has ``overall = None`` (everything was skipped).
    boxes: a zoom-in run's numbers too (module docstring).
    """
    out: dict = {}
    for m in methods:
        out[m] = {}
        for v in pnp:
            recs = [r for r in records if r.method == m and r.pnp == v]
            per_obj = {}
            for oid in sorted({r.obj_id for r in recs}):
                sub = [r for r in recs if r.obj_id == oid]
                per_obj[oid] = _metrics(sub, np.full(len(sub), objects[oid].diameter_mm), boxes)
            diam = np.array([objects[r.obj_id].diameter_mm for r in recs], dtype=np.float64)
            out[m][v] = {"overall": _metrics(recs, diam, boxes) if recs else None, "per_object": per_obj}
    return out
