#!/usr/bin/env python
"""Lens distortion onboard: undistort the keypoints before PnP, or the whole frame before the network?

The frames of a BOP split (pinhole renders or photos) are distorted with known OpenCV coefficients
(:meth:`hvnet.geometry.camera_model.Camera.distort_image`, the inverse map), then each goes through
:class:`hvnet.runtime.PoseEstimator` with that :class:`~hvnet.geometry.camera_model.Camera` in both
``undistort`` modes, and the original pinhole frame with ``K`` (the reference).  Prints, per mode, the
ADD(-S) recall at 10 % of the diameter against the ground truth, the median rotation / translation
errors, the median change of the pose from the pinhole frame's, and the latency of ``estimate`` (median
over the frames, after ``--warmup`` calls); and the geometric floor of the keypoint path (ground-truth
keypoints projected through the lens, undistorted, PnP). A Markdown table with the machine
(docs/BENCHMARKS.md, "Lens distortion: undistorting keypoints or frames").

    python scripts/bench_distortion.py --model DIR/model.onnx --data DIR/data --split test
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hvnet.common.machine import machine_info
from hvnet.common.tables import markdown_table
from hvnet.data.io.bop_reader import BopReader
from hvnet.data.io.mesh import load_mesh
from hvnet.eval.metrics import add, adds, rotation_error_deg, translation_error
from hvnet.geometry.camera_model import Camera
from hvnet.pose import keypoints_to_pose
from hvnet.runtime import PoseEstimator

#: A wide-angle lens's barrel distortion (k1 k2 p1 p2 k3): about 6 % at the frame's corners.
DEFAULT_DIST = (-0.25, 0.08, 0.001, -0.001, 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--dist", type=float, nargs="+", default=list(DEFAULT_DIST))
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    reader = BopReader(args.data, args.split)
    samples = [reader.get_sample(i) for i in range(len(reader))]
    if args.max_frames is not None:
        samples = samples[: args.max_frames]
    est = {m: PoseEstimator(args.model, threads=args.threads, undistort=m) for m in ("keypoints", "frame")}
    info = est["keypoints"].info
    mesh = load_mesh(reader.models_dir / f"obj_{samples[0].obj_id:06d}.ply")
    pts = mesh.vertices[:: max(1, len(mesh.vertices) // 2000)]
    metric = adds if info.symmetric else add
    thr = 0.1 * info.diameter_mm
    rows, stats = [], {}
    frames = []
    for s in samples:
        cam = Camera(s.K, np.asarray(args.dist), s.rgb.shape[:2])
        frames.append((s, cam, cam.distort_image(s.rgb)))
    for name, run in (
        ("pinhole frame, K (reference)", lambda s, cam, img: est["keypoints"].estimate(s.rgb, s.K)),
        ("distorted, undistort=keypoints", lambda s, cam, img: est["keypoints"].estimate(img, cam)),
        ("distorted, undistort=frame", lambda s, cam, img: est["frame"].estimate(img, cam)),
    ):
        for s, cam, img in frames[: args.warmup]:
            run(s, cam, img)
        hits, rot, tra, ms, poses = 0, [], [], [], []
        for s, cam, img in frames:
            t0 = time.perf_counter()
            r = run(s, cam, img)
            ms.append(1e3 * (time.perf_counter() - t0))
            poses.append((r.R, r.t) if r.success else None)
            if r.success:
                hits += metric(r.R, r.t, s.R_m2c, s.t_m2c, pts) < thr
                rot.append(rotation_error_deg(r.R, s.R_m2c))
                tra.append(translation_error(r.t, s.t_m2c))
        stats[name] = {"poses": poses, "hits": int(hits), "rot": rot, "tra": tra, "ms": ms}
    ref = stats["pinhole frame, K (reference)"]["poses"]
    for name, st in stats.items():
        moved = [
            rotation_error_deg(p[0], q[0])
            for p, q in zip(st["poses"], ref, strict=True)
            if p is not None and q is not None
        ]
        rows.append(
            [
                name,
                f"{st['hits']} / {len(frames)}",
                f"{np.median(st['rot']):.2f}" if st["rot"] else "-",
                f"{np.median(st['tra']):.1f}" if st["tra"] else "-",
                f"{np.median(moved):.3f}" if moved else "-",
                f"{np.median(st['ms']):.2f}",
            ]
        )
    # the geometric floor of the keypoint path: GT keypoints through the lens, undistorted, PnP
    worst_deg, worst_mm = 0.0, 0.0
    for s, cam, _ in frames:
        kp = cam.project(info.keypoints_3d, s.R_m2c, s.t_m2c)
        e = keypoints_to_pose(cam.undistort_points(kp), info.keypoints_3d, s.K, spec="epnp_refine")
        if e.success:
            worst_deg = max(worst_deg, rotation_error_deg(e.R, s.R_m2c))
            worst_mm = max(worst_mm, translation_error(e.t, s.t_m2c))
    head = [
        "input",
        "ADD(-S) < 0.1 d",
        "rot err median (°)",
        "trans err median (mm)",
        "Δ rot vs pinhole (°)",
        "ms / frame",
    ]
    print(markdown_table(head, rows))
    print(f"\nGT keypoints through the lens → undistorted → PnP: worst {worst_deg:.2e}° / {worst_mm:.2e} mm")
    print(f"dist = {args.dist}, {len(frames)} frames of {args.data} ({args.split}), threads {args.threads}")
    print(json.dumps(machine_info()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "head": head, "dist": args.dist, "machine": machine_info()}, f, indent=2)


if __name__ == "__main__":
    main()
