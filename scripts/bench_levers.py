#!/usr/bin/env python
"""Onboard cost of the precision levers on real 640×480 frames: exported files (e.g. a BatchNorm and a
GroupNorm model) × test-time recentre passes × PnP variants, through ``hvnet.runtime.PoseEstimator.estimate`` (whole
frame → localiser → crop → keypoints → PnP) in onnxruntime fp32 on CPU threads.  Prints a Markdown table
with the machine (docs/BENCHMARKS.md, "Precision levers: onboard cost").

    python scripts/bench_levers.py --onnx bn.onnx gn.onnx --recentre 0 1 --root ../shared/data/lmo
    python scripts/bench_levers.py --onnx lmo.onnx --recentre 0 --pnp weighted ransac

The measurement is :func:`hvnet.benchmarks.levers.bench_levers`: interleaved rounds over the same frames, so a
busy machine slows every configuration alike; the table gives the median ms a frame and the frames/s
relative to the first configuration measured in the same run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from hvnet.benchmarks.levers import bench_levers, format_levers_report
from hvnet.common.machine import machine_info


def _frames(root: Path, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    scene = root / "test/000002"
    cams = json.loads((scene / "scene_camera.json").read_text())
    ids = sorted(int(k) for k in cams)[:n]
    out = []
    for i in ids:
        bgr = cv2.imread(str(scene / "rgb" / f"{i:06d}.png"))
        if bgr is None:
            raise FileNotFoundError(2, "frame not readable", str(scene / "rgb" / f"{i:06d}.png"))
        out.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.asarray(cams[str(i)]["cam_K"], float).reshape(3, 3)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--onnx", nargs="+", required=True, help="exported zoom-in files (hvnet export)")
    ap.add_argument("--recentre", nargs="+", type=int, default=[0, 1], help="recentre_passes values")
    ap.add_argument(
        "--pnp", nargs="+", default=None, help="PnP variants (hvnet eval's names; default: each file's own)"
    )
    ap.add_argument("--root", default="../shared/data/lmo", help="a BOP dataset with test/000002 (LM-O)")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3, help="passes over the frames (the first is warm-up)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--spinning", nargs="+", choices=["off", "on"], default=["off"], help="onnxruntime's threads busy-wait"
    )
    args = ap.parse_args()
    frames = _frames(Path(args.root), args.frames)
    res = bench_levers(
        args.onnx,
        frames,
        args.recentre,
        args.rounds,
        args.threads,
        progress=lambda it: tqdm(it, desc="rounds"),
        pnp=args.pnp or [None],
        spinning=[v == "on" for v in args.spinning],
    )
    print(json.dumps(machine_info()))
    print(f"\n{res['frames']} LM-O frames 640×480, {res['rounds'] - 1} timed rounds, {args.threads} threads\n")
    print(format_levers_report(res))


if __name__ == "__main__":
    main()
