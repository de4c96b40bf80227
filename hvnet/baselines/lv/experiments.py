"""The L–V paper's experiments (§4) on rendered shore-plug frames (``hvnet beacon``).

* **Table 1** (§4.1): line-extraction success η_L = N_L / N_P over ``frames``
  frames per sequence, ``repetitions`` sequences per depth z_C × light; the plug
  "shaken" (turning about its axis, two pendulum swings, a translation),
  motion-blurred.  N_P counts the frames in which the detector found the plug
  (``detector: gt``, the ground-truth mask's box: every frame with the plug in view;
  ``detector: localizer``: a box of the trained localiser with IoU ≥ 0.5 with the mask's
  box, :mod:`~hvnet.baselines.lv.detector`; a frame it misses is a detection failure, left
  out of N_P as the paper's "frames of successfully detecting plug" leave it, and reported
  as the detection rate N_P / N_view and in the end-to-end rate N_L / N_view); N_L those
  of N_P whose line L lies on the beacon: both ends of the beacon face's true centre line within
  ``success.band_frac`` × the beacon's nominal image width ``f · 12 mm / z``
  (at least ``success.min_offset_px``) of L, and L's direction within
  ``success.max_angle_deg``.  Any-line rates are reported beside.  With the
  localiser the sensor model covers the whole frame (the localiser reads all of it) and
  the mask box's chain runs on the same frames too (``gt_correct``: a paired comparison).
* **Tables 2–4** (§4.2): static scenes, the plug at a random position, θ about
  ``Y_C``, φ about ``Z_C``, and θ then φ; per row and method the estimates of
  ``static.valid_frames`` valid frames are averaged (the paper discards frames
  whose line or corners were not found: here a frame counts for L–V when its
  line was found and for a corner method when the corners were, so one failing
  detector does not empty the other's row; with ``detector: localizer`` a frame
  it misses is counted as a failure "detector miss"), for L–V (eqs. 7–15, "paper"), L–V
  exact (ours), C–H, C–IPPE and C–EPnP.  **Table 5** is Table 4's relative errors.
* **Extension** (ours, §6): ψ about ``X_C`` from the beacon's projected length
  and from the depth image (:mod:`~hvnet.baselines.lv.tilt`).

:class:`~hvnet.baselines.lv.config.BeaconConfig` holds the settings (``configs/beacon.yaml``),
:func:`beacon_experiments` runs its jobs; :func:`hvnet.apps.beacon.run_beacon` is the Hydra adapter
that aggregates and writes.

Randomness: job ``(kind, i, j, …)`` draws everything from
``Generator([seed, kind, i, j, …])``, so results do not depend on ``workers``.
Workers are spawned processes (no GL context crosses a fork).
The adapter writes ``results.json``, ``tables.md`` and ``beacon_*.png`` into ``out_dir``
(:func:`hvnet.baselines.lv.report.write`).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np
from tqdm.auto import tqdm

from hvnet.baselines.lv.config import BeaconConfig
from hvnet.baselines.lv.detector import DETECTION_IOU, load_detector
from hvnet.baselines.lv.pipeline import detector_box, estimate_frame, grow_box
from hvnet.baselines.lv.sim import PlugScene, plug_rotation, sensor_frame
from hvnet.baselines.lv.solver import LV_METHODS
from hvnet.baselines.lv.tilt import beacon_length_px, tilt_from_depth, tilt_from_length, tilt_sign_from_depth
from hvnet.data.synth.objects import PLUG_BEACON_LENGTH_MM, PLUG_BEACON_WIDTH_MM
from hvnet.geometry.zoom import box_from_mask, box_iou

__all__ = ["METHODS", "beacon_experiments", "sequence_job", "static_job"]

#: Table columns: L–V by the paper's equations, L–V exact (ours), the corner baselines.
METHODS = ("L-V", "L-V exact", "C-H", "C-IPPE", "C-EPnP")
_LV_NAMES = {"paper": "L-V", "exact": "L-V exact"}
_KIND = {"table1": 1, "table2": 2, "table3": 3, "table4": 4, "extension": 6}
# Extra pixels around the detector box that get the sensor model (blur support).
_REGION_PAD = 8


class _Context:
    """Per-process state: the scene (mesh, renderer), parameters, the detector (None: the mask box)."""

    def __init__(self, c: BeaconConfig, threads: int | None = None):
        self.c = c
        self.K = c.K
        self.scene = PlugScene(self.K, c.width, c.height, backend=c.render_backend)
        self.sensor = c.sensor
        self.params = c.pipeline
        self.kinds = c.background.kinds
        self.avoid_hue = None if c.background.beacon_colours else self.params.extraction.hue
        self.detector = load_detector(c.detector, c.detector_ckpt, threads=threads)

    def background(self, rng) -> np.ndarray:
        return self.scene.background(rng, self.kinds, self.avoid_hue)


_CTX: _Context | None = None


def _init_worker(c: BeaconConfig, threads: int | None = 1) -> None:
    global _CTX
    try:
        import cv2

        cv2.setNumThreads(1)  # the processes are the parallelism
    except Exception:  # pragma: no cover
        pass
    _CTX = _Context(c, threads)


def _region(box, pad: int = _REGION_PAD):
    return None if box is None else (box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad)


def _detect(ctx: _Context, rgb, mask) -> tuple[tuple | None, float]:
    """The localiser's grown box on ``rgb`` (None: no box) and the IoU of its raw box with the
    mask's box (NaN without either)."""
    loc = ctx.detector.detect(rgb)
    if loc is None:
        return None, math.nan
    truth = box_from_mask(mask)
    iou = math.nan if truth is None else float(box_iou(loc.box, truth))
    return grow_box(loc.box, ctx.params.roi_margin_frac, ctx.params.roi_margin_px, mask.shape), iou


def _rng(c: BeaconConfig, *keys: int) -> np.random.Generator:
    return np.random.default_rng([c.seed, *[int(k) for k in keys]])


# --------------------------------------------------------------------------- Table 1: shaken sequences


def _beacon_width_px(ctx: _Context, t) -> float:
    """The beacon's nominal image width (pixels) at the plug's depth (not foreshortened:
    a stripe turned 60° away is half as wide, and its visible side face shifts it)."""
    return float(ctx.K[0, 0]) * PLUG_BEACON_WIDTH_MM / float(t[2])


def _line_check(line, gt_px: np.ndarray, max_angle: float, max_offset: float) -> tuple[bool, float, float]:
    if not line.ok:
        return False, math.nan, math.nan
    d = line.end - line.start
    d = d / np.linalg.norm(d)
    g = gt_px[1] - gt_px[0]
    ang = math.degrees(math.acos(min(1.0, abs(float(d @ g)) / float(np.linalg.norm(g)))))
    n = np.array([-d[1], d[0]])
    off = float(np.max(np.abs((gt_px - line.start) @ n)))
    return (ang <= max_angle and off <= max_offset), ang, off


def sequence_job(ctx: _Context, depth_idx: int, light_idx: int, rep: int, example: bool = False) -> dict:
    """One Table-1 sequence (module docstring)."""
    c, t1 = ctx.c, ctx.c.table1
    z0 = t1.depths_mm[depth_idx]
    light_name = t1.lights[light_idx]
    rng = _rng(c, _KIND["table1"], depth_idx, light_idx, rep)
    mo = t1.motion
    ox, oy = t1.offset_mm
    x0, y0 = rng.uniform(-ox, ox), rng.uniform(-oy, oy)
    phases = rng.uniform(0.0, 2 * math.pi, 6)
    light, preset, gain = ctx.scene.light(light_name, rng)
    background = ctx.background(rng)
    amp, per = mo.xyz_mm, mo.xyz_period

    def pose(k: float):
        w = 2 * math.pi * k
        theta = mo.theta_deg * math.sin(w / mo.theta_period + phases[0])
        phi = mo.phi_deg * math.sin(w / mo.phi_period + phases[1])
        psi = mo.psi_deg * math.sin(w / mo.psi_period + phases[2])
        t = np.array(
            [
                x0 + amp[0] * math.sin(w / per[0] + phases[3]),
                y0 + amp[1] * math.sin(w / per[1] + phases[4]),
                z0 + amp[2] * math.sin(w / per[2] + phases[5]),
            ]
        )
        return plug_rotation(theta, phi, psi), t, (theta, phi, psi)

    sc = c.success
    keys = ["in_view", "detected", "box_iou", "found", "correct", "angle_err", "offset_err"]
    keys += ["theta", "phi", "psi", "lv_theta", "lv_exact_theta", "lv_phi"]
    if ctx.detector is not None:
        keys.append("gt_correct")
    rec: dict[str, list] = {k: [] for k in keys}

    def skip(detected: bool, iou: float, gt_correct: bool = False) -> None:
        rec["detected"].append(detected), rec["box_iou"].append(iou)
        for key in ("found", "correct"):
            rec[key].append(False)
        for key in ("angle_err", "offset_err", "lv_theta", "lv_exact_theta", "lv_phi"):
            rec[key].append(math.nan)
        if "gt_correct" in rec:
            rec["gt_correct"].append(gt_correct)

    ex = None
    half = 0.5 * float(ctx.sensor.exposure_frac)
    for k in range(t1.frames):
        R, t, (theta, phi, psi) = pose(k)
        clean = ctx.scene.render(R, t, light, background)
        gt_box = detector_box(clean["mask"], ctx.params.roi_margin_frac, ctx.params.roi_margin_px, clean["mask"].shape)
        rec["in_view"].append(gt_box is not None)
        rec["theta"].append(theta), rec["phi"].append(phi), rec["psi"].append(psi)
        if gt_box is None:
            skip(False, math.nan)
            continue
        gt = ctx.scene.beacon_line_px(R, t)
        Ra, ta, _ = pose(k - half)
        Rb, tb, _ = pose(k + half)
        motion = ctx.scene.beacon_line_px(Rb, tb).mean(0) - ctx.scene.beacon_line_px(Ra, ta).mean(0)
        flicker = gain * (1.0 + rng.uniform(-0.02, 0.02))
        # The localiser reads the whole frame: the sensor model everywhere (else only around the box).
        region = None if (example and k == 0) or ctx.detector is not None else _region(gt_box)
        rgb, depth = sensor_frame(clean["rgb"], clean["depth"], rng, preset, flicker, ctx.sensor, motion, region)
        max_off = max(sc.min_offset_px, sc.band_frac * _beacon_width_px(ctx, t))
        if ctx.detector is None:
            box, iou = gt_box, 1.0
        else:
            box, iou = _detect(ctx, rgb, clean["mask"])
            est_gt = estimate_frame(rgb, depth, clean["mask"], ctx.K, ctx.params, corners=False, box=gt_box)
            gt_ok = _line_check(est_gt.line, gt, sc.max_angle_deg, max_off)[0]
            if box is None:
                skip(False, iou, gt_ok)
                continue
            rec["gt_correct"].append(gt_ok)
        rec["detected"].append(bool(iou >= DETECTION_IOU)), rec["box_iou"].append(iou)
        est = estimate_frame(rgb, depth, clean["mask"], ctx.K, ctx.params, corners=False, box=box)
        ok, ang, off = _line_check(est.line, gt, sc.max_angle_deg, max_off)
        rec["found"].append(est.line.ok), rec["correct"].append(ok)
        rec["angle_err"].append(ang), rec["offset_err"].append(off)
        rec["lv_theta"].append(est.lv["paper"].theta_deg), rec["lv_exact_theta"].append(est.lv["exact"].theta_deg)
        rec["lv_phi"].append(est.lv["exact"].phi_deg)
        if example and k == 0:
            ex = _example(rgb, est, clean["mask"])
    out = {"kind": "table1", "depth_mm": z0, "light": light_name, "rep": rep, **rec}
    if ex is not None:
        out["example"] = ex
    return out


def _example(rgb, est, mask) -> dict:
    """What an overlay needs (kept small: the target's box crop only)."""
    x0, y0, x1, y1 = est.box
    pad = 12
    h, w = mask.shape
    X0, Y0, X1, Y1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
    return {
        "crop": rgb[Y0:Y1, X0:X1].copy(),
        "origin": (X0, Y0),
        "box": est.box,
        "line": None if not est.line.ok else (est.line.start.tolist(), est.line.end.tolist()),
        "segments": est.line.segments.tolist(),
        "corners": None if est.corners is None or not est.corners.ok else est.corners.corners.tolist(),
        "center": est.center.pixel.tolist(),
    }


# --------------------------------------------------------------------------- Tables 2–4 and the extension: static rows


def static_job(
    ctx: _Context, table: str, row: int, theta: float, phi: float, psi: float = 0.0, example: bool = False
) -> dict:
    """One static row: render once, then ``valid_frames`` valid noisy frames (module docstring)."""
    c, st = ctx.c, ctx.c.static
    want = c.extension.valid_frames if table == "extension" else st.valid_frames
    rng = _rng(c, _KIND[table], row)
    z = rng.uniform(*st.depth_mm)
    ox, oy = st.offset_mm
    t = np.array([rng.uniform(-ox, ox), rng.uniform(-oy, oy), z])
    R = plug_rotation(theta, phi, psi)
    light, preset, gain = ctx.scene.light(st.light, rng)
    clean = ctx.scene.render(R, t, light, ctx.background(rng))
    box = detector_box(clean["mask"], ctx.params.roi_margin_frac, ctx.params.roi_margin_px, clean["mask"].shape)
    values = {m: {"theta": [], "phi": [], "psi": []} for m in METHODS}
    tilt = {"length": [], "depth": [], "length_px": []}
    failures: dict[str, int] = {}
    tried = 0
    ex = None
    # A frame counts for a method when that method's chain worked (line for L–V; corners for
    # the corner methods); rows stop when every method has `want` frames or after max_frames.
    while box is not None and tried < st.max_frames and min(len(v["theta"]) for v in values.values()) < want:
        region = None if (example and ex is None) or ctx.detector is not None else _region(box)
        rgb, depth = sensor_frame(clean["rgb"], clean["depth"], rng, preset, gain, ctx.sensor, (0.0, 0.0), region)
        tried += 1
        frame_box = box
        if ctx.detector is not None:
            frame_box, iou = _detect(ctx, rgb, clean["mask"])
            if frame_box is None or not iou >= DETECTION_IOU:
                failures["detector miss"] = failures.get("detector miss", 0) + 1
                continue
        est = estimate_frame(rgb, depth, clean["mask"], ctx.K, ctx.params, corners=True, box=frame_box)
        results = {_LV_NAMES[m]: est.lv[m] for m in LV_METHODS} | est.corner_poses
        for name, r in results.items():
            if not r.ok:
                key = f"{name}: {_failure_reason(est, name.startswith('L-V'), r.status)}"
                failures[key] = failures.get(key, 0) + 1
                continue
            if len(values[name]["theta"]) >= want:
                continue
            values[name]["theta"].append(r.theta_deg)
            values[name]["phi"].append(r.phi_deg)
            values[name]["psi"].append(getattr(r, "psi_deg", 0.0))
        if example and ex is None and est.line.ok and est.corners.ok:
            ex = _example(rgb, est, clean["mask"])
        if table == "extension" and est.lv["exact"].ok and len(tilt["length"]) < want:
            lv = est.lv["exact"]
            length = beacon_length_px(est.line.beacon_mask, est.line.roi[:2], est.line.start, est.line.end)
            sign = tilt_sign_from_depth(depth, clean["mask"], est.line.start, est.line.end)
            res = tilt_from_length(
                length,
                lv.theta_deg,
                lv.phi_deg,
                est.center.cam,
                ctx.K,
                ctx.params.radius_mm,
                PLUG_BEACON_LENGTH_MM,
                sign=sign or 1,
            )
            tilt["length"].append(res.psi_deg)
            tilt["length_px"].append(length)
            tilt["depth"].append(tilt_from_depth(depth, clean["mask"], ctx.K, est.line.start, est.line.end).psi_deg)
    out = {
        "kind": "static",
        "table": table,
        "row": row,
        "true": {"theta": theta, "phi": phi, "psi": psi},
        "t_mm": t.tolist(),
        "frames_tried": tried,
        "valid": {m: len(v["theta"]) for m, v in values.items()},
        "values": values,
        "failures": failures,
    }
    if table == "extension":
        out["tilt"] = tilt
    if ex is not None:
        out["example"] = ex
    return out


def _failure_reason(est, is_lv: bool, status: str) -> str:
    """The first stage of the chain that failed."""
    if is_lv:
        stages = [("line", est.line.status), ("centre", est.center.status)]
    else:
        stages = [
            ("line", est.line.status if est.line.beacon_mask is None else "ok"),
            ("corners", est.corners.status if est.corners is not None else "not run"),
        ]
    for stage, st in stages:
        if st != "ok":
            return f"{stage} {st}"
    return status


# --------------------------------------------------------------------------- running


def _jobs(c: BeaconConfig) -> list[tuple]:
    jobs = []
    if "table1" in c.tables:
        t1 = c.table1
        for i in range(len(t1.depths_mm)):
            for j in range(len(t1.lights)):
                for r in range(t1.repetitions):
                    jobs.append(("table1", i, j, r, r == 0))
    examples = {"table2": 30.0, "table3": 20.0}
    if "table2" in c.tables:
        for i, th in enumerate(c.table2):
            jobs.append(("table2", i, float(th), 0.0, 0.0, float(th) == examples["table2"]))
    if "table3" in c.tables:
        for i, ph in enumerate(c.table3):
            jobs.append(("table3", i, 0.0, float(ph), 0.0, float(ph) == examples["table3"]))
    if "table4" in c.tables:
        for i, (th, ph) in enumerate(c.table4):
            jobs.append(("table4", i, float(th), float(ph), 0.0, (float(th), float(ph)) == (20.0, -20.0)))
    if "extension" in c.tables:
        e = c.extension
        for i, ps in enumerate(e.psi_deg):
            jobs.append(("extension", i, e.theta_deg, e.phi_deg, ps, False))
    return jobs


def _run_job(job: tuple) -> dict:
    if job[0] == "table1":
        return sequence_job(_CTX, job[1], job[2], job[3], example=job[4])
    return static_job(_CTX, *job)


def beacon_experiments(c: BeaconConfig) -> list[dict]:
    """Run every configured job (in ``workers`` spawned processes, or here); results in job order."""
    jobs = _jobs(c)
    # The longest jobs first so the pool's tail is short.
    order = sorted(range(len(jobs)), key=lambda i: jobs[i][0] != "table1")
    if not isinstance(c, BeaconConfig):
        raise ValueError(f"c: expected a BeaconConfig (hvnet.baselines.lv.config), got {type(c).__name__}")
    workers = c.workers
    workers = min(workers if workers > 0 else (os.cpu_count() or 1), max(len(jobs), 1))
    bar = tqdm(total=len(jobs), desc="hvnet beacon", unit="job", disable=not c.progress)
    results: list[dict | None] = [None] * len(jobs)
    if workers <= 1:
        _init_worker(c, None)
        for i in order:
            results[i] = _run_job(jobs[i])
            bar.update()
    else:
        with ProcessPoolExecutor(
            workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(c,)
        ) as pool:
            futures = {pool.submit(_run_job, jobs[i]): i for i in order}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                bar.update()
    bar.close()
    return results
