"""`hvnet bench` (Hydra, ``configs/bench.yaml``): run the configured benchmark suites, print tables, write results.

Each suite reads its block of the config (``geometry``, ``data``, ``models``, ``inference``)
and calls the library functions of :mod:`hvnet.benchmarks` with explicit arguments; it
returns ``{table name: rows}``.  Outputs in ``cfg.out_dir`` (Hydra's run directory):
``bench.json`` (all rows + machine), ``bench.md`` (the printed tables) and ``pnp_noise.png``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path

from hvnet.benchmarks.dataloader import bench_dataloader
from hvnet.benchmarks.geometry import bench_adds, bench_epnp, noise_study, plot_noise_study
from hvnet.benchmarks.inference import BACKENDS, bench_inference
from hvnet.benchmarks.models import bench_models
from hvnet.benchmarks.render import bench_render
from hvnet.common.machine import machine_info
from hvnet.common.plain import to_plain
from hvnet.common.tables import rows_table
from hvnet.data.bop import BopReader
from hvnet.data.mesh import load_mesh
from hvnet.data.objects import builtin_object
from hvnet.data.render import available_backends
from hvnet.data.synth import synthesize
from hvnet.data.synth_config import synth_config

__all__ = ["SUITES", "run_bench", "run_data_suite", "run_geometry_suite", "run_inference_suite", "run_models_suite"]


def _block(cfg, name: str) -> dict:
    """``cfg[name]`` as a plain dict ({} when absent)."""
    block = cfg.get(name) if hasattr(cfg, "get") else None
    return to_plain(block) if block else {}


def run_geometry_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    """ADD-S speed and memory, EPnP throughput, PnP accuracy vs keypoint noise (+ ``pnp_noise.png``)."""
    g = _block(cfg, "geometry")
    seed = int(cfg.seed)
    adds_rows = bench_adds(seed=seed, progress=progress, **g["adds"])
    epnp_rows = bench_epnp(seed=seed, progress=progress, **g["epnp"])
    ns = dict(g["noise_study"])
    ns["sigmas_px"] = [float(s) for s in ns["sigmas_px"]]
    noise_rows = noise_study(seed=seed, progress=progress, **ns)
    plot_noise_study(noise_rows, out_dir / "pnp_noise.png")
    return {"adds": adds_rows, "epnp": epnp_rows, "pnp_noise": noise_rows}


def _meshes(extra: Mapping | None) -> dict:
    """The built-in meshes and the ``extra_meshes`` files that exist (e.g. LM-O's driller where ../shared
    is present)."""
    meshes = {"docking_ring": builtin_object("docking_ring").mesh, "shore_plug": builtin_object("shore_plug").mesh}
    for name, path in (extra or {}).items():
        if Path(str(path)).is_file():
            meshes[str(name)] = load_mesh(str(path), require_faces=True)
    return meshes


def _synth_rows(dataset_dir: Path, images: int, workers: int, progress: bool) -> list[dict]:
    """`hvnet synth` images/s written with 1 and ``workers`` processes (datasets in ``dataset_dir_<workers>``)."""
    rows = []
    for w in sorted({1, int(workers)}):
        scfg = synth_config(
            [
                f"out_dir={dataset_dir}_{w}",
                f"num_images={int(images)}",
                f"workers={w}",
                f"progress={str(progress).lower()}",
                "object=docking_ring",
            ]
        )
        t0 = time.perf_counter()
        synthesize(scfg)
        dt = time.perf_counter() - t0
        rows.append(
            {
                "case": f"hvnet synth docking_ring 640x480, {w} worker(s)",
                "images": int(images),
                "images_per_s": int(images) / dt,
                "total_s": dt,
            }
        )
    return rows


def _loader_rows(reader, crop_size, batch_size: int, workers: int, batches: int) -> list[dict]:
    """DataLoader samples/s: the full image with augmentation, a crop with and without."""
    rows = []
    for size, augment in ((None, True), (tuple(crop_size), True), (tuple(crop_size), False)):
        r = bench_dataloader(
            reader, size, batch_size=int(batch_size), num_workers=int(workers), batches=int(batches), augment=augment
        )
        rows.append(
            {
                "input": "480x640 (full)" if size is None else f"{size[0]}x{size[1]} crop",
                "augment": augment,
                "workers": r["num_workers"],
                "batch": r["batch_size"],
                "samples_per_s": r["samples_per_s"],
                "mb_per_batch": r["mb_per_batch"],
            }
        )
    return rows


def run_data_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    """Renderer frames/s (both backends), `hvnet synth` images/s written, DataLoader samples/s."""
    d = _block(cfg, "data")
    render_rows = bench_render(_meshes(d.get("extra_meshes")), frames=int(d["render_frames"]))
    dataset_dir = out_dir / "synth_bench"
    synth_rows = _synth_rows(dataset_dir, d["synth_images"], d["synth_workers"], progress)
    reader = BopReader(f"{dataset_dir}_1", split="train", mask_source="files")
    loader_rows = _loader_rows(reader, d["crop_size"], d["batch_size"], d["loader_workers"], d["loader_batches"])
    return {"render": render_rows, "synth": synth_rows, "dataloader": loader_rows}


def run_models_suite(cfg, out_dir: Path, progress: bool = True) -> dict:
    """Networks and voting layers: parameters, FLOPs, latency, memory, keypoint error
    (``cfg.models``: sizes, repeats, warmup, threads, trials, memory, bf16)."""
    m = _block(cfg, "models")
    result = bench_models(
        sizes=[tuple(s) for s in m.get("sizes", [(480, 640), (240, 320)])],
        bf16_cases=("stage_os8_bf16_cl",) if bool(m.get("bf16", True)) else (),
        repeats=int(m.get("repeats", 10)),
        warmup=int(m.get("warmup", 2)),
        threads=int(m.get("threads", 2)),
        trials=int(m.get("trials", 5)),
        memory=bool(m.get("memory", True)),
        progress=progress,
    )
    return {k: result[k] for k in ("networks", "voting", "accuracy", "targets")}


def run_inference_suite(cfg, out_dir: Path | None = None, progress: bool = True) -> dict:
    """End to end: torch eager vs the onboard ONNX runtime (fp32, int8), HVNet vs PVNet, light
    configuration (``cfg.inference``, configs/bench.yaml)."""
    c = _block(cfg, "inference")
    res = bench_inference(
        configs=c.get("configs", ["hvnet", "pvnet", "hvnet_light"]),
        backends=c.get("backends", list(BACKENDS)),
        repeats=int(c.get("repeats", 30)),
        warmup=int(c.get("warmup", 3)),
        threads=int(c.get("threads", 2)),
        num_images=int(c.get("num_images", 4)),
        num_calibration=int(c.get("num_calibration", 8)),
        bf16=c.get("bf16", "auto"),
        memory=bool(c.get("memory", True)),
        ckpt=c.get("ckpt"),
        light_ckpt=c.get("light_ckpt"),
        dataset=c.get("dataset"),
        split=c.get("split"),
        accuracy_images=int(c.get("accuracy_images", 30)),
        sizes=c.get("sizes"),
        out_dir=None if out_dir is None else Path(out_dir) / "inference_models",
        progress=progress,
    )
    return {k: res[k] for k in ("conv_rate", "latency", "memory", "accuracy", "targets")}


#: `models` and `inference` are not in the default suites: they run for long on a CPU (docs/BENCHMARKS.md).
SUITES = {
    "geometry": run_geometry_suite,
    "data": run_data_suite,
    "models": run_models_suite,
    "inference": run_inference_suite,
}


def _machine() -> dict:
    machine = machine_info()
    try:
        machine["render_backends"] = available_backends()
    except Exception as exc:  # noqa: BLE001 - the renderer is optional for the geometry suite
        machine["render_backends"] = f"unavailable: {exc}"
    return machine


def run_bench(cfg) -> dict:
    """Run ``cfg.suites`` and write ``bench.json`` / ``bench.md`` to ``cfg.out_dir``."""
    out_dir = Path(str(cfg.out_dir))
    suites = [str(s) for s in cfg.suites]
    unknown = [s for s in suites if s not in SUITES]
    if unknown:
        raise ValueError(f"suites: unknown suite(s) {unknown}; available: {sorted(SUITES)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    machine = _machine()
    results = {"machine": machine}
    md = [
        f"# hvnet bench\n\nMachine: {machine['cpu']}, {machine['cores']} cores; "
        f"Python {machine['python']}, numpy {machine['numpy']}, OpenCV {machine['opencv']}\n"
    ]
    for suite in suites:
        tables = SUITES[suite](cfg, out_dir)
        results[suite] = tables
        for name, rows in tables.items():
            md.append(f"## {suite}: {name}\n\n{rows_table(rows)}\n")
    text = "\n".join(md)
    print(text)
    (out_dir / "bench.md").write_text(text)
    (out_dir / "bench.json").write_text(json.dumps(results, indent=2))
    print(
        f"results: {out_dir / 'bench.json'}, {out_dir / 'bench.md'}"
        + (f", {out_dir / 'pnp_noise.png'}" if "geometry" in suites else "")
    )
    return results
