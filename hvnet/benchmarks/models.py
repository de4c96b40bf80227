"""Model benchmarks: the vector-field stage, the confidence net, Hough
and RANSAC voting — parameters, FLOPs, latency, peak memory, keypoint error.

Every function returns plain dicts (table rows) so ``scripts/bench_models.py``,
``hvnet bench`` (:mod:`hvnet.apps.bench`) and tests share one implementation; the
numbers measured so far are in docs/BENCHMARKS.md.

What is measured
----------------
* **params**: ``sum(p.numel())``.
* **GFLOP**: :class:`torch.utils.flop_counter.FlopCounterMode` on one call
  (it counts convolutions / matmuls at 2 FLOP per multiply-add, nothing else:
  the voting layers' element-wise work is not counted, so they show "–").
* **latency**: median wall time of ``repeats`` (≥ 10) calls after ``warmup``
  calls, batch 1, ``torch.set_num_threads(threads)`` (2), eval mode,
  ``torch.inference_mode``.  A case whose first warm-up call takes longer
  than ``slow_s`` gets no further warm-up and a single timed call (column
  ``n`` says how many calls the median is of).
* **peak MB**: growth of the resident set during the *first* call in a fresh
  subprocess (Linux ``VmHWM`` reset through ``/proc/self/clear_refs`` just
  before the call, minus ``VmRSS`` at that moment, which already holds the
  model and the input).  It includes every allocation the call makes
  (activations, oneDNN weight reorders / scratch pads), not Python objects that
  existed before.  (``tracemalloc`` cannot see torch's allocations, and an
  in-process delta after warm-up undercounts because glibc keeps freed heap
  pages resident.)  Without ``/proc`` it falls back to ``ru_maxrss`` growth.
* **keypoint error**: on synthetic fields (:func:`synthetic_scene`): an
  elliptical object covering ≈ 7.5 % of the image, K = 9 sub-pixel keypoints
  (8 inside the object's ellipse grown by 10 %, its centre last), PVNet's unit
  vector targets with ``outlier_fraction`` (30 %) of the object pixels'
  vectors replaced by random directions per keypoint, and two heatmap cases
  for Hough voting: ``ideal`` (the σ = 1 px training target) and ``degraded``
  (σ = 2.5 px, peak 0.8, centred 1 px off the keypoint in a random
  direction, + uniform noise in [0, 0.05)) — the heatmap-only arg-max error is
  reported beside it, so what the votes add is visible.  Each case also with
  N(0, 3°) angular noise on the remaining vectors.  RANSAC uses only the mask
  and the vectors, so its error is the same for both heatmap cases.  "Equal
  error" in the targets table means Hough's mean error ≤ RANSAC's + 0.05 px.

Timings are wall clock on whatever machine runs them (``machine_info``);
compare ratios from one run.  ``bf16`` autocast is fast only on CPUs with
AMX / AVX512-BF16; on others oneDNN falls back to much slower kernels (rows
are labelled with the CPU capability torch reports).
"""

from __future__ import annotations

import json
import math
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import nullcontext

import torch

from hvnet.common.machine import machine_info
from hvnet.common.tables import rows_table
from hvnet.data.samples.dataset import batch_heatmaps, batch_vector_field
from hvnet.models import ConfidenceNet, HVNet, VectorFieldStage
from hvnet.voting import hough_voting, ransac_voting

__all__ = [
    "count_parameters",
    "count_flops",
    "time_call",
    "first_call_peak_rss_mb",
    "synthetic_scene",
    "make_case",
    "NETWORK_CASES",
    "VOTING_CASES",
    "bench_case",
    "voting_accuracy",
    "bench_models",
    "format_report",
    "has_bf16_hw",
]

# ----------------------------------------------------------------------------- measurement helpers


def default_zoom_hvnet(quick: bool = False):
    """The default full-size HVNet of ``configs/model/hvnet.yaml`` with its localiser, for the docking
    ring, and ``data.zoom``'s ``{"size", "padding"}`` (random weights, ``torch.manual_seed(0)``, eval
    mode); quick: narrow decoder and confidence net, a 30×40 localiser and a 64-px crop (smoke runs).
    The onboard benchmarks' model (``scripts/bench_zoom_runtime.py``, ``scripts/bench_export.py``)."""
    from hvnet.common.config import load_config
    from hvnet.common.plain import to_plain
    from hvnet.data.synth.objects import builtin_object

    c = load_config("train", ["model=hvnet"])
    kwargs = to_plain(c.model, "model")
    zoom = {k: to_plain(c.data.zoom[k], k) for k in ("size", "padding")}
    for key in ("_target_", "keypoints_3d"):
        kwargs.pop(key)
    if quick:
        kwargs.update(
            stage1={"decoder_channels": [16, 16, 8, 8], "fc_dim": 32},
            confidence={"channels": [8, 8, 8, 8]},
            localizer={"input_size": [30, 40], "channels": [8, 8, 16]},
        )
        zoom["size"] = 64
    torch.manual_seed(0)
    ring = builtin_object("docking_ring")
    return HVNet(**kwargs, keypoints_3d=ring.keypoints_3d).eval(), zoom


def count_parameters(module: torch.nn.Module) -> int:
    """Number of parameters (all, trainable or not)."""
    return sum(p.numel() for p in module.parameters())


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one ``fn()`` call as :class:`torch.utils.flop_counter.FlopCounterMode` counts them."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def time_call(fn: Callable[[], object], warmup: int = 2, repeats: int = 10, slow_s: float = 30.0) -> dict:
    """Median wall time (ms) of ``repeats`` calls after ``warmup`` calls.

    If the first warm-up call takes longer than ``slow_s`` seconds, the rest of
    the warm-up is skipped and one call is timed (``n`` = 1).
    Returns ``{"median_ms", "min_ms", "max_ms", "n"}``.
    """
    times = []
    for i in range(max(int(warmup), 1)):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        if i == 0 and dt > slow_s:
            repeats = 1
            break
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "n": len(times)}


def _proc_status_kb(key: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _measure_peak_rss_mb(fn: Callable[[], object]) -> float | None:
    """RSS growth (MB) during ``fn()`` in this process (see the module docstring)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset VmHWM to the current RSS
        rss0 = _proc_status_kb("VmRSS")
        fn()
        hwm = _proc_status_kb("VmHWM")
        if rss0 is not None and hwm is not None:
            return (hwm - rss0) / 1024.0
    except OSError:
        pass
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    fn()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024.0


def first_call_peak_rss_mb(case: dict, timeout_s: float = 1800.0) -> float | None:
    """Peak RSS growth (MB) of a case's first call, measured in a fresh subprocess.
    ``case``: the keyword arguments of :func:`make_case` (JSON-serialisable)."""
    code = "import sys, json; from hvnet.benchmarks.models import _memory_child; _memory_child(json.loads(sys.argv[1]))"
    try:
        res = subprocess.run(
            [sys.executable, "-c", code, json.dumps(case)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=True,
        )
        return float(json.loads(res.stdout.strip().splitlines()[-1])["peak_mb"])
    except (subprocess.SubprocessError, ValueError, IndexError, KeyError):
        return None


def _memory_child(case: dict) -> None:
    torch.set_num_threads(int(case.pop("threads", 2)))
    c = make_case(**case)
    print(json.dumps({"peak_mb": _measure_peak_rss_mb(c["fn"])}))


# ----------------------------------------------------------------------------- synthetic fields


def synthetic_scene(
    height: int,
    width: int,
    num_keypoints: int = 9,
    outlier_fraction: float = 0.3,
    noise_deg: float = 0.0,
    heatmap: str = "ideal",
    seed: int = 0,
) -> dict:
    """Ideal-ish network outputs for one image (batch 1), float32.

    Returns ``mask`` (1, 1, H, W) 0/1, ``vectors`` (1, 2K, H, W) unit vectors
    (``outlier_fraction`` of the object pixels random per keypoint, the rest
    rotated by N(0, ``noise_deg``°)), ``heatmaps`` (1, K, H, W) (``"ideal"``:
    σ = 1 px Gaussians at the keypoints; ``"degraded"``: see the module
    docstring), ``keypoints`` (1, K, 2) px [x, y] (the truth).
    """
    if heatmap not in ("ideal", "degraded"):
        raise ValueError(f"heatmap: expected 'ideal' or 'degraded', got {heatmap!r}")
    g = torch.Generator().manual_seed(int(seed))
    H, W, K = int(height), int(width), int(num_keypoints)
    cx = W / 2 + (torch.rand((), generator=g).item() - 0.5) * 0.2 * W
    cy = H / 2 + (torch.rand((), generator=g).item() - 0.5) * 0.2 * H
    ax, ay = 0.14 * W, 0.17 * H
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    mask = (((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 < 1).float()
    # keypoints: K − 1 uniform in the ellipse grown by 10 % (some just off the object), the centre last
    r = torch.sqrt(torch.rand(K - 1, generator=g)) * 1.1
    t = torch.rand(K - 1, generator=g) * 2 * math.pi
    kp = torch.stack([cx + r * torch.cos(t) * ax, cy + r * torch.sin(t) * ay], -1)
    kp = torch.cat([kp, torch.tensor([[cx, cy]])], 0)[None]  # (1, K, 2)

    v = batch_vector_field(mask[None] > 0, kp).view(1, K, 2, H, W)
    if noise_deg:
        a = torch.randn(1, K, H, W, generator=g) * math.radians(noise_deg)
        v = torch.stack([a.cos() * v[:, :, 0] - a.sin() * v[:, :, 1], a.sin() * v[:, :, 0] + a.cos() * v[:, :, 1]], 2)
    bad = torch.rand(1, K, H, W, generator=g) < outlier_fraction
    ang = torch.rand(1, K, H, W, generator=g) * (2 * math.pi)
    v = torch.where(bad[:, :, None], torch.stack([ang.cos(), ang.sin()], 2), v) * mask[None, None, None]
    vectors = v.reshape(1, 2 * K, H, W)

    if heatmap == "ideal":
        hm = batch_heatmaps(kp, H, W, sigma_px=1.0)
    else:
        phi = torch.rand(1, K, generator=g) * 2 * math.pi
        centre = kp + torch.stack([phi.cos(), phi.sin()], -1)  # 1 px off
        hm = 0.8 * batch_heatmaps(centre, H, W, sigma_px=2.5) + 0.05 * torch.rand(1, K, H, W, generator=g)
    return {"mask": mask[None, None], "vectors": vectors, "heatmaps": hm, "keypoints": kp}


# ----------------------------------------------------------------------------- cases

#: name → (component, description, builder kwargs)
NETWORK_CASES = {
    "stage_os8": ("vector-field stage", "os 8, fp32", {"output_stride": 8}),
    "stage_os8_cl": ("vector-field stage", "os 8, fp32, channels_last", {"output_stride": 8, "channels_last": True}),
    "stage_os8_bf16_cl": (
        "vector-field stage",
        "os 8, bf16 autocast, channels_last",
        {"output_stride": 8, "channels_last": True, "bf16": True},
    ),
    "stage_os8_bf16": ("vector-field stage", "os 8, bf16 autocast", {"output_stride": 8, "bf16": True}),
    "stage_os16": ("vector-field stage", "os 16, fp32", {"output_stride": 16}),
    "conf_32_256": ("confidence net", "32–256, fp32", {"channels": (32, 64, 128, 256)}),
    "conf_32_256_cl": (
        "confidence net",
        "32–256, fp32, channels_last",
        {"channels": (32, 64, 128, 256), "channels_last": True},
    ),
    "conf_16_128": ("confidence net", "16–128, fp32", {"channels": (16, 32, 64, 128)}),
}
VOTING_CASES = {
    "hough_hard": ("Hough voting", "hard, n=10, M=128", {"mode": "hard"}),
    "hough_soft": ("Hough voting", "soft, n=10, M=128", {"mode": "soft"}),
    "hough_full": ("Hough voting", "hard, n=10, every pixel (exact)", {"mode": "hard", "candidates": None}),
    "ransac": ("RANSAC voting", "128 hyp./round, ≤ 20 rounds, conf 0.99", {}),
}


def make_case(name: str, height: int, width: int, num_keypoints: int = 9, seed: int = 0) -> dict:
    """Build one benchmark case: ``{"fn": () -> outputs, "component", "variant", "params",
    "module" (or None), "flops_ok" (False where the FLOP counter would only re-run a slow variant)}``.
    Network weights are random (timings do not depend on them)."""
    H, W, K = int(height), int(width), int(num_keypoints)
    if name in NETWORK_CASES:
        component, variant, kw = NETWORK_CASES[name]
        kw = dict(kw)
        cl, bf16 = kw.pop("channels_last", False), kw.pop("bf16", False)
        torch.manual_seed(seed)
        if component == "vector-field stage":
            module = VectorFieldStage(num_keypoints=K, **kw).eval()
            x = torch.randn(1, 3, H, W)
        else:
            module = ConfidenceNet(num_keypoints=K, **kw).eval()
            x = torch.rand(1, 2 * K + 1, H, W)
        if cl:
            module = module.to(memory_format=torch.channels_last)
            x = x.contiguous(memory_format=torch.channels_last)

        def fn():
            ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()
            with torch.inference_mode(), ctx:
                return module(x)

        return {
            "fn": fn,
            "component": component,
            "variant": variant,
            "params": count_parameters(module),
            "module": module,
            "flops_ok": not (bf16 or cl),
        }
    if name in VOTING_CASES:
        component, variant, kw = VOTING_CASES[name]
        scene = synthetic_scene(H, W, K, seed=seed)
        if component == "Hough voting":

            def fn():
                with torch.inference_mode():
                    return hough_voting(scene["mask"], scene["vectors"], scene["heatmaps"], **kw)
        else:

            def fn():
                with torch.inference_mode():
                    return ransac_voting(scene["mask"], scene["vectors"], **kw)

        return {"fn": fn, "component": component, "variant": variant, "params": 0, "module": None, "flops_ok": False}
    raise ValueError(f"name: unknown case {name!r}; available: {sorted(NETWORK_CASES) + sorted(VOTING_CASES)}")


def bench_case(
    name: str,
    height: int,
    width: int,
    num_keypoints: int = 9,
    warmup: int = 2,
    repeats: int = 10,
    threads: int = 2,
    slow_s: float = 30.0,
    memory: bool = True,
    flops: bool = True,
) -> dict:
    """One table row: params, GFLOP, median latency (ms), n, peak MB (fresh subprocess)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        c = make_case(name, height, width, num_keypoints)
        row = {
            "component": c["component"],
            "variant": c["variant"],
            "input": f"{height}x{width}",
            "params_M": c["params"] / 1e6 if c["params"] else None,
        }
        row["GFLOP"] = count_flops(c["fn"]) / 1e9 if (flops and c["flops_ok"]) else None
        t = time_call(c["fn"], warmup=warmup, repeats=repeats, slow_s=slow_s)
        row.update(latency_ms=t["median_ms"], min_ms=t["min_ms"], n=t["n"])
    finally:
        torch.set_num_threads(prev)
    row["peak_MB"] = (
        first_call_peak_rss_mb(
            {"name": name, "height": height, "width": width, "num_keypoints": num_keypoints, "threads": threads}
        )
        if memory
        else None
    )
    return row


# ----------------------------------------------------------------------------- accuracy


def voting_accuracy(
    height: int,
    width: int,
    num_keypoints: int = 9,
    trials: int = 5,
    outlier_fraction: float = 0.3,
    noise_degs: Sequence[float] = (0.0, 3.0),
    threads: int = 2,
    seed: int = 0,
) -> list[dict]:
    """Keypoint error (px) of Hough (hard, soft) and RANSAC voting on the same synthetic
    fields (``trials`` scenes per case), for ``outlier_fraction`` random vectors and
    each angular noise in ``noise_degs``, with the ``ideal`` and ``degraded`` heatmaps;
    plus the heatmap arg-max alone.  Rows: field, heatmaps, method, mean / median /
    max error over all valid keypoints, valid %, median ms per image."""
    prev = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    methods = ("heatmap arg-max only", "Hough hard", "Hough soft", "RANSAC")
    rows = []
    try:
        for noise in noise_degs:
            field = f"{100 * outlier_fraction:.0f} % random" + (f" + {noise:g}° noise" if noise else "")
            for hm_kind in ("ideal", "degraded"):
                errs = {m: [] for m in methods}
                valid = {m: [] for m in methods}
                times = {m: [] for m in methods}
                for i in range(int(trials)):
                    s = synthetic_scene(height, width, num_keypoints, outlier_fraction, noise, hm_kind, seed + i)
                    kp = s["keypoints"]
                    for m in methods:
                        t0 = time.perf_counter()
                        with torch.inference_mode():
                            if m == "heatmap arg-max only":
                                flat = s["heatmaps"].flatten(2).argmax(-1)
                                est = torch.stack([flat % width, flat // width], -1).float()
                                ok = torch.ones(est.shape[:2], dtype=torch.bool)
                            elif m == "RANSAC":
                                o = ransac_voting(s["mask"], s["vectors"], seed=seed + i)
                                est, ok = o["keypoints"], o["valid"]
                            else:
                                o = hough_voting(s["mask"], s["vectors"], s["heatmaps"], mode=m.split()[1])
                                est, ok = o["keypoints"], o["valid"]
                        times[m].append((time.perf_counter() - t0) * 1e3)
                        e = (est.float() - kp).norm(dim=-1)
                        errs[m] += e[ok].tolist()
                        valid[m] += ok.flatten().tolist()
                for m in methods:  # RANSAC ignores heatmaps: its ideal/degraded rows are the same fields
                    e = errs[m]
                    rows.append(
                        {
                            "input": f"{height}x{width}",
                            "field": field,
                            "heatmaps": hm_kind,
                            "method": m,
                            "err_mean_px": statistics.fmean(e) if e else None,
                            "err_median_px": statistics.median(e) if e else None,
                            "err_max_px": max(e) if e else None,
                            "valid_pct": 100.0 * sum(valid[m]) / max(len(valid[m]), 1),
                            "median_ms": statistics.median(times[m]),
                        }
                    )
    finally:
        torch.set_num_threads(prev)
    return rows


# ----------------------------------------------------------------------------- the whole run


def bench_models(
    sizes: Sequence[Sequence[int]] = ((480, 640), (240, 320)),
    num_keypoints: int = 9,
    network_cases: Sequence[str] = (
        "stage_os8",
        "stage_os8_cl",
        "stage_os16",
        "conf_32_256",
        "conf_32_256_cl",
        "conf_16_128",
    ),
    bf16_cases: Sequence[str] = ("stage_os8_bf16_cl",),
    bf16_sizes: Sequence[Sequence[int]] | None = None,
    voting_cases: Sequence[str] = tuple(VOTING_CASES),
    warmup: int = 2,
    repeats: int = 10,
    threads: int = 2,
    slow_s: float = 30.0,
    trials: int = 5,
    memory: bool = True,
    progress: bool = True,
) -> dict:
    """Run every case at every size; returns ``{"machine", "networks", "voting", "accuracy", "targets"}``.

    ``bf16_cases`` run only at ``bf16_sizes`` (default: the smallest size) because
    without AMX / AVX512-BF16 they are emulated, many times slower than fp32 (docs/BENCHMARKS.md).
    """
    sizes = [tuple(int(v) for v in s) for s in sizes]
    bf16_sizes = [tuple(int(v) for v in s) for s in (bf16_sizes or [min(sizes, key=lambda s: s[0] * s[1])])]
    machine = machine_info()
    machine.update(
        torch=torch.__version__,
        cpu_capability=torch.backends.cpu.get_cpu_capability(),
        threads=int(threads),
        amx_or_avx512_bf16=has_bf16_hw(),
    )
    kw = dict(
        num_keypoints=num_keypoints, warmup=warmup, repeats=repeats, threads=threads, slow_s=slow_s, memory=memory
    )

    def log(msg):
        if progress:
            print(msg, file=sys.stderr, flush=True)

    networks, voting, accuracy = [], [], []
    for h, w in sizes:
        for name in list(network_cases) + [c for c in bf16_cases if (h, w) in bf16_sizes]:
            log(f"[bench_models] {name} {h}x{w}")
            row = bench_case(name, h, w, **kw)
            if "bf16" in name:
                row["variant"] += (
                    f" ({'AMX/AVX512-BF16' if machine['amx_or_avx512_bf16'] else 'no bf16 hardware: emulated'})"
                )
            networks.append(row)
        for name in voting_cases:
            log(f"[bench_models] {name} {h}x{w}")
            voting.append(bench_case(name, h, w, **kw))
        log(f"[bench_models] voting accuracy {h}x{w}")
        accuracy += voting_accuracy(h, w, num_keypoints, trials=trials, threads=threads)
    return {
        "machine": machine,
        "networks": networks,
        "voting": voting,
        "accuracy": accuracy,
        "targets": _targets(networks, voting, accuracy, sizes),
    }


def has_bf16_hw() -> bool:
    """Whether this CPU has AMX-BF16 or AVX512-BF16 (``/proc/cpuinfo`` flags): bf16 autocast is fast only there."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        return False
    return any(f in flags for f in ("amx_bf16", "avx512_bf16"))


def _targets(networks, voting, accuracy, sizes) -> list[dict]:
    """The two targets, per size: Hough ≤ 10 % of the stage, Hough ≤ RANSAC time."""
    rows = []
    for h, w in sizes:
        inp = f"{h}x{w}"
        stage = next((r for r in networks if r["input"] == inp and r["variant"] == "os 8, fp32"), None)
        hough = next((r for r in voting if r["input"] == inp and r["variant"].startswith("hard, n=10, M=")), None)
        soft = next((r for r in voting if r["input"] == inp and r["variant"].startswith("soft")), None)
        ransac = next((r for r in voting if r["input"] == inp and r["component"] == "RANSAC voting"), None)
        if stage and hough:
            rows.append(
                {
                    "input": inp,
                    "target": "Hough (hard) time ≤ 10 % of the vector-field stage (os 8, fp32)",
                    "measured": f"{100 * hough['latency_ms'] / stage['latency_ms']:.2f} %",
                    "met": hough["latency_ms"] <= 0.1 * stage["latency_ms"],
                }
            )
        if ransac and hough:
            acc = {(r["field"], r["heatmaps"], r["method"]): r for r in accuracy if r["input"] == inp}
            for field, hm in dict.fromkeys((f, h) for f, h, _ in acc):
                for label, vr, mname in (("hard", hough, "Hough hard"), ("soft", soft, "Hough soft")):
                    a, b = acc.get((field, hm, mname)), acc.get((field, hm, "RANSAC"))
                    if vr is None or a is None or b is None or a["err_mean_px"] is None or b["err_mean_px"] is None:
                        continue
                    rows.append(
                        {
                            "input": inp,
                            "target": f"Hough ({label}) time ≤ RANSAC time at equal error ({field}, {hm} heatmaps)",
                            "measured": (
                                f"{vr['latency_ms']:.1f} vs {ransac['latency_ms']:.1f} ms; "
                                f"error {a['err_mean_px']:.3f} vs {b['err_mean_px']:.3f} px"
                            ),
                            "met": vr["latency_ms"] <= ransac["latency_ms"]
                            and a["err_mean_px"] <= b["err_mean_px"] + 0.05,
                        }
                    )
    return rows


def format_report(result: dict) -> str:
    """Markdown: machine line + the four tables."""
    m = result["machine"]
    head = (
        f"Machine: {m['cpu']}, {m['cores']} cores, torch {m.get('torch')} (CPU capability "
        f"{m.get('cpu_capability')}, bf16 hardware: {'yes' if m.get('amx_or_avx512_bf16') else 'no'}), "
        f"{m.get('threads')} threads, batch 1, eval mode, inference_mode.  latency = median of n calls "
        f"after warm-up; peak_MB = RSS growth during the first call in a fresh process; GFLOP from "
        f"torch.utils.flop_counter (convs/matmuls only)."
    )
    cols = ["component", "variant", "input", "params_M", "GFLOP", "latency_ms", "min_ms", "n", "peak_MB"]
    parts = [
        head,
        "",
        "## Networks",
        "",
        rows_table(result["networks"], cols),
        "",
        "## Voting (synthetic fields: 30 % random vectors, ideal heatmaps)",
        "",
        rows_table(result["voting"], ["component", "variant", "input", "latency_ms", "min_ms", "n", "peak_MB"]),
        "",
        "## Keypoint error on the same fields",
        "",
        rows_table(result["accuracy"]),
        "",
        "## Targets",
        "",
        rows_table(result["targets"]),
    ]
    return "\n".join(parts)
