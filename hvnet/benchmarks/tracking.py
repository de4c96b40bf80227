"""Tracking benchmark: per-frame localisation vs the runtime's tracking on a sequence (numbers: docs/BENCHMARKS.md).

An exported zoom-in file runs through :class:`hvnet.runtime.PoseEstimator` on the frames of a BOP split in
frame order, each scene a stream of its own (e.g. ``hvnet synth sequence=true``: the HVNet paper's 40-position
approach, one scene per sequence), whole frames in, no ground truth before the metric, in several modes:

* ``per frame``: :meth:`~hvnet.runtime.PoseEstimator.estimate` — the localiser on every frame, the file's PnP;
* ``per frame, weighted``: the same with the ``weighted`` PnP (what a file recommending ``weighted_mask``, the
  demo's, gains from its mask fit: the pairing below);
* ``tracked``: :meth:`~hvnet.runtime.PoseEstimator.track` with the runtime's defaults (re-localise when a
  tracked pose disagrees with its box, and every ``RELOCALIZE_EVERY`` tracked frames);
* ``tracked, no prior``: ``track_prior=False`` — the pose filter without the temporal prior for the PnP;
* ``tracked, constant velocity``: ``track_motion="velocity"`` — the filter's constant-velocity model in place of
  the random walk;
* ``tracked, no filter``: ``track_filter=False`` — each frame's own PnP pose (no pose filter, no prior);
* ``tracked, no interval``: ``track_relocalize_every=0`` (only the doubt test);
* ``tracked, no doubt``: ``track_min_iou=0, track_relocalize_every=0`` — the tracker that never re-localises
  while it has a pose (it feeds on its own errors).

Per mode: ADD(-S) recall as k of n with its 95 % Wilson interval, the frames paired with the first mode
(``per frame``): how many pass only in this mode and how many only in the first, with McNemar's exact
two-sided p-value (the same frames in both modes: the paired test, far tighter than two intervals), the box's
mean IoU with the ground-truth visible-mask box, the median keypoint error (px, frames with keypoints), how
many frames ran the localiser, and the median latency.
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import numpy as np

from hvnet.common.tables import markdown_table
from hvnet.data.io.bop import BopReader
from hvnet.eval.card import wilson_interval
from hvnet.eval.metrics import ADD_RECALL_FRACTION, add, adds
from hvnet.geometry import project
from hvnet.geometry.zoom import box_from_mask, box_iou
from hvnet.runtime import PoseEstimator

__all__ = ["MODES", "bench_tracking", "format_tracking_report", "mcnemar_exact_p"]

#: The modes (module docstring): name → PoseEstimator settings, and whether it tracks.
MODES = {
    "per frame": ({}, False),
    "per frame, weighted": ({"pnp": "weighted"}, False),
    "tracked": ({}, True),
    "tracked, no prior": ({"track_prior": False}, True),
    "tracked, constant velocity": ({"track_motion": "velocity"}, True),
    "tracked, no filter": ({"track_filter": False}, True),
    "tracked, no interval": ({"track_relocalize_every": 0}, True),
    "tracked, no doubt": ({"track_min_iou": 0.0, "track_relocalize_every": 0}, True),
}


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """McNemar's exact two-sided p-value for paired pass/fail outcomes: ``only_a`` pairs pass only under A,
    ``only_b`` only under B (the discordant pairs; under the null each is a fair coin)."""
    for name, v in (("only_a", only_a), ("only_b", only_b)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name}: expected a count >= 0, got {v!r}")
    n = int(only_a) + int(only_b)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2.0**n
    return float(min(1.0, 2.0 * tail))


def _error_mm(R, t, s, pts, symmetric: bool) -> float:
    if R is None:
        return float("inf")
    return float((adds if symmetric else add)(R, t, s.R_m2c, s.t_m2c, pts))


def bench_tracking(model, root, *, split: str = "test", obj_id: int | None = None, threads: int = 1, modes=None):
    """Each mode of :data:`MODES` (or ``modes``, a subset of its names) on the frames of ``root``/``split`` in
    order (image id).  model: an ``hvnet export`` zoom-in file.  obj_id: the object (None: the file's).
    Returns ``{"frames", "model", "dataset", "rows": [...]}``, one row per mode."""
    model, root = Path(model), Path(root)
    probe = PoseEstimator(model, threads=threads)
    if not probe.info.is_zoom:
        raise ValueError(f"model: {model} is a whole-frame file; tracking needs a zoom-in export")
    oid = int(probe.info.obj_id if obj_id is None else obj_id)
    reader = BopReader(root, split=split, obj_ids=[oid])
    if len(reader) == 0:
        raise ValueError(f"root: no frames of object {oid} in {root} split {split}")
    samples = sorted(
        (reader.get_sample(i) for i in range(len(reader))), key=lambda s: (s.meta["scene_id"], s.meta["im_id"])
    )
    pts = reader.mesh(oid).vertices
    diameter = float(reader.models_info[oid]["diameter"])
    symmetric = probe.info.symmetric
    rows = []
    first = None  # the first mode's pass/fail per frame: the pairing of every other mode
    for name in modes or MODES:
        settings, tracks = MODES[name]
        est = PoseEstimator(model, threads=threads, **settings)
        errs, ious, kp_errs, localised, ms = [], [], [], 0, []
        scene = None
        for s in samples:
            if s.meta["scene_id"] != scene:  # a new sequence: the stream starts over
                scene = s.meta["scene_id"]
                est.reset()
            t0 = time.perf_counter()
            r = est.track(s.rgb, s.K) if tracks else est.estimate(s.rgb, s.K)
            ms.append(1e3 * (time.perf_counter() - t0))
            errs.append(_error_mm(r.R, r.t, s, pts, symmetric))
            if len(r.keypoints):
                gt_kp = project(probe.info.keypoints_3d, s.K, s.R_m2c, s.t_m2c)
                kp_errs.append(float(np.linalg.norm(r.keypoints - gt_kp, axis=1).mean()))
            gt = box_from_mask(s.mask)
            ious.append(0.0 if r.box is None or gt is None else box_iou(r.box, gt))
            localised += r.box_source == "localizer"
        passed = np.asarray(errs) < ADD_RECALL_FRACTION * diameter
        k = int(np.sum(passed))
        n = len(samples)
        lo, hi = wilson_interval(k, n)
        first = passed if first is None else first
        only_this, only_first = int(np.sum(passed & ~first)), int(np.sum(first & ~passed))
        rows.append(
            {
                "mode": name,
                "add_s_k": k,
                "n": n,
                "add_s_recall": k / n,
                "ci95": [lo, hi],
                "only_this": only_this,
                "only_first": only_first,
                "mcnemar_p": mcnemar_exact_p(only_this, only_first),
                "box_iou_mean": float(np.mean(ious)),
                "kp_err_px_median": float(np.median(kp_errs)) if kp_errs else None,
                "localized_frames": int(localised),
                "latency_ms_median": float(statistics.median(ms)),
            }
        )
    return {"frames": len(samples), "model": str(model), "dataset": f"{root} ({split}, obj {oid})", "rows": rows}


def format_tracking_report(result: dict) -> str:
    """The benchmark's table (markdown)."""
    rows = [
        [
            r["mode"],
            f"{r['add_s_k']}/{r['n']} = {r['add_s_recall']:.3f} [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]",
            "–" if i == 0 else f"+{r['only_this']} / −{r['only_first']} (p = {r['mcnemar_p']:.2g})",
            f"{r['box_iou_mean']:.3f}",
            "–" if r["kp_err_px_median"] is None else f"{r['kp_err_px_median']:.2f}",
            str(r["localized_frames"]),
            f"{r['latency_ms_median']:.1f}",
        ]
        for i, r in enumerate(result["rows"])
    ]
    first = result["rows"][0]["mode"] if result["rows"] else "the first mode"
    head = [
        "mode",
        "ADD(-S) k/n [95 %]",
        f"paired with {first}: frames only here / only there",
        "box IoU",
        "keypoint error (median px)",
        "frames localised",
        "median ms",
    ]
    title = f"{result['model']} on {result['dataset']}, {result['frames']} frames in order"
    return f"{title}\n\n{markdown_table(head, rows)}"
