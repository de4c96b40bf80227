"""Training throughput benchmark (docs/BENCHMARKS.md, "Training"): python scripts/bench_train.py [--size H W]."""

import argparse
import json

import torch

from hvnet.benchmarks.train import run
from hvnet.common.machine import cpu_model
from hvnet.common.tables import markdown_table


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
    print(f"machine: {cpu_model()}, torch {torch.__version__}, {a.threads} threads")
    print(
        markdown_table(
            ["model", "input", "batch", "stride", "precision", "channels_last", "s/step", "images/s"],
            [
                [
                    r["model"],
                    r["input"],
                    r["batch"],
                    r["output_stride"],
                    r["precision"],
                    r["channels_last"],
                    f"{r['s_per_step']:.3f}",
                    f"{r['images_per_s']:.2f}",
                ]
                for r in res["steps"]
            ],
        )
    )
    if res["ddp"]:
        print()
        print(
            markdown_table(
                [
                    "model",
                    "input",
                    "global batch",
                    "processes × threads",
                    "s/step",
                    "images/s",
                    "speed-up vs 1 process",
                ],
                [
                    [
                        r["model"],
                        r["input"],
                        r["batch"],
                        f"{r['world_size']} × {r['threads_per_rank']}",
                        f"{r['s_per_step']:.3f}",
                        f"{r['images_per_s']:.2f}",
                        f"{r['speedup_vs_1_process']:.2f}",
                    ]
                    for r in res["ddp"]
                ],
            )
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
