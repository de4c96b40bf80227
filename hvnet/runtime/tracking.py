"""Following one object through a stream with a zoom-in model: the localiser only when lost or in doubt.

While the previous frame's status was ``"ok"``, the next frame's box is the previous pose's
projection of the object's model points (the metadata's ``track_points_3d``: farthest-point
samples of its mesh, else the corners of ``bbox_3d``, else the keypoints), clipped to the frame
as the localiser's and the training's boxes are; the crop's padding (``zoom.padding``) leaves
room for the motion between frames.  The localiser runs (pass 1) on the first frame, after a
frame whose status was not ok, when the projected box is None (a point behind the camera) or
falls wholly outside the frame, after :meth:`Tracker.reset`, and every ``relocalize_every``
tracked frames in a row (drift the next test cannot see; 0: never).  A tracked frame whose pose
disagrees with the box it was cropped from — the box that pose projects overlaps the tracked box by
less than ``min_iou`` (a box that shrank, grew or slid: the tracker feeding on its own errors) — is
estimated again in the same frame from the localiser's box, and that result stands (its ``extra``
says ``relocalized`` and why).  A roll-normalised file turns a tracked frame's first crop with the
previous pose, which usually settles the turn in one pass.  A frame whose tracked box gives no pose
keeps its status: the next frame localises.

The tracked poses are filtered (:class:`PoseFilter`): the pose is a random walk between frames (per frame,
``rotation_noise_deg`` about each camera axis and ``translation_noise`` object diameters along each), each
frame's PnP pose with its 6×6 covariance (``PoseResult.pose_covariance``) is a measurement of it, and the
result is their information-weighted fusion (a Kalman update in the camera-frame perturbation of
docs/ARCHITECTURE.md §1).  A measurement whose Mahalanobis distance² from the prediction exceeds ``gate``
(the target moved more than the walk allows, or one of the two is wrong) is rejected — the prediction
stands, its covariance grown by the walk — up to ``max_rejects`` frames in a row (a single wrong PnP pose,
e.g. the ring's mirror image, does not take the filter with it); the next one restarts the filter at the
measurement (the target did move), as do a frame without a pose or without a covariance and a frame
re-localised in doubt (a jump the box sees at once).  The result then carries the filtered pose and
covariance; its ``extra["filter"]`` says the distance², whether it fused and whether it was rejected.
The next frame's box is projected with the filtered pose.  A caller that keeps the poses itself
(``remember=False``, ``hvnet eval``) gets the frame's own PnP pose.

``motion="velocity"`` (:class:`VelocityPoseFilter`) adds the pose's change per frame to the state (constant
velocity, the change itself a random walk) for targets that turn or move steadily; the random walk is the
default (docs/BENCHMARKS.md 'Tracking on a sequence': chosen on validation sequences, approaching and turning).

The prediction is also a temporal prior for the PnP (``prior``, on by default with the filter): a frame's
keypoints can fit two poses almost equally well — the docking ring's coplanar keypoints at a metre or more
give a pose and its out-of-plane mirror image a few tenths of a pixel apart — and PnP alone picks one by those
tenths.  Before the update the weighted PnP is run again from the prediction
(:meth:`~hvnet.runtime.PoseEstimator.pose_near`: the local minimum nearest it), and of the frame's own pose and
that one the pose with the lower ``cost + d²`` stands — ``cost`` the weighted reprojection cost ``Σ rᵀ Σ⁻¹ r``,
``d²`` its Mahalanobis distance² from the prediction under the prediction's covariance: the larger
posterior of the two modes, keypoints and motion together.  A target that really moved fits its keypoints
far better at its own pose than near the prediction, so the frame's pose stands there (and the gate then
restarts the filter); ``extra["prior"]`` says both costs and which pose stood.

Whole-frame models have no box: :meth:`Tracker.track` is then plain ``estimate``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from hvnet.common.checks import check_int, check_positive
from hvnet.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from hvnet.geometry.zoom import box_iou, projected_box
from hvnet.runtime.overlay import box_corners
from hvnet.runtime.zoom import clip_box

__all__ = [
    "Tracker",
    "PoseFilter",
    "BOX_SOURCES",
    "TRACK_MIN_IOU",
    "RELOCALIZE_EVERY",
    "ROTATION_NOISE_DEG",
    "TRANSLATION_NOISE",
    "FILTER_GATE",
    "MAX_REJECTS",
    "MOTIONS",
    "VelocityPoseFilter",
    "track_points",
]

#: Where a zoom-in result's box came from: pass 1, the caller, the previous pose.
BOX_SOURCES = ("localizer", "given", "track")
#: A tracked frame whose pose projects a box overlapping the tracked box by less than this IoU is
#: estimated again from the localiser's box (module docstring).
TRACK_MIN_IOU = 0.5
#: The localiser runs after this many tracked frames in a row (0: only when lost or in doubt).
RELOCALIZE_EVERY = 10
#: The pose filter's random walk per frame: degrees about each camera axis, object diameters along each
#: (chosen with MAX_REJECTS on validation sequences apart from the reported ones: docs/BENCHMARKS.md
#: 'Tracking on a sequence').
ROTATION_NOISE_DEG = 0.5
TRANSLATION_NOISE = 0.05
#: A measurement farther than this Mahalanobis distance² from the filter's prediction is rejected (the
#: prediction stands) up to MAX_REJECTS times in a row; the next one restarts the filter at the measurement.
FILTER_GATE = 50.0
MAX_REJECTS = 2
#: The pose filter's motion models (Tracker ``motion``): a random walk of the pose, or constant velocity.
MOTIONS = ("walk", "velocity")
#: Constant velocity: the velocity's walk per frame (degrees about each axis; object diameters along each) and
#: its spread at a (re)start, where it is taken as zero (degrees and diameters per frame).
ACCELERATION_NOISE_DEG = 0.2
ACCELERATION_NOISE = 0.01
VELOCITY_SD_DEG = 2.0
VELOCITY_SD = 0.05


class PoseFilter:
    """A random-walk pose filter fed with PnP poses and their covariances (module docstring).

    rotation_noise_deg: the walk's standard deviation per frame about each camera axis (degrees).
    translation_noise_mm: the same along each camera axis (mm).  gate: the Mahalanobis distance² of a
    measurement from the prediction above which it is rejected (the prediction stands), ``max_rejects`` times
    in a row at most; the next such measurement restarts the filter there (0: every one restarts it).
    """

    def __init__(
        self,
        rotation_noise_deg: float,
        translation_noise_mm: float,
        gate: float = FILTER_GATE,
        max_rejects: int = MAX_REJECTS,
    ):
        r = np.radians(check_positive(rotation_noise_deg, "rotation_noise_deg"))
        t = check_positive(translation_noise_mm, "translation_noise_mm")
        self.process = np.diag([r * r] * 3 + [t * t] * 3)
        self.gate = check_positive(gate, "gate")
        self.max_rejects = check_int(max_rejects, "max_rejects", 0)
        self.reset()

    def reset(self) -> None:
        self.state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (R_m2c, t_m2c, covariance)
        self.rejected = 0  # measurements rejected in a row by the gate

    def prediction(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The next frame's predicted ``(R, t, covariance)`` (the state with one step of the walk added), or
        None before the first measurement."""
        if self.state is None:
            return None
        R, t, cov = self.state
        return R, t, cov + self.process

    def distance2(self, R, t, prediction=None) -> float | None:
        """The Mahalanobis distance² of a pose from :meth:`prediction` under its covariance (None without one);
        prediction: that prediction when the caller already has it (it is not computed again)."""
        pred = self.prediction() if prediction is None else prediction
        if pred is None:
            return None
        Rp, tp, P = pred
        d = np.concatenate([matrix_to_axis_angle(np.asarray(R, np.float64) @ Rp.T), np.asarray(t, np.float64) - tp])
        try:
            return float(d @ np.linalg.solve(P, d))
        except np.linalg.LinAlgError:
            return None

    def update(self, R, t, covariance) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict]:
        """Fuse one measured pose; returns the filtered ``(R, t, covariance, info)``.  info: ``fused`` (bool)
        and ``d2`` (the measurement's Mahalanobis distance² from the prediction; None when it restarted
        without one)."""
        R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
        cov = None if covariance is None else np.asarray(covariance, dtype=np.float64)
        if cov is None or not np.all(np.isfinite(cov)):
            self.state = None  # nothing to weigh it by: no filtering until a measurement with a covariance
            return R, t, cov, {"fused": False, "d2": None}
        if self.state is None:
            self.state = (R, t, cov)
            return R, t, cov, {"fused": False, "d2": None}
        Rp, tp, cp = self.state
        prior = cp + self.process
        # The prediction in the measurement's perturbation: R_p = exp([d_r]x) R, t_p = t + d_t.
        d = np.concatenate([matrix_to_axis_angle(Rp @ R.T), tp - t])
        try:
            d2 = float(d @ np.linalg.solve(prior + cov, d))
            info_p, info_m = np.linalg.inv(prior), np.linalg.inv(cov)
            fused_cov = np.linalg.inv(info_p + info_m)
        except np.linalg.LinAlgError:
            self.state = (R, t, cov)
            return R, t, cov, {"fused": False, "d2": None}
        if not np.isfinite(d2) or d2 > self.gate:
            if self.rejected < self.max_rejects:  # an outlier until more follow: the prediction stands
                self.rejected += 1
                self.state = (Rp, tp, prior)
                return Rp, tp, prior, {"fused": False, "d2": d2, "rejected": True}
            self.state, self.rejected = (R, t, cov), 0
            return R, t, cov, {"fused": False, "d2": d2}
        self.rejected = 0
        x = fused_cov @ (info_p @ d)
        R_f, t_f = axis_angle_to_matrix(x[:3]) @ R, t + x[3:]
        fused_cov = 0.5 * (fused_cov + fused_cov.T)
        self.state = (R_f, t_f, fused_cov)
        return R_f, t_f, fused_cov, {"fused": True, "d2": d2}


class VelocityPoseFilter(PoseFilter):
    """A constant-velocity pose filter (``motion="velocity"``, module docstring): the state is the pose and its
    change per frame (a rotation vector in the camera frame and a translation, rad and mm per frame), the pose
    moves by that change each frame and the change itself walks — ``rotation_noise_deg`` and
    ``translation_noise_mm`` are then the walk of the *velocity* per frame (white-noise acceleration, the
    discrete model's ``Q = σ² [[1/4, 1/2], [1/2, 1]]`` per axis).  A (re)start takes the measured pose with a
    velocity of zero, uncertain by ``velocity_sd_deg`` / ``velocity_sd_mm`` per frame.  Gate, rejections and
    the outputs are :class:`PoseFilter`'s; a rejected frame coasts on the velocity."""

    def __init__(
        self,
        rotation_noise_deg: float,
        translation_noise_mm: float,
        gate: float = FILTER_GATE,
        max_rejects: int = MAX_REJECTS,
        *,
        velocity_sd_deg: float,
        velocity_sd_mm: float,
    ):
        super().__init__(rotation_noise_deg, translation_noise_mm, gate, max_rejects)
        q = np.diag(self.process)
        self.process = np.block([[np.diag(q / 4), np.diag(q / 2)], [np.diag(q / 2), np.diag(q)]])
        vr = np.radians(check_positive(velocity_sd_deg, "velocity_sd_deg"))
        vt = check_positive(velocity_sd_mm, "velocity_sd_mm")
        self.velocity_prior = np.diag([vr * vr] * 3 + [vt * vt] * 3)

    def reset(self) -> None:
        super().reset()
        self.velocity = np.zeros(6)

    def _start(self, R, t, cov):
        self.velocity = np.zeros(6)
        P = np.zeros((12, 12))
        P[:6, :6], P[6:, 6:] = cov, self.velocity_prior
        self.state, self.rejected = (R, t, P), 0

    def _predict(self):
        R, t, P = self.state
        w = self.velocity
        F = np.eye(12)
        F[:6, 6:] = np.eye(6)
        return axis_angle_to_matrix(w[:3]) @ R, t + w[3:], F @ P @ F.T + self.process

    def prediction(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The next frame's predicted ``(R, t, covariance)`` (6×6, the pose's block), or None before the first
        measurement."""
        if self.state is None:
            return None
        Rp, tp, P = self._predict()
        return Rp, tp, P[:6, :6]

    def update(self, R, t, covariance) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict]:
        """:meth:`PoseFilter.update` for the constant-velocity state (the returned covariance: the pose's 6×6)."""
        R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
        cov = None if covariance is None else np.asarray(covariance, dtype=np.float64)
        if cov is None or not np.all(np.isfinite(cov)):
            self.state = None
            self.velocity = np.zeros(6)
            return R, t, cov, {"fused": False, "d2": None}
        if self.state is None:
            self._start(R, t, cov)
            return R, t, cov, {"fused": False, "d2": None}
        Rp, tp, P = self._predict()
        y = np.concatenate([matrix_to_axis_angle(R @ Rp.T), t - tp])  # the measurement about the prediction
        try:
            S = P[:6, :6] + cov
            d2 = float(y @ np.linalg.solve(S, y))
            gain = np.linalg.solve(S, P[:6, :]).T  # (12, 6): P Hᵀ S⁻¹ with H = [I 0]
        except np.linalg.LinAlgError:
            self._start(R, t, cov)
            return R, t, cov, {"fused": False, "d2": None}
        if not np.isfinite(d2) or d2 > self.gate:
            if self.rejected < self.max_rejects:  # coast: the prediction stands, the velocity kept
                self.rejected += 1
                self.state = (Rp, tp, P)
                return Rp, tp, P[:6, :6], {"fused": False, "d2": d2, "rejected": True}
            self._start(R, t, cov)
            return R, t, cov, {"fused": False, "d2": d2}
        self.rejected = 0
        x = gain @ y
        R_f, t_f = axis_angle_to_matrix(x[:3]) @ Rp, tp + x[3:6]
        self.velocity = self.velocity + x[6:]
        P_f = P - gain @ P[:6, :]
        P_f = 0.5 * (P_f + P_f.T)
        self.state = (R_f, t_f, P_f)
        return R_f, t_f, P_f[:6, :6], {"fused": True, "d2": d2}


def track_points(info) -> np.ndarray:
    """(N, 3) mm model points whose projected box is the tracking box of a model's
    :class:`~hvnet.runtime.ModelInfo` (module docstring)."""
    if getattr(info, "track_points_3d", None) is not None:
        return np.asarray(info.track_points_3d, dtype=np.float64)
    if getattr(info, "bbox_3d", None) is not None:
        return box_corners(info.bbox_3d)
    return np.asarray(info.keypoints_3d, dtype=np.float64)


class Tracker:
    """The tracking state of one stream through a :class:`~hvnet.runtime.PoseEstimator` (module docstring).

    ``track(image_rgb, K=None) -> PoseResult`` (``result.tracked``: the box came from the
    previous pose; ``box_source`` ``"localizer"`` otherwise); ``reset()`` forgets the pose;
    ``observe(R_m2c, t_m2c)`` sets the pose the next box comes from (``hvnet eval`` feeds the pose of its
    first PnP variant, which is the pipeline's own when the pipeline is configured with it).  The estimator
    is used through its public :meth:`~hvnet.runtime.PoseEstimator.estimate` only.

    min_iou: the agreement a tracked pose must keep with its box (:data:`TRACK_MIN_IOU`; 0: never in doubt).
    relocalize_every: localise after this many tracked frames in a row (:data:`RELOCALIZE_EVERY`; 0: never).
    filter_poses: filter the poses (:class:`PoseFilter`; default: the estimator's ``track_filter``, else True);
    prior: the prediction as a temporal prior for the PnP (module docstring; default: the estimator's
    ``track_prior``, else True; needs the filter);
    rotation_noise_deg, translation_noise: its walk per frame (:data:`ROTATION_NOISE_DEG`, degrees;
    :data:`TRANSLATION_NOISE`, object diameters — the metadata's ``diameter_mm``, else the tracking points'
    extent); gate: :data:`FILTER_GATE`; max_rejects: :data:`MAX_REJECTS`;
    motion: the filter's motion model, ``"walk"`` (:class:`PoseFilter`) or ``"velocity"``
    (:class:`VelocityPoseFilter`, whose velocity walks by acceleration_noise_deg, :data:`ACCELERATION_NOISE_DEG`,
    and acceleration_noise, :data:`ACCELERATION_NOISE` diameters, per frame; :data:`MOTIONS`, the first the default).
    Each defaults to the estimator's ``track_*`` attribute where it has one.
    """

    def __init__(
        self,
        estimator,
        *,
        min_iou: float | None = None,
        relocalize_every: int | None = None,
        filter_poses: bool | None = None,
        prior: bool | None = None,
        rotation_noise_deg: float | None = None,
        translation_noise: float | None = None,
        gate: float | None = None,
        max_rejects: int | None = None,
        motion: str | None = None,
        acceleration_noise_deg: float | None = None,
        acceleration_noise: float | None = None,
    ):
        self.estimator = estimator
        self.points = track_points(estimator.info)
        if min_iou is None:
            min_iou = getattr(estimator, "track_min_iou", TRACK_MIN_IOU)
        if relocalize_every is None:
            relocalize_every = getattr(estimator, "track_relocalize_every", RELOCALIZE_EVERY)
        if isinstance(min_iou, bool) or not (isinstance(min_iou, (int, float)) and 0.0 <= min_iou <= 1.0):
            raise ValueError(f"min_iou: expected an IoU in [0, 1], got {min_iou!r}")
        self.min_iou = float(min_iou)
        self.relocalize_every = check_int(relocalize_every, "relocalize_every", 0)

        def setting(value, name, default):
            return getattr(estimator, f"track_{name}", default) if value is None else value

        use = setting(filter_poses, "filter", True)
        if not isinstance(use, (bool, np.bool_)):
            raise ValueError(f"filter_poses: expected true or false, got {use!r}")
        use_prior = setting(prior, "prior", True)
        if not isinstance(use_prior, (bool, np.bool_)):
            raise ValueError(f"prior: expected true or false, got {use_prior!r}")
        self.prior = bool(use_prior) and bool(use)
        self.pose_filter: PoseFilter | None = None
        if use:
            diameter = float(getattr(estimator.info, "diameter_mm", 0.0) or 0.0)
            if not diameter > 0:  # no diameter stored: the tracking points' extent stands in for it
                diameter = float(np.ptp(self.points, axis=0).max()) if len(self.points) else 0.0
            if not diameter > 0:
                raise ValueError("filter_poses: the metadata has no object size to scale translation_noise by")
            gate_args = (setting(gate, "filter_gate", FILTER_GATE), setting(max_rejects, "filter_rejects", MAX_REJECTS))
            kind = setting(motion, "motion", MOTIONS[0])
            if kind not in MOTIONS:
                raise ValueError(f"motion: expected one of {list(MOTIONS)}, got {kind!r}")
            if kind == "walk":
                noise = check_positive(
                    setting(translation_noise, "translation_noise", TRANSLATION_NOISE), "translation_noise"
                )
                self.pose_filter = PoseFilter(
                    setting(rotation_noise_deg, "rotation_noise_deg", ROTATION_NOISE_DEG), noise * diameter, *gate_args
                )
            else:
                noise = check_positive(
                    setting(acceleration_noise, "acceleration_noise", ACCELERATION_NOISE), "acceleration_noise"
                )
                self.pose_filter = VelocityPoseFilter(
                    setting(acceleration_noise_deg, "acceleration_noise_deg", ACCELERATION_NOISE_DEG),
                    noise * diameter,
                    *gate_args,
                    velocity_sd_deg=VELOCITY_SD_DEG,
                    velocity_sd_mm=VELOCITY_SD * diameter,
                )
        self.reset()

    def reset(self) -> None:
        self.last_pose: tuple[np.ndarray, np.ndarray] | None = None  # (R_m2c, t_m2c) of the last ok frame
        self.tracked_run = 0  # tracked frames since the localiser last ran
        if getattr(self, "pose_filter", None) is not None:
            self.pose_filter.reset()

    def observe(self, R_m2c, t_m2c) -> None:
        """The pose the next frame's box is projected with (None: lost, the next frame localises)."""
        self.last_pose = None if R_m2c is None or t_m2c is None else (np.asarray(R_m2c), np.asarray(t_m2c))

    def next_box(self, frame_size, K) -> np.ndarray | None:
        """The box the previous ok pose predicts in a frame of ``frame_size`` (H, W) seen with ``K``,
        or None (lost, behind the camera, outside the frame)."""
        if self.last_pose is None:
            return None
        box = projected_box(self.points, K, *self.last_pose)
        return None if box is None else clip_box(box, frame_size)

    def agreement(self, res, box, frame_size, K) -> float | None:
        """IoU of the box ``res``'s pose projects (clipped to the frame) with the ``box`` it was cropped from;
        None when there is no pose to compare."""
        if not res.success or res.R is None or res.t is None:
            return None
        got = projected_box(self.points, K, res.R, res.t)
        got = None if got is None else clip_box(got, frame_size)
        return 0.0 if got is None else box_iou(got, box)

    def track(self, image_rgb, K=None, *, box=None, remember: bool = True):
        """The next frame of the stream (module docstring).  box: the frame's box when there is no pose to
        track (an outside detector's, the ground truth's in ``hvnet eval crop=gt``; None: the localiser finds
        it); remember: keep the result's pose for the next frame (False: the caller :meth:`observe` gives one)."""
        est = self.estimator
        if getattr(est.info, "zoom", None) is None:
            return est.estimate(image_rgb, K)
        lost_box = box

        def fresh():
            self.tracked_run = 0
            return est.estimate(image_rgb, K) if lost_box is None else est.estimate(image_rgb, K, box=lost_box)

        t0 = time.perf_counter()
        box = size = K_box = None
        due = self.relocalize_every > 0 and self.tracked_run >= self.relocalize_every
        if self.last_pose is not None and not due and np.ndim(image_rgb) == 3:  # else estimate says what is wrong
            size = np.shape(image_rgb)[:2]
            K_box = est.camera(None, size) if K is None else K
            box = self.next_box(size, K_box)
        if box is None:
            res = fresh()
        else:
            res = est.estimate(image_rgb, K, box=box, rotation=self.last_pose[0])
            iou = self.agreement(res, box, size, K_box)
            if iou is not None and iou < self.min_iou:  # the pose disagrees with its box: pass 1 on this frame
                why = f"the tracked pose's box overlaps its crop's box by IoU {iou:.2f} < {self.min_iou:g}"
                res = fresh()
                res = replace(res, extra=dict(res.extra or {}, relocalized=why))
                if self.pose_filter is not None:  # in doubt of its own state: the filter starts again here
                    self.pose_filter.reset()
            else:
                self.tracked_run += 1
                projected_ms = 1e3 * (time.perf_counter() - t0) - float(res.timings.get("total", 0.0))
                timings = dict(res.timings)
                if "localize" in timings:  # the box's projection is this frame's pass 1
                    timings["localize"] = float(timings["localize"]) + max(0.0, projected_ms)
                res = replace(res, box_source="track", timings=timings)
        if remember:
            res = self._filtered(res, image_rgb, K, K_box)
            self.observe(res.R, res.t) if res.success else self.observe(None, None)
        return res

    def _filtered(self, res, image_rgb=None, K=None, K_frame=None):
        """``res`` with the filter's pose and covariance (module docstring), after the temporal prior when on;
        the filter restarts on a frame without a pose.  K_frame: the camera the frame was estimated with
        (None: ``K``, else the estimator's own for the frame's size)."""
        if self.pose_filter is None:
            return res
        if not res.success or res.R is None or res.t is None:
            self.pose_filter.reset()
            return res
        if self.prior and self.pose_filter.state is not None:
            if K_frame is None:
                K_frame = K if K is not None else self.estimator.camera(None, np.shape(image_rgb)[:2])
            res = self._with_prior(res, K_frame)
        R, t, cov, info = self.pose_filter.update(res.R, res.t, res.pose_covariance)
        return replace(res, R=R, t=t, pose_covariance=cov, extra=dict(res.extra or {}, filter=info))

    def _with_prior(self, res, K):
        """``res`` or its keypoints' PnP minimum nearest the filter's prediction, whichever has the lower
        ``cost + d²`` (module docstring)."""
        pred = self.pose_filter.prediction()
        near = self.estimator.pose_near(res, K, pred[0], pred[1])
        if near is None:
            return res
        d2_own = self.pose_filter.distance2(res.R, res.t, pred)
        d2_near = self.pose_filter.distance2(near["R"], near["t"], pred)
        if d2_own is None or d2_near is None:
            return res
        own, alt = near["own_cost"] + d2_own, near["cost"] + d2_near
        moved = float(np.degrees(np.linalg.norm(matrix_to_axis_angle(near["R"] @ np.asarray(res.R).T))))
        info = {"own": own, "near": alt, "rotation_deg": moved, "chose": "own"}
        if not alt < own:
            return replace(res, extra=dict(res.extra or {}, prior=info))
        info["chose"] = "near"
        return replace(
            res,
            R=near["R"],
            t=near["t"],
            reprojection_error=near["reprojection_error"],
            pose_covariance=near["covariance"],
            extra=dict(res.extra or {}, prior=info),
        )
