"""`hvnet bench`: run the configured benchmark suites, print tables, write results.

Outputs in ``cfg.out_dir`` (Hydra's run directory): ``bench.json`` (all rows +
machine), ``bench.md`` (the printed tables) and ``pnp_noise.png``.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

__all__ = ["machine_info", "format_table", "run_geometry_suite", "run_bench"]


def machine_info() -> dict:
    """CPU model, cores, Python and library versions: recorded beside every number."""
    import cv2
    import numpy as np
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "opencv": cv2.__version__,
        "os": f"{platform.system()} {platform.release()}",
    }


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def format_table(rows: list[dict], columns: list[str] | None = None) -> str:
    """Rows of dicts → a Markdown table (columns default to the first row's keys)."""
    if not rows:
        return "(no rows)"
    columns = columns or list(rows[0])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def run_geometry_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    from hvnet.benchmarks.geometry import bench_adds, bench_epnp, noise_study, plot_noise_study

    g = cfg.geometry
    seed = int(cfg.seed)
    adds_rows = bench_adds(seed=seed, progress=progress, **dict(g.adds))
    epnp_rows = bench_epnp(seed=seed, progress=progress, **dict(g.epnp))
    ns = dict(g.noise_study)
    ns["sigmas_px"] = [float(s) for s in ns["sigmas_px"]]
    noise_rows = noise_study(seed=seed, progress=progress, **ns)
    plot_noise_study(noise_rows, out_dir / "pnp_noise.png")
    return {"adds": adds_rows, "epnp": epnp_rows, "pnp_noise": noise_rows}


def run_data_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    """Renderer frames/s (both backends), `hvnet synth` images/s written, DataLoader samples/s."""
    import time

    from hvnet.benchmarks.dataloader import bench_dataloader
    from hvnet.benchmarks.render import bench_render
    from hvnet.common.config import packaged_config
    from hvnet.data.bop import BopReader
    from hvnet.data.mesh import load_mesh
    from hvnet.data.objects import builtin_object
    from hvnet.data.synth import synthesize

    d = cfg.data
    meshes = {"docking_ring": builtin_object("docking_ring").mesh, "shore_plug": builtin_object("shore_plug").mesh}
    for name, path in (d.extra_meshes or {}).items():
        if Path(str(path)).is_file():  # e.g. LM-O's driller where ../shared is present
            meshes[str(name)] = load_mesh(str(path), require_faces=True)
    render_rows = bench_render(meshes, frames=int(d.render_frames))

    synth_rows = []
    dataset_dir = out_dir / "synth_bench"
    for workers in sorted({1, int(d.synth_workers)}):
        scfg = packaged_config("synth", [
            f"out_dir={dataset_dir}_{workers}", f"num_images={int(d.synth_images)}", f"workers={workers}",
            f"progress={str(progress).lower()}", "object=docking_ring"])
        t0 = time.perf_counter()
        synthesize(scfg)
        dt = time.perf_counter() - t0
        synth_rows.append({"case": f"hvnet synth docking_ring 640x480, {workers} worker(s)",
                           "images": int(d.synth_images), "images_per_s": int(d.synth_images) / dt, "total_s": dt})

    reader = BopReader(f"{dataset_dir}_1", split="train", mask_source="files")
    loader_rows = []
    for size, augment in ((None, True), (tuple(d.crop_size), True), (tuple(d.crop_size), False)):
        r = bench_dataloader(reader, size, batch_size=int(d.batch_size), num_workers=int(d.loader_workers),
                             batches=int(d.loader_batches), augment=augment)
        loader_rows.append({"input": "480x640 (full)" if size is None else f"{size[0]}x{size[1]} crop",
                            "augment": augment, "workers": r["num_workers"], "batch": r["batch_size"],
                            "samples_per_s": r["samples_per_s"], "mb_per_batch": r["mb_per_batch"]})
    return {"render": render_rows, "synth": synth_rows, "dataloader": loader_rows}


def run_models_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    """Networks and voting layers: parameters, FLOPs, latency, memory, keypoint error."""
    from hvnet.benchmarks.models import run_models_suite as run

    return run(cfg, out_dir, progress=progress)


def run_inference_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    """End to end: torch eager vs the onboard ONNX runtime (fp32, int8), HVNet vs PVNet, light configuration."""
    from hvnet.benchmarks.inference import run_inference_suite as run

    return run(cfg, out_dir, progress=progress)


#: `models` and `inference` are not in the default suites: they run minutes (ResNet18 at 480×640 on a CPU).
SUITES = {"geometry": run_geometry_suite, "data": run_data_suite, "models": run_models_suite,
          "inference": run_inference_suite}


def run_bench(cfg) -> dict:
    """Run ``cfg.suites`` and write ``bench.json`` / ``bench.md`` to ``cfg.out_dir``."""
    out_dir = Path(str(cfg.out_dir))
    out_dir.mkdir(parents=True, exist_ok=True)
    unknown = [s for s in cfg.suites if s not in SUITES]
    if unknown:
        raise ValueError(f"suites: unknown suite(s) {unknown}; available: {sorted(SUITES)}")
    machine = machine_info()
    results = {"machine": machine}
    try:
        from hvnet.data.render import available_backends

        machine["render_backends"] = available_backends()
    except Exception as exc:  # the renderer is optional for the geometry suite
        machine["render_backends"] = f"unavailable: {exc}"
    md = [f"# hvnet bench\n\nMachine: {machine['cpu']}, {machine['cores']} cores; "
          f"Python {machine['python']}, numpy {machine['numpy']}, OpenCV {machine['opencv']}\n"]
    for suite in cfg.suites:
        tables = SUITES[suite](cfg, out_dir)
        results[suite] = tables
        for name, rows in tables.items():
            md.append(f"## {suite}: {name}\n\n{format_table(rows)}\n")
    text = "\n".join(md)
    print(text)
    (out_dir / "bench.md").write_text(text)
    (out_dir / "bench.json").write_text(json.dumps(results, indent=2))
    print(f"results: {out_dir / 'bench.json'}, {out_dir / 'bench.md'}" +
          (f", {out_dir / 'pnp_noise.png'}" if "geometry" in cfg.suites else ""))
    return results
