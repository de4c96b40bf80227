"""THE inference pipeline: whole frames → 6D pose, with numpy and OpenCV (docs/ARCHITECTURE.md §2.3).

``PoseEstimator(onnx_path).estimate(image_rgb, K=None) -> PoseResult`` runs an exported ``.onnx`` file
(onnxruntime: :class:`~hvnet.runtime.backend.OnnxBackend`); ``PoseEstimator.from_backend(backend)`` runs
the same pipeline on another network (:mod:`hvnet.runtime.backend`; ``hvnet eval`` and the benchmarks:
a torch model).  :meth:`PoseEstimator.estimate_batch` takes several frames at once: one call of the
localiser for every frame without a box, one of the keypoint network for every crop (and for each round
of turned passes); the results are those of :meth:`~PoseEstimator.estimate` frame by frame.

1. the image is checked (``(H, W, 3)`` uint8 RGB, at least ``min_size`` px each side), then
   ``K`` (a given one must have its principal point on the image, else it is a camera of
   another image size: a ``ValueError``, unless ``check_principal_point=False`` for crops; none
   given: the stored training camera, which needs an image of that camera's
   size — any other size is a ``ValueError`` saying to pass ``K``); a frame whose focal
   length exceeds the training camera's by ``s >`` :data:`SHRINK_ABOVE` is shrunk by ``1/s``
   to the model's working resolution (:class:`~hvnet.runtime.scaling.FrameScale`, ``K``
   scaled exactly),
   so a 4000×3000 frame costs what one at the training resolution does; the network input
   must then fit ``memory_limit_mb`` (:data:`BYTES_PER_PIXEL` per pixel);
2. the network runs (the backend; an ONNX file: the input laid out as the graph wants,
   ``(B, 3, h, w)`` uint8 or float32 in [0, 1]).  ``variant`` is the model's output contract
   (:mod:`hvnet.pose.contract`): ``"keypoints"``: the network votes (HVNet: the Hough voting of
   the HVNet paper, Information 2022) and returns keypoints, confidences and
   covariances; ``"vector_field"``: it returns the mask and the vector field and
   :func:`hvnet.runtime.ransac.ransac_voting_np` votes here (the parameters the
   checkpoint was trained with, from the metadata, as a :class:`~hvnet.pose.RansacParams`);
3. keypoints → pose by :func:`hvnet.pose.keypoints_to_pose`, the policy ``hvnet eval``
   uses too: ``"no_object"`` (fewer than ``min_mask_pixels`` object pixels,
   :func:`hvnet.pose.count_mask_pixels` at the voting's mask threshold),
   ``"too_few_keypoints"`` (fewer than 4 keypoints that are ``valid`` and have
   confidence ≥ ``min_confidence``), then PnP (a :data:`~hvnet.pose.PNP_VARIANTS` name or a
   :class:`~hvnet.pose.PnPSpec`; default: the file's metadata ``pnp``, the variant its training recipe chose, and
   ``"weighted"`` where it names none: EPnP weighted by the voting covariances floored at
   :data:`~hvnet.pose.COVARIANCE_FLOOR_PX2` — one without spread gets no weight,
   :func:`~hvnet.pose.pnp_covariances` — as ``hvnet eval``'s "weighted" variant,
   optional LM refinement and RANSAC); a solver failure or a pose behind the camera is
   ``"pnp_failed"`` (the message says why).

**Lens distortion**: wherever a ``K`` is taken, a :class:`~hvnet.geometry.camera_model.Camera` (``K`` and
OpenCV's distortion coefficients, :func:`~hvnet.geometry.camera_model.load_camera`) may be given instead; one
without distortion is its ``K`` (the same results, bit for bit).  With distortion, ``undistort``
(:meth:`PoseEstimator.configure`, :data:`UNDISTORT_MODES`) says how: ``"keypoints"`` (the default) — the network
sees the frame as the lens took it and its keypoints and covariances are undistorted
(:meth:`~hvnet.geometry.camera_model.Camera.undistort_points`, ``J Σ Jᵀ``) before PnP with ``K``, so keypoints,
boxes and the reprojection error stay in the given frame's pixels; ``"frame"`` — the frame is undistorted first
(:meth:`~hvnet.geometry.camera_model.Camera.undistort_image`, maps cached per camera) and the pinhole pipeline
runs on it (the keypoints are distorted back to the given frame's pixels; boxes, given or found, are the
undistorted frame's).  The keypoint path is the default because it was measured at least as accurate and
cheaper (docs/BENCHMARKS.md, "Lens distortion: undistorting keypoints or frames").

``PoseResult.R`` / ``.t`` are ``R_m2c`` (3, 3) and ``t_m2c`` (3,) mm (``X_cam = R X_model + t``)
when ``status == "ok"``, else None; keypoints and covariances are in the frame's pixels (PnP
runs on the network's, with the scaled camera: the same pose).  ``timings`` (ms):
``preprocess`` (shrinking included), ``network`` (the graph, Hough voting included for HVNet),
``voting`` (RANSAC, PVNet only), ``pnp``, ``total``.

**Zoom-in models** (the metadata's ``zoom`` is set: :attr:`ModelInfo.is_zoom`) take a whole frame
too, in two passes of the one graph (:mod:`hvnet.runtime.zoom`; the graph has two independent
inputs, and the pass that does not need one feeds it a dummy, an empty batch, :data:`DUMMY_SIDE`):

1. pass 1, unless ``estimate(..., box=...)`` gives the box: the frame resized to the localiser's
   size (:func:`hvnet.pose.localize.localizer_input`) → the graph's ``loc_logits`` → sigmoid →
   :func:`hvnet.pose.localize.localize_frame` → the object's box in frame pixels; nothing found
   is ``"no_object"`` (empty keypoint arrays, ``box`` None);
2. the S×S crop of the box (:func:`hvnet.geometry.zoom.zoom_affine`, ``cv2.warpAffine``
   bilinear, black outside the frame: what training does) → pass 2, the keypoint graph (+ numpy
   RANSAC for a PVNet file) → keypoints and covariances mapped back to frame pixels (``A⁻¹``,
   ``L Σ Lᵀ``) → :func:`hvnet.pose.keypoints_to_pose` with the frame's ``K`` (a mask-fitting variant,
   ``"weighted_mask"`` / ``"ransac_weighted_mask"``, with the crop's mask too: :attr:`PoseResult.mask_evidence`,
   for files whose tracking points are the mesh's, :attr:`ModelInfo.surface_points_3d`);
3. roll normalisation (the metadata's ``zoom.roll_axis`` set): when step 2 gave a pose, pass 2
   again on the crop of the same box with the camera rolled so that the model's roll axis points
   up (:func:`hvnet.geometry.zoom.derotation_deg` of that pose; the crop map stays affine, the way
   back is the same), each turned pass's pose turning the next crop until the turn settles
   (:func:`hvnet.geometry.zoom.settle_roll`: at most ``roll_passes`` turned passes,
   :meth:`configure`); a turned pass without a pose keeps the result before it (timings: every
   pass summed, ``extra["roll_deg"]`` the turn of the crop whose result it is, ``extra["roll_passes"]``
   how many passes ran).  ``estimate(..., rotation=R)`` (and tracking, with the previous pose)
   turns the first crop with ``R``; a good ``R`` settles at once (one pass);
4. recentring (``recentre_passes`` ≥ 1, :meth:`configure`; 0, the default, runs none): when the result so
   far has a pose, pass 2 again on the crop of the box that pose projects — the tracking points' box
   (:func:`~hvnet.runtime.tracking.track_points`, :func:`hvnet.geometry.zoom.projected_box`) clipped to the
   frame, the box :meth:`track` would crop in the next frame — turned by the settled roll; a tighter,
   centred crop.  Its result replaces the one before when it gives a pose, else the one before stays and
   recentring stops (as it does when the box is None: a point behind the camera, or wholly outside the
   frame); at most ``recentre_passes`` passes (timings: every pass summed; ``extra["recentre_passes"]``
   how many ran, ``extra["recentre_boxes"]`` the box each cropped, ``extra["recentre_kept"]`` how many of
   them the result went through, 0: the first crop's).  ``PoseResult.box`` stays the first crop's box
   (where ``box_source`` says it came from).

The crop is always S×S and the localiser's input fixed, so the network's memory does not grow
with the frame (no shrinking; the memory limit is checked once, on S² + h·w pixels).
``PoseResult.box`` is the frame box used and ``box_source`` where it came from (``"localizer"``,
``"given"``, ``"track"``); timings add ``localize`` (pass 1, or the tracking box's projection)
and ``crop``.  :meth:`PoseEstimator.track` (:class:`~hvnet.runtime.tracking.Tracker`) follows
an object through a stream: the next box is the previous ok pose's projected model box.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hvnet.common.checks import check_camera_matrix, check_int, check_rotation
from hvnet.common.jsonio import json_ready
from hvnet.geometry import (
    matrix_to_quaternion,
    pose_covariance,
    project,
    refine_pnp_weighted,
    reprojection_errors,
    weighted_reprojection_cost,
)
from hvnet.geometry.camera_model import UNDISTORT_MODES, Camera
from hvnet.geometry.maskfit import MaskEvidence, mask_evidence
from hvnet.geometry.pnp import is_coplanar
from hvnet.geometry.zoom import (
    RECENTRE_PASSES,
    ROLL_PASSES,
    check_box,
    check_recentre_passes,
    check_roll_passes,
    covariance_to_frame,
    derotation_deg,
    projected_box,
    settle_roll,
)
from hvnet.pose.contract import VECTOR_FIELD
from hvnet.pose.localize import Localization, localize_frame
from hvnet.pose.postprocess import (
    COVARIANCE_FLOOR_PX2,
    MASK_FIT_COPLANAR,
    MIN_MASK_PIXELS,
    STATUSES,
    PnPSpec,
    RansacParams,
    calibrated_covariances,
    count_mask_pixels,
    floor_covariance,
    keypoints_to_pose,
    mask_threshold,
    pnp_covariances,
    pnp_spec,
    require_calibration,
)
from hvnet.runtime.backend import DUMMY_SIDE, OnnxBackend
from hvnet.runtime.metadata import ModelInfo, camera_image_size
from hvnet.runtime.ransac import ransac_voting_np
from hvnet.runtime.scaling import FrameScale
from hvnet.runtime.session import open_session
from hvnet.runtime.tracking import (
    ACCELERATION_NOISE,
    ACCELERATION_NOISE_DEG,
    BOX_SOURCES,
    MAX_REJECTS,
    MOTIONS,
    RELOCALIZE_EVERY,
    ROTATION_NOISE_DEG,
    TRACK_MIN_IOU,
    TRANSLATION_NOISE,
    Tracker,
    track_points,
)
from hvnet.runtime.zoom import clip_box, crop_frame, crop_to_frame, localizer_input

__all__ = [
    "PoseEstimator",
    "PoseResult",
    "UNITS",
    "open_session",
    "floor_covariance",
    "STATUSES",
    "COVARIANCE_FLOOR_PX2",
    "BYTES_PER_PIXEL",
    "DEFAULT_MEMORY_LIMIT_MB",
    "MAX_FRAME_SIDE",
    "SHRINK_ABOVE",
    "DUMMY_SIDE",
    "UNDISTORT_MODES",
]

#: Peak memory (resident set growth) of one CPU inference per network input pixel, bytes: the
#: default HVNet graph (configs/model/hvnet.yaml, fp32, onnxruntime CPU), the slope between
#: 480×640 and 960×1280 inputs with a mask over most of the image (Hough voting's worst case;
#: docs/BENCHMARKS.md).  The frame size limit comes from it:
#: ``memory_limit_mb · 2²⁰ / BYTES_PER_PIXEL`` network pixels.
BYTES_PER_PIXEL = 1500
#: Default ``memory_limit_mb`` of :class:`PoseEstimator`: about 2.9 MP at the network (1920×1080 fits).
DEFAULT_MEMORY_LIMIT_MB = 4096
#: Largest frame side accepted at all (OpenCV's coordinate limit); larger frames must be shrunk
#: by the caller.  What the network sees is bounded by the memory limit instead.
MAX_FRAME_SIDE = 32767
#: A frame is shrunk only when its focal length exceeds the training camera's by more than this
#: factor: within the training's scale augmentation (``augment.scale_range`` [0.8, 1.2]) the
#: model takes the frame as it is, and resampling would only blur it.
SHRINK_ABOVE = 1.25


#: Default ``spinning`` of :class:`PoseEstimator`: onnxruntime's threads sleep between two network calls, so
#: the pipeline's own work between them (PnP, the mask fit) has the cores (docs/BENCHMARKS.md, "Precision
#: levers: onboard cost").
SPINNING = False
#: The translation units of :meth:`PoseResult.to_dict`: name → factor from mm.
UNITS = {"mm": 1.0, "m": 1e-3}


def _merge_passes(old: dict, new: dict, use_new: bool) -> dict:
    """An item's pass-2 result after one more pass (turned or recentred): the new one when ``use_new`` (it
    gave a pose), else the old; the kept one carries both passes' times."""
    keep, other = (new, old) if use_new else (old, new)
    keep["timings"] = {k: v + other["timings"].get(k, 0.0) for k, v in keep["timings"].items()}
    return keep


def _centred_side(c: float) -> int:
    """The image side whose centre is the principal point coordinate ``c``: ``(n − 1) / 2`` (pixel
    centres) when ``c`` is a half-integer, else ``n / 2``."""
    return round(2 * c + 1) if c % 1 == 0.5 else round(2 * c)


@dataclass
class PoseResult:
    """One image's result (module docstring).

    R, t: ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm, or None when ``status != "ok"``.
    keypoints: (K, 2) px [x, y] (all K, also those not used); confidences: (K,) in [0, 1];
    covariances: (K, 2, 2) px²; valid: (K,) the voting's flag; used: (K,) used by PnP.
    keypoints, covariances and reprojection_error are in the frame's pixels; mask_pixels
    counts the network's (object pixels at its input's resolution).  status: one of
    :data:`STATUSES`; message: why, when not ok.  timings: ms.  extra: ``network_size``
    [h, w] when the frame was shrunk for the network; zoom-in: ``crop_scale`` (crop px per frame
    px), ``localizer_score`` / ``localizer_pixels`` when pass 1 ran, ``roll_deg`` / ``roll_passes`` (roll
    normalisation), ``recentre_passes`` / ``recentre_boxes`` / ``recentre_kept`` (recentring on).
    box: zoom-in models: the (4,) frame box ``(x0, y0, x1, y1)`` the crop was made of (None: no
    box, or a whole-frame model); box_source: ``"localizer"`` | ``"given"`` | ``"track"`` (None
    for whole-frame models).  With no box found the keypoint arrays are empty ((0, 2), …).
    pose_covariance: (6, 6) the pose's first-order covariance ``[rx, ry, rz, tx, ty, tz]`` (rad, mm; the
    camera-frame perturbation ``R = exp([δr]×) · R̂``, ``t = t̂ + δt``, docs/ARCHITECTURE.md §1), from
    the keypoint covariances through the PnP (:attr:`hvnet.pose.PoseEstimate.covariance`); None unless
    ok or without keypoint covariances.
    calibrated_covariances: (K, 2, 2) px² in the frame's pixels, the model's per-keypoint calibration
    (metadata ``keypoint_sigma_px``: σ_k² I in the network's pixels, mapped as ``covariances`` are), the weights
    of a ``calibrated`` PnP spec (``"ransac_weighted"``, ``"ransac_weighted_mask"``); None when the model has no
    calibration.
    mask_evidence: zoom-in models with the object's surface points (:attr:`ModelInfo.surface_points_3d`): the
    network's mask of the crop the result is from, as a mask-fitting PnP spec reads it (frame pixels →
    mask pixels, :class:`~hvnet.geometry.maskfit.MaskEvidence`); None otherwise or when the mask is empty.
    A mask-fitting spec's result has ``extra["mask_fit"]`` (:attr:`hvnet.pose.PoseEstimate.mask_fit`).
    """

    R: np.ndarray | None
    t: np.ndarray | None
    keypoints: np.ndarray
    confidences: np.ndarray
    status: str
    timings: dict
    covariances: np.ndarray | None = None
    valid: np.ndarray | None = None
    used: np.ndarray | None = None
    reprojection_error: float = math.inf
    mask_pixels: int | None = 0
    message: str = ""
    extra: dict = field(default_factory=dict)
    box: np.ndarray | None = None
    box_source: str | None = None
    pose_covariance: np.ndarray | None = None
    calibrated_covariances: np.ndarray | None = None
    mask_evidence: MaskEvidence | None = None

    @property
    def success(self) -> bool:
        return self.status == "ok"

    @property
    def tracked(self) -> bool:
        """The box came from the previous frame's pose (:meth:`PoseEstimator.track`)."""
        return self.box_source == "track"

    def to_dict(self, units: str = "mm") -> dict:
        """JSON-ready (lists, floats; ``R_m2c`` / ``q_m2c`` (scalar-first ``(w, x, y, z)``, w ≥ 0) /
        ``t_m2c`` / ``pose_covariance`` null when there is no pose; ``extra`` when there is any: the crop
        scale, the localiser's score, a roll-normalised file's ``roll_deg`` and ``roll_passes``, a shrunk
        frame's ``network_size``).  units: ``"mm"`` | ``"m"``, of ``t_m2c`` and the covariance's
        translation rows and columns (rotation in rad; pixels stay pixels); said in ``units``."""
        if units not in UNITS:
            raise ValueError(f"units: expected one of {list(UNITS)}, got {units!r}")
        scale = UNITS[units]

        def arr(a):
            return None if a is None else np.asarray(a).tolist()

        cov = None
        if self.pose_covariance is not None:
            S = np.diag([1.0, 1.0, 1.0, scale, scale, scale])
            cov = S @ np.asarray(self.pose_covariance, np.float64) @ S
        return (
            {
                "status": self.status,
                "message": self.message,
                "units": units,
                "R_m2c": arr(self.R),
                "q_m2c": None if self.R is None else matrix_to_quaternion(self.R).tolist(),
                "t_m2c": None if self.t is None else arr(np.asarray(self.t, np.float64) * scale),
                "pose_covariance": arr(cov),
                "reprojection_error_px": None
                if not math.isfinite(self.reprojection_error)
                else self.reprojection_error,
                "keypoints": arr(self.keypoints),
                "confidences": arr(self.confidences),
                "valid": arr(self.valid),
                "used": arr(self.used),
                "mask_pixels": None if self.mask_pixels is None else int(self.mask_pixels),
                "timings_ms": {k: round(float(v), 3) for k, v in self.timings.items()},
            }
            | ({} if self.box_source is None else {"box": arr(self.box), "box_source": self.box_source})
            | ({"extra": json_ready(self.extra)} if self.extra else {})
        )


class PoseEstimator:
    """THE inference pipeline: whole frames in, poses out (module docstring).

    Args:
        onnx_path: the ``.onnx`` file; everything else (keypoints, object, camera,
            normalisation, voting parameters) is read from its metadata.
        providers: onnxruntime execution providers: names and ``(name, options)`` pairs, in order
            (None: TensorRT, CUDA, OpenVINO where installed, then CPU; :func:`open_session`'s).
        threads: intra-op threads (None: onnxruntime's default).
        memory_pattern: onnxruntime's memory-pattern planner (off: lower peak memory, see :func:`open_session`).
        spinning: onnxruntime's threads busy-wait between two network calls (see :func:`open_session`); off
            by default (:data:`SPINNING`): the pipeline's PnP and mask fit run between them, on the same cores.
        settings: the post-processing settings, keyword arguments of :meth:`configure`
            (``pnp``, ``min_confidence``, ``min_mask_pixels``, ``voting``, …).

    :meth:`from_backend` runs the same pipeline on another network (:mod:`hvnet.runtime.backend`: a torch
    model for ``hvnet eval`` and the benchmarks).
    """

    def __init__(
        self,
        onnx_path,
        providers=None,
        threads: int | None = None,
        *,
        memory_pattern: bool = False,
        spinning: bool = SPINNING,
        **settings,
    ):
        self._attach(OnnxBackend(onnx_path, providers, threads, memory_pattern, spinning), settings)

    @classmethod
    def from_backend(cls, backend, **settings) -> PoseEstimator:
        """The pipeline on ``backend`` (:mod:`hvnet.runtime.backend`'s interface); settings: :meth:`configure`'s."""
        self = cls.__new__(cls)
        self._attach(backend, settings)
        return self

    def _attach(self, backend, settings: dict) -> None:
        self.backend = backend
        self.info: ModelInfo = backend.info
        self.path = Path(str(backend.name))
        self.configure(**settings)

    @property
    def session(self):
        """The onnxruntime session (an :class:`~hvnet.runtime.backend.OnnxBackend`'s; None for other backends)."""
        return getattr(self.backend, "session", None)

    @property
    def providers(self) -> list:
        return list(getattr(self.backend, "providers", []))

    @property
    def dummy_shapes(self) -> dict:
        """A zoom-in file's dummies (:data:`~hvnet.runtime.backend.DUMMY_SIDE`): ``{input name: shape}`` fed
        to the input a pass does not use; empty for whole-frame files and other backends."""
        return dict(getattr(self.backend, "dummy_shapes", {}))

    @property
    def _static_hw(self) -> tuple:
        return tuple(self.backend.static_hw)

    def configure(
        self,
        *,
        pnp: str | PnPSpec | None = None,
        min_confidence: float = 0.0,
        min_mask_pixels: int = MIN_MASK_PIXELS,
        weighted: bool | None = None,
        refine: bool | None = None,
        ransac: bool | None = None,
        ransac_threshold_px: float | None = None,
        voting: Mapping | None = None,
        downscale: bool = True,
        memory_limit_mb: float = DEFAULT_MEMORY_LIMIT_MB,
        localizer_threshold: float | None = None,
        localizer_min_pixels: int | None = None,
        roll_passes: int = ROLL_PASSES,
        recentre_passes: int = RECENTRE_PASSES,
        track_min_iou: float = TRACK_MIN_IOU,
        track_relocalize_every: int = RELOCALIZE_EVERY,
        track_filter: bool = True,
        track_prior: bool = True,
        track_filter_rejects: int = MAX_REJECTS,
        track_motion: str = MOTIONS[0],
        track_acceleration_noise_deg: float = ACCELERATION_NOISE_DEG,
        track_acceleration_noise: float = ACCELERATION_NOISE,
        track_rotation_noise_deg: float = ROTATION_NOISE_DEG,
        track_translation_noise: float = TRANSLATION_NOISE,
        check_principal_point: bool = True,
        undistort: str = UNDISTORT_MODES[0],
    ) -> None:
        """Set the post-processing (statuses, PnP, RANSAC voting), checked; ``self.info`` must be set.

        pnp: a name of :data:`~hvnet.pose.PNP_VARIANTS` (``hvnet eval``'s ``pnp`` columns) or a
        :class:`~hvnet.pose.PnPSpec`; None (the default): the variant the file recommends (its metadata
        ``pnp``, the training recipe's choice; ``"weighted"``, EPnP weighted by the voting covariances, for
        files that name none).  weighted, refine, ransac, ransac_threshold_px: None
        keeps the spec's field; a value replaces it (the fields of :class:`~hvnet.pose.PnPSpec`).
        min_confidence: keypoints below this confidence are not used for PnP.
        min_mask_pixels: fewer object pixels (:func:`~hvnet.pose.count_mask_pixels` above the
        voting's ``mask_threshold``) → ``"no_object"``.
        voting: overrides of the metadata's voting arguments (PVNet variant: fields of
            :class:`~hvnet.pose.RansacParams`; either variant: ``mask_threshold``, which counts
            the object pixels).
        downscale: shrink frames whose focal length exceeds the training camera's to the
            model's working resolution (module docstring); False: the network sees every pixel.
        memory_limit_mb: the network input may take at most this much memory
            (:data:`BYTES_PER_PIXEL` per pixel); a larger one is a ``ValueError`` (zoom-in
            models: checked here, on the crop's and the localiser's pixels, which no frame changes).
        localizer_threshold, localizer_min_pixels: zoom-in models: the localiser's probability
            threshold and smallest component (None: the metadata's,
            :func:`hvnet.pose.localize.localize_frame`).
        roll_passes: roll-normalised zoom-in models: at most this many turned passes after the
            first (module docstring; 1: one turned pass).
        recentre_passes: zoom-in models: at most this many recentre passes after pass 2 (module docstring,
            step 4; 0: none).
        track_min_iou, track_relocalize_every: :meth:`track`'s doubt and interval
            (:class:`~hvnet.runtime.tracking.Tracker`: a tracked pose whose box overlaps its crop's by less
            than this IoU is estimated again from the localiser's box; the localiser runs after this many
            tracked frames in a row, 0: never).
        track_filter, track_rotation_noise_deg, track_translation_noise: :meth:`track`'s pose filter (on or
            off; its random walk per frame in degrees and object diameters:
            :class:`~hvnet.runtime.tracking.PoseFilter`).
        track_filter_rejects: gated measurements the pose filter rejects in a row before it restarts at one
            (:class:`~hvnet.runtime.tracking.PoseFilter`, ``max_rejects``).
        track_motion, track_acceleration_noise_deg, track_acceleration_noise: the filter's motion model,
            ``"walk"`` or ``"velocity"`` (constant velocity, whose velocity walks by these per frame:
            :class:`~hvnet.runtime.tracking.VelocityPoseFilter`).
        track_prior: :meth:`track`'s temporal prior for the PnP (the filter's prediction picks between the
            frame's pose and the PnP minimum nearest the prediction: :class:`~hvnet.runtime.tracking.Tracker`).
        check_principal_point: a given ``K`` must have its principal point inside the image it
            comes with (a whole frame's camera; :meth:`camera`); False: the images may be crops
            whose ``K`` keeps the frame's principal point, which can then lie outside the crop
            (``hvnet eval``'s ground-truth-centred ``input_size`` crops).
        undistort: a camera with lens distortion (module docstring): ``"keypoints"`` (undistort the
            network's keypoints before PnP) or ``"frame"`` (undistort the frame before the network).

        Sets ``pnp_spec`` (:class:`~hvnet.pose.PnPSpec`), ``min_confidence``,
        ``min_mask_pixels``, ``mask_threshold``, ``downscale``, ``memory_limit_mb``, ``check_principal_point``,
        ``camera_size`` (the stored
        camera's image size, :func:`~hvnet.runtime.metadata.camera_image_size`), ``voting`` (the
        metadata's voting arguments with ``voting`` applied) and ``ransac_params`` (PVNet variant;
        None for HVNet, whose graph votes)."""
        if not 0.0 <= float(min_confidence) <= 1.0:
            raise ValueError(f"min_confidence: expected a value in [0, 1], got {min_confidence}")
        name = self.info.pnp if pnp is None else pnp
        spec = pnp_spec(name)
        if spec.calibrated and weighted is False:
            raise ValueError(
                f"weighted: false (--no-weights), but pnp {name!r} weighs the keypoints by their calibration; "
                "choose an unweighted pnp instead (e.g. ransac)"
            )
        fields = {"weighted": weighted, "refine": refine, "ransac": ransac, "ransac_threshold_px": ransac_threshold_px}
        self.pnp_spec = replace(spec, **{k: v for k, v in fields.items() if v is not None})
        if self.pnp_spec.uses_mask and self.info.surface_points_3d is None:
            raise ValueError(
                f"pnp: {name!r} fits the pose to the network's mask, which needs the object's surface points (a "
                f"zoom-in file exported with the object's mesh: metadata track_points_source 'mesh'); "
                f"{self.path.name} has none; choose another pnp"
            )
        if self.pnp_spec.needs_coplanar and not is_coplanar(self.info.keypoints_3d):
            raise ValueError(f"pnp: {name!r}: {MASK_FIT_COPLANAR}; {self.path.name}'s keypoints are not coplanar")
        # the mask fit (one of its variants) applies to any file with mesh surface points: only those pay for evidence
        self._mask_fit_points = self.info.surface_points_3d
        sigma = self.info.keypoint_sigma_px
        require_calibration(name, sigma, "pnp", f"{self.path.name} (metadata keypoint_sigma_px)", "choose another pnp")
        self._calibrated = None if sigma is None else calibrated_covariances(sigma)
        self.min_confidence = float(min_confidence)
        self.min_mask_pixels = check_int(min_mask_pixels, "min_mask_pixels", 0)
        if not isinstance(downscale, (bool, np.bool_)):
            raise ValueError(f"downscale: expected true or false, got {downscale!r}")
        self.downscale = bool(downscale)
        if not isinstance(check_principal_point, (bool, np.bool_)):
            raise ValueError(f"check_principal_point: expected true or false, got {check_principal_point!r}")
        self.check_principal_point = bool(check_principal_point)
        if undistort not in UNDISTORT_MODES:
            raise ValueError(f"undistort: expected one of {UNDISTORT_MODES}, got {undistort!r}")
        self.undistort = undistort
        self.camera_size: tuple[int, int] | None = camera_image_size(self.info)
        limit = memory_limit_mb
        if isinstance(limit, bool) or not (isinstance(limit, (int, float)) and math.isfinite(limit) and limit > 0):
            raise ValueError(f"memory_limit_mb: expected a positive number of MB, got {memory_limit_mb!r}")
        self.memory_limit_mb = float(memory_limit_mb)
        self.voting = {**self.info.voting, **dict(voting or {})}
        self.ransac_params: RansacParams | None = (
            RansacParams.from_mapping(self.voting) if self.info.variant == VECTOR_FIELD else None
        )
        self.mask_threshold = mask_threshold(self.voting)
        self.roll_passes = check_roll_passes(roll_passes, "roll_passes")
        self.recentre_passes = check_recentre_passes(recentre_passes, "recentre_passes")
        self.track_min_iou, self.track_relocalize_every = track_min_iou, track_relocalize_every
        self.track_filter = track_filter
        self.track_prior = track_prior
        self.track_filter_rejects = track_filter_rejects
        self.track_motion = track_motion
        self.track_acceleration_noise_deg = track_acceleration_noise_deg
        self.track_acceleration_noise = track_acceleration_noise
        self.track_rotation_noise_deg, self.track_translation_noise = track_rotation_noise_deg, track_translation_noise
        self._configure_zoom(localizer_threshold, localizer_min_pixels)

    def _configure_zoom(self, threshold, min_pixels) -> None:
        """A zoom-in model's pass-1 settings and its (fixed) network memory; the tracker."""
        self.tracker = Tracker(self)
        self._track_points = track_points(self.info)
        loc = self.info.localizer
        if loc is None:
            return
        t = loc.threshold if threshold is None else float(threshold)
        if not 0.0 < t < 1.0:
            raise ValueError(f"localizer_threshold: expected a probability in (0, 1), got {threshold!r}")
        self.localizer_threshold = t
        self.localizer_min_pixels = check_int(
            loc.min_pixels if min_pixels is None else min_pixels, "localizer_min_pixels", 1
        )
        S = self.info.zoom.size
        pixels = S * S + loc.input_size[0] * loc.input_size[1]
        if pixels > self.max_network_pixels:
            raise ValueError(
                f"memory_limit_mb: {self.memory_limit_mb:g} MB is below what this zoom-in model's networks need "
                f"({S}x{S} crop + {loc.input_size[0]}x{loc.input_size[1]} localiser input, about "
                f"{pixels * BYTES_PER_PIXEL / 2**20:.0f} MB at {BYTES_PER_PIXEL} B per pixel)"
            )

    # ------------------------------------------------------------------ checks

    @property
    def max_network_pixels(self) -> int:
        """The most pixels the network input may have under ``memory_limit_mb``."""
        return int(self.memory_limit_mb * 2**20 // BYTES_PER_PIXEL)

    def check_image(self, image_rgb) -> np.ndarray:
        """The image as (H, W, 3) uint8, or a ValueError saying what is wrong with it."""
        img = image_rgb
        if not isinstance(img, np.ndarray):
            raise ValueError(f"image_rgb: expected a numpy array (H, W, 3) uint8 RGB, got {type(img).__name__}")
        if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
            raise ValueError(
                f"image_rgb: got a single-channel (grayscale) image of shape {img.shape}; the model "
                "needs RGB (H, W, 3) — convert with cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)"
            )
        if img.ndim != 3 or img.shape[2] != 3:
            hint = " (RGBA? drop the alpha channel: img[..., :3])" if img.ndim == 3 and img.shape[2] == 4 else ""
            raise ValueError(f"image_rgb: expected shape (H, W, 3) RGB, got {img.shape}{hint}")
        if img.dtype != np.uint8:
            raise ValueError(
                f"image_rgb: expected dtype uint8 (RGB 0-255), got {img.dtype}; a float image in "
                "[0, 1] needs (img * 255).round().astype(np.uint8)"
            )
        h, w = img.shape[:2]
        lo = self.info.min_size
        if min(h, w) < lo:
            raise ValueError(
                f"image_rgb: image size {h}x{w} is smaller than the model's minimum ({lo} px; "
                f"each side {lo}…{MAX_FRAME_SIDE} px)"
            )
        if max(h, w) > MAX_FRAME_SIDE:
            raise ValueError(
                f"image_rgb: image size {h}x{w} is larger than any frame the model takes (each side "
                f"{lo}…{MAX_FRAME_SIDE} px); shrink it and scale its K by the same factor"
            )
        return img

    def camera(self, K=None, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """``K`` checked (finite, positive focal lengths, last row [0, 0, 1]), or the metadata's camera.

        image_size: (H, W) of the image the camera is for.  A given ``K`` must have its principal
        point on the image (``0 ≤ cx ≤ W − 1``, ``0 ≤ cy ≤ H − 1``): a whole frame's camera has it
        near the centre, so one outside is a camera for another image size (a frame resized
        without scaling its ``K``), and would give a wrong pose without an error — a
        ``ValueError`` naming both sizes.  Crops whose ``K`` keeps the frame's principal point
        (``hvnet eval``'s ground-truth-centred crops) set ``check_principal_point=False``
        (:meth:`configure`); the check is only on the principal point, so a camera of a larger
        frame that still holds it is not caught here.  Without ``K`` the image must be of the
        stored camera's size (:attr:`camera_size`) — a frame of another size comes from another
        camera (or a resized one), so that is a ``ValueError`` that says to pass ``K``.  When
        the stored camera's image size is unknown (older files of crop-trained models), its
        principal point must at least lie inside the image.

        A :class:`~hvnet.geometry.camera_model.Camera` is checked the same way (and, when it names the image
        size it was calibrated for, against that size); one with distortion is returned as it is, one
        without as its ``K``."""
        if isinstance(K, Camera):
            if image_size is not None and K.size is not None and tuple(int(v) for v in image_size) != K.size:
                h, w = (int(v) for v in image_size)
                raise ValueError(
                    f"K: the camera was calibrated for {K.size[0]}x{K.size[1]} images but this image is {h}x{w}; "
                    "its distortion is in those pixels (give the camera of this image size)"
                )
            matrix = self.camera(K.K, image_size)
            return K if K.has_distortion else matrix
        if K is not None:
            K = check_camera_matrix(K, "K")
            if image_size is not None and self.check_principal_point:
                h, w = (int(v) for v in image_size)
                cx, cy = float(K[0, 2]), float(K[1, 2])
                if not (0.0 <= cx <= w - 1 and 0.0 <= cy <= h - 1):
                    other = (
                        f": the camera of {_centred_side(cy)}x{_centred_side(cx)} images (principal point at "
                        "their centre)?"
                        if cx > 0 and cy > 0
                        else ""
                    )
                    raise ValueError(
                        f"K: its principal point ({cx:g}, {cy:g}) lies outside this {h}x{w} image{other}; pass "
                        "the K of the camera that took this image (a resized image: its K scaled by the same "
                        "factor; crops of a frame: check_principal_point=False)"
                    )
            return K
        if self.info.camera_K is None:
            raise ValueError(f"K: {self.path.name} carries no camera matrix; pass K (3, 3) (or --camera K.json)")
        if image_size is not None:
            h, w = (int(v) for v in image_size)
            if self.camera_size is not None and (h, w) != self.camera_size:
                ch, cw = self.camera_size
                raise ValueError(
                    f"K: the image is {h}x{w} but the camera stored in {self.path.name} is for {ch}x{cw} "
                    "images; pass this camera's K (3, 3) (or --camera K.json)"
                )
            cx, cy = float(self.info.camera_K[0, 2]), float(self.info.camera_K[1, 2])
            if self.camera_size is None and not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
                raise ValueError(
                    f"K: the principal point ({cx:g}, {cy:g}) of the camera stored in {self.path.name} is "
                    f"outside this {h}x{w} image; pass this camera's K (3, 3) (or --camera K.json)"
                )
        return self.info.camera_K

    def frame_scale(self, image_size: tuple[int, int], K=None) -> FrameScale:
        """How a frame of ``image_size`` (H, W) px maps onto the network input (module docstring).

        The working resolution is the training camera's: with ``K`` (the frame's camera) and a
        stored camera ``K₀``, ``s = √(fx fy / (fx₀ fy₀))``; ``s >`` :data:`SHRINK_ABOVE` shrinks
        the frame by ``1/s`` (never below ``min_size``; never enlarged).  A static-shape graph takes its size only:
        a frame of that size, or a larger one of the same aspect ratio (shrunk to it).  The
        network input must fit :attr:`max_network_pixels`; else ``ValueError``."""
        h, w = (int(v) for v in image_size)
        net = (h, w)
        K0 = self.info.camera_K
        if self.downscale and K is not None and K0 is not None:
            s = math.sqrt(float(K[0, 0]) * float(K[1, 1]) / (float(K0[0, 0]) * float(K0[1, 1])))
            if s > SHRINK_ABOVE:
                lo = self.info.min_size
                net = (min(h, max(lo, round(h / s))), min(w, max(lo, round(w / s))))
        sh, sw = self._static_hw
        if sh is not None and sw is not None and net != (sh, sw):
            same_aspect = h >= sh and w >= sw and abs(h * sw / w - sh) <= 1.0
            if not (self.downscale and same_aspect):
                raise ValueError(
                    f"image_rgb: size {h}x{w}, but {self.path.name} was exported for {sh}x{sw} only "
                    "(or a larger frame of that aspect ratio)"
                )
            net = (sh, sw)
        pixels = net[0] * net[1]
        if pixels > self.max_network_pixels:
            what = f"shrunk to {net[0]}x{net[1]}" if net != (h, w) else "at full size"
            raise ValueError(
                f"image_rgb: a {h}x{w} frame ({what} for the network) needs about "
                f"{pixels * BYTES_PER_PIXEL / 2**20:.0f} MB ({BYTES_PER_PIXEL} B per pixel), over "
                f"memory_limit_mb = {self.memory_limit_mb:g}; pass a smaller frame, its K (so it is "
                "shrunk to the model's working resolution) or raise memory_limit_mb"
            )
        return FrameScale((h, w), net)

    # ------------------------------------------------------------------ the network

    def predict_batch(self, images) -> list[dict]:
        """The keypoint network on images of one size exactly as given (no resize, no check): per image
        ``keypoints (K, 2)`` px of the image, ``confidence (K,)``, ``covariance (K, 2, 2)`` px², ``valid (K,)``,
        ``calibrated_covariance`` (K, 2, 2) px² (σ_k² I of the model's calibration, or None),
        ``mask`` (h', w') probability or None, ``timings`` (ms, the batch's shared evenly: ``preprocess``,
        ``network``, ``voting``).  A vector-field backend's output is voted on here (numpy RANSAC with the
        metadata's parameters, :attr:`ransac_params`)."""
        n = len(images)
        t0 = time.perf_counter()
        x = np.stack([np.ascontiguousarray(i) for i in images])
        t1 = time.perf_counter()
        out = dict(self.backend.keypoints(x))
        t2 = time.perf_counter()
        voted_ms = float(out.pop("voting_ms", 0.0))
        masks = out.get("mask")
        per = []
        for b in range(n):
            mask = None if masks is None else masks[b]
            if "keypoints" in out:
                res = {
                    "keypoints": np.asarray(out["keypoints"][b], np.float64),
                    "confidence": np.asarray(out["confidence"][b], np.float64),
                    "covariance": np.asarray(out["covariance"][b], np.float64),
                    "valid": np.asarray(out["valid"][b]).astype(bool),
                }
            else:
                if self.ransac_params is None:
                    raise ValueError(f"model: {self.path.name} gives a vector field but no RANSAC voting parameters")
                v = ransac_voting_np(mask, out["vectors"][b], self.ransac_params)
                res = {
                    "keypoints": v["keypoints"],
                    "confidence": v["inlier_ratio"],
                    "covariance": v["covariance"],
                    "valid": v["valid"],
                }
            res["mask"] = mask
            res["calibrated_covariance"] = None if self._calibrated is None else self._calibrated.copy()
            per.append(res)
        t3 = time.perf_counter()
        net_ms = max(0.0, 1e3 * (t2 - t1) - voted_ms)
        timings = {
            "preprocess": 1e3 * (t1 - t0) / n,
            "network": net_ms / n,
            "voting": (1e3 * (t3 - t2) + voted_ms) / n,
        }
        for r in per:
            r["timings"] = dict(timings)
        return per

    def predict(self, image_rgb, K=None) -> dict:
        """Keypoints of one image without PnP, in the image's pixels: ``keypoints (K, 2)``,
        ``confidence (K,)``, ``covariance (K, 2, 2)`` px², ``valid (K,)``, ``mask (h, w)``
        probability at the network's resolution (None: the network gives none), ``scale``
        (:class:`FrameScale`), ``timings`` (ms).  K: the image's camera, for shrinking it to the working
        resolution (None: the network sees the image as it is, :meth:`frame_scale`).  A zoom-in model's
        image is a crop (its S×S pass 2)."""
        t0 = time.perf_counter()
        img = self.check_image(image_rgb)
        scale = self.frame_scale(img.shape[:2], None if K is None else check_camera_matrix(K, "K"))
        x = scale.resize(img)
        dt = 1e3 * (time.perf_counter() - t0)
        (res,) = self.predict_batch([x])
        res["timings"]["preprocess"] += dt
        return self._to_frame(res, scale)

    @staticmethod
    def _to_frame(res: dict, scale: FrameScale) -> dict:
        """A prediction in the network input's pixels → the frame's (keypoints, covariances)."""
        out = dict(res, scale=scale)
        if not scale.identity:
            out["keypoints"] = scale.points_to_frame(res["keypoints"])
            out["covariance"] = scale.covariances_to_frame(res["covariance"])
            if res.get("calibrated_covariance") is not None:
                out["calibrated_covariance"] = scale.covariances_to_frame(res["calibrated_covariance"])
        return out

    def _mask_pixels(self, mask) -> int | None:
        return None if mask is None else count_mask_pixels(mask, self.mask_threshold)

    # ------------------------------------------------------------------ the pipeline

    def estimate(self, image_rgb, K=None, box=None, rotation=None) -> PoseResult:
        """Pose of the model's object in one (H, W, 3) uint8 RGB image; ``K`` (3, 3) or the exported
        camera (for an image of the stored camera's size only, :meth:`camera`).  box: zoom-in
        models only, the object's (x0, y0, x1, y1) frame box (None: the localiser finds it).
        rotation: zoom-in models only, an approximate R_m2c (e.g. the previous frame's): a
        roll-normalised file turns its first crop with it (a good one settles in one pass;
        ignored by other zoom-in files)."""
        return self.estimate_batch([image_rgb], [K], [box], [rotation])[0]

    def estimate_batch(self, images, Ks=None, boxes=None, rotations=None) -> list[PoseResult]:
        """:meth:`estimate` of several frames at once (one :class:`PoseResult` each, in order): pass 1 runs on
        every frame without a box in one call of the localiser, pass 2 on every crop in one call of the
        keypoint network, the turned passes of roll normalisation likewise; whole-frame models batch the
        frames whose network input has one size.  Ks, boxes, rotations: one per frame (None: all None)."""
        n = len(images)
        Ks, boxes, rotations = (
            self._per_frame(v, n, name) for v, name in ((Ks, "Ks"), (boxes, "boxes"), (rotations, "rotations"))
        )
        if self.undistort == "frame" and any(isinstance(K, Camera) and K.has_distortion for K in Ks):
            return self._estimate_undistorted(images, Ks, boxes, rotations)
        if not self.info.is_zoom:
            for what, vals in (("box", boxes), ("rotation", rotations)):
                if any(v is not None for v in vals):
                    raise ValueError(f"{what}: {self.path.name} is a whole-frame model; only zoom-in models take one")
            return self._estimate_frames(images, Ks)
        t0 = time.perf_counter()
        imgs = [self.check_image(i) for i in images]
        Ks = [self.camera(K, img.shape[:2]) for K, img in zip(Ks, imgs, strict=True)]
        rotations = [None if R is None else check_rotation(R, "rotation") for R in rotations]
        boxes = [None if b is None else check_box(b, "box") for b in boxes]
        checked_ms = 1e3 * (time.perf_counter() - t0) / max(n, 1)
        need = [i for i in range(n) if boxes[i] is None]
        t1 = time.perf_counter()
        locs = self._localize_many([imgs[i] for i in need])
        loc_ms = 1e3 * (time.perf_counter() - t1) / max(len(need), 1)
        results: list = [None] * n
        sources, extras, localize_ms = ["given"] * n, [{} for _ in range(n)], [checked_ms] * n
        for i, loc in zip(need, locs, strict=True):
            sources[i], localize_ms[i] = "localizer", checked_ms + loc_ms
            if loc is None:
                results[i] = self._no_box(localize_ms[i])
            else:
                boxes[i] = loc.box
                extras[i] = {"localizer_score": loc.score, "localizer_pixels": loc.pixels}
        todo = [i for i in range(n) if results[i] is None]
        done = self._estimate_in_boxes(
            [imgs[i] for i in todo],
            [Ks[i] for i in todo],
            [boxes[i] for i in todo],
            [sources[i] for i in todo],
            [localize_ms[i] for i in todo],
            [extras[i] for i in todo],
            [rotations[i] for i in todo],
        )
        for i, r in zip(todo, done, strict=True):
            results[i] = r
        return results

    def _estimate_undistorted(self, images, Ks, boxes, rotations) -> list[PoseResult]:
        """``undistort="frame"``: the frames of distorted cameras undistorted (their ``K`` then a pinhole
        camera's), the pipeline on them, the keypoints distorted back to the given frames' pixels."""
        t0 = time.perf_counter()
        cams, frames = [], []
        for image_rgb, K in zip(images, Ks, strict=True):
            img = self.check_image(image_rgb)
            cam = self.camera(K, img.shape[:2])
            cam = cam if isinstance(cam, Camera) else None
            cams.append(cam)
            frames.append(img if cam is None else cam.undistort_image(img))
        undistort_ms = 1e3 * (time.perf_counter() - t0) / max(len(frames), 1)
        Ks = [K if cam is None else cam.K for K, cam in zip(Ks, cams, strict=True)]
        results = self.estimate_batch(frames, Ks, boxes, rotations)
        out = []
        for res, cam in zip(results, cams, strict=True):
            if cam is not None:
                timings = dict(res.timings)
                timings["undistort"] = undistort_ms
                timings["total"] = float(timings.get("total", 0.0)) + undistort_ms
                kp = cam.distort_points(res.keypoints) if len(res.keypoints) else res.keypoints
                res = replace(res, keypoints=kp, timings=timings)
            out.append(res)
        return out

    @staticmethod
    def _per_frame(values, n: int, name: str) -> list:
        if values is None:
            return [None] * n
        values = list(values)
        if len(values) != n:
            raise ValueError(f"{name}: expected one per image ({n}), got {len(values)}")
        return values

    def track(self, image_rgb, K=None) -> PoseResult:
        """:meth:`estimate` for a stream: the box is the previous ok pose's projected model box,
        the localiser runs only when there is none (:class:`~hvnet.runtime.tracking.Tracker`);
        ``result.tracked`` says which.  Whole-frame models: :meth:`estimate`."""
        return self.tracker.track(image_rgb, K)

    def reset(self) -> None:
        """Forget the tracked pose: the next :meth:`track` localises."""
        self.tracker.reset()

    # ------------------------------------------------------------------ zoom-in

    def _require_zoom(self, what: str) -> None:
        if not self.info.is_zoom:
            raise ValueError(f"{what}: {self.path.name} is a whole-frame model (no localiser, no zoom-in)")

    def predict_localizer(self, small_rgb) -> np.ndarray:
        """Pass 1: the localiser's object probability (h, w) float32 of the frame already resized
        to its input size (h, w, 3) uint8."""
        return self.backend.localizer(np.ascontiguousarray(small_rgb)[None])[0]

    def localize(self, image_rgb, K=None) -> Localization | None:
        """The object's box in a whole (H, W, 3) uint8 RGB frame (pass 1, module docstring), or
        None when the localiser finds nothing.  K: not needed (the box is in pixels); checked
        when given."""
        self._require_zoom("localize")
        img = self.check_image(image_rgb)
        if K is not None:
            check_camera_matrix(K, "K")
        return self._localize_many([img])[0]

    def _localize_many(self, imgs: list) -> list[Localization | None]:
        """Pass 1 on checked frames (any sizes: each is resized to the localiser's input, one call)."""
        if not imgs:
            return []
        size = self.info.localizer.input_size
        probs = self.backend.localizer(np.stack([localizer_input(img, size) for img in imgs]))
        return [
            localize_frame(p, img.shape[:2], self.localizer_threshold, self.localizer_min_pixels)
            for p, img in zip(probs, imgs, strict=True)
        ]

    def crop(self, image_rgb, box, K=None, theta_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """``(crop (S, S, 3) uint8, A (2, 3) frame → crop)`` of ``box`` in a frame, as training
        makes it (:func:`hvnet.runtime.zoom.crop_frame`), the camera rolled by ``theta_deg``
        (roll normalisation; needs the frame's ``K`` when not 0)."""
        self._require_zoom("crop")
        return crop_frame(image_rgb, box, self.info.zoom.size, self.info.zoom.padding, K, theta_deg)

    def roll_deg(self, R_m2c) -> float | None:
        """The crop's camera roll for an object at ``R_m2c`` (:func:`hvnet.geometry.zoom.derotation_deg`
        of the file's ``zoom.roll_axis``); None: no roll normalisation, or no roll to read."""
        axis = self.info.zoom.roll_axis if self.info.zoom is not None else None
        return None if axis is None or R_m2c is None else derotation_deg(R_m2c, axis)

    def _no_box(self, localize_ms: float) -> PoseResult:
        """The result when the localiser finds no object: ``"no_object"``, no keypoints."""
        t = {"localize": localize_ms, "crop": 0.0, "preprocess": 0.0, "network": 0.0, "voting": 0.0, "pnp": 0.0}
        return PoseResult(
            R=None,
            t=None,
            keypoints=np.zeros((0, 2)),
            confidences=np.zeros(0),
            status="no_object",
            timings=t | {"total": localize_ms},
            covariances=np.zeros((0, 2, 2)),
            valid=np.zeros(0, bool),
            used=np.zeros(0, bool),
            message="the localiser found no object in the frame",
            box_source="localizer",
        )

    def _estimate_in_boxes(self, imgs, Ks, boxes, sources, localize_ms, extras, rotations) -> list[PoseResult]:
        """Pass 2 of a zoom-in model on the crops of ``boxes`` in checked frames with checked cameras:
        keypoints back in frame pixels, PnP with each frame's ``K``; a roll-normalised file turns each crop
        with its ``rotations`` entry, else with its own first pass's pose, until the turn settles (module
        docstring).  sources: where each box came from (:data:`~hvnet.runtime.tracking.BOX_SOURCES`);
        localize_ms: the time before the crop, per frame."""
        if not imgs:
            return []
        for s in sources:
            if s not in BOX_SOURCES:
                raise ValueError(f"source: expected one of {BOX_SOURCES}, got {s!r}")
        t1 = time.perf_counter()
        thetas = [self.roll_deg(R) or 0.0 for R in rotations]
        firsts = self._pass2_many(imgs, Ks, boxes, thetas)
        passes = [1] * len(imgs)
        rolls = self.info.zoom.roll_axis is not None
        if rolls:

            def run(todo, turns):
                for b in todo:
                    passes[b] += 1
                return self._pass2_many([imgs[b] for b in todo], [Ks[b] for b in todo], [boxes[b] for b in todo], turns)

            def pose_of(_, res):
                return res["est"].R if res["est"].success else None

            firsts, thetas = settle_roll(firsts, thetas, run, pose_of, self.roll_deg, _merge_passes, self.roll_passes)
        recentred = self._recentre(imgs, Ks, firsts, thetas) if self.recentre_passes > 0 else None
        t_end = time.perf_counter()
        share_ms = 1e3 * (t_end - t1) / len(imgs)
        out = []
        for b, r in enumerate(firsts):
            timings = {"localize": localize_ms[b], **r["timings"]}
            timings["total"] = localize_ms[b] + share_ms
            A = r["A"]
            more = {"crop_scale": float(math.hypot(A[0, 0], A[0, 1])), **extras[b]}
            if rolls:
                more["roll_deg"] = float(thetas[b])
                more["roll_passes"] = passes[b]
            if recentred is not None:
                more |= recentred[b]
            box = np.asarray(boxes[b], dtype=np.float64).copy()
            out.append(
                self._result(
                    r["est"],
                    r["kp"],
                    r["cov"],
                    r["p"],
                    r["mask_px"],
                    timings,
                    more,
                    box=box,
                    box_source=sources[b],
                    calibrated_covariances=r["cal"],
                    mask_evidence=r["mask"],
                )
            )
        return out

    def recentre_box(self, R_m2c, t_m2c, K, frame_size) -> np.ndarray | None:
        """The box a recentre pass crops for a pose (module docstring, step 4): the tracking points'
        projected box in a frame of ``frame_size`` (H, W) seen with ``K`` (a distorted
        :class:`~hvnet.geometry.camera_model.Camera`: the distorted points' box), clipped to the frame;
        None when a point is behind the camera or the box lies wholly outside the frame."""
        points = self._track_points
        box = projected_box(points, K.K if isinstance(K, Camera) else K, R_m2c, t_m2c)
        if box is not None and isinstance(K, Camera):
            uv = K.project(points, R_m2c, t_m2c)
            box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
            box = box if np.all(np.isfinite(box)) else None
        return None if box is None else clip_box(box, frame_size)

    def _recentre(self, imgs, Ks, results: list, thetas) -> list[dict]:
        """The recentre passes of a batch (module docstring, step 4): ``results`` replaced in place by each
        item's kept pass; returns each item's ``extra`` entries."""
        info = [{"recentre_passes": 0, "recentre_boxes": [], "recentre_kept": 0} for _ in results]
        active = list(range(len(results)))
        for _ in range(self.recentre_passes):
            todo, crops = [], []
            for b in active:
                est = results[b]["est"]
                box = self.recentre_box(est.R, est.t, Ks[b], imgs[b].shape[:2]) if est.success else None
                if box is not None:
                    todo.append(b)
                    crops.append(box)
            if not todo:
                break
            got = self._pass2_many([imgs[b] for b in todo], [Ks[b] for b in todo], crops, [thetas[b] for b in todo])
            active = []
            for b, box, new in zip(todo, crops, got, strict=True):
                ok = new["est"].success
                info[b]["recentre_passes"] += 1
                info[b]["recentre_boxes"].append([float(v) for v in box])
                results[b] = _merge_passes(results[b], new, ok)
                if ok:
                    info[b]["recentre_kept"] = info[b]["recentre_passes"]
                    active.append(b)
        return info

    def _solve(self, keypoints, K, p: dict, covariance, mask_px, calibrated=None, mask=None):
        """PnP of frame ``keypoints`` with camera ``K`` under the estimator's policy (module docstring);
        ``p``: the prediction's ``valid`` and ``confidence``; ``calibrated``: the calibrated covariances in the
        same pixels, which a ``calibrated`` spec uses instead of ``covariance``.  A
        :class:`~hvnet.geometry.camera_model.Camera` with distortion: the keypoints and covariances are
        undistorted first, PnP runs with its ``K``.  ``mask``: the crop's :class:`MaskEvidence` (a mask-fitting
        spec; the distorted frame's pixels, so such a spec refuses a lens with distortion: undistort the frame)."""
        if self.pnp_spec.calibrated:
            covariance = calibrated
        if isinstance(K, Camera) and K.has_distortion and self.pnp_spec.uses_mask:
            raise ValueError(
                "pnp: a mask-fitting variant compares the pinhole projection with the mask of the distorted "
                "frame; configure undistort='frame' (the frame is undistorted before the network) for this camera"
            )
        if isinstance(K, Camera):
            covariance = K.undistort_covariances(keypoints, covariance)
            keypoints, K = K.undistort_points(keypoints), K.K
        return keypoints_to_pose(
            keypoints,
            self.info.keypoints_3d,
            K,
            valid=p["valid"],
            confidence=p["confidence"],
            covariance=covariance,
            spec=self.pnp_spec,
            min_confidence=self.min_confidence,
            mask_pixels=mask_px,
            min_mask_pixels=self.min_mask_pixels,
            mask=mask,
        )

    def pose_near(self, result: PoseResult, K, R_init, t_init) -> dict | None:
        """The uncertainty-weighted PnP's local minimum nearest an initial pose, for the keypoints of ``result``
        (an ok result with covariances): LM (:func:`~hvnet.geometry.refine_pnp_weighted`) from
        ``(R_init, t_init)`` on the keypoints ``result`` gave PnP (``used``), weighted by their
        :func:`~hvnet.pose.pnp_covariances`, with the frame's ``K`` (a distorted
        :class:`~hvnet.geometry.camera_model.Camera`: the keypoints undistorted first, as for PnP).

        Returns ``{"R", "t", "cost", "own_cost", "covariance", "reprojection_error"}`` — ``cost`` the weighted
        reprojection cost ``Σ rᵀ Σ⁻¹ r`` there, ``own_cost`` the same at ``result``'s own pose, ``covariance``
        the new pose's 6×6 (:func:`~hvnet.geometry.pose_covariance`) — or None: no pose, no covariances, fewer
        than 4 keypoints used, or a minimum with a point behind the camera.  The tracker's temporal prior
        (:class:`~hvnet.runtime.tracking.Tracker`) starts it from the pose filter's prediction."""
        if not result.success or result.R is None or result.covariances is None or result.used is None:
            return None
        used = np.asarray(result.used, dtype=bool)
        if int(used.sum()) < 4:
            return None
        kp = np.asarray(result.keypoints, dtype=np.float64)
        given = result.calibrated_covariances if self.pnp_spec.calibrated else result.covariances
        if given is None:
            return None
        cov = np.asarray(given, dtype=np.float64)
        if isinstance(K, Camera):
            cov = K.undistort_covariances(kp, cov)
            kp, K = K.undistort_points(kp), K.K
        X, x = np.asarray(self.info.keypoints_3d, dtype=np.float64)[used], kp[used]
        C = pnp_covariances(cov[used])
        try:
            R, t, cost, _ = refine_pnp_weighted(X, x, K, R_init, t_init, C)
            own = weighted_reprojection_cost(X, x, K, result.R, result.t, C)
        except (ValueError, np.linalg.LinAlgError):
            return None
        if not (math.isfinite(cost) and np.all((X @ R.T + t)[:, 2] > 0)):
            return None
        return {
            "R": R,
            "t": t,
            "cost": float(cost),
            "own_cost": float(own),
            "covariance": pose_covariance(X, K, R, t, C, weighted=True),
            "reprojection_error": float(reprojection_errors(X, x, K, R, t).mean()),
        }

    @staticmethod
    def _result(est, keypoints, covariance, p: dict, mask_px, timings, extra, reprojection_error=None, **box):
        """The :class:`PoseResult` of a solved estimate (``box``: ``box`` / ``box_source`` of a zoom-in pass,
        ``calibrated_covariances`` and ``mask_evidence``)."""
        if est.mask_fit is not None:
            extra = {**extra, "mask_fit": dict(est.mask_fit)}
        return PoseResult(
            R=est.R,
            t=est.t,
            keypoints=keypoints,
            confidences=p["confidence"],
            status=est.status,
            timings=timings,
            covariances=covariance,
            valid=p["valid"],
            used=est.used,
            reprojection_error=est.reprojection_error if reprojection_error is None else reprojection_error,
            mask_pixels=mask_px,
            message=est.message,
            extra=extra,
            pose_covariance=est.covariance,
            **box,
        )

    def _pass2(self, img: np.ndarray, K: np.ndarray, box: np.ndarray, theta: float) -> dict:
        """One crop → keypoints → frame → PnP (:meth:`_pass2_many` of one frame)."""
        return self._pass2_many([img], [K], [box], [theta])[0]

    def _pass2_many(self, imgs, Ks, boxes, thetas) -> list[dict]:
        """Crops → keypoints (one network call) → frame → PnP, per frame ``{"A", "p", "kp", "cov", "mask_px",
        "est", "timings"}`` (timings ms: crop, the network's, pnp)."""
        t0 = time.perf_counter()
        crops = [self.crop(img, box, K, th) for img, K, box, th in zip(imgs, Ks, boxes, thetas, strict=True)]
        crop_ms = 1e3 * (time.perf_counter() - t0) / len(imgs)
        preds = self.predict_batch([c for c, _ in crops])  # the crops' pixels
        out = []
        for (_, A), p, K in zip(crops, preds, Ks, strict=True):
            mask_px = self._mask_pixels(p["mask"])
            kp, cov = crop_to_frame(p["keypoints"], p["covariance"], A)
            cal = p.get("calibrated_covariance")
            cal = None if cal is None else covariance_to_frame(cal, A)
            ev = self._mask_evidence(p["mask"], A)
            est = self._solve(kp, K, p, cov, mask_px, cal, ev)
            timings = {"crop": crop_ms, **p["timings"], "pnp": 1e3 * est.time_pnp_s}
            out.append(
                {
                    "A": A,
                    "p": p,
                    "kp": kp,
                    "cov": cov,
                    "cal": cal,
                    "mask_px": mask_px,
                    "est": est,
                    "timings": timings,
                    "mask": ev,
                }
            )
        return out

    def _mask_evidence(self, mask, A) -> MaskEvidence | None:
        """A crop's mask as the mask fit reads it: frame pixels → crop pixels (``A``) → mask pixels (the mask
        may be coarser than the crop; pixel centres kept); None without object pixels, or for a file the mask fit does
        not apply to (no mesh surface points)."""
        points = self._mask_fit_points
        if mask is None or points is None:
            return None
        s = self.info.zoom.size
        h, w = np.asarray(mask).shape
        S = np.diag([w / s, h / s])
        to_mask = np.hstack([S @ A[:, :2], (S @ A[:, 2] + 0.5 * np.array([w / s, h / s]) - 0.5)[:, None]])
        return mask_evidence(mask, to_mask, points, self.mask_threshold)

    # ------------------------------------------------------------------ whole frames

    def _estimate_frames(self, images, Ks) -> list[PoseResult]:
        """:meth:`estimate_batch` of a whole-frame model: frames whose network input has one size share a call."""
        prepared = []
        for image_rgb, K in zip(images, Ks, strict=True):
            t0 = time.perf_counter()
            img = self.check_image(image_rgb)
            K = self.camera(K, img.shape[:2])
            scale = self.frame_scale(img.shape[:2], np.asarray(K))
            prepared.append((img, K, scale, scale.resize(img), 1e3 * (time.perf_counter() - t0)))
        groups: dict = {}
        for i, (_, _, _, x, _) in enumerate(prepared):
            groups.setdefault(x.shape, []).append(i)
        preds: list = [None] * len(prepared)
        for idx in groups.values():
            for i, p in zip(idx, self.predict_batch([prepared[i][3] for i in idx]), strict=True):
                preds[i] = p
        return [self._frame_result(*prepared[i][:3], preds[i], prepared[i][4]) for i in range(len(prepared))]

    def _frame_result(self, img, K, scale: FrameScale, p: dict, prep_ms: float) -> PoseResult:
        t0 = time.perf_counter()
        timings = dict(p["timings"])
        timings["preprocess"] = timings.get("preprocess", 0.0) + prep_ms
        mask_px = self._mask_pixels(p["mask"])
        # PnP on the network's pixels with its camera (the same pose as on the frame's pixels with K;
        # the covariance floor stays in the pixels the network resolves)
        kp_net, cov_net, cal_net = p["keypoints"], p["covariance"], p.get("calibrated_covariance")
        if isinstance(K, Camera):  # undistorted in the frame's pixels, then back to the network's
            f = self._to_frame(p, scale)
            s = np.array([scale.sx, scale.sy])
            kp_net = (K.undistort_points(f["keypoints"]) + 0.5) / s - 0.5
            ss = s[:, None] * s[None, :]
            cov_net = K.undistort_covariances(f["keypoints"], f["covariance"]) / ss
            if cal_net is not None:
                cal_net = K.undistort_covariances(f["keypoints"], f["calibrated_covariance"]) / ss
        est = self._solve(kp_net, scale.camera_to_network(np.asarray(K)), p, cov_net, mask_px, cal_net)
        f = self._to_frame(p, scale)
        err = est.reprojection_error
        if est.success and (not scale.identity or isinstance(K, Camera)):  # in the frame's pixels
            used = est.used
            proj = K.project if isinstance(K, Camera) else lambda X, R, t: project(X, K, R, t)
            err = float(
                np.mean(np.linalg.norm(proj(self.info.keypoints_3d[used], est.R, est.t) - f["keypoints"][used], axis=1))
            )
        timings["pnp"] = 1e3 * est.time_pnp_s
        timings["total"] = sum(timings[k] for k in ("preprocess", "network", "voting")) + 1e3 * (
            time.perf_counter() - t0
        )
        extra = {} if scale.identity else {"network_size": list(scale.network)}
        return self._result(
            est,
            f["keypoints"],
            f["covariance"],
            f,
            mask_px,
            timings,
            extra,
            err,
            calibrated_covariances=f.get("calibrated_covariance"),
        )
