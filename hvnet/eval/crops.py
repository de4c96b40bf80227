"""How ``hvnet eval`` names where a zoom-in model's box came from, and the record of that box.

Every method runs through the one inference pipeline (:class:`hvnet.runtime.PoseEstimator`; torch models
through :mod:`hvnet.eval.torch_backend`), which localises, crops, maps keypoints back to the frame, solves,
settles the roll and tracks; nothing here crops or localises.  What eval adds is the choice of box and its
scoring:

* ``crop="localizer"``: the pipeline's own pass 1 on the frame alone.  No ground truth is read; the
  ground-truth box (the visible mask's, :func:`hvnet.geometry.zoom.box_from_mask`) only scores it
  afterwards (IoU, the localiser's box recall).  No localisation → the frame's records say ``"no_object"``;
* ``crop="gt"``: the ground-truth visible mask's box, given to the pipeline — the *oracle-localisation
  ablation*, never the default, labelled as such (:data:`CROP_LABELS`) in every report;
* ``crop="none"``: the whole frame (a whole-frame model);
* ``crop="auto"``: ``"localizer"`` for a zoom-in model, else ``"none"`` (:func:`resolve_crop`).

Tracking (``track``): the runtime's :class:`~hvnet.runtime.Tracker` — a frame's box is the previous
estimate's projected tracking points (source :data:`BOX_TRACK`) while that estimate was ``ok``, else the
frame's own box as above.  Roll normalisation (the checkpoint's ``zoom`` has a ``roll_axis``) is the
pipeline's turned passes (:func:`hvnet.geometry.zoom.settle_roll`, at most ``Zoom.roll_passes``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hvnet.geometry.zoom import ROLL_PASSES, Zoom, box_from_mask, box_iou, check_roll_passes

__all__ = [
    "CROP_AUTO",
    "CROP_GT",
    "CROP_LOCALIZER",
    "CROP_NONE",
    "CROP_MODES",
    "CROP_LABELS",
    "BOX_TRACK",
    "BOX_IOU_THRESHOLD",
    "zoom_plan",
    "zoom_report",
    "FrameView",
    "resolve_crop",
    "no_box_view",
    "gt_box",
    "boxes_iou",
]

CROP_AUTO, CROP_GT, CROP_LOCALIZER, CROP_NONE = "auto", "gt", "localizer", "none"
#: The values of ``crop`` (configs/eval.yaml).
CROP_MODES = (CROP_AUTO, CROP_GT, CROP_LOCALIZER, CROP_NONE)
#: How the reports name each (resolved) crop mode.
CROP_LABELS = {
    CROP_NONE: "whole frames",
    CROP_LOCALIZER: "zoom-in crops of the localiser's box (pass 1 → pass 2, the deployed pipeline)",
    CROP_GT: (
        "zoom-in crops of the ground-truth visible-mask box (the oracle-localisation ablation, "
        "not the deployed pipeline)"
    ),
}
#: The box source of a tracked frame: the previous estimate's projected model points.
BOX_TRACK = "track"
#: A box counts as found (the localiser's box recall) when its IoU with the ground truth's is at least this.
BOX_IOU_THRESHOLD = 0.5


def zoom_plan(zoom) -> tuple[Zoom | None, int]:
    """A run's zoom — a checkpoint's ``zoom`` entry, optionally with eval's ``roll_passes`` — as THE zoom type
    (:class:`hvnet.geometry.zoom.Zoom`) and the most turned passes; None → (None, :data:`ROLL_PASSES`); else
    ValueError naming ``zoom`` and the field."""
    if zoom is None or isinstance(zoom, Zoom):
        return zoom, ROLL_PASSES
    if not isinstance(zoom, Mapping):
        raise ValueError(f"zoom: expected {{'size': S, 'padding': p}} or None, got {zoom!r}")
    passes = check_roll_passes(zoom.get("roll_passes", ROLL_PASSES), "zoom.roll_passes")
    return Zoom.from_entry({k: v for k, v in zoom.items() if k != "roll_passes"}, "zoom"), passes


def zoom_report(zoom: Zoom | None, roll_passes: int) -> dict | None:
    """eval_info.json's ``zoom``: the entry, with ``roll_passes`` when the roll is normalised."""
    if zoom is None:
        return None
    return zoom.entry() | ({} if zoom.roll_axis is None else {"roll_passes": int(roll_passes)})


def resolve_crop(crop: str, *, zoomed: bool, has_localizer: bool, needs_localizer: bool) -> str:
    """The crop mode a run uses (module docstring); ValueError naming ``crop`` when it cannot.

    zoomed: the evaluated methods are zoom-in models.  has_localizer: a pass-1 network is
    there for the torch methods; needs_localizer: some torch method needs it (for
    ``"localizer"``; an exported file localises itself)."""
    if crop not in CROP_MODES:
        raise ValueError(f"crop: expected one of {list(CROP_MODES)}, got {crop!r}")
    mode = (CROP_LOCALIZER if zoomed else CROP_NONE) if crop == CROP_AUTO else crop
    if mode == CROP_NONE and zoomed:
        raise ValueError(
            "crop: 'none' (whole frames) cannot feed a zoom-in model, which sees S×S crops only; "
            "use crop=localizer (the deployed pipeline) or crop=gt (the oracle-localisation ablation)"
        )
    if mode != CROP_NONE and not zoomed:
        raise ValueError(
            f"crop: {mode!r} needs a zoom-in model (a checkpoint whose 'zoom' is set, or a zoom-in export); "
            "these methods see whole frames (crop=none / auto)"
        )
    if mode == CROP_LOCALIZER and needs_localizer and not has_localizer:
        raise ValueError(
            "crop: 'localizer' needs the checkpoint's localiser (model.localizer), which this one lacks; "
            "crop=gt evaluates with the ground-truth box instead (the oracle-localisation ablation)"
        )
    return mode


@dataclass
class FrameView:
    """The box one method's pipeline used on one frame (the records' ``crop`` / ``box`` / ``box_iou`` columns).

    box: (4,) frame px, the box cropped (None: none).  source: ``"none"`` | ``"gt"`` | ``"localizer"`` |
    :data:`BOX_TRACK`.  gt_box: the ground-truth visible mask's box (scoring only), None when the mask is
    empty.  iou: IoU(box, gt_box); 0 when there is no box, NaN when there is no ground-truth box.  score: the
    localiser's.  t_localize (pass 1; 0 when the box was given or tracked), t_crop: seconds.  reason: why there
    is no box.  theta_deg: the crop's camera roll (roll normalisation).
    """

    box: np.ndarray | None
    source: str
    gt_box: np.ndarray | None = None
    iou: float = math.nan
    score: float | None = None
    t_localize: float = 0.0
    t_crop: float = 0.0
    reason: str = ""
    theta_deg: float = 0.0


def gt_box(sample) -> np.ndarray | None:
    """The box (4,) of a sample's visible mask, or None when it is empty."""
    return box_from_mask(sample.mask)


def boxes_iou(box, gt) -> float:
    """IoU of ``box`` with the ground truth's: 0 when ``box`` is None, NaN when ``gt`` is None."""
    if gt is None:
        return math.nan
    return 0.0 if box is None else box_iou(box, gt)


def no_box_view(source: str, gt, reason: str, t_localize: float = 0.0) -> FrameView:
    """A frame without a box: its crop methods' records say ``"no_object"`` (``reason``)."""
    return FrameView(None, source, gt, boxes_iou(None, gt), None, t_localize, 0.0, reason)
