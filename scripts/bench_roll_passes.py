#!/usr/bin/env python
"""What roll normalisation's turned passes cost onboard: a roll-normalised zoom-in export (its
metadata's ``zoom.roll_axis`` set) through :class:`hvnet.runtime.PoseEstimator` on whole frames of
a BOP split, for each ``--passes`` value (``roll_passes``, :func:`hvnet.geometry.zoom.settle_roll`):
the passes a frame ran (``extra["roll_passes"]``: 1 = the plain crop only), their mean and most,
and the latency of ``estimate(frame, K)`` (median / p90 over the frames, after ``--warmup`` calls).
Prints a Markdown table with the machine (docs/BENCHMARKS.md, "Roll normalisation's turned
passes"); accuracy is `hvnet eval roll_passes=N` (docs/RESULTS.md §0b).

    python scripts/bench_roll_passes.py --model DIR/model.onnx --data DIR/data --split test
    # DIR: an every-roll `hvnet demo ... 'train.roll_axis=[1.0,0.0,0.0]'` run (docs/RESULTS.md §0b)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hvnet.common.machine import machine_info
from hvnet.common.tables import markdown_table
from hvnet.data.io.bop_reader import BopReader
from hvnet.runtime import PoseEstimator


def frames_of(root: Path, split: str, max_frames: int | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rgb, K) of each image of a BOP split (one per image: its first instance), evenly spaced when capped."""
    reader = BopReader(root, split)
    seen, out = set(), []
    for i in range(len(reader)):
        s = reader.get_sample(i)
        key = (s.meta.get("scene_id"), s.meta["im_id"])
        if key not in seen:
            seen.add(key)
            out.append((s.rgb, s.K))
    if max_frames is not None and len(out) > max_frames:
        out = [out[int(j)] for j in np.linspace(0, len(out) - 1, max_frames).round()]
    return out


def bench(model: Path, frames, passes: int, threads: int, warmup: int) -> dict:
    est = PoseEstimator(model, threads=threads, roll_passes=passes)
    if est.info.zoom is None or est.info.zoom.roll_axis is None:
        raise ValueError(f"--model: {model} is not a roll-normalised zoom-in export (no zoom.roll_axis)")
    for rgb, K in frames[:warmup]:
        est.estimate(rgb, K)
    ran, ms, ok = [], [], 0
    for rgb, K in frames:
        t0 = time.perf_counter()
        r = est.estimate(rgb, K)
        ms.append(1e3 * (time.perf_counter() - t0))
        ran.append(int(r.extra.get("roll_passes", 0)))
        ok += r.status == "ok"
    return {
        "roll_passes": passes,
        "frames": len(frames),
        "poses": ok,
        "mean passes a frame": round(float(np.mean(ran)), 2),
        "most passes": max(ran),
        "median ms": round(float(np.median(ms)), 1),
        "p90 ms": round(float(np.percentile(ms, 90)), 1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, required=True, help="a roll-normalised zoom-in `hvnet export` file")
    ap.add_argument("--data", type=Path, required=True, help="a BOP dataset folder (its frames and cameras)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--passes", type=int, nargs="+", default=[1, 2, 4, 8], help="roll_passes values to time")
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows and the machine here")
    args = ap.parse_args(argv)
    for flag, path in (("--model", args.model), ("--data", args.data)):
        if not path.exists():
            raise FileNotFoundError(f"{flag}: no such file or folder {path}")
    frames = frames_of(args.data, args.split, args.max_frames)
    if not frames:
        raise ValueError(f"--data: no frames in {args.data} split {args.split!r}")
    rows = [bench(args.model, frames, p, args.threads, args.warmup) for p in args.passes]
    machine = machine_info()
    h, w = frames[0][0].shape[:2]
    print(f"# Roll normalisation's turned passes: {args.model.name} on {len(frames)} frames ({w}x{h}) of {args.data}")
    print(f"Machine: {machine['cpu']}, {machine['cores']} cores; onnxruntime {args.threads} threads\n")
    print(markdown_table(list(rows[0]), [list(r.values()) for r in rows]))
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "machine": machine}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
