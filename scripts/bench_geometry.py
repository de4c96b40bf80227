#!/usr/bin/env python
"""Geometry benchmark (ADD-S with 10^4 model points x 10^3 poses, 10^4 EPnP problems of
9 points, PnP accuracy vs noise); prints Markdown tables with the machine.

    python scripts/bench_geometry.py            # the sizes of docs/BENCHMARKS.md
    python scripts/bench_geometry.py --quick    # small sizes, a few seconds

The same code runs as `hvnet bench` (Hydra config configs/bench.yaml).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from omegaconf import OmegaConf

from hvnet.apps.bench import run_bench

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "bench.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()
    cfg = OmegaConf.load(CONFIG)
    cfg.pop("hydra")
    cfg.out_dir = str(args.out or tempfile.mkdtemp(prefix="hvnet-bench-"))
    if args.quick:
        cfg.geometry.adds.num_poses, cfg.geometry.adds.brute_poses = 50, 2
        cfg.geometry.adds.memory_points = 20_000
        cfg.geometry.epnp.num_problems = 300
        cfg.geometry.noise_study.trials = 20
    run_bench(cfg)


if __name__ == "__main__":
    main()
