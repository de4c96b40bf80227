"""Reproduce the L–V paper's (Sensors 2021) Tables 1–5 (and our §6 extension) with `hvnet beacon`,
plus three variants, and refresh the generated block of docs/RESULTS.md (section 3) and docs/img/beacon_*.png.

    python scripts/reproduce_beacon.py                 # all runs, docs updated
    python scripts/reproduce_beacon.py --no-variants   # the main run only
    python scripts/reproduce_beacon.py --no-docs       # leave docs/ alone
    python scripts/reproduce_beacon.py --bench         # per-frame cost of each stage (docs/BENCHMARKS.md)
    python scripts/reproduce_beacon.py --train-detector /work/exp/lv_detector   # render + train a plug localiser,
                                                       # then the --detector runs with its best.pt
    python scripts/reproduce_beacon.py --detector RUN/checkpoints/best.pt [--repetitions 1]
                                                       # Table 1 with detector=gt and detector=localizer,
                                                       # side by side (docs/RESULTS.md, "L–V Table 1 with a
                                                       # trained detector"; printed, docs left alone)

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
from hvnet.common.tables import fmt_number, markdown_table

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


# --------------------------------------------------------------------------- the trained detector

#: The beacon's camera and frames (configs/beacon.yaml) for hvnet synth.
BEACON_CAMERA = "camera={fx:615.0,fy:615.0,cx:319.5,cy:239.5}"
DETECTOR_LIGHTS = {"weak": 134, "normal": 133, "strong": 133}  # 400 renders in the experiments' three lights
DETECTOR_TRAIN = [
    "model=pvnet",
    "model.localizer.enabled=true",
    "data.zoom.enabled=true",
    "model.backbone.output_stride=16",
    "model.stage1.fc_dim=64",
    "model.stage1.decoder_channels=[32,16,16,16]",
    "trainer.time_budget_min=8",
    "trainer.epochs=200",
    "data.num_workers=1",
    "trainer.monitor=val/loc_box_recall",
    "trainer.progress=false",
]


def _call(cmd: list[str]) -> float:
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def train_detector(out: Path) -> Path:
    """Render the shore plug in the beacon's camera, lights and backgrounds at the experiments'
    poses (hvnet.baselines.lv.detector.detector_training_poses) and train a localiser on it
    (8 minutes on 128-px crops, then 8 minutes on 64-px crops: a second run from the first one's weights,
    since a resume keeps the crop size); returns the second run's best checkpoint (best val/loc_box_recall)."""
    from hvnet.baselines.lv.detector import detector_training_poses

    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    for i, (light, n) in enumerate(DETECTOR_LIGHTS.items()):
        poses = out / f"poses_{light}.json"
        poses.write_text(json.dumps(detector_training_poses(n, seed=i)))
        _call(
            [
                "hvnet",
                "synth",
                "object=shore_plug",
                f"out_dir={override_value(data)}",
                f"append={'false' if i == 0 else 'true'}",
                f"poses.file={override_value(poses)}",
                f"lighting={light}",
                "seed=13",
                "workers=2",
                "progress=false",
                "width=640",
                "height=480",
                BEACON_CAMERA,
                "background.kinds=[noise,clutter,gradient,dark]",
                "distractors.count=[0,2]",
                "distractors.occluder_prob=0.0",
                f"hydra.run.dir={override_value(out / f'synth_{light}')}",
            ]
        )
    run_dir = out / "train"
    train = ["hvnet", "train", f"data.root={override_value(data)}", "data.obj_id=1", *DETECTOR_TRAIN]
    _call([*train, f"hydra.run.dir={override_value(run_dir)}"])
    # 8 more minutes on 64-px crops (stage 1 four times cheaper; the localiser sees whole frames either way),
    # starting from the first run's weights: a new run, since trainer.resume=true refuses another crop size.
    small = out / "train_64"
    first = override_value(run_dir / "checkpoints" / "last.pt")
    _call([*train, f"init_ckpt={first}", "data.zoom.size=64", f"hydra.run.dir={override_value(small)}"])
    return small / "checkpoints" / "best.pt"


def side_by_side(gt: dict, loc: dict) -> str:
    """Table 1 with the mask box and with the localiser, one row per depth × light."""
    header = [
        "z_C",
        "light",
        "η_L mask box %",
        "η_L localiser %",
        "detected %",
        "N_L / N_view localiser %",
        "η_L mask box, same frames %",
        "box IoU (median)",
        "any box %",
        "η_L in any box %",
        "paper η_L %",
    ]
    rows = []
    for a, b in zip(gt["table1"]["rows"], loc["table1"]["rows"], strict=True):
        rows.append(
            [
                f"{a['depth_mm']:.0f}",
                a["light"],
                fmt_number(a["eta_L"], ".2f"),
                fmt_number(b["eta_L"], ".2f"),
                fmt_number(b["detection_rate"], ".2f"),
                fmt_number(b["eta_end_to_end"], ".2f"),
                fmt_number(b.get("eta_L_mask_box_same_frames"), ".2f"),
                fmt_number(b["box_iou_median"], ".3f"),
                fmt_number(b["box_rate"], ".2f"),
                fmt_number(b["eta_L_any_box"], ".2f"),
                fmt_number(a["paper"], ".2f"),
            ]
        )
    for light in gt["table1"]["average"]:
        sel = [(a, b) for a, b in zip(gt["table1"]["rows"], loc["table1"]["rows"], strict=True) if a["light"] == light]

        def mean(key, which, sel=sel):
            vals = [(a if which == 0 else b).get(key) for a, b in sel]
            vals = [v for v in vals if v is not None and v == v]
            return sum(vals) / len(vals) if vals else None

        rows.append(
            [
                "average",
                light,
                fmt_number(mean("eta_L", 0), ".2f"),
                fmt_number(mean("eta_L", 1), ".2f"),
                fmt_number(mean("detection_rate", 1), ".2f"),
                fmt_number(mean("eta_end_to_end", 1), ".2f"),
                fmt_number(mean("eta_L_mask_box_same_frames", 1), ".2f"),
                fmt_number(mean("box_iou_median", 1), ".3f"),
                fmt_number(mean("box_rate", 1), ".2f"),
                fmt_number(mean("eta_L_any_box", 1), ".2f"),
                fmt_number(gt["table1"]["paper_average"].get(light), ".2f"),
            ]
        )
    return markdown_table(header, rows)


def detector_runs(ckpt: Path, out: Path, workers: int, repetitions: int | None) -> str:
    """Table 1 with detector=gt and detector=localizer; the side-by-side table and the runs' lines."""
    extra = ["tables=[table1]"] + ([f"table1.repetitions={repetitions}"] if repetitions else [])
    gt = run("detector-gt", [*extra, "detector=gt"], out, workers)
    loc = run(
        "detector-localizer", [*extra, "detector=localizer", f"detector_ckpt={override_value(ckpt)}"], out, workers
    )
    m = loc["summary"]["machine"]
    lines = [side_by_side(gt["summary"], loc["summary"]), "", "| run | command | wall time |", "|---|---|---|"]
    lines += [f"| {r['name']} | `{r['command']}` | {r['wall_s']:.0f} s |" for r in (gt, loc)]
    lines += ["", f"Machine: {m['cpu']}, {m['cores']} cores, load {m.get('load_avg_1_5_15')}."]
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
    from hvnet.data.synth.objects import shore_plug_beacon_corners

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
    ap.add_argument(
        "--train-detector", type=Path, metavar="DIR", help="render + train a plug localiser in DIR, then run --detector"
    )
    ap.add_argument("--detector", type=Path, metavar="CKPT", help="Table 1 with the mask box and this localiser")
    ap.add_argument("--repetitions", type=int, default=None, help="--detector: table1.repetitions (default: 3)")
    args = ap.parse_args(argv)
    if args.bench:
        bench()
        return 0
    if args.train_detector or args.detector:
        ckpt = train_detector(args.train_detector) if args.train_detector else args.detector
        print(f"detector checkpoint: {ckpt}")
        print(detector_runs(ckpt, args.out, args.workers, args.repetitions))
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
