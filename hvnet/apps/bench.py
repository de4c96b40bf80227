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
from hvnet.benchmarks.inference import bench_inference
from hvnet.benchmarks.models import bench_models
from hvnet.benchmarks.render import bench_render
from hvnet.common.config import override_value
from hvnet.common.machine import machine_info
from hvnet.common.plain import to_plain
from hvnet.common.tables import rows_table
from hvnet.data.io.bop import BopReader
from hvnet.data.io.mesh import load_mesh
from hvnet.data.render import available_backends
from hvnet.data.synth.config import synth_config
from hvnet.data.synth.objects import builtin_object
from hvnet.data.synth.scenes import synthesize

__all__ = ["SUITES", "run_bench", "run_data_suite", "run_geometry_suite", "run_inference_suite", "run_models_suite"]


def _block(cfg, name: str) -> dict:
    """``cfg[name]`` (a block of configs/bench.yaml) as a plain dict."""
    return to_plain(cfg[name])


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
                f"out_dir={override_value(Path(f'{dataset_dir}_{w}'))}",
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
    render_rows = bench_render(_meshes(d["extra_meshes"]), frames=int(d["render_frames"]))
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
        sizes=[tuple(s) for s in m["sizes"]],
        bf16_cases=("stage_os8_bf16_cl",) if bool(m["bf16"]) else (),
        repeats=int(m["repeats"]),
        warmup=int(m["warmup"]),
        threads=int(m["threads"]),
        trials=int(m["trials"]),
        memory=bool(m["memory"]),
        progress=progress,
    )
    return {k: result[k] for k in ("networks", "voting", "accuracy", "targets")}


def run_inference_suite(cfg, out_dir: Path | None = None, progress: bool = True) -> dict:
    """End to end: torch eager vs the onboard ONNX runtime (fp32, int8), HVNet vs PVNet, light
    configuration (``cfg.inference``, configs/bench.yaml)."""
    c = _block(cfg, "inference")
    res = bench_inference(
        configs=c["configs"],
        backends=c["backends"],
        repeats=int(c["repeats"]),
        warmup=int(c["warmup"]),
        threads=int(c["threads"]),
        num_images=int(c["num_images"]),
        num_calibration=int(c["num_calibration"]),
        bf16=c["bf16"],
        memory=bool(c["memory"]),
        ckpt=c["ckpt"],
        light_ckpt=c["light_ckpt"],
        dataset=c["dataset"],
        split=c["split"],
        accuracy_images=int(c["accuracy_images"]),
        sizes=c["sizes"],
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
