#!/usr/bin/env python
"""Onboard speed of the zoom-in pipeline: 480×640 frames → localiser (120×160) → 128×128 crop →
the default full-size HVNet (output stride 8, confidence net 32–256, Hough voting in the graph)
→ PnP, in onnxruntime fp32 on CPU threads; localise + estimate, and tracking (the box from the
previous pose, no localiser pass).  Prints Markdown tables with the machine (docs/BENCHMARKS.md,
"Zoom-in onboard runtime").

    python scripts/bench_zoom_runtime.py               # the default model (a few minutes: the export)
    python scripts/bench_zoom_runtime.py --quick       # narrow decoder + confidence net, 64×64 crop: a smoke run

What is timed (median of ``--repeats`` calls after ``--warmup``, frames/s = calls / wall time):

* ``localise + estimate``: ``PoseEstimator.estimate(frame, K)``; ``tracking``:
  ``PoseEstimator.track(frame, K)`` with the previous pose set before each call (so every call
  tracks: random weights give no pose to track from);
* the stages: pass 1 (the graph with the 120×160 frame and a dummy crop), pass 2 (the 128×128
  crop and a dummy frame), the graph on two dummies (what the dummy branch of either pass costs at
  most), each with the runtime's empty-batch dummy (0, 3, h, w) and with one black image of the
  input's fixed size (what the runtime's fallback for a graph that refused an empty batch costs), and
  the runtime's own steps (``localize`` / ``crop`` / ``network`` / ``pnp``);
* the FLOP floor: the networks' GFLOP (``torch.utils.flop_counter``, convolutions) ÷ this
  machine's dense-convolution rate in onnxruntime fp32 (:func:`hvnet.benchmarks.inference.dense_conv_rate`),
  as docs/BENCHMARKS.md "Inference" defines it (pass 2 includes the Hough voting, which is no FLOPs).

Random weights (timings do not depend on them), made to see an object: the localiser's and the
keypoint network's segmentation heads are set so that every pixel is object (the whole frame is
the box; the whole crop is mask: Hough voting's and PnP's work is done as with a real object).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hvnet.benchmarks.inference import dense_conv_rate
from hvnet.benchmarks.models import count_flops, default_zoom_hvnet
from hvnet.common.machine import machine_info
from hvnet.data.synth.objects import builtin_object
from hvnet.export import ModelDescription, ParityOptions, export_onnx
from hvnet.export.images import load_planned_frames, plan_images
from hvnet.models import HVNet
from hvnet.pose import ObjectInfo
from hvnet.runtime import PoseEstimator, crop_frame, localizer_input

FRAME = (480, 640)
TARGETS = {"localise + estimate": 4.0, "tracking": 6.0}  # frames/s


def build_model(quick: bool) -> tuple[HVNet, dict]:
    """The default model of configs/model/hvnet.yaml (+ its localiser) and data.zoom's crop, or (quick)
    a tiny one (:func:`hvnet.benchmarks.models.default_zoom_hvnet`); random weights, every pixel
    object (module docstring)."""
    model, zoom = default_zoom_hvnet(quick)
    with torch.no_grad():
        n = model.stage1.seg_channels
        model.stage1.head.weight[:n] = 0.0
        model.stage1.head.bias[:n] = torch.tensor([10.0] if n == 1 else [-10.0, 10.0])
        model.localizer.head.weight.zero_()
        model.localizer.head.bias.fill_(10.0)
    return model, zoom


def stats(times_s: list[float]) -> dict:
    ms = sorted(1e3 * t for t in times_s)
    p90 = ms[min(len(ms) - 1, int(0.9 * len(ms)))]
    return {"median_ms": statistics.median(ms), "p90_ms": p90, "min_ms": ms[0], "n": len(ms)}


def time_fn(fn, warmup: int, repeats: int) -> dict:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return stats(times)


def time_pipeline(call, frames, warmup: int, repeats: int) -> dict:
    """frames/s and the median of each timing the results report."""
    for i in range(warmup):
        call(frames[i % len(frames)])
    results, t0 = [], time.perf_counter()
    for i in range(repeats):
        results.append(call(frames[i % len(frames)]))
    wall = time.perf_counter() - t0
    row = stats([r.timings["total"] / 1e3 for r in results])
    for k in ("localize", "crop", "preprocess", "network", "voting", "pnp"):
        row[f"{k}_ms"] = statistics.median(r.timings[k] for r in results)
    row["frames_per_s"] = repeats / wall
    row["statuses"] = sorted({r.status for r in results})
    row["box_sources"] = sorted({r.box_source for r in results})
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="narrow heads, 64x64 crop, 5 repeats (smoke run)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="also write every number here")
    ap.add_argument("--onnx", type=Path, default=None, help="time this export of the same model (skip the export)")
    ap.add_argument("--out-dir", type=Path, default=None, help="keep the exported zoom.onnx here")
    args = ap.parse_args(argv)
    repeats = 5 if args.quick else args.repeats
    t_start = time.perf_counter()
    load_before = os.getloadavg()[0]
    torch.set_num_threads(args.threads)

    model, zoom = build_model(args.quick)
    S, loc_size = zoom["size"], tuple(model.localizer.input_size)
    ring = builtin_object("docking_ring")
    obj = ObjectInfo(1, "docking_ring", float(ring.info["diameter"]), False, ring.keypoints_3d)
    frames = load_planned_frames(plan_images(obj), 4, size=FRAME, seed=0)
    K = frames.camera_K

    with torch.inference_mode():
        gflop_crop = count_flops(lambda: model.forward(torch.zeros(1, 3, S, S), vote=False)) / 1e9
        gflop_loc = count_flops(lambda: model.localizer(torch.zeros(1, 3, *loc_size))) / 1e9
    rate_repeats = 3 if args.quick else 10
    rates = [dense_conv_rate(threads=args.threads, repeats=rate_repeats)["ort_fp32_gflops"]]

    with tempfile.TemporaryDirectory(prefix="hvnet_bench_zoom_") as tmp:
        t = time.perf_counter()
        path = args.onnx
        if path is None:
            out = (args.out_dir or Path(tmp)) / "zoom.onnx"
            describe = ModelDescription(
                obj=obj, input_size=(S, S), camera_K=K, camera_size=FRAME, zoom=zoom, config={"benchmark": "zoom"}
            )
            parity = ParityOptions(threads=args.threads)
            path = export_onnx(
                model,
                out,
                describe=describe,
                images=frames.images[:2],
                boxes=frames.boxes[:2],
                parity=parity,
                progress=False,
            ).path
        export_s = time.perf_counter() - t if args.onnx is None else None
        file_mb = path.stat().st_size / 2**20
        est = PoseEstimator(path, threads=args.threads)
        sess, info = est.session, est.info
        crop_in, frame_in = "image", info.localizer.input
        small = localizer_input(frames.images[0], loc_size).transpose(2, 0, 1)[None].copy()
        crop = crop_frame(frames.images[0], frames.boxes[0], S, zoom["padding"])[0].transpose(2, 0, 1)[None].copy()
        outs = [o.name for o in sess.get_outputs()]
        loc_out = info.localizer.output
        crop_outs = [o for o in outs if o != loc_out]
        stages = {}
        for batch, what in ((0, "empty-batch"), (1, "one black image")):
            dc = np.zeros((batch, 3, S, S), np.uint8)  # the file's fixed input sizes
            df = np.zeros((batch, 3, *loc_size), np.uint8)
            runs = {
                f"pass 1: localiser + {what} dummy crop": (
                    f"{loc_size[0]}x{loc_size[1]}",
                    gflop_loc,
                    lambda dc=dc: sess.run([loc_out], {frame_in: small, crop_in: dc}),
                ),
                f"pass 2: HVNet + Hough + {what} dummy frame": (
                    f"{S}x{S}",
                    gflop_crop,
                    lambda df=df: sess.run(crop_outs, {crop_in: crop, frame_in: df}),
                ),
                f"the graph on two {what} dummies": (
                    "dummies",
                    gflop_loc + gflop_crop if batch else 0.0,
                    lambda dc=dc, df=df: sess.run(outs, {crop_in: dc, frame_in: df}),
                ),
            }
            for name, (inp, g, fn) in runs.items():
                stages[name] = (inp, g, time_fn(fn, 2, repeats))
        dummies = est.dummy_shapes
        pose = (np.eye(3), np.array([0.0, 0.0, 1500.0]))

        def tracked(frame):
            est.tracker.last_pose = pose
            return est.track(frame, K)

        pipelines = {
            "localise + estimate": time_pipeline(lambda f: est.estimate(f, K), frames.images, args.warmup, repeats),
            "tracking": time_pipeline(tracked, frames.images, args.warmup, repeats),
        }
    rates.append(dense_conv_rate(threads=args.threads, repeats=rate_repeats)["ort_fp32_gflops"])
    rate = max(rates)  # the floor: the best rate this machine reached, before or after the timings
    floor_frame_ms = 1e3 * (gflop_loc + gflop_crop) / rate
    floor_track_ms = 1e3 * gflop_crop / rate
    result = {
        "machine": machine_info() | {"threads": args.threads, "onnxruntime_rate_gflops": rate, "rates": rates},
        "model": {"crop": S, "padding": zoom["padding"], "localizer": list(loc_size), "quick": args.quick},
        "runtime_dummies": {k: list(v) for k, v in dummies.items()},
        "export_s": export_s,
        "file_mb": file_mb,
        "stages": {k: {"input": i, "GFLOP": g, **st, "floor_ms": 1e3 * g / rate} for k, (i, g, st) in stages.items()},
        "pipelines": pipelines,
        "floor_ms": {"localise + estimate": floor_frame_ms, "tracking": floor_track_ms},
        "wall_s": time.perf_counter() - t_start,
        "load_average_1min": [load_before, os.getloadavg()[0]],
    }
    print(format_report(result))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2))
    return result


def format_report(r: dict) -> str:
    m = r["machine"]
    export = "–" if r["export_s"] is None else f"{r['export_s']:.0f}"
    lines = [
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['threads']} onnxruntime threads, "
        f"onnxruntime fp32 dense 3×3 convolution {m['onnxruntime_rate_gflops']:.1f} GFLOP/s (best of before / after "
        f"the timings: {', '.join(f'{v:.1f}' for v in m['rates'])}); "
        f"crop {r['model']['crop']}×{r['model']['crop']} (padding {r['model']['padding']}), localiser "
        f"{r['model']['localizer'][0]}×{r['model']['localizer'][1]}; file {r['file_mb']:.1f} MB, export "
        f"{export} s, "
        f"whole run {r['wall_s']:.0f} s; the runtime's dummies: {r['runtime_dummies']}; load average (1 min) "
        f"{r['load_average_1min'][0]:.1f} before, {r['load_average_1min'][1]:.1f} after.",
        "",
        "| pipeline | frames/s | median ms | p90 ms | localize ms | crop ms | network ms | PnP ms | floor ms "
        "| ÷ floor | target |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, p in r["pipelines"].items():
        floor = r["floor_ms"][name]
        met = "met" if p["frames_per_s"] >= TARGETS[name] else "not met"
        lines.append(
            f"| {name} | {p['frames_per_s']:.2f} | {p['median_ms']:.0f} | {p['p90_ms']:.0f} | {p['localize_ms']:.1f} | "
            f"{p['crop_ms']:.2f} | {p['network_ms']:.0f} | {p['pnp_ms']:.1f} | {floor:.0f} | "
            f"{p['median_ms'] / floor:.2f} | ≥ {TARGETS[name]:g} frames/s: {met} |"
        )
    lines.append(
        "statuses: "
        + "; ".join(
            f"{k}: {', '.join(p['statuses'])} (boxes: {', '.join(p['box_sources'])})" for k, p in r["pipelines"].items()
        )
    )
    lines += [
        "",
        "| stage (one onnxruntime run) | input | GFLOP | median ms | p90 ms | min ms | floor ms | median ÷ floor "
        "| min ÷ floor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in r["stages"].items():
        has = s["floor_ms"] > 0
        ratios = [f"{s[k] / s['floor_ms']:.2f}" if has else "–" for k in ("median_ms", "min_ms")]
        floor = f"{s['floor_ms']:.1f}" if has else "–"
        lines.append(
            f"| {name} | {s['input']} | {s['GFLOP']:.2f} | {s['median_ms']:.1f} | {s['p90_ms']:.1f} | "
            f"{s['min_ms']:.1f} | {floor} | {ratios[0]} | {ratios[1]} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
