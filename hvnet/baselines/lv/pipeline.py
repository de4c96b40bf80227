"""One frame through the L–V paper's whole chain: the target's box and centre point, the
beacon line, L–V (paper and exact), and the corner baselines C–H, C–IPPE, C–EPnP.

The target's region comes from a detector box (the paper uses a YOLOv3 box; here the
ground-truth mask's bounding box in the controlled experiments, or a trained localiser's
box, :mod:`~hvnet.baselines.lv.detector`): the box grown by ``roi_margin_frac`` of its size
plus ``roi_margin_px`` on every side (:func:`grow_box`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hvnet.baselines.lv._util import yaml_default
from hvnet.baselines.lv.center import CenterPoint, center_from_mask, mask_box
from hvnet.baselines.lv.corners import CORNER_METHODS, BeaconCorners, detect_beacon_corners, pose_from_corners
from hvnet.baselines.lv.extraction import BeaconLine, ExtractionParams, extract_beacon_line
from hvnet.baselines.lv.solver import LV_METHODS, solve_lv
from hvnet.common.checks import dataclass_from_mapping
from hvnet.data.synth.objects import PLUG_BEACON_RADIUS_MM, PLUG_DIAMETER_MM, shore_plug_beacon_corners

__all__ = ["PipelineParams", "FrameEstimate", "grow_box", "detector_box", "estimate_frame"]


@dataclass(frozen=True)
class PipelineParams:
    """radius_mm: r of L–V (the beacon face's distance from the axis; None: the plug's,
      ``PLUG_BEACON_RADIUS_MM``).
    corners_3d: (4, 3) mm, the beacon face corners (model frame) for C–H / C–IPPE / C–EPnP.
    center_mode: ``"centroid"`` | ``"box"``; center_window: depth window half-size;
    axis_offset_mm: seen surface → axis along the ray (:mod:`~hvnet.baselines.lv.center`;
      None: the plug's radius, ``PLUG_DIAMETER_MM / 2``).
    roi_margin_frac, roi_margin_px: detector box growth (module docstring).
    region: ``"box"`` (the paper: segment the beacon inside the detector box) |
      ``"mask"`` (inside the target's mask too, as an instance-segmentation network gives).
    A field not given is ``configs/beacon.yaml``'s ``pipeline`` (``extraction``) value; corners_3d
    (no YAML key) is the shore plug's.
    """

    extraction: ExtractionParams = field(default_factory=ExtractionParams)
    radius_mm: float | None = yaml_default("pipeline", "radius_mm")
    corners_3d: np.ndarray = field(default_factory=shore_plug_beacon_corners)
    center_mode: str = yaml_default("pipeline", "center_mode")
    center_window: int = yaml_default("pipeline", "center_window")
    axis_offset_mm: float | None = yaml_default("pipeline", "axis_offset_mm")
    roi_margin_frac: float = yaml_default("pipeline", "roi_margin_frac")
    roi_margin_px: int = yaml_default("pipeline", "roi_margin_px")
    region: str = yaml_default("pipeline", "region")

    def __post_init__(self) -> None:
        if self.region not in ("box", "mask"):
            raise ValueError(f"pipeline.region: expected 'box' or 'mask', got {self.region!r}")
        radius = PLUG_BEACON_RADIUS_MM if self.radius_mm is None else self.radius_mm
        offset = PLUG_DIAMETER_MM / 2 if self.axis_offset_mm is None else self.axis_offset_mm
        object.__setattr__(self, "radius_mm", float(radius))
        object.__setattr__(self, "axis_offset_mm", float(offset))
        object.__setattr__(self, "center_mode", str(self.center_mode))
        object.__setattr__(self, "center_window", int(self.center_window))
        object.__setattr__(self, "roi_margin_frac", float(self.roi_margin_frac))
        object.__setattr__(self, "roi_margin_px", int(self.roi_margin_px))

    @classmethod
    def from_config(cls, pipeline, extraction) -> PipelineParams:
        """From the ``pipeline`` and ``extraction`` nodes of ``configs/beacon.yaml``; unknown
        and missing keys raise."""
        not_keys = [k for k in ("extraction", "corners_3d") if k in pipeline]
        if not_keys:
            raise ValueError(f"pipeline: unknown keys {not_keys} (configs/beacon.yaml: extraction is its own node)")
        given = {**pipeline, "extraction": ExtractionParams.from_config(extraction)}
        given["corners_3d"] = shore_plug_beacon_corners()
        return dataclass_from_mapping(cls, given, "pipeline", source="configs/beacon.yaml")


@dataclass
class FrameEstimate:
    """box: the detector box (x0, y0, x1, y1) or None; line: :class:`BeaconLine`;
    center: :class:`CenterPoint`; lv: method → :class:`LVResult`;
    corners: :class:`BeaconCorners` (None when not asked); corner_poses: table name → :class:`CornerPose`."""

    box: tuple | None
    line: BeaconLine
    center: CenterPoint
    lv: dict
    corners: BeaconCorners | None = None
    corner_poses: dict = field(default_factory=dict)


def grow_box(box, margin_frac: float, margin_px: int, shape) -> tuple[int, int, int, int] | None:
    """The detector box: ``box`` grown by ``margin_frac`` × its size + ``margin_px`` on every side,
    clipped to ``shape``; None stays None.

    box: ``(x0, y0, x1, y1)`` end-exclusive integer pixels (:func:`~hvnet.baselines.lv.center.mask_box`'s),
    or a float box of inclusive pixel centres (a localiser's, :class:`~hvnet.pose.localize.Localization`)
    given as ``np.ndarray``: its corners are rounded to pixels and its end made exclusive
    (``x1 + 1``), so a mask's inclusive box gives exactly the mask box's growth."""
    if box is None:
        return None
    if isinstance(box, np.ndarray):
        b = np.asarray(box, dtype=np.float64)
        if b.shape != (4,) or not np.all(np.isfinite(b)):
            raise ValueError(f"box: expected 4 finite numbers (x0, y0, x1, y1), got {box!r}")
        x0, y0, x1, y1 = (int(v) for v in np.floor(b + 0.5))
        x1, y1 = x1 + 1, y1 + 1
    else:
        x0, y0, x1, y1 = (int(v) for v in box)
    mx = int(round(margin_frac * (x1 - x0))) + int(margin_px)
    my = int(round(margin_frac * (y1 - y0))) + int(margin_px)
    h, w = shape[:2]
    return max(x0 - mx, 0), max(y0 - my, 0), min(x1 + mx, w), min(y1 + my, h)


def detector_box(mask, margin_frac: float, margin_px: int, shape) -> tuple[int, int, int, int] | None:
    """The mask's bounding box grown by ``margin_frac`` × its size + ``margin_px``, clipped to ``shape``
    (:func:`grow_box` of :func:`~hvnet.baselines.lv.center.mask_box`)."""
    return grow_box(mask_box(mask), margin_frac, margin_px, shape)


def estimate_frame(
    rgb, depth_mm, mask, K, params: PipelineParams | None = None, corners: bool = True, box=None
) -> FrameEstimate:
    """Run the chain on one frame.

    rgb: (H, W, 3) uint8 RGB; depth_mm: (H, W) mm (0 = no measurement); mask: (H, W)
    bool, the target; K: (3, 3) with fx ≈ fy (L–V uses fx).  corners: also run the
    corner baselines.  box: the grown detector box (:func:`grow_box`; None: the mask's,
    :func:`detector_box`); the centre point (and ``region="mask"``) still read ``mask``.
    Every stage reports its own status; nothing raises on a frame where the beacon or
    the target is missing.
    """
    params = params or PipelineParams()
    K = np.asarray(K, dtype=np.float64)
    if box is None:
        box = detector_box(mask, params.roi_margin_frac, params.roi_margin_px, np.shape(mask))
    else:
        box = tuple(int(v) for v in box)
    center = center_from_mask(
        mask, depth_mm, K, window=params.center_window, mode=params.center_mode, axis_offset_mm=params.axis_offset_mm
    )
    if box is None:
        line = BeaconLine(status="empty_region")
    else:
        line = extract_beacon_line(rgb, box, params.extraction, region_mask=mask if params.region == "mask" else None)
    lv = {
        m: solve_lv(
            line.start,
            line.end,
            center.pixel if center.ok else (np.nan, np.nan),
            center.cam,
            K[0, 0],
            params.radius_mm,
            method=m,
        )
        for m in LV_METHODS
    }
    est = FrameEstimate(box=box, line=line, center=center, lv=lv)
    if corners:
        if line.beacon_mask is None:
            est.corners = BeaconCorners(None, "no_beacon_pixels")
        else:
            near = 0.5 * (line.start + line.end) if line.ok else None
            est.corners = detect_beacon_corners(
                line.beacon_mask, offset=line.roi[:2], min_pixels=params.extraction.min_pixels, near=near
            )
        est.corner_poses = {
            name: pose_from_corners(est.corners.corners, params.corners_3d, K, method)
            for name, method in CORNER_METHODS.items()
        }
    return est
