"""The evaluation loop of ``hvnet eval``: every method on every sample, every PnP variant.

:func:`evaluate_models` runs every model of a mapping (e.g. ``{"hvnet": HVNet,
"pvnet": PVNet}``; ``"oracle"`` = the ground-truth 2D keypoints) on every sample
of a :class:`~hvnet.data.io.records.SampleSource` and solves each image's pose with
every PnP variant of :data:`hvnet.pose.PNP_VARIANTS`.  Conventions:
docs/ARCHITECTURE.md §1 (mm, ``X_cam = R_m2c X_model + t_m2c``, OpenCV camera,
pixels (x, y)).

Per instance and method (one :class:`~hvnet.eval.records.PoseRecord` per PnP variant)
--------------------------------------------------------------------------------------
* every method runs through THE inference pipeline, the onboard runtime's
  :class:`hvnet.runtime.PoseEstimator` (docs/ARCHITECTURE.md §2.3): an exported file through its
  own, a torch model through :func:`hvnet.eval.torch_backend.torch_pipeline` (the same pipeline,
  the networks in torch), configured with the first PnP variant, which steers roll settling and
  tracking as the runtime's ``pnp`` does; a batch's frames go through it together
  (:meth:`~hvnet.runtime.PoseEstimator.estimate_batch`).  What the pipeline gives — keypoints and
  covariances in the frame's pixels, the box, the mask's pixel count — is what is scored;
* a whole-frame model sees the whole image (``input_size=None``) or a crop of ``input_size``
  centred on the object's visible mask (ground-truth localisation, as training validation crops;
  ``K`` shifted accordingly, the pose unchanged); each torch method gets the input kind it
  declares (:mod:`hvnet.eval.inputs`: normalised floats, or the uint8 bytes);
* a zoom-in model (``zoom`` set, :mod:`hvnet.eval.crops`) runs on the whole frame in two passes:
  ``crop="localizer"``: the pipeline's own pass 1, no ground truth read (the torch methods share
  the primary checkpoint's localiser, so they see the same box); ``crop="gt"``: the ground-truth
  visible mask's box is given, the oracle-localisation ablation.  PnP and every error use the
  frame's K and pixels.  No box → the method's record is ``no_object`` (a miss in the recalls).
  The oracle needs no box.  Roll normalisation (the zoom's ``roll_axis``) is the pipeline's
  turned passes, at most ``roll_passes``; ``recentre_passes`` ≥ 1: the pipeline's recentre passes (pass 2
  again on the crop of the box its pose projects, :meth:`hvnet.runtime.PoseEstimator.configure`), for every
  zoom-in method, exports included (the box scored for the localiser stays the first crop's);
* ``track=True`` adds a tracking pass (:attr:`EvalResult.tracking`): the frames in order, each
  method's :class:`hvnet.runtime.Tracker` per scene and object — the box of its own previous
  estimate (the first variant's pose) while that was ``ok``, else the frame's box as above;
* keypoints → pose through the one policy of the torch and the onboard side,
  :func:`hvnet.pose.keypoints_to_pose` with the variant's :class:`~hvnet.pose.PnPSpec`:
  ``no_object`` when the model's mask (where it gives one) has fewer than
  :data:`hvnet.pose.MIN_MASK_PIXELS` object pixels (:func:`hvnet.pose.count_mask_pixels`
  at the model's voting ``mask_threshold``, as the onboard runtime counts), then
  the keypoints whose ``valid`` flag is set (fewer than 4: status
  ``too_few_keypoints``); ``"weighted"`` uses the voting covariances (Mahalanobis
  reprojection error, PVNet §3.2) with eigenvalues floored at
  :data:`hvnet.pose.COVARIANCE_FLOOR_PX2`; ``"weighted_mask"`` then fits that pose to the keypoints and the
  network's mask of the crop together (:mod:`hvnet.geometry.maskfit`: the pipeline's
  :attr:`~hvnet.runtime.PoseResult.mask_evidence`; the oracle, with no network mask, keeps the weighted pose);
  a solver error or failure is ``pnp_failed`` with the reason in the record's ``message``;
* errors against the ground truth: ADD(-S) in mm (ADD-S for symmetric objects),
  2D projection error in px, rotation error in degrees, translation error in mm,
  the mean keypoint pixel error (all K keypoints, against the projected
  ground-truth keypoints of the *model's* ``keypoints_3d``), and the timings of
  the network, the voting and the PnP.  A failed PnP has status ≠ ``"ok"`` and
  infinite errors.

Images or objects that cannot be evaluated (a reader error, an object missing
from ``objects``, keypoints behind the camera, …) are counted and listed in
:attr:`EvalResult.skipped`, never fatal.  The summary is :func:`hvnet.eval.summary.summarize`'s,
the HVNet paper's sequence tables :func:`hvnet.eval.sequence.sequence_tables`' (for the
tracking pass too).

Timings are the pipeline's (:class:`~hvnet.runtime.PoseResult` ``timings``): network (its
preprocessing included) and voting per frame, the batch's shared evenly (a torch model's network
time ends with its last direct child module: :class:`~hvnet.eval.torch_backend.TorchBackend`);
zoom-in runs add pass 1 (``time_localize_s``; 0 when the box was given or tracked) and the crop
(``time_crop_s``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from hvnet.common.checks import check_int
from hvnet.data.samples.augment import augment_sample
from hvnet.eval.crops import (
    BOX_IOU_THRESHOLD,
    BOX_TRACK,
    CROP_AUTO,
    CROP_GT,
    CROP_LABELS,
    CROP_LOCALIZER,
    CROP_NONE,
    FrameView,
    boxes_iou,
    gt_box,
    no_box_view,
    resolve_crop,
    zoom_plan,
    zoom_report,
)
from hvnet.eval.inputs import INPUT_FRAME, input_kind
from hvnet.eval.metrics import (
    ModelPointIndex,
    add,
    pose_mahalanobis_sq,
    proj2d,
    rotation_error_deg,
    translation_error,
)
from hvnet.eval.records import ORACLE, EvalResult, PoseRecord
from hvnet.eval.sequence import find_sequence, sequence_tables
from hvnet.eval.summary import summarize
from hvnet.eval.torch_backend import torch_pipeline
from hvnet.geometry import project
from hvnet.geometry.camera_model import Camera
from hvnet.geometry.maskfit import MaskEvidence
from hvnet.geometry.pnp import is_coplanar, planar_mirror_pose
from hvnet.geometry.zoom import RECENTRE_PASSES, Zoom, check_recentre_passes
from hvnet.pose import (
    MIN_MASK_PIXELS,
    PNP_VARIANTS,
    ObjectInfo,
    keypoints_to_pose,
    pnp_spec,
)
from hvnet.pose.object import track_points_3d
from hvnet.runtime import Tracker
from hvnet.runtime.tracking import RELOCALIZE_EVERY, TRACK_MIN_IOU

__all__ = ["DEFAULT_PNP", "evaluate_models", "mesh_track_points"]

log = logging.getLogger(__name__)

#: The PnP variants of :func:`evaluate_models` when none are given (configs/eval.yaml ``pnp``).
DEFAULT_PNP = ("epnp", "epnp_refine", "weighted")


# ----------------------------------------------------------------------------- arguments


@dataclass(frozen=True)
class _Object:
    """One evaluated object and its ADD-S index (symmetric objects only)."""

    info: ObjectInfo
    index: ModelPointIndex | None


def _has_mirror(kp3d: np.ndarray) -> bool:
    """Whether keypoints have a planar mirror pose (:func:`~hvnet.geometry.pnp.planar_mirror_pose`): 4+, coplanar."""
    if len(kp3d) < 4:
        return False
    try:
        return is_coplanar(kp3d)
    except ValueError:  # collinear keypoints: no plane, no mirror
        return False


def mesh_track_points(source, obj_id: int) -> np.ndarray | None:
    """The tracking and mask-fit points an export of the object writes (:func:`hvnet.pose.object.track_points_3d`
    of its mesh's vertices, ``models/`` of a BOP source or a LINEMOD folder's mesh), for the torch methods to run
    what the file runs; None when the source has no mesh (they fall back on the metrics' model points)."""
    mesh = getattr(source, "mesh", None)
    if mesh is None:
        return None
    try:
        verts = mesh(obj_id).vertices if hasattr(source, "models_info") else mesh().vertices
    except (FileNotFoundError, ValueError, TypeError):
        return None
    return track_points_3d(verts)


def _check_objects(objects) -> dict[int, _Object]:
    if not isinstance(objects, Mapping) or not objects:
        raise ValueError("objects: expected a non-empty mapping obj_id -> hvnet.pose.ObjectInfo")
    out = {}
    for oid, o in objects.items():
        if not isinstance(o, ObjectInfo):
            raise ValueError(
                f"objects[{oid}]: expected an hvnet.pose.ObjectInfo (obj_id, name, diameter_mm, "
                f"symmetric, keypoints_3d, model_points), got {type(o).__name__}"
            )
        if o.model_points is None:
            raise ValueError(
                f"objects[{oid}].model_points: required (N, 3) mm for ADD(-S); ObjectInfo.with_model_points adds them"
            )
        if o.obj_id != int(oid):
            raise ValueError(f"objects[{oid}].obj_id: is {o.obj_id}, expected the key {oid}")
        out[int(oid)] = _Object(o, ModelPointIndex(o.model_points) if o.symmetric else None)
    return out


def _check_pnp(pnp) -> list[str]:
    names = [pnp] if isinstance(pnp, str) else list(pnp)
    if not names:
        raise ValueError(f"pnp: expected at least one of {sorted(PNP_VARIANTS)}")
    bad = [p for p in names if p not in PNP_VARIANTS]
    if bad:
        raise ValueError(f"pnp: unknown variant(s) {bad}; choose from {sorted(PNP_VARIANTS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"pnp: repeated variant in {names}")
    return names


def _check_models(models) -> None:
    if not isinstance(models, Mapping) or not models:
        raise ValueError("models: expected a non-empty mapping name -> model (or 'oracle')")
    for name, m in models.items():
        if not (isinstance(m, torch.nn.Module) or (isinstance(m, str) and m == ORACLE)):
            raise ValueError(f"models[{name!r}]: expected a torch.nn.Module or {ORACLE!r}, got {type(m).__name__}")
        if isinstance(m, torch.nn.Module):
            input_kind(m)


def _check_input_size(input_size) -> tuple[int, int] | None:
    if input_size is None:
        return None
    size = (int(input_size[0]), int(input_size[1]))
    if min(size) <= 0:
        raise ValueError(f"input_size: expected positive (H, W), got {size}")
    return size


def _check_indices(indices, n_total: int) -> list[int]:
    idx = list(range(n_total)) if indices is None else [int(i) for i in indices]
    bad = [i for i in idx if not 0 <= i < n_total]
    if bad:
        raise ValueError(f"indices: {bad[:5]} out of range for a source of {n_total} samples")
    return idx


def _example_indices(idx: list[int], num_examples: int) -> set[int]:
    """The sample indices kept for overlays: ``num_examples`` evenly spread."""
    if num_examples <= 0 or not idx:
        return set()
    return {idx[k] for k in np.unique(np.linspace(0, len(idx) - 1, num_examples).round().astype(int)).tolist()}


@dataclass(frozen=True)
class _Plan:
    """How the run's methods see the frames (:mod:`hvnet.eval.crops`)."""

    mode: str  # the resolved crop mode
    zoom: Zoom | None  # the torch methods' zoom-in (None: whole frames)
    roll_passes: int  # a roll-normalised zoom's most turned passes
    localizer: torch.nn.Module | None  # pass 1 of the torch methods (crop="localizer")
    track: bool
    crops: bool = False  # input_size: GT-centred crops, whose K's principal point may lie outside them
    recentre_passes: int = RECENTRE_PASSES  # the zoom-in pipeline's recentre passes


def _check_plan(models, crop, zoom, localizer, input_size, track, recentre_passes=RECENTRE_PASSES) -> _Plan:
    """The run's crop plan, or ValueError naming the argument that makes it impossible.

    Zoom-in torch methods (``zoom`` set) and zoom-in exports (input kind ``"frame"``) may be
    mixed; a whole-frame method (``zoom`` None with torch methods, or a method whose own
    ``zoom`` attribute is None) may not join them: it would need other inputs."""
    zoom, roll_passes = zoom_plan(zoom)
    nets = {n: m for n, m in models.items() if not isinstance(m, str)}
    frame = [n for n, m in nets.items() if input_kind(m) == INPUT_FRAME]
    croppers = [n for n in nets if n not in frame]
    zoomed = zoom is not None or bool(frame)
    if zoomed and zoom is None and croppers:
        raise ValueError(
            f"models: {frame} are zoom-in exports but {croppers} are whole-frame models (zoom=None); "
            "evaluate them in separate runs"
        )
    whole = [n for n in croppers if zoomed and getattr(nets[n], "zoom", zoom) is None]
    if whole:
        raise ValueError(f"models: {whole} are whole-frame exports in a zoom-in run; evaluate them in a separate run")
    if localizer is not None and not isinstance(localizer, torch.nn.Module):
        raise ValueError(f"localizer: expected a torch module (the checkpoint's model.localizer), got {localizer!r}")
    mode = resolve_crop(
        str(crop) if crop is not None else CROP_AUTO,
        zoomed=zoomed,
        has_localizer=localizer is not None,
        needs_localizer=bool(croppers),
    )
    if zoomed and input_size is not None:
        raise ValueError(
            f"input_size: {list(input_size)} is for whole-frame models (GT-centred crops); a zoom-in model "
            "sees its own S×S crops (leave input_size null)"
        )
    if track and mode == CROP_NONE:
        raise ValueError("track: tracking moves a zoom-in model's box; these methods see whole frames (crop=none)")
    loc = localizer if mode == CROP_LOCALIZER and croppers else None
    recentre = check_recentre_passes(recentre_passes, "recentre_passes")
    return _Plan(mode, zoom, roll_passes, loc, bool(track), crops=input_size is not None, recentre_passes=recentre)


# ----------------------------------------------------------------------------- network


def _sample_ids(sample, index: int) -> tuple[int, int, int]:
    meta = getattr(sample, "meta", None) or {}
    return int(meta.get("scene_id", 0)), int(meta.get("im_id", index)), int(meta.get("gt_index", 0))


_FAILED_ERRORS = {
    "add_s_err_mm": math.inf,
    "proj2d_err_px": math.inf,
    "rot_err_deg": math.inf,
    "trans_err_mm": math.inf,
}


def _pose_errors(obj: _Object, R, t, R_gt, t_gt, K, mirror=None) -> dict:
    """The record's error fields; ``mirror``: the ground truth's planar mirror pose ``(R, t)``, or None."""
    if R is None:
        return dict(_FAILED_ERRORS)
    pts = obj.info.model_points
    e = obj.index.adds(R, t, R_gt, t_gt) if obj.index is not None else add(R, t, R_gt, t_gt, pts)
    return {
        "add_s_err_mm": float(e),
        "proj2d_err_px": proj2d(R, t, R_gt, t_gt, pts, K),
        "rot_err_deg": rotation_error_deg(R, R_gt),
        "trans_err_mm": translation_error(t, t_gt),
        "mirror_err_deg": math.nan if mirror is None else rotation_error_deg(R, mirror[0]),
    }


def _describe_source(source) -> dict:
    """The dataset facts of eval_info.json: type, root, name (a BOP folder's name; ``lm`` for the
    LINEMOD layout, its object in ``obj_name``), split, sample count."""
    root = getattr(source, "root", None)
    d = {
        "type": type(source).__name__,
        "root": None if root is None else str(root),
        "name": None if root is None else Path(str(root)).resolve().name,
        "split": getattr(source, "split", None),
        "num_samples": len(source),
    }
    if getattr(source, "obj_name", None):
        d["name"], d["obj_name"] = "lm", str(source.obj_name)
    return d


# ----------------------------------------------------------------------------- one run


@dataclass
class _Keypoints:
    """One method's keypoints of one instance in frame pixels (the oracle's: the ground truth's)."""

    kp2d: np.ndarray  # (K, 2) px
    cov: np.ndarray  # (K, 2, 2) px²
    conf: np.ndarray  # (K,)
    valid: np.ndarray  # (K,) bool
    t_net: float
    t_vote: float
    mask_pixels: int | None = None  # the model's object pixels (None: it gives no mask)
    view: FrameView | None = None  # the box it saw (None: whole frames, the oracle)
    no_object: str | None = None  # why there was no box (the records say "no_object")
    cal_cov: np.ndarray | None = None  # (K, 2, 2) px²: the model's calibrated covariances (None: no calibration)
    mask: MaskEvidence | None = None  # the network's mask as a mask-fitting PnP reads it (None: none)


def _steering_pnp(variants, calibrated: bool, surface: bool, coplanar: bool) -> str:
    """The PnP variant a torch method's pipeline is configured with: the first of ``variants`` it can run (a
    ``calibrated`` one needs the model's calibration, a mask-fitting one the object's ``surface`` points — a
    zoom-in run with model points — and, if one-sided, ``coplanar`` keypoints), else ``"ransac"``."""

    def runs(spec) -> bool:
        fits = surface and (coplanar or not spec.needs_coplanar)
        return (calibrated or not spec.calibrated) and (fits or not spec.uses_mask)

    return next((v for v in variants if runs(pnp_spec(v))), "ransac")


class _Run:
    """The state of one :func:`evaluate_models` call: its arguments, pipelines, records, skips and examples."""

    def __init__(
        self, models, objs, variants, device, normalize, examples_at, progress, total, plan: _Plan, tracker_settings
    ):
        self.models, self.objs, self.variants = models, objs, variants
        self.device = device
        self.normalize, self.examples_at = normalize, examples_at
        self.plan = plan
        self.nets = {n: m for n, m in models.items() if not isinstance(m, str)}
        self.records: list[PoseRecord] = []
        self.track_records: list[PoseRecord] = []
        self.pipes: dict[tuple[str, int], object] = {}
        self.trackers: dict[tuple, Tracker] = {}
        self.tracker_settings: dict = dict(tracker_settings)  # Tracker's min_iou / relocalize_every
        self.restore: list[tuple] = []  # (estimator, attribute, value) of the exports' settings this run changed
        # the localiser's view of every frame (crop="localizer"): the first torch method's pass 1
        self.pass1: list[FrameView] = []
        self.pass1_method = next((n for n, m in self.nets.items() if not _is_export(m)), None)
        self.skipped: list[dict] = []
        self.examples: list[dict] = []
        self._kp3d: dict[tuple[str, int], np.ndarray] = {}
        self._planar: dict[int, bool] = {}  # id of a keypoint set in _kp3d → whether its pose has a planar mirror
        self.mesh_points: dict[int, np.ndarray | None] = {}  # obj_id → the torch pipelines' tracking points
        self.bar = tqdm(total=total, desc="hvnet eval", unit="img", disable=not progress)

    def skip(self, i, where, reason, method=None) -> None:
        self.skipped.append({"index": int(i), "source": where, "method": method, "reason": reason})
        log.warning("eval: skipping sample %d (%s)%s: %s", i, where, f" for {method}" if method else "", reason)

    def keypoints_3d(self, name: str, obj_id: int) -> np.ndarray:
        """A method's 3D keypoints: its own ``keypoints_3d`` buffer, else the object's."""
        key = (name, obj_id)
        if key not in self._kp3d:
            buf = getattr(self.nets.get(name), "keypoints_3d", None)
            self._kp3d[key] = (
                buf.detach().cpu().double().numpy() if buf is not None else self.objs[obj_id].info.keypoints_3d
            )
        return self._kp3d[key]

    def mirror(self, s, kp3d: np.ndarray, obj: _Object, cache: dict) -> tuple | None:
        """Sample ``s``'s planar mirror pose for keypoints ``kp3d`` (:func:`~hvnet.geometry.pnp.planar_mirror_pose`),
        once per keypoint set and sample (``cache``); None for a symmetric object or keypoints that are not coplanar."""
        key = id(kp3d)
        if key not in self._planar:
            self._planar[key] = not obj.info.symmetric and _has_mirror(kp3d)
        if not self._planar[key]:
            return None
        if key not in cache:
            cache[key] = planar_mirror_pose(s.R_m2c, s.t_m2c, kp3d, s.K)
        return cache[key]

    # -- the one pipeline of every method
    def pipeline(self, name: str, obj_id: int):
        """Method ``name``'s :class:`hvnet.runtime.PoseEstimator` for object ``obj_id``: an exported file's own,
        or the onboard pipeline on the torch model (:func:`hvnet.eval.torch_backend.torch_pipeline`: the run's
        zoom and localiser, the first PnP variant steering roll settling and tracking).  With ``input_size``
        crops the pipeline takes each crop's K as it is (``check_principal_point`` off: a GT-centred crop keeps
        the frame's principal point, which may lie outside the crop).  An export's own estimator takes the run's
        ``recentre_passes`` for the run (restored after it)."""
        key = (name, obj_id)
        if key not in self.pipes:
            m = self.nets[name]
            if _is_export(m):
                self.pipes[key] = m.estimator
                run_settings = {"check_principal_point": False} if self.plan.crops else {}
                if self.plan.mode != CROP_NONE and hasattr(m.estimator, "recentre_passes"):  # a PoseEstimator's
                    run_settings["recentre_passes"] = self.plan.recentre_passes
                for attr, value in run_settings.items():  # for this run only: evaluate_models restores them
                    self.restore.append((m.estimator, attr, getattr(m.estimator, attr)))
                    setattr(m.estimator, attr, value)
            else:
                z = self.plan.zoom
                self.pipes[key] = torch_pipeline(
                    m,
                    self.objs[obj_id].info,
                    keypoints_3d=self.keypoints_3d(name, obj_id),
                    zoom=z,
                    localizer=self.plan.localizer,
                    normalize=self.normalize,
                    device=self.device,
                    pnp=_steering_pnp(
                        self.variants,
                        getattr(m, "keypoint_sigma_px", None) is not None,
                        z is not None and self.objs[obj_id].info.model_points is not None,
                        _has_mirror(self.keypoints_3d(name, obj_id)),
                    ),
                    min_mask_pixels=MIN_MASK_PIXELS,
                    track_points=self.mesh_points.get(obj_id),
                    roll_passes=self.plan.roll_passes,
                    recentre_passes=self.plan.recentre_passes,
                    check_principal_point=not self.plan.crops,
                )
        return self.pipes[key]

    def no_object(self, name: str, s, view: FrameView | None, reason: str, t_net=0.0, t_vote=0.0) -> _Keypoints:
        n = len(self.keypoints_3d(name, s.obj_id))
        nan = np.full((n, 2), np.nan)
        return _Keypoints(
            nan, np.full((n, 2, 2), np.nan), np.zeros(n), np.zeros(n, bool), t_net, t_vote, None, view, reason
        )

    def keypoints_of(self, name: str, s, r, gt) -> _Keypoints:
        """A pipeline's :class:`~hvnet.runtime.PoseResult` as the records' keypoints (frame pixels) and box."""
        tm = dict(r.timings or {})
        ms = lambda *keys: sum(float(tm.get(k) or 0.0) for k in keys) / 1e3  # noqa: E731
        t_net, t_vote = ms("preprocess", "network"), ms("voting")
        view = None
        if self.plan.mode != CROP_NONE:
            box = None if r.box is None else np.asarray(r.box, dtype=np.float64)
            source = _BOX_SOURCE_MODES.get(r.box_source, self.plan.mode)
            view = FrameView(
                box,
                source,
                gt,
                boxes_iou(box, gt),
                (r.extra or {}).get("localizer_score"),
                ms("localize") if source == CROP_LOCALIZER else 0.0,
                ms("crop"),
                "" if box is not None else r.message,
                float((r.extra or {}).get("roll_deg", 0.0)),
            )
            if box is None:
                return self.no_object(name, s, view, r.message or "the localiser found no object", t_net, t_vote)
        n = len(self.keypoints_3d(name, s.obj_id))
        cov = r.covariances if r.covariances is not None else np.full((n, 2, 2), np.nan)
        valid = r.valid if r.valid is not None else np.ones(n, dtype=bool)
        cal = getattr(r, "calibrated_covariances", None)
        return _Keypoints(
            np.asarray(r.keypoints, np.float64),
            np.asarray(cov, np.float64),
            np.asarray(r.confidences, np.float64),
            np.asarray(valid, bool),
            t_net,
            t_vote,
            None if r.mask_pixels is None else int(r.mask_pixels),
            view,
            cal_cov=None if cal is None else np.asarray(cal, np.float64),
            mask=getattr(r, "mask_evidence", None),
        )

    def run_method(self, name, batch, gts) -> list[_Keypoints | None]:
        """Method ``name`` through its pipeline on a batch's frames (crop=gt: given the ground-truth boxes; a frame
        without one is ``no_object``); None for a frame whose estimate failed (skipped for this method)."""
        out: list[_Keypoints | None] = [None] * len(batch)
        by_obj: dict[int, list[int]] = {}
        for b, (_, s) in enumerate(batch):
            if self.plan.mode == CROP_GT and gts[b] is None:
                reason = "the ground-truth visible mask is empty (crop=gt has no box)"
                out[b] = self.no_object(name, s, no_box_view(CROP_GT, None, reason), reason)
            else:
                by_obj.setdefault(s.obj_id, []).append(b)
        for obj_id, idx in by_obj.items():
            pipe = self.pipeline(name, obj_id)
            boxes = [gts[b] for b in idx] if self.plan.mode == CROP_GT else None
            try:
                cams = [sample_camera(batch[b][1]) for b in idx]
                results = _estimate_all(pipe, [batch[b][1].rgb for b in idx], cams, boxes)
            except (RuntimeError, ValueError) as exc:
                for b in idx:
                    i, s = batch[b]
                    self.skip(i, s.source, f"estimate failed: {type(exc).__name__}: {exc}", name)
                continue
            for b, r in zip(idx, results, strict=True):
                out[b] = self.keypoints_of(name, batch[b][1], r, gts[b])
        return out

    def oracle_keypoints(self, s, kp3d: np.ndarray, kp_gt: np.ndarray) -> _Keypoints:
        unit = np.broadcast_to(np.eye(2), (len(kp3d), 2, 2)).copy()  # exact keypoints: every one weighs the same
        return _Keypoints(
            kp_gt, unit, np.ones(len(kp3d)), (kp3d @ s.R_m2c.T + s.t_m2c)[:, 2] > 0, 0.0, 0.0, cal_cov=unit.copy()
        )

    # -- records
    def instance(self, i: int, s, ks: Mapping, out: list, with_example: bool = True) -> dict[str, PoseRecord]:
        """The records of sample ``s`` for every method in ``ks`` (``{name: _Keypoints | ORACLE}``; a method
        that failed on it is absent) into ``out``; returns each method's default-variant record."""
        scene_id, im_id, gt_index = _sample_ids(s, i)
        obj = self.objs[s.obj_id]
        example = None
        if with_example and i in self.examples_at:
            example = {
                "index": i,
                "rgb": s.rgb,
                "K": s.K,
                "R_gt": s.R_m2c,
                "t_gt": s.t_m2c,
                "obj_id": s.obj_id,
                "scene_id": scene_id,
                "im_id": im_id,
                "model_points": obj.info.model_points,
                "methods": {},
            }
        firsts = {}
        mirrors: dict[int, tuple | None] = {}  # per keypoint set of this sample
        for name, k in ks.items():
            kp3d = self.keypoints_3d(name, s.obj_id)
            kp_gt = project(kp3d, s.K, s.R_m2c, s.t_m2c)
            if isinstance(k, str):
                k = self.oracle_keypoints(s, kp3d, kp_gt)
            if k.kp2d.shape != kp_gt.shape:
                self.skip(
                    i, s.source, f"the model gives {k.kp2d.shape[0]} keypoints, keypoints_3d has {len(kp3d)}", name
                )
                continue
            if example is not None:
                example["methods"][name] = {"keypoints": k.kp2d, "keypoints_3d": kp3d, "valid": k.valid}
                if k.view is not None and k.view.box is not None:
                    example["methods"][name]["box"] = k.view.box
            ids = {
                "index": i,
                "scene_id": scene_id,
                "im_id": im_id,
                "gt_index": gt_index,
                "obj_id": s.obj_id,
                "method": name,
            }
            recs = self.variant_records(ids, obj, s, kp3d, kp_gt, k, example, self.mirror(s, kp3d, obj, mirrors))
            out.extend(recs)
            firsts[name] = recs[0]
        if example is not None:
            self.examples.append(example)
        return firsts

    def variant_records(
        self, ids: dict, obj: _Object, s, kp3d, kp_gt, k: _Keypoints, example, mirror=None
    ) -> list[PoseRecord]:
        """One :class:`PoseRecord` per PnP variant, through :func:`hvnet.pose.keypoints_to_pose`; ``mirror``: the
        ground truth's planar mirror pose for ``kp3d`` (None: it has none)."""
        v = k.view
        box = (
            {}
            if v is None
            else {
                "crop": v.source,
                "box": v.box,
                "box_iou": v.iou,
                "time_localize_s": v.t_localize,
                "time_crop_s": v.t_crop,
            }
        )
        if k.no_object is not None:
            kp_err, score = math.inf, 0.0
        else:
            kp_err = float(np.linalg.norm(k.kp2d - kp_gt, axis=1).mean())
            score = float(k.conf[k.valid].mean()) if k.valid.any() else 0.0
        recs = []
        oracle = isinstance(self.models.get(ids["method"]), str)
        for variant in self.variants:
            spec = pnp_spec(variant)
            if oracle and spec.uses_mask:  # exact keypoints and no network mask: the keypoints' own pose
                spec = replace(spec, mask_weight=0.0, coverage_weight=0.0)
            if k.no_object is not None:
                status, message, R, t, reproj, t_pnp = "no_object", k.no_object, None, None, math.inf, 0.0
                pose_cov = None
            elif spec.calibrated and k.cal_cov is None:
                status, R, t, reproj, t_pnp, pose_cov = "pnp_failed", None, None, math.inf, 0.0, None
                message = f"{variant}: the model has no per-keypoint calibration (keypoint_sigma_px)"
            else:
                est = keypoints_to_pose(
                    k.kp2d,
                    kp3d,
                    s.K,
                    valid=k.valid,
                    covariance=k.cal_cov if spec.calibrated else k.cov,
                    spec=spec,
                    mask_pixels=k.mask_pixels,
                    min_mask_pixels=MIN_MASK_PIXELS,
                    mask=k.mask,
                )
                status, message, R, t = est.status, est.message, est.R, est.t
                reproj, t_pnp = est.reprojection_error, est.time_pnp_s
                pose_cov = None if oracle or obj.info.symmetric else est.covariance  # the oracle: no noise
            recs.append(
                PoseRecord(
                    **ids,
                    pnp=variant,
                    status=status,
                    message=message,
                    R=R,
                    t=t,
                    kp_err_px=kp_err,
                    kp_valid=0 if k.no_object is not None else int(k.valid.sum()),
                    reproj_err_px=reproj,
                    score=score,
                    time_network_s=k.t_net,
                    time_voting_s=k.t_vote,
                    time_pnp_s=t_pnp,
                    **box,
                    **_pose_errors(obj, R, t, s.R_m2c, s.t_m2c, s.K, mirror),
                    pose_mahalanobis_sq=pose_mahalanobis_sq(R, t, pose_cov, s.R_m2c, s.t_m2c),
                )
            )
            if example is not None and variant == self.variants[0]:
                example["methods"][ids["method"]].update(R=R, t=t, status=status)
        return recs

    # -- one batch, then (track=True) each of its frames tracked
    def run_batch(self, batch) -> None:
        """batch: list of (index, sample); all images of one size.  Every method's pipeline on the whole batch,
        then (track=True) each frame in order through the tracking pass."""
        gts = [None if self.plan.mode == CROP_NONE else gt_box(s) for _, s in batch]
        outs: dict = {}
        for name, m in self.models.items():
            outs[name] = ORACLE if isinstance(m, str) else self.run_method(name, batch, gts)
            if name == self.pass1_method and self.plan.localizer is not None:
                self.pass1.extend(
                    k.view if k is not None else no_box_view(CROP_LOCALIZER, g, "estimate failed")
                    for k, g in zip(outs[name], gts, strict=True)
                )
        for b, (i, s) in enumerate(batch):
            ks = {n: o if isinstance(o, str) else o[b] for n, o in outs.items()}
            self.instance(i, s, {n: k for n, k in ks.items() if k is not None}, self.records)
            if self.plan.track:
                self.track_frame(i, s, gts[b])
            self.bar.update()

    def track_frame(self, i: int, s, gt) -> None:
        """The tracking pass on frame ``s``: each method's :class:`hvnet.runtime.Tracker` (one per method, scene and
        object) — the box of its previous estimate while that was ``ok``, else the frame's own box (the localiser's;
        crop=gt: the ground truth's)."""
        scene_id = _sample_ids(s, i)[0]
        ks: dict = {}
        for name, m in self.models.items():
            if isinstance(m, str):
                ks[name] = ORACLE
                continue
            key = (name, scene_id, s.obj_id)
            if key not in self.trackers:
                self.trackers[key] = Tracker(self.pipeline(name, s.obj_id), **self.tracker_settings)
            tracker = self.trackers[key]
            lost_box = gt if self.plan.mode == CROP_GT else None
            if lost_box is None and self.plan.mode == CROP_GT:
                reason = "the ground-truth visible mask is empty (crop=gt has no box)"
                tracker.reset()
                ks[name] = self.no_object(name, s, no_box_view(CROP_GT, None, reason), reason)
                continue
            try:
                r = tracker.track(s.rgb, sample_camera(s), box=lost_box, remember=False)
            except (RuntimeError, ValueError) as exc:
                self.skip(i, s.source, f"tracking failed: {type(exc).__name__}: {exc}", name)
                tracker.reset()
                continue
            ks[name] = self.keypoints_of(name, s, r, gt)
        firsts = self.instance(i, s, ks, self.track_records, with_example=False)
        for name in self.models:
            tracker = self.trackers.get((name, scene_id, s.obj_id))
            if tracker is None:
                continue
            r = firsts.get(name)
            tracker.observe(r.R, r.t) if r is not None and r.success else tracker.reset()


#: A pipeline result's ``box_source`` → the records' ``crop`` (where the box came from).
_BOX_SOURCE_MODES = {"localizer": CROP_LOCALIZER, "given": CROP_GT, "track": BOX_TRACK}


def _is_export(m) -> bool:
    """An exported file as a method (:class:`hvnet.eval.onnx_model.OnnxPoseModel`: it brings its own pipeline)."""
    return getattr(m, "estimator", None) is not None


def sample_camera(s):
    """The camera the pipeline gets for a sample: its ``K``, or a :class:`~hvnet.geometry.camera_model.Camera`
    when its dataset records the lens (scene_camera.json's ``dist_coeffs``, ``meta["dist_coeffs"]``).  The
    metrics use ``K``: poses are the camera's whatever its lens."""
    dist = s.meta.get("dist_coeffs")
    return s.K if dist is None else Camera(s.K, dist, (s.height, s.width))


def _estimate_all(pipe, rgbs, Ks, boxes) -> list:
    """``pipe.estimate_batch`` (one call per network for the whole batch), or frame by frame for a pipeline that
    has only ``estimate`` (an estimator with the runtime's interface)."""
    if hasattr(pipe, "estimate_batch"):
        return pipe.estimate_batch(rgbs, Ks, boxes)
    boxes = [None] * len(rgbs) if boxes is None else boxes
    kws = [{} if box is None else {"box": box} for box in boxes]
    return [pipe.estimate(rgb, K=K, **kw) for rgb, K, kw in zip(rgbs, Ks, kws, strict=True)]


def _samples(run: _Run, source, idx: list[int], input_size) -> Iterator[tuple[int, object]]:
    """The evaluable samples, cropped to ``input_size``; the others are skipped (listed, not fatal)."""
    for i in idx:
        try:
            s = source.get_sample(i)
        except Exception as exc:  # a reader's message names the file
            run.skip(i, f"sample {i}", f"get_sample failed: {type(exc).__name__}: {exc}")
            run.bar.update()
            continue
        reason = None
        if s.obj_id not in run.objs:
            reason = f"object {s.obj_id} is not in objects (have {sorted(run.objs)})"
        elif s.t_m2c[2] <= 0:
            reason = f"object origin behind the camera (t_m2c z = {s.t_m2c[2]} mm)"
        elif input_size is not None and "dist_coeffs" in s.meta:
            reason = "input_size crops of a camera with lens distortion are not supported: evaluate whole frames"
        elif input_size is not None:
            try:
                s, _ = augment_sample(s, np.random.default_rng(0), None, input_size, train=False)
            except ValueError as exc:
                reason = f"crop failed: {exc}"
        if reason is not None:
            run.skip(i, s.source, reason)
            run.bar.update()
            continue
        yield i, s


def _batches(samples: Iterable, batch_size: int) -> Iterator[list]:
    """Consecutive samples, at most ``batch_size`` of one image size per batch."""
    batch: list = []
    for i, s in samples:
        if batch and (len(batch) >= batch_size or batch[0][1].rgb.shape != s.rgb.shape):
            yield batch
            batch = []
        batch.append((i, s))
    if batch:
        yield batch


# ----------------------------------------------------------------------------- entry


def evaluate_models(
    models: Mapping,
    source,
    *,
    objects: Mapping[int, ObjectInfo],
    pnp: Sequence[str] | str = DEFAULT_PNP,
    device="cpu",
    batch_size: int = 1,
    progress: bool = True,
    input_size=None,
    indices: Iterable[int] | None = None,
    num_examples: int = 6,
    normalize: Mapping | None = None,
    zoom: Mapping | None = None,
    crop: str = CROP_AUTO,
    localizer: torch.nn.Module | None = None,
    track: bool = False,
    track_min_iou: float = TRACK_MIN_IOU,
    track_relocalize_every: int = RELOCALIZE_EVERY,
    recentre_passes: int = RECENTRE_PASSES,
    track_points: Mapping[int, np.ndarray] | None = None,
) -> EvalResult:
    """Evaluate every model of ``models`` on ``source`` with every PnP variant (module docstring).

    models: ``{name: nn.Module}`` whose ``forward(image, vote=True)`` returns
        ``keypoints (B, K, 2)``, ``covariance (B, K, 2, 2)``, ``confidence (B, K)``,
        ``valid (B, K)`` (HVNet, PVNet; ``image`` of the module's ``input_kind``,
        :mod:`hvnet.eval.inputs`; an exported file's method brings its own pipeline, ``.estimator``); a value
        equal to :data:`ORACLE` (``"oracle"``) is the ground-truth keypoints.  Models are moved
        to ``device`` and put in eval mode (their train/eval mode is restored).
    source: a SampleSource (``len``, ``get_sample(i)``).
    objects: ``{obj_id: ObjectInfo}`` carrying ``model_points`` (N, 3) mm.  A model's
        keypoints are its own ``keypoints_3d`` buffer, else the object's (the oracle's).
    pnp: variant names of :data:`hvnet.pose.PNP_VARIANTS`; the first is the default.
    batch_size: images per forward pass (consecutive images of one size).
    input_size: None (whole images) or (H, W): crops centred on the object (whole-frame models).
    indices: the samples to evaluate (None: all).  num_examples: instances kept
        for overlay images (evenly spread).  normalize: ``{"mean", "std"}`` of the
        normalised input (None: ImageNet's).
    zoom: ``{"size", "padding"}`` (a checkpoint's ``zoom``): the torch methods are zoom-in
        models (None: whole-frame ones).  crop: ``"auto"`` | ``"localizer"`` | ``"gt"`` |
        ``"none"`` (:mod:`hvnet.eval.crops`).  localizer: the primary checkpoint's pass 1
        (``model.localizer``), needed by crop="localizer" with torch methods.
    track: also evaluate in tracking mode (:attr:`EvalResult.tracking`; zoom-in runs only): the
        samples in order, each method's box from its previous estimate while that was ``ok``.
    track_min_iou, track_relocalize_every: the tracker's doubt and interval (:class:`hvnet.runtime.Tracker`,
        the runtime's ``PoseEstimator(track_min_iou=, track_relocalize_every=)``), for every method.
    recentre_passes: zoom-in runs: the pipeline's recentre passes (module docstring; 0: none), for every
        method; eval_info.json and each method's metrics.json entry say it.
    track_points: ``{obj_id: (N, 3) mm}`` the torch methods' tracking and mask-fit points — what the object's
        export writes, :func:`mesh_track_points` of the dataset's mesh — where the objects' ``model_points`` are
        another sampling (BOP's ``models_eval``); None, or an object left out: from its ``model_points``.
    """
    objs = _check_objects(objects)
    variants = _check_pnp(pnp)
    _check_models(models)
    if int(batch_size) < 1:
        raise ValueError(f"batch_size: must be ≥ 1, got {batch_size}")
    input_size = _check_input_size(input_size)
    plan = _check_plan(models, crop, zoom, localizer, input_size, track, recentre_passes)
    device = torch.device(device)
    idx = _check_indices(indices, len(source))
    tracker_settings = {
        "min_iou": float(track_min_iou),
        "relocalize_every": check_int(track_relocalize_every, "track_relocalize_every", 0),
    }
    examples_at = _example_indices(idx, num_examples)
    run = _Run(models, objs, variants, device, normalize, examples_at, progress, len(idx), plan, tracker_settings)
    run.mesh_points = {int(k): np.asarray(v, np.float64) for k, v in (track_points or {}).items() if v is not None}
    modules = dict(run.nets) | ({} if plan.localizer is None else {"<localizer>": plan.localizer})
    modes = {n: m.training for n, m in modules.items()}
    for m in modules.values():
        m.to(device).eval()
    try:
        for batch in _batches(_samples(run, source, idx, input_size), int(batch_size)):
            run.run_batch(batch)
    finally:
        run.bar.close()
        for n, m in modules.items():
            m.train(modes[n])
        for est, attr, value in reversed(run.restore):
            setattr(est, attr, value)
    return _result(run, source, idx, input_size, int(batch_size))


def _pass1_info(views: list[FrameView]) -> dict:
    """The localiser's run facts: frames, localised frames, box recall (IoU ≥ :data:`BOX_IOU_THRESHOLD`
    with the ground-truth visible-mask box, a miss when nothing was found; frames without a
    ground-truth box left out), mean IoU of the found boxes, time per frame."""
    ious = np.array([v.iou for v in views], dtype=np.float64)
    judged = ious[np.isfinite(ious)]
    found = np.array([v.box is not None for v in views], dtype=bool)
    found_ious = ious[found & np.isfinite(ious)]
    return {
        "num_frames": len(views),
        "num_localized": int(found.sum()),
        "iou_threshold": BOX_IOU_THRESHOLD,
        "box_recall": float(np.mean(judged >= BOX_IOU_THRESHOLD)) if judged.size else None,
        "box_iou_mean": float(found_ious.mean()) if found_ious.size else None,
        "time_ms": float(np.mean([v.t_localize for v in views]) * 1e3) if views else None,
    }


def _result(run: _Run, source, idx: list[int], input_size, batch_size: int) -> EvalResult:
    """The :class:`EvalResult` of a finished run: summary, run facts and the sequence tables."""
    names = list(run.models)
    objects = {oid: o.info for oid, o in run.objs.items()}
    plan = run.plan
    zoomed = plan.mode != CROP_NONE
    info = {
        "num_samples": len(idx),
        "num_skipped": len({d["index"] for d in run.skipped}),
        "device": str(run.device),
        "input_size": None if input_size is None else list(input_size),
        "batch_size": batch_size,
        "dataset": _describe_source(source),
    }
    if zoomed:
        info |= {
            "crop": plan.mode,
            "crop_label": CROP_LABELS[plan.mode],
            "zoom": zoom_report(plan.zoom, plan.roll_passes),
            "track": plan.track,
            "recentre_passes": plan.recentre_passes,
        }
        if plan.localizer is not None and run.pass1_method is not None:
            size = [int(v) for v in plan.localizer.input_size]
            info["localizer"] = _pass1_info(run.pass1) | {"input_size": size}
    result = EvalResult(
        records=run.records,
        methods=names,
        pnp=run.variants,
        objects=objects,
        skipped=run.skipped,
        summary=summarize(run.records, objects, names, run.variants, boxes=zoomed),
        examples=run.examples,
        info=info,
    )
    seq = find_sequence(source, idx)
    if seq is not None:
        result.sequence = sequence_tables(result, seq)
    if plan.track:
        tracking = EvalResult(
            records=run.track_records,
            methods=names,
            pnp=run.variants,
            objects=objects,
            skipped=[],
            summary=summarize(run.track_records, objects, names, run.variants, boxes=True),
            info={"mode": "tracking", "crop": plan.mode, "box_source": BOX_TRACK},
        )
        if seq is not None:
            tracking.sequence = sequence_tables(tracking, seq)
        result.tracking = tracking
    return result
