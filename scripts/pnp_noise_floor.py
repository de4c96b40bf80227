#!/usr/bin/env python
"""What keypoint precision a pose target needs (:mod:`hvnet.eval.noise_floor`): the ground-truth
keypoints of a dataset's split plus isotropic Gaussian noise of σ px, through the pipeline's own
keypoints → pose step and ``hvnet eval``'s metrics.  No network is involved: the table is the best
a keypoint predictor with that error can reach on those poses, so a measured keypoint error reads
off as an accuracy ceiling (the mean error of isotropic noise is σ·√(π/2) ≈ 1.25 σ).

Coplanar keypoints (the docking ring's 8 rim points + centre) are the interesting case: at a
distance the tilt's sign rests on the perspective of a few pixels (docs/RESULTS.md §0b).

    python scripts/pnp_noise_floor.py --root DIR --split test --obj-id 1        # σ 0.5…6 px, 5 draws an image
    python scripts/pnp_noise_floor.py --root ../shared/data/lmo --split test --obj-id 8 --sigmas 1 2 4 8 16
    python scripts/pnp_noise_floor.py ... --quick                               # 4 images, 1 draw: a smoke run
"""

from __future__ import annotations

import argparse
import math
import time

from hvnet.common.machine import cpu_model
from hvnet.data.io.bop import BopReader
from hvnet.data.io.sources import object_info
from hvnet.eval.noise_floor import DEFAULT_SIGMAS, noise_floor, object_samples
from hvnet.pose.postprocess import PNP_VARIANTS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="a BOP dataset folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("--obj-id", type=int, required=True)
    ap.add_argument("--sigmas", type=float, nargs="+", default=list(DEFAULT_SIGMAS), help="noise σ px per coordinate")
    ap.add_argument("--pnp", nargs="+", default=["weighted", "epnp", "epnp_refine"], choices=sorted(PNP_VARIANTS))
    ap.add_argument("--draws", type=int, default=5, help="noise draws per image")
    ap.add_argument("--max-images", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="4 images, 1 draw, σ 1 and 4: a smoke run")
    args = ap.parse_args(argv)
    if any(not (math.isfinite(s) and s >= 0) for s in args.sigmas):
        raise ValueError(f"--sigmas: expected numbers >= 0, got {args.sigmas}")
    if args.draws < 1:
        raise ValueError(f"--draws: expected >= 1, got {args.draws}")
    sigmas, draws, limit = (args.sigmas, args.draws, args.max_images)
    if args.quick:
        sigmas, draws, limit = [1.0, 4.0], 1, 4
    reader = BopReader(args.root, split=args.split, obj_ids=[args.obj_id])
    obj = object_info(reader, args.obj_id)
    samples = object_samples(reader, args.obj_id, limit)
    t0 = time.perf_counter()
    rows = noise_floor(samples, obj, sigmas, args.pnp, draws, args.seed)
    print(
        f"\nPnP noise floor: {args.root} split {args.split}, object {args.obj_id} ({len(obj.keypoints_3d)} keypoints, "
        f"d = {obj.diameter_mm:.1f} mm{', symmetric: ADD-S' if obj.symmetric else ''}), {len(samples)} images × "
        f"{draws} draws; {time.perf_counter() - t0:.1f} s on {cpu_model()}\n"
    )
    print("| σ (px) | mean kp err (px) | PnP | ADD(-S) | 2D proj | 5°5cm | ADD(-S) median (mm) |")
    print("|--:|--:|---|--:|--:|--:|--:|")
    for r in rows:
        print(
            f"| {r['sigma_px']:g} | {r['kp_err_px']:.2f} | {r['pnp']} | {r['add_s']:.3f} | {r['proj2d']:.3f} | "
            f"{r['cm5deg5']:.3f} | {r['add_median_mm']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
