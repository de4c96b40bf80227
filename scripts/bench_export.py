#!/usr/bin/env python
"""What an ONNX export's trace costs, by the input shapes it is traced with: the default full-size
zoom-in HVNet (configs/model/hvnet.yaml + its localiser, data.zoom's 128×128 crop; random weights:
a trace does not depend on them) through ``torch.onnx.export(dynamo=True)`` as
:func:`hvnet.export.onnx.trace_onnx` does it, once per shape mode:

* zoom-in graph, symbolic batch at the fixed crop and localiser sizes (what ``hvnet export`` writes);
* zoom-in graph, symbolic batch, height and width on both inputs (what it wrote before);
* zoom-in graph, static shapes (batch 2: the floor of the trace's cost);
* the whole-frame graph (keypoint branch alone) at the crop's size, symbolic batch, height and width
  (what a whole-frame checkpoint's export traces).

Each row: the trace's wall time (one run each, in this order, in one process, after an untimed
static trace that pays the exporter's one-time setup), the graph's node count and what its pass 2
costs in onnxruntime (a black crop, batch 1, the frame input an empty batch; median / min of
``--repeats`` runs): a fixed-size graph must not run slower.  Prints a
Markdown table with the machine (docs/BENCHMARKS.md, "Export trace time").

    python scripts/bench_export.py              # the default model (several minutes)
    python scripts/bench_export.py --quick      # narrow heads, 64×64 crop (a smoke run)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hvnet.benchmarks.models import default_zoom_hvnet
from hvnet.common.machine import machine_info
from hvnet.common.tables import markdown_table
from hvnet.export.graph import FRAME_INPUT, LOCALIZER_OUTPUT, InferenceGraph, ZoomInferenceGraph
from hvnet.export.onnx import MIN_OPSET, trace_onnx
from hvnet.runtime.session import open_session


def pass2_ms(proto, S: int, loc: tuple, threads: int, repeats: int) -> dict:
    """Median / min ms of one onnxruntime pass 2 of the graph: a black S×S crop (batch 1) and, for a
    zoom-in graph, the runtime's empty-batch dummy frame."""
    with tempfile.TemporaryDirectory(prefix="hvnet_bench_export_") as tmp:  # the runtime's own session settings
        path = Path(tmp) / "graph.onnx"
        path.write_bytes(proto.SerializeToString())
        sess = open_session(path, ["CPUExecutionProvider"], threads)[0]
    feed = {"image": np.zeros((1, 3, S, S), np.uint8)}
    if len(sess.get_inputs()) == 2:
        feed[FRAME_INPUT] = np.zeros((0, 3, *loc), np.uint8)
    outs = [o.name for o in sess.get_outputs() if o.name != LOCALIZER_OUTPUT]
    times = []
    for i in range(3 + repeats):
        t = time.perf_counter()
        sess.run(outs, feed)
        if i >= 3:
            times.append(1e3 * (time.perf_counter() - t))
    return {"pass2_median_ms": statistics.median(times), "pass2_min_ms": min(times)}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="narrow heads, 64x64 crop (smoke run)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads while tracing")
    ap.add_argument("--ort-threads", type=int, default=2, help="onnxruntime threads for the pass-2 timing")
    ap.add_argument("--repeats", type=int, default=20, help="timed pass-2 runs (after 3 warm-up runs)")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]
    model, zoom = default_zoom_hvnet(args.quick)
    S = int(zoom["size"])
    loc = tuple(model.localizer.input_size)
    crop = torch.zeros(2, 3, S, S, dtype=torch.uint8)
    frame = torch.zeros(2, 3, *loc, dtype=torch.uint8)
    zoom_graph = ZoomInferenceGraph(model).eval()
    whole_graph = InferenceGraph(model).eval()
    modes = [
        ("zoom-in, symbolic batch, fixed sizes (hvnet export)", zoom_graph, frame, True, None),
        ("zoom-in, symbolic batch, height and width (before)", zoom_graph, frame, True, True),
        ("zoom-in, static (batch 2)", zoom_graph, frame, False, None),
        ("whole-frame graph, symbolic batch, height and width", whole_graph, None, True, None),
    ]
    with torch.no_grad():  # untimed: the exporter's one-time setup (registries, decompositions) is paid here
        trace_onnx(zoom_graph, crop, MIN_OPSET, False, frame)
    rows = []
    for name, graph, example_frame, dynamic, symbolic in modes:
        t = time.perf_counter()
        with torch.no_grad():
            proto = trace_onnx(graph, crop, MIN_OPSET, dynamic, example_frame, symbolic_sizes=symbolic)
        seconds = time.perf_counter() - t
        shapes = [[d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in proto.graph.input]
        run = pass2_ms(proto, S, loc, args.ort_threads, args.repeats) if dynamic else {}
        rows.append({"graph": name, "trace_s": seconds, "nodes": len(proto.graph.node), "inputs": shapes, **run})
        print(f"{name}: {seconds:.1f} s", flush=True)
    machine = machine_info()
    base = rows[0]["trace_s"]
    what = "tiny" if args.quick else "default"
    print(f"\n# Export trace time: {what} HVNet, crop {S}x{S}, localiser {loc[0]}x{loc[1]}")
    print(
        f"Machine: {machine['cpu']}, {machine['cores']} cores; torch {torch.__version__}, {args.threads} thread(s); "
        f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after\n"
    )

    def ms(r: dict) -> str:
        return f"{r['pass2_median_ms']:.1f} / {r['pass2_min_ms']:.1f}" if "pass2_median_ms" in r else "–"

    table = [
        [r["graph"], f"{r['trace_s']:.1f}", f"{r['trace_s'] / base:.2f}", str(r["nodes"]), ms(r), str(r["inputs"])]
        for r in rows
    ]
    header = ["graph", "trace s", "÷ hvnet export's", "nodes", f"pass 2 ms median / min ({args.ort_threads} thr.)"]
    print(markdown_table([*header, "input shapes"], table))
    if args.json is not None:
        args.json.write_text(json.dumps({"machine": machine, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
