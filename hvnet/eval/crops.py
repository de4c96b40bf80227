"""What the pass-2 networks of ``hvnet eval`` see: whole frames, or the zoom-in crop of a box.

A zoom-in model (a checkpoint whose ``zoom`` is ``{"size": S, "padding": p}``, docs issue 13)
runs in two passes: pass 1, the localiser (``model.localizer``), finds the object's box in
the whole frame; pass 2, the keypoint network, sees the S×S crop of that box
(:func:`hvnet.geometry.zoom.zoom_affine`, warped as training warps,
:func:`hvnet.data.augment.warp_image`), and its keypoints and covariances go back to the
frame (:func:`hvnet.geometry.zoom.invert_affine`, :func:`~hvnet.geometry.zoom.covariance_to_frame`),
where PnP runs with the frame's K and every metric is measured (2D errors in frame pixels).

The box of a frame (``crop``, configs/eval.yaml):

* ``"localizer"``: pass 1 on the frame alone — :class:`FrameLocalizer`: the frame resized
  with ``cv2.resize`` (``INTER_AREA``) to ``localizer.input_size``, normalised as the
  keypoint inputs, sigmoid → :func:`hvnet.pose.localize.localize_frame`.  No ground truth is
  read; the ground-truth box (the visible mask's, :func:`hvnet.geometry.zoom.box_from_mask`)
  only scores it afterwards (IoU).  No localisation → the frame's records say ``"no_object"``;
* ``"gt"``: the ground-truth visible mask's box — the *oracle-localisation ablation*, never
  the default, labelled as such (:data:`CROP_LABELS`) in every report;
* ``"none"``: the whole frame (a whole-frame model; today's behaviour);
* ``"auto"``: ``"localizer"`` for a zoom-in model, else ``"none"`` (:func:`resolve_crop`).

Tracking (``track``): a frame's box is the previous frame's estimated pose's projected model
points (:func:`tracked_box`, source :data:`BOX_TRACK`) while that estimate was ``ok``, else
the frame's own box as above (re-localisation).

Roll normalisation (the checkpoint's ``zoom`` has a ``roll_axis``, :mod:`hvnet.geometry.zoom`):
pass 2 runs first on the plain crop, then on the crop of the same box turned by that pass's pose
(the default PnP variant's), each turned pass's pose turning the next crop until the turn settles
(:func:`hvnet.geometry.zoom.settle_roll`, at most ``Zoom.roll_passes`` turned passes; a turned
pass without a pose keeps the result before it); a tracked frame's first crop is turned by the
previous estimate (it usually settles at once).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from hvnet.data.samples.augment import warp_image
from hvnet.eval.inputs import INPUT_NORMALIZED, method_input
from hvnet.geometry.zoom import (
    ROLL_PASSES,
    box_from_mask,
    box_iou,
    check_roll_passes,
    check_zoom_entry,
    crop_to_frame,
    derotation_deg,
    projected_box,
    zoom_affine,
)
from hvnet.pose.localize import Localization, localize_frame

__all__ = [
    "CROP_AUTO",
    "CROP_GT",
    "CROP_LOCALIZER",
    "CROP_NONE",
    "CROP_MODES",
    "CROP_LABELS",
    "BOX_TRACK",
    "BOX_IOU_THRESHOLD",
    "Zoom",
    "FrameView",
    "FrameLocalizer",
    "resolve_crop",
    "whole_frame_view",
    "crop_view",
    "no_box_view",
    "gt_box",
    "gt_view",
    "boxes_iou",
    "to_frame",
    "tracked_box",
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


@dataclass(frozen=True)
class Zoom:
    """A checkpoint's ``zoom`` entry: pass 2 sees ``size`` × ``size`` crops, side = max(w, h) · (1 + padding);
    ``roll_axis`` (3,) model-frame direction or None: roll normalisation (module docstring), with at
    most ``roll_passes`` turned passes."""

    size: int
    padding: float
    roll_axis: tuple | None = None
    roll_passes: int = ROLL_PASSES

    @classmethod
    def from_mapping(cls, zoom: Mapping | None) -> Zoom | None:
        """``{"size", "padding"[, "roll_axis", "roll_passes"]}`` (a checkpoint's ``zoom``, eval's
        ``roll_passes``) → Zoom; None → None; else ValueError naming ``zoom``."""
        if zoom is None or isinstance(zoom, Zoom):
            return zoom
        if not isinstance(zoom, Mapping):
            raise ValueError(f"zoom: expected {{'size': S, 'padding': p}} or None, got {zoom!r}")
        passes = check_roll_passes(zoom.get("roll_passes", ROLL_PASSES), "zoom.roll_passes")
        z = check_zoom_entry({k: v for k, v in zoom.items() if k != "roll_passes"}, "zoom")
        axis = z.get("roll_axis")
        return cls(z["size"], z["padding"], None if axis is None else tuple(axis), passes)

    def to_dict(self) -> dict:
        d = {"size": self.size, "padding": self.padding}
        if self.roll_axis is not None:
            d["roll_axis"] = list(self.roll_axis)
            d["roll_passes"] = self.roll_passes
        return d

    def derotation(self, R_m2c) -> float | None:
        """The roll θ (degrees) of the normalised crop for an object at ``R_m2c``; None: no roll
        normalisation, or no roll to read."""
        return None if self.roll_axis is None else derotation_deg(R_m2c, self.roll_axis)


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
    """What pass 2 sees of one frame.

    image: the network input (H', W', 3) uint8 — the crop, or the whole image — or None (no box).
    A: the (2, 3) frame → crop map (None: ``image`` is the frame).  box: (4,) frame px, the box
    cropped (None: none).  source: ``"none"`` | ``"gt"`` | ``"localizer"`` | :data:`BOX_TRACK`.
    gt_box: the ground-truth visible mask's box (scoring only), None when the mask is empty.
    iou: IoU(box, gt_box); 0 when there is no box, NaN when there is no ground-truth box (or
    no box is involved, ``source == "none"``).  score: the localiser's.  t_localize, t_crop:
    seconds.  reason: why there is no box.  theta_deg: the crop's camera roll (roll normalisation).
    """

    image: np.ndarray | None
    A: np.ndarray | None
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


def whole_frame_view(rgb) -> FrameView:
    """The whole image as pass 2's input (a whole-frame model)."""
    return FrameView(rgb, None, None, CROP_NONE)


def crop_view(
    rgb, box, zoom: Zoom, source: str, gt=None, score=None, t_localize: float = 0.0, K=None, theta_deg: float = 0.0
) -> FrameView:
    """The S×S zoom-in crop of ``box`` (frame px) out of ``rgb`` (module docstring), its camera rolled
    by ``theta_deg`` (needs the frame's ``K`` when not 0)."""
    t0 = time.perf_counter()
    A = zoom_affine(box, zoom.size, zoom.padding, K, theta_deg)
    image = warp_image(rgb, A, (zoom.size, zoom.size))
    dt = time.perf_counter() - t0
    box = np.asarray(box, dtype=np.float64)
    return FrameView(image, A, box, source, gt, boxes_iou(box, gt), score, t_localize, dt, "", float(theta_deg))


def no_box_view(source: str, gt, reason: str, t_localize: float = 0.0) -> FrameView:
    """A frame without a box: its crop methods' records say ``"no_object"`` (``reason``)."""
    return FrameView(None, None, None, source, gt, boxes_iou(None, gt), None, t_localize, 0.0, reason)


def gt_view(sample, zoom: Zoom | None) -> FrameView:
    """``crop=gt``: the crop of the ground-truth visible mask's box (the oracle-localisation ablation);
    zoom None: the box alone, no crop (for methods that crop themselves, zoom-in exports)."""
    gt = gt_box(sample)
    if gt is None:
        return no_box_view(CROP_GT, None, "the ground-truth visible mask is empty (crop=gt has no box)")
    if zoom is None:
        return FrameView(None, None, gt, CROP_GT, gt, boxes_iou(gt, gt))
    return crop_view(sample.rgb, gt, zoom, CROP_GT, gt)


class FrameLocalizer:
    """Pass 1 of the torch methods: the primary checkpoint's localiser on whole frames.

    module: a :class:`hvnet.models.localizer.Localizer` (``input_size`` (h, w); ``forward`` →
    ``{"loc_logits": (B, 1, h, w)}``).  normalize: the checkpoint's ``{"mean", "std"}``
    (None: ImageNet's).  Calling it on frames of one size gives, per frame,
    ``(Localization | None, seconds)`` (the batch's time shared evenly): resize
    (``INTER_AREA``), normalise, forward, sigmoid, :func:`hvnet.pose.localize.localize_frame`.
    """

    def __init__(self, module, normalize: Mapping | None = None, device="cpu"):
        size = getattr(module, "input_size", None)
        if not isinstance(module, torch.nn.Module) or size is None or len(size) != 2:
            raise ValueError(
                f"localizer: expected a torch module with input_size (h, w) (hvnet.models.localizer.Localizer), "
                f"got {type(module).__name__}"
            )
        self.module = module
        self.size = (int(size[0]), int(size[1]))
        self.normalize = normalize
        self.device = torch.device(device)
        self.sync = self.device.type == "cuda"

    def __call__(self, rgbs: Sequence[np.ndarray]) -> list[tuple[Localization | None, float]]:
        if not rgbs:
            return []
        if self.sync:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        h, w = self.size
        small = [cv2.resize(np.ascontiguousarray(r), (w, h), interpolation=cv2.INTER_AREA) for r in rgbs]
        x = method_input(small, INPUT_NORMALIZED, self.normalize, self.device)
        with torch.inference_mode():
            prob = torch.sigmoid(self.module(x)["loc_logits"][:, 0].float()).cpu().numpy()
        locs = [localize_frame(p, r.shape[:2]) for p, r in zip(prob, rgbs, strict=True)]
        if self.sync:
            torch.cuda.synchronize()
        dt = (time.perf_counter() - t0) / len(rgbs)
        return [(loc, dt) for loc in locs]


def to_frame(keypoints, covariance, A) -> tuple[np.ndarray, np.ndarray]:
    """Crop keypoints (K, 2) px and covariances (K, 2, 2) px² → the frame's, through the inverse of ``A``
    (frame → crop); ``A`` None: unchanged."""
    kp = np.asarray(keypoints, dtype=np.float64)
    cov = np.asarray(covariance, dtype=np.float64)
    if A is None:
        return kp, cov
    return crop_to_frame(kp, cov, A)


def tracked_box(points, K, R_m2c, t_m2c, frame_size) -> np.ndarray | None:
    """Tracking: the box of model points (N, 3) mm projected with the previous estimate (R, t),
    clipped to the (H, W) frame (as a visible-mask box is), or None when any point is behind the
    camera or the box misses the frame."""
    box = projected_box(points, K, R_m2c, t_m2c)
    if box is None:
        return None
    H, W = (int(v) for v in frame_size)
    x0, y0 = max(box[0], 0.0), max(box[1], 0.0)
    x1, y1 = min(box[2], W - 1.0), min(box[3], H - 1.0)
    if x1 < x0 or y1 < y0:
        return None
    return np.array([x0, y0, x1, y1])
