#!/usr/bin/env python
"""Inference benchmark: torch eager (NCHW, channels_last) vs the onboard ONNX runtime
(fp32, int8) end to end — latency median / p90, throughput, network / voting / PnP breakdown, peak
RSS, model size, the FLOP floor — for HVNet and the PVNet pipeline at 480×640 and the light
configuration at 240×320.  Prints Markdown tables with the machine; definitions:
hvnet/benchmarks/inference.py (the same code as `hvnet bench suites=[inference]`).

    python scripts/bench_inference.py                   # full run (its wall time: docs/BENCHMARKS.md)
    python scripts/bench_inference.py --quick           # small inputs, 3 repeats: a smoke run
    python scripts/bench_inference.py --ckpt best.pt --dataset data/ring   # + accuracy cost of int8
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hvnet.benchmarks.inference import BACKENDS, CONFIGS, bench_inference, format_inference_report


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="96x128 / 64x80 inputs, 3 repeats, no peak RSS (smoke run)")
    ap.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), default=["hvnet", "pvnet", "hvnet_light"])
    ap.add_argument("--backends", nargs="+", choices=BACKENDS, default=list(BACKENDS))
    ap.add_argument("--repeats", type=int, default=30, help="timed calls per case (median and p90 reported)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--bf16",
        choices=("auto", "on", "off"),
        default="auto",
        help="bf16 + channels_last torch backend (auto: only with AVX512-BF16/AMX)",
    )
    ap.add_argument("--ckpt", type=Path, default=None, help="trained checkpoint for hvnet / pvnet")
    ap.add_argument("--light-ckpt", type=Path, default=None, help="trained light-architecture checkpoint")
    ap.add_argument("--dataset", type=Path, default=None, help="BOP folder with ground truth (accuracy table)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--accuracy-images", type=int, default=30)
    ap.add_argument("--no-memory", action="store_true", help="skip the per-backend peak-RSS subprocesses")
    ap.add_argument("--out-dir", type=Path, default=None, help="keep the exported .onnx files here")
    ap.add_argument("--json", type=Path, default=None, help="also write all rows + machine to this file")
    ap.add_argument("--md", type=Path, default=None, help="also write the Markdown tables to this file")
    args = ap.parse_args(argv)

    kw = dict(
        configs=args.configs,
        backends=args.backends,
        repeats=args.repeats,
        warmup=args.warmup,
        threads=args.threads,
        bf16={"auto": "auto", "on": True, "off": False}[args.bf16],
        memory=not args.no_memory,
        ckpt=args.ckpt,
        light_ckpt=args.light_ckpt,
        dataset=args.dataset,
        split=args.split,
        accuracy_images=args.accuracy_images,
        out_dir=args.out_dir,
    )
    if args.quick:
        kw.update(
            repeats=min(args.repeats, 3),
            warmup=1,
            memory=False,
            num_calibration=2,
            num_images=2,
            sizes={"hvnet": [96, 128], "pvnet": [96, 128], "hvnet_light": [64, 80]},
        )
    result = bench_inference(**kw)
    text = format_inference_report(result)
    print(text)
    for path, content in ((args.json, json.dumps(result, indent=2, default=str)), (args.md, text)):
        if path is not None:
            path.write_text(content + "\n")
    return result


if __name__ == "__main__":
    main()
