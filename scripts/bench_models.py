#!/usr/bin/env python
"""Model benchmark: vector-field stage, confidence net, Hough and RANSAC
voting at 480×640 and 240×320 — parameters, FLOPs, latency (median of ≥ 10 calls after
warm-up, batch 1, 2 threads, eval mode, inference_mode), peak memory (RSS growth of the
first call in a fresh process), and both votings' keypoint error on the same synthetic
fields.  Prints Markdown tables with the machine; definitions: hvnet/benchmarks/models.py.

    python scripts/bench_models.py            # full run (its wall time: docs/BENCHMARKS.md)
    python scripts/bench_models.py --quick    # 120×160, 3 repeats, no bf16: a smoke run
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hvnet.benchmarks.models import bench_models, format_report


def _size(text: str) -> tuple[int, int]:
    h, _, w = text.lower().partition("x")
    try:
        return int(h), int(w)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW, e.g. 480x640, got {text!r}") from None


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one small size, 3 repeats, no bf16 (smoke run)")
    ap.add_argument("--sizes", type=_size, nargs="+", default=None, help="input sizes HxW (default 480x640 240x320)")
    ap.add_argument("--repeats", type=int, default=10, help="timed calls per case (median reported)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    ap.add_argument("--trials", type=int, default=5, help="synthetic scenes for the keypoint error")
    ap.add_argument(
        "--bf16-contiguous",
        action="store_true",
        help="also time bf16 autocast without channels_last (minutes per call without AMX)",
    )
    ap.add_argument("--no-memory", action="store_true", help="skip the per-case subprocess memory measurement")
    ap.add_argument("--json", type=Path, default=None, help="also write all rows + machine to this file")
    args = ap.parse_args(argv)

    kw = dict(
        repeats=args.repeats, warmup=args.warmup, threads=args.threads, trials=args.trials, memory=not args.no_memory
    )
    bf16 = ["stage_os8_bf16_cl"] + (["stage_os8_bf16"] if args.bf16_contiguous else [])
    if args.quick:
        kw.update(repeats=min(args.repeats, 3), warmup=1, trials=min(args.trials, 2))
        result = bench_models(sizes=args.sizes or [(120, 160)], bf16_cases=(), **kw)
    else:
        result = bench_models(sizes=args.sizes or [(480, 640), (240, 320)], bf16_cases=bf16, **kw)
    print(format_report(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=str))
    return result


if __name__ == "__main__":
    main()
