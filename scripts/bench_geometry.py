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

from hvnet.apps.bench import run_bench
from hvnet.common.config import load_config, override_value

#: --quick: small sizes (configs/bench.yaml overrides).
QUICK = [
    "geometry.adds.num_poses=50",
    "geometry.adds.brute_poses=2",
    "geometry.adds.memory_points=20000",
    "geometry.epnp.num_problems=300",
    "geometry.noise_study.trials=20",
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="hvnet-bench-"))
    run_bench(load_config("bench", [f"out_dir={override_value(Path(out))}", *(QUICK if args.quick else [])]))


if __name__ == "__main__":
    main()
