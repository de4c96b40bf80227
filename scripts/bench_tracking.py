#!/usr/bin/env python
"""Per-frame localisation vs the runtime's tracking on a sequence (hvnet.benchmarks.tracking): ADD(-S) k of n
with its 95 % interval, box IoU, frames that ran the localiser, latency; prints a Markdown table with the
machine (docs/BENCHMARKS.md, "Tracking on a sequence").

    hvnet synth object=docking_ring sequence=true out_dir=SEQ width=320 height=256 camera.fx=286 camera.fy=286 \\
        camera.cx=159.5 camera.cy=127.5 lighting=halogen split=test     # the demo's camera (configs/demo.yaml)
    python scripts/bench_tracking.py --model DEMO/model.onnx --data SEQ
    python scripts/bench_tracking.py --model DEMO/model.onnx --data DEMO/data --modes "per frame" "per frame, weighted"
                                     # the file's PnP against the weighted one, paired, on the demo's test renders
"""

from __future__ import annotations

import argparse
import json

from hvnet.benchmarks.tracking import MODES, bench_tracking, format_tracking_report
from hvnet.common.machine import machine_info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="an hvnet export zoom-in .onnx file")
    ap.add_argument("--data", required=True, help="a BOP folder whose split holds the sequence")
    ap.add_argument("--split", default="test")
    ap.add_argument("--obj-id", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the result here")
    ap.add_argument("--modes", nargs="+", choices=list(MODES), default=None, help="a subset of the modes, in order")
    args = ap.parse_args()
    res = bench_tracking(
        args.model, args.data, split=args.split, obj_id=args.obj_id, threads=args.threads, modes=args.modes
    )
    res["machine"] = machine_info()
    print(format_tracking_report(res))
    print(f"\nmachine: {res['machine']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
