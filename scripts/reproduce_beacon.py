"""Reproduce the L–V paper's (Sensors 2021) Tables 1–5 (and our §6 extension) with `hvnet beacon`,
plus three variants, and refresh the generated block of docs/RESULTS.md (section 3) and docs/img/beacon_*.png.

    python scripts/reproduce_beacon.py                 # all runs, docs updated
    python scripts/reproduce_beacon.py --no-variants   # the main run only
    python scripts/reproduce_beacon.py --no-docs       # leave docs/ alone
    python scripts/reproduce_beacon.py --bench         # per-frame cost of each stage (docs/BENCHMARKS.md)

Runs (each the console script, timed, into OUT/<name>):

* ``main``: ``hvnet beacon`` — the full reproduction (defaults of configs/beacon.yaml);
* ``band``: Tables 2–4 with ``extraction.fit=band`` (ours: L through the segmented
  band's centre instead of the PPHT segment ends);
* ``as-described``: Table 1 with the extraction exactly as the paper describes it
  (``extraction.fill_holes=false extraction.max_offset_frac=null``);
* ``interference``: Table 1 with beacon-coloured surfaces left in the backgrounds
  (``background.beacon_colours=true``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from hvnet.common.config import override_value

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "RESULTS.md"  # section 3; only the marked block is rewritten
BEGIN, END = "<!-- BEGIN GENERATED: scripts/reproduce_beacon.py -->", "<!-- END GENERATED -->"

RUNS = {
    "main": [],
    "band": ["tables=[table2,table3,table4]", "extraction.fit=band"],
    "as-described": ["tables=[table1]", "extraction.fill_holes=false", "extraction.max_offset_frac=null"],
    "interference": ["tables=[table1]", "background.beacon_colours=true"],
}


def run(name: str, overrides: list[str], out: Path, workers: int) -> dict:
    cmd = [
        "hvnet",
        "beacon",
        f"workers={workers}",
        "progress=false",
        *overrides,
        f"hydra.run.dir={override_value(out / name)}",
    ]
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        sys.stderr.write(res.stdout + res.stderr)
        raise SystemExit(f"run {name!r} failed (exit {res.returncode})")
    summary = json.loads((out / name / "results.json").read_text())["summary"]
    return {
        "name": name,
        "command": " ".join(cmd[:-1]),
        "wall_s": wall,
        "summary": summary,
        "tables": (out / name / "tables.md").read_text(),
    }


def _section(title: str, md: str, keep: tuple[str, ...]) -> str:
    """The tables of ``md`` whose heading starts with one of ``keep``."""
    parts = [p for p in md.split("### ") if p.strip()]
    return "\n".join(f"#### {title}: {p.strip()}\n" for p in parts if p.startswith(keep))


def generated(results: list[dict]) -> str:
    main = results[0]
    m = main["summary"]["machine"]
    lines = [
        BEGIN,
        "",
        "### Runs",
        "",
        "| run | command | wall time | load average (1, 5, 15 min) at the end |",
        "|---|---|---|---|",
    ]
    for r in results:
        load = r["summary"]["machine"].get("load_avg_1_5_15", [])
        lines.append(f"| {r['name']} | `{r['command']}` | {r['wall_s']:.0f} s | {', '.join(map(str, load))} |")
    lines += [
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores (shared with other jobs: see the load), "
        f"Python {m['python']}, numpy {m['numpy']}, OpenCV {m['opencv']}, {m['os']}.",
        "",
        "### Main run (`hvnet beacon`)",
        "",
        main["tables"].replace("### ", "#### "),
    ]
    names = {
        "band": ("Tables 2–4 with extraction.fit=band (ours)", ("Table 2", "Table 3", "Table 5")),
        "as-described": ("Table 1 with the extraction as the paper describes it", ("Table 1",)),
        "interference": ("Table 1 with beacon-coloured backgrounds", ("Table 1",)),
    }
    for r in results[1:]:
        title, keep = names[r["name"]]
        lines += [f"### Variant `{r['name']}`", "", _section(title, r["tables"], keep)]
    lines.append(END)
    return "\n".join(lines) + "\n"


def update_doc(text: str) -> None:
    doc = (
        DOC.read_text() if DOC.is_file() else f"# The L–V paper (Sensors 2021): beacon reproduction\n\n{BEGIN}\n{END}\n"
    )
    if BEGIN not in doc or END not in doc:
        doc = doc.rstrip() + f"\n\n{BEGIN}\n{END}\n"
    head, rest = doc.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    DOC.write_text(head + text.rstrip() + tail)


def bench(frames: int = 60, repeats: int = 5) -> list[dict]:
    """Median per-frame time of each stage on rendered 640 × 480 frames (one process, one thread)."""
    import statistics

    import cv2
    import numpy as np

    from hvnet.baselines.lv.corners import detect_beacon_corners, pose_from_corners
    from hvnet.baselines.lv.extraction import extract_beacon_line
    from hvnet.baselines.lv.pipeline import PipelineParams, detector_box, estimate_frame
    from hvnet.baselines.lv.sim import PlugScene, SensorParams, plug_rotation, sensor_frame
    from hvnet.baselines.lv.solver import solve_lv
    from hvnet.data.objects import shore_plug_beacon_corners

    cv2.setNumThreads(1)
    K = np.array([[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]])
    scene, rng, params = PlugScene(K, 640, 480), np.random.default_rng(0), PipelineParams()
    light, preset, gain = scene.light("normal", rng)
    bg = scene.background(rng, avoid_hue=params.extraction.hue)
    data = []
    for _ in range(frames):
        R = plug_rotation(rng.uniform(-45, 45), rng.uniform(-25, 25))
        t = np.array([rng.uniform(-50, 50), rng.uniform(-30, 30), rng.uniform(480, 1100)])
        out = scene.render(R, t, light, bg)
        rgb, depth = sensor_frame(out["rgb"], out["depth"], rng, preset, gain, SensorParams())
        data.append((rgb, depth, out["mask"], detector_box(out["mask"], 0.05, 4, out["mask"].shape)))
    X = shore_plug_beacon_corners()
    lines = [extract_beacon_line(rgb, box) for rgb, _, _, box in data]
    est = [estimate_frame(rgb, d, m, K, params) for rgb, d, m, _ in data]
    corners = [e.corners.corners for e in est]

    def timed(fn) -> float:
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            runs.append((time.perf_counter() - t0) / frames)
        return statistics.median(runs) * 1e3

    stages = {
        "beacon line (HSV + Zhang–Suen + PPHT + LS)": lambda: [extract_beacon_line(r, b) for r, _, _, b in data],
        "solve_lv paper": lambda: [
            solve_lv(ln.start, ln.end, e.center.pixel, e.center.cam, 615.0, 44.5, "paper")
            for ln, e in zip(lines, est, strict=True)
        ],
        "solve_lv exact": lambda: [
            solve_lv(ln.start, ln.end, e.center.pixel, e.center.cam, 615.0, 44.5, "exact")
            for ln, e in zip(lines, est, strict=True)
        ],
        "beacon corners": lambda: [detect_beacon_corners(ln.beacon_mask, ln.roi[:2]) for ln in lines],
        "C–H pose": lambda: [pose_from_corners(c, X, K, "homography") for c in corners],
        "C–IPPE pose": lambda: [pose_from_corners(c, X, K, "ippe") for c in corners],
        "C–EPnP pose": lambda: [pose_from_corners(c, X, K, "epnp") for c in corners],
        "whole frame (estimate_frame, all methods)": lambda: [
            estimate_frame(r, d, m, K, params) for r, d, m, _ in data
        ],
    }
    rows = [{"stage": name, "ms_per_frame": timed(fn)} for name, fn in stages.items()]
    print("| stage | ms / frame (median of 5 × 60 frames) |\n|---|---|")
    for r in rows:
        print(f"| {r['stage']} | {r['ms_per_frame']:.3f} |")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "beacon" / "reproduce")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-variants", action="store_true")
    ap.add_argument("--no-docs", action="store_true")
    ap.add_argument("--bench", action="store_true", help="time the stages and exit")
    args = ap.parse_args(argv)
    if args.bench:
        bench()
        return 0
    names = ["main"] if args.no_variants else list(RUNS)
    results = [run(n, RUNS[n], args.out, args.workers) for n in names]
    for r in results:
        print(f"{r['name']}: {r['wall_s']:.1f} s")
    if not args.no_docs:
        img = ROOT / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        for png in sorted((args.out / "main").glob("beacon_*.png")):
            shutil.copy2(png, img / png.name)
        update_doc(generated(results))
        print(f"updated {DOC.relative_to(ROOT)} and docs/img/beacon_*.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
