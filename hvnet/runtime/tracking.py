"""Following one object through a stream with a zoom-in model: the localiser only when lost.

While the previous frame's status was ``"ok"``, the next frame's box is the previous pose's
projection of the object's model points (the metadata's ``track_points_3d``: farthest-point
samples of its mesh, else the corners of ``bbox_3d``, else the keypoints), clipped to the frame
as the localiser's and the training's boxes are; the crop's padding (``zoom.padding``) leaves
room for the motion between frames.  The localiser runs (pass 1) on the first frame, after a
frame whose status was not ok, when the projected box is None (a point behind the camera) or
falls wholly outside the frame, and after :meth:`Tracker.reset`.  A roll-normalised file turns a
tracked frame's first crop with the previous pose, which usually settles the turn in one pass.  A
frame whose tracked box loses the object gives its status (no retry in the same frame): the next
frame localises.

Whole-frame models have no box: :meth:`Tracker.track` is then plain ``estimate``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from hvnet.geometry.zoom import projected_box
from hvnet.runtime.overlay import box_corners
from hvnet.runtime.zoom import clip_box

__all__ = ["Tracker", "BOX_SOURCES", "track_points"]

#: Where a zoom-in result's box came from: pass 1, the caller, the previous pose.
BOX_SOURCES = ("localizer", "given", "track")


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
    """

    def __init__(self, estimator):
        self.estimator = estimator
        self.points = track_points(estimator.info)
        self.reset()

    def reset(self) -> None:
        self.last_pose: tuple[np.ndarray, np.ndarray] | None = None  # (R_m2c, t_m2c) of the last ok frame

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

    def track(self, image_rgb, K=None, *, box=None, remember: bool = True):
        """The next frame of the stream (module docstring).  box: the frame's box when there is no pose to
        track (an outside detector's, the ground truth's in ``hvnet eval crop=gt``; None: the localiser finds
        it); remember: keep the result's pose for the next frame (False: the caller :meth:`observe` gives one)."""
        lost_box = box
        est = self.estimator
        if getattr(est.info, "zoom", None) is None:
            return est.estimate(image_rgb, K)
        t0 = time.perf_counter()
        img = image_rgb
        box = None
        if self.last_pose is not None and np.ndim(img) == 3:  # anything else: estimate says what is wrong
            size = np.shape(img)[:2]
            box = self.next_box(size, est.camera(None, size) if K is None else K)
        if box is None:
            res = est.estimate(img, K) if lost_box is None else est.estimate(img, K, box=lost_box)
        else:
            res = est.estimate(img, K, box=box, rotation=self.last_pose[0])
            projected_ms = 1e3 * (time.perf_counter() - t0) - float(res.timings.get("total", 0.0))
            timings = dict(res.timings)
            if "localize" in timings:  # the box's projection is this frame's pass 1
                timings["localize"] = float(timings["localize"]) + max(0.0, projected_ms)
            res = replace(res, box_source="track", timings=timings)
        if remember:
            self.observe(res.R, res.t) if res.success else self.reset()
        return res
