"""The L–V paper's beacon solver and its corner baselines C–H, C–IPPE, C–EPnP (numpy + OpenCV; torch only
when a trained localiser is the detector).

Cao, Peng, Liu, "State Estimation of Axisymmetric Target Based on Beacon Linear
Features and View Relation", Sensors 21, 5750 (2021).  Modules:

* :mod:`~hvnet.baselines.lv.solver` — :func:`solve_lv` (eqs. 7–15, ``method="paper"``,
  and our exact variant ``method="exact"``) → :class:`LVResult`;
* :mod:`~hvnet.baselines.lv.extraction` — beacon line: HSV segmentation, Zhang–Suen
  thinning (:mod:`~hvnet.baselines.lv.thinning`), PPHT, least squares;
* :mod:`~hvnet.baselines.lv.center` — the centre point from a mask and the depth image;
* :mod:`~hvnet.baselines.lv.corners` — beacon corners and C–H / C–IPPE / C–EPnP;
* :mod:`~hvnet.baselines.lv.pipeline` — one frame through the whole chain;
* :mod:`~hvnet.baselines.lv.detector` — the target detector: the mask box or a checkpoint's localiser;
* :mod:`~hvnet.baselines.lv.tilt` — ours, §6: the rotation about X_C;
* :mod:`~hvnet.baselines.lv.config` — :class:`BeaconConfig`, the typed ``configs/beacon.yaml``;
* :mod:`~hvnet.baselines.lv.sim`, :mod:`~hvnet.baselines.lv.experiments`,
  :mod:`~hvnet.baselines.lv.report` — the reproduction of Tables 1–5 (`hvnet beacon`: :mod:`hvnet.apps.beacon`).
"""

from hvnet.baselines.lv.corners import CORNER_METHODS, CornerPose, detect_beacon_corners, pose_from_corners
from hvnet.baselines.lv.extraction import BeaconLine, ExtractionParams, extract_beacon_line
from hvnet.baselines.lv.solver import LV_METHODS, LVResult, solve_lv

__all__ = [
    "CORNER_METHODS",
    "CornerPose",
    "detect_beacon_corners",
    "pose_from_corners",
    "BeaconLine",
    "ExtractionParams",
    "extract_beacon_line",
    "LV_METHODS",
    "LVResult",
    "solve_lv",
]
