"""Training throughput benchmark (docs/BENCHMARKS.md, "Training"): python scripts/bench_train.py [--size H W]."""

import argparse
import json
import platform

import torch

from hvnet.benchmarks.train import run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--size", type=int, nargs=2, default=[128, 128], metavar=("H", "W"))
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-bf16", action="store_true")
    p.add_argument("--no-ddp", action="store_true")
    p.add_argument("--json", default=None)
    a = p.parse_args()
    res = run(a.size[0], a.size[1], a.batch, a.steps, a.threads, not a.no_bf16, not a.no_ddp)
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, {a.threads} threads")
    print("| model | input | batch | stride | precision | channels_last | s/step | images/s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in res["steps"]:
        print(f"| {r['model']} | {r['input']} | {r['batch']} | {r['output_stride']} | {r['precision']} | "
              f"{r['channels_last']} | {r['s_per_step']:.3f} | {r['images_per_s']:.2f} |")
    if res["ddp"]:
        print("\n| model | input | global batch | processes × threads | s/step | images/s | speed-up vs 1 process |")
        print("|---|---|---|---|---|---|---|")
        for r in res["ddp"]:
            print(f"| {r['model']} | {r['input']} | {r['batch']} | {r['world_size']} × {r['threads_per_rank']} | "
                  f"{r['s_per_step']:.3f} | {r['images_per_s']:.2f} | {r['speedup_vs_1_process']:.2f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
