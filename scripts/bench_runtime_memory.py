#!/usr/bin/env python
"""Peak memory of the onboard runtime per network pixel: what ``hvnet.runtime.estimator.BYTES_PER_PIXEL``
(and so ``PoseEstimator``'s ``memory_limit_mb`` frame limit) rests on.

Exports a configuration of :data:`hvnet.benchmarks.inference.CONFIGS` (default ``hvnet``, the
HVNet paper's full model, fp32, dynamic height/width) with random weights to a temporary folder
(``--mask full``, the default: the segmentation head set so that the mask covers every pixel —
random weights see no object — the worst case of the mask-driven steps).  Then, in a fresh
process per frame size that imports only ``hvnet.runtime`` (no torch), it opens a
``PoseEstimator`` (``downscale=False``: the network sees every pixel; no memory limit) and runs
``estimate`` on a random RGB frame ``--repeats`` times.  Peak growth = the process's resident-set
peak during the calls (``VmHWM``, reset just before them through /proc/self/clear_refs where the
kernel allows it) minus its resident set before them.  Prints the machine and a Markdown table
with bytes per pixel and the slope between the smallest and the largest frame.

    python scripts/bench_runtime_memory.py              # 480x640, 720x960, 960x1280 (docs/BENCHMARKS.md)
    python scripts/bench_runtime_memory.py --quick      # the light configuration, small frames
    python scripts/bench_runtime_memory.py --onnx m.onnx   # measure an existing export instead
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm.auto import tqdm

_KB = 1024  # /proc/self/status reports kB (KiB)


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def _reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux ≥ 4.0: ``echo 5 > /proc/self/clear_refs``)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def child(args: dict) -> dict:
    """One frame size in this (fresh) process: import the runtime only, estimate, measure."""
    import numpy as np

    from hvnet.runtime import PoseEstimator

    h, w = args["size"]
    est = PoseEstimator(args["onnx"], threads=args["threads"], downscale=False, memory_limit_mb=1e9, min_mask_pixels=0)
    img = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    K = np.array(
        [
            [572.4 * w / 640, 0, (325.3 + 0.5) * w / 640 - 0.5],
            [0, 573.6 * h / 480, (242.0 + 0.5) * h / 480 - 0.5],
            [0, 0, 1.0],
        ]
    )
    before_peak = _status_kb("VmHWM")
    reset = _reset_peak()
    before = _status_kb("VmRSS")
    times, r = [], None
    for _ in range(int(args["repeats"])):
        t0 = time.perf_counter()
        r = est.estimate(img, K)
        times.append(time.perf_counter() - t0)
    peak = _status_kb("VmHWM")
    net = r.extra.get("network_size", [h, w])
    return {
        "size": [h, w],
        "network": list(net),
        "rss_before_mb": before / _KB,
        "peak_growth_mb": (peak - (before if reset else before_peak)) / _KB,
        "peak_reset": reset,
        "process_peak_mb": max(peak, before_peak) / _KB,
        "mask_fraction": r.mask_pixels / (net[0] * net[1]),
        "first_s": times[0],
        "last_s": times[-1],
        "torch_imported": "torch" in sys.modules,
    }


def fill_mask(model) -> None:
    """Make the network's mask cover every pixel (the segmentation logits' weights 0, bias +10;
    softmax: channel 1 wins): a random-weight network sees no object, and an object over the
    whole image is the worst case of anything the mask drives."""
    import torch

    stage = model.stage1
    n = stage.seg_channels
    with torch.no_grad():
        stage.head.weight[:n] = 0.0
        stage.head.bias[:n] = torch.tensor([10.0] if n == 1 else [-10.0, 10.0])


def export_model(config: str, out: Path, threads: int, full_mask: bool) -> Path:
    """``config`` with random weights → ``out/<config>.onnx`` (fp32, dynamic shapes, parity
    report-only); ``full_mask``: :func:`fill_mask` first."""
    import torch

    from hvnet.benchmarks.inference import CONFIGS, build_config_model
    from hvnet.export import ParityOptions, export_onnx

    torch.set_num_threads(int(threads))
    cm = build_config_model(config)
    if full_mask:
        fill_mask(cm.model)
    src, describe = cm.export_source(tuple(CONFIGS[config]["size"]))
    with torch.no_grad():
        res = export_onnx(
            src,
            out / f"{config}.onnx",
            describe=describe,
            parity=ParityOptions(enabled=False, num_images=1, image_size=(96, 128), threads=threads),
        )
    return Path(res.path)


def _size(text: str) -> tuple[int, int]:
    h, _, w = text.lower().partition("x")
    return int(h), int(w)


def bytes_per_pixel(rows: list[dict]) -> dict:
    """Per-row bytes per network pixel and the slope between the smallest and the largest input (B/pixel)."""
    px = [r["network"][0] * r["network"][1] for r in rows]
    per = [r["peak_growth_mb"] * 2**20 / p for r, p in zip(rows, px, strict=True)]
    lo, hi = px.index(min(px)), px.index(max(px))
    slope = None
    if px[hi] > px[lo]:
        slope = (rows[hi]["peak_growth_mb"] - rows[lo]["peak_growth_mb"]) * 2**20 / (px[hi] - px[lo])
    return {"per_pixel": per, "slope": slope}


def format_report(rows: list[dict], config: str, machine: dict, mask: str = "full") -> str:
    from hvnet.runtime.estimator import BYTES_PER_PIXEL, DEFAULT_MEMORY_LIMIT_MB

    b = bytes_per_pixel(rows)
    lines = [
        f"Machine: {machine['cpu']} ({machine['cores']} cores), Python {machine['python']}, "
        f"numpy {machine['numpy']}, onnxruntime {machine.get('onnxruntime', '?')}",
        f"Configuration {config} (random weights, fp32, mask: {mask}), {rows[0]['threads']} threads, "
        f"{rows[0]['repeats']} estimate calls per size, a fresh process each (torch not imported: "
        f"{not any(r['torch_imported'] for r in rows)})",
        "",
        "| frame | network pixels | mask fraction | RSS before MB | peak growth MB | B / pixel | process peak MB "
        "| first s | last s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r, per in zip(rows, b["per_pixel"], strict=True):
        n = r["network"][0] * r["network"][1]
        lines.append(
            f"| {r['size'][0]}x{r['size'][1]} | {n} | {r['mask_fraction']:.2f} | {r['rss_before_mb']:.0f} | "
            f"{r['peak_growth_mb']:.0f} | {per:.0f} | {r['process_peak_mb']:.0f} | {r['first_s']:.1f} | "
            f"{r['last_s']:.1f} |"
        )
    if b["slope"] is not None:
        limit = DEFAULT_MEMORY_LIMIT_MB * 2**20 / b["slope"]
        lines += [
            "",
            f"Slope between the smallest and the largest frame: {b['slope']:.0f} B per network pixel "
            f"(runtime: BYTES_PER_PIXEL = {BYTES_PER_PIXEL}; at this slope the default "
            f"memory_limit_mb = {DEFAULT_MEMORY_LIMIT_MB} holds {limit / 1e6:.2f} MP).",
        ]
    if not all(r["peak_reset"] for r in rows):
        lines.append("(VmHWM could not be reset here: growth is measured from the peak after loading the session.)")
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--sizes",
        nargs="+",
        type=_size,
        default=None,
        help="frame sizes HxW (default 480x640 720x960 960x1280; --quick: 120x160 240x320)",
    )
    ap.add_argument(
        "--config",
        default=None,
        help="configuration of hvnet.benchmarks.inference.CONFIGS (default hvnet; --quick: hvnet_light)",
    )
    ap.add_argument("--onnx", type=Path, default=None, help="an existing export to measure (skips the export)")
    ap.add_argument("--out-dir", type=Path, default=None, help="keep the exported file here")
    ap.add_argument(
        "--mask",
        choices=("full", "model"),
        default="full",
        help="full: the mask covers every pixel (the worst case); model: the random weights' own mask",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2, help="estimate calls per size")
    ap.add_argument("--quick", action="store_true", help="light configuration, small frames (smoke run)")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(json.loads(args.child))))
        return []
    config = args.config or ("hvnet_light" if args.quick else "hvnet")
    sizes = args.sizes or ([(120, 160), (240, 320)] if args.quick else [(480, 640), (720, 960), (960, 1280)])
    rows = []
    with tempfile.TemporaryDirectory(prefix="hvnet-mem-") as tmp:
        onnx = args.onnx
        if onnx is None:
            out = args.out_dir or Path(tmp)
            out.mkdir(parents=True, exist_ok=True)
            onnx = export_model(config, out, args.threads, args.mask == "full")
        for h, w in tqdm(sizes, desc="bench_runtime_memory", unit="size"):
            job = {"onnx": str(onnx), "size": [h, w], "threads": args.threads, "repeats": args.repeats}
            res = subprocess.run(
                [sys.executable, __file__, "--child", json.dumps(job)], capture_output=True, text=True, check=True
            )
            rows.append(
                {**json.loads(res.stdout.strip().splitlines()[-1]), "threads": args.threads, "repeats": args.repeats}
            )
    import onnxruntime

    from hvnet.common.machine import machine_info

    machine = {**machine_info(), "onnxruntime": onnxruntime.__version__}
    print(format_report(rows, config, machine, args.mask if args.onnx is None else "as exported"))
    if args.json is not None:
        record = {"machine": machine, "config": config, "mask": args.mask, "rows": rows}
        args.json.write_text(json.dumps(record, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main()
