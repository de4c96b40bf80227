"""Geometry benchmarks: ADD-S speed and memory, EPnP throughput, PnP accuracy vs noise.

Every function returns plain dicts (rows of a table) so `hvnet bench`,
``scripts/bench_geometry.py`` and tests share one implementation.  Timings are
wall-clock on whatever machine runs them; compare ratios from one run.
"""

from __future__ import annotations

import os
import time
import tracemalloc

import cv2
import numpy as np
from tqdm.auto import tqdm

from hvnet.eval.metrics import ModelPointIndex, adds, nearest_distances, rotation_error_deg, translation_error
from hvnet.geometry import LINEMOD_K, axis_angle_to_matrix, project, solve_pnp

__all__ = ["random_poses", "bench_adds", "bench_epnp", "noise_study"]


def random_poses(n: int, rng: np.random.Generator, z_range=(600.0, 1400.0)):
    """n random poses in front of the LINEMOD camera: R (n, 3, 3), t (n, 3) mm."""
    R = axis_angle_to_matrix(rng.normal(size=(n, 3)))
    z = rng.uniform(*z_range, size=n)
    t = np.column_stack([rng.uniform(-0.15, 0.15, n) * z, rng.uniform(-0.1, 0.1, n) * z, z])
    return R, t


def _perturb(R, t, rng, deg=3.0, mm=10.0):
    dR = axis_angle_to_matrix(rng.normal(size=(len(R), 3)) * np.deg2rad(deg))
    return dR @ R, t + rng.normal(size=t.shape) * mm


def _timed(fn):
    """(fn(), wall seconds)."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _adds_model(num_points: int, rng: np.random.Generator) -> np.ndarray:
    """A noisy ellipsoid shell, LM-sized (100 mm): (num_points, 3) mm."""
    d = rng.normal(size=(num_points, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * [60.0, 40.0, 30.0] + rng.normal(0, 1.0, (num_points, 3))


def _adds_timings(pts, R_est, t_est, R_gt, t_gt, brute_poses: int, progress: bool) -> dict:
    """Time the k-d tree (batched on one core and all cores, one call per pose) and the
    chunked brute force on the same pose pairs; raise if they disagree."""
    num_poses = len(R_gt)
    index, build_s = _timed(lambda: ModelPointIndex(pts))
    batch, batch_s = _timed(lambda: index.adds_batch(R_est, t_est, R_gt, t_gt))
    index_all = ModelPointIndex(pts, workers=-1)
    batch_all, batch_all_s = _timed(lambda: index_all.adds_batch(R_est, t_est, R_gt, t_gt))

    n_loop = min(num_poses, 200)
    loop, loop_s = _timed(lambda: [adds(R_est[i], t_est[i], R_gt[i], t_gt[i], index) for i in range(n_loop)])

    n_brute = min(brute_poses, num_poses)
    brute, brute_s = _timed(
        lambda: [
            adds(R_est[i], t_est[i], R_gt[i], t_gt[i], pts, method="brute")
            for i in tqdm(range(n_brute), desc="ADD-S brute force", disable=not progress, leave=False)
        ]
    )
    max_diff = float(np.max(np.abs(np.asarray(brute) - batch[:n_brute])))
    if (
        not np.allclose(loop, batch[:n_loop], atol=1e-9)
        or not np.allclose(batch_all, batch, atol=1e-9)
        or max_diff > 1e-9
    ):
        raise RuntimeError(f"ADD-S implementations disagree (max |brute − kdtree| = {max_diff:.3g} mm)")
    return {
        "build_s": build_s,
        "batch_s": batch_s,
        "batch_all_s": batch_all_s,
        "n_loop": n_loop,
        "loop_s": loop_s,
        "n_brute": n_brute,
        "brute_s": brute_s,
    }


def _brute_memory(memory_points: int, rng: np.random.Generator) -> tuple[float, int]:
    """Peak memory of the chunked brute force at ``memory_points`` model points: (seconds, bytes).
    The tiles bound the memory whatever the number of query points, so 2 000 queries measure it."""
    big = rng.normal(size=(memory_points, 3)) * 50.0
    tracemalloc.start()
    _, mem_s = _timed(lambda: nearest_distances(big[:2000] + 1.0, big))  # the kernel adds(method="brute") runs
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return mem_s, peak


def _adds_row(case: str, points: int, ms_per_pose, total_s: float, peak_MiB=None) -> dict:
    return {"case": case, "points": points, "ms_per_pose": ms_per_pose, "total_s": total_s, "peak_MiB": peak_MiB}


def bench_adds(num_points=10_000, num_poses=1000, brute_poses=20, memory_points=100_000, seed=0, progress=True):
    """ADD-S of ``num_poses`` pose pairs on a ``num_points`` model (a noisy ellipsoid
    shell, LM-sized: 100 mm).  Rows: k-d tree (batched and per call) and chunked
    brute force; plus the brute-force peak memory for ``memory_points`` points."""
    rng = np.random.default_rng(seed)
    pts = _adds_model(num_points, rng)
    R_gt, t_gt = random_poses(num_poses, rng)
    R_est, t_est = _perturb(R_gt, t_gt, rng)
    tm = _adds_timings(pts, R_est, t_est, R_gt, t_gt, brute_poses, progress)
    mem_s, peak = _brute_memory(memory_points, rng)

    per = lambda s, n: 1e3 * s / max(n, 1)  # noqa: E731  ms per pose
    n_loop, n_brute = tm["n_loop"], tm["n_brute"]
    return [
        _adds_row(
            f"ADD-S k-d tree, batched ({num_poses} poses)",
            num_points,
            per(tm["batch_s"], num_poses),
            tm["batch_s"] + tm["build_s"],
        ),
        _adds_row(
            f"ADD-S k-d tree, batched, all {os.cpu_count()} cores ({num_poses} poses)",
            num_points,
            per(tm["batch_all_s"], num_poses),
            tm["batch_all_s"],
        ),
        _adds_row(
            f"ADD-S k-d tree, one call per pose ({n_loop} poses)", num_points, per(tm["loop_s"], n_loop), tm["loop_s"]
        ),
        _adds_row(
            f"ADD-S chunked brute force ({n_brute} poses)", num_points, per(tm["brute_s"], n_brute), tm["brute_s"]
        ),
        _adds_row("ADD-S brute-force kernel memory (2000 queries)", memory_points, None, mem_s, peak / 2**20),
    ]


def bench_epnp(num_problems=10_000, num_points=9, seed=0, progress=True):
    """``num_problems`` EPnP problems of ``num_points`` points (σ = 1 px): hvnet's
    ``solve_pnp`` (checks included) against a bare ``cv2.solvePnP`` loop."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-60, 60, size=(num_problems, num_points, 3))
    R, t = random_poses(num_problems, rng)
    x = np.stack([project(X[i], LINEMOD_K, R[i], t[i]) for i in range(num_problems)])
    x += rng.normal(0, 1.0, x.shape)

    rows = []
    t0 = time.perf_counter()
    for i in range(num_problems):
        cv2.solvePnP(X[i], x[i], LINEMOD_K, None, flags=cv2.SOLVEPNP_EPNP)
    cv_s = time.perf_counter() - t0
    rows.append(
        {
            "case": "cv2.solvePnP EPnP (bare loop)",
            "problems": num_problems,
            "us_per_problem": 1e6 * cv_s / num_problems,
            "total_s": cv_s,
        }
    )
    for label, kwargs in [("hvnet solve_pnp epnp", {}), ("hvnet solve_pnp epnp + LM refine", {"refine": True})]:
        t0 = time.perf_counter()
        results = [
            solve_pnp(X[i], x[i], LINEMOD_K, method="epnp", **kwargs)
            for i in tqdm(range(num_problems), desc=label, disable=not progress, leave=False)
        ]
        s = time.perf_counter() - t0
        rot = rotation_error_deg(np.stack([r.R for r in results]), R)
        rows.append(
            {
                "case": label,
                "problems": num_problems,
                "us_per_problem": 1e6 * s / num_problems,
                "total_s": s,
                "rot_err_deg_mean": float(np.mean(rot)),
            }
        )
    return rows


NOISE_METHODS = {
    "EPnP": dict(method="epnp"),
    "EPnP + LM": dict(method="epnp", refine=True),
    "SQPnP": dict(method="sqpnp"),
    "iterative (LM)": dict(method="iterative"),
}


def noise_study(
    sigmas_px=(0.0, 0.5, 1.0, 2.0, 4.0), trials=200, num_points=9, noisy_factor=10.0, seed=0, progress=True
):
    """PnP accuracy vs Gaussian keypoint noise σ (px), 9 keypoints of an LM-sized object.

    For each σ: every method of :data:`NOISE_METHODS` on the same problems; then a
    second set of problems where keypoint 0 is ``noisy_factor``× noisier, solved
    unweighted (EPnP + LM) and uncertainty-weighted (true covariances).
    Rows: mean / median rotation error (deg) and mean translation error (mm).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for sigma in tqdm(list(sigmas_px), desc="PnP noise study", disable=not progress, leave=False):
        errs = {name: ([], []) for name in [*NOISE_METHODS, "EPnP + LM (1 noisy kp)", "weighted (1 noisy kp)"]}
        for _ in range(trials):
            X = rng.uniform(-60, 60, size=(num_points, 3))
            R, t = random_poses(1, rng)
            R, t = R[0], t[0]
            clean = project(X, LINEMOD_K, R, t)
            x = clean + rng.normal(0, sigma, clean.shape)
            for name, kw in NOISE_METHODS.items():
                res = solve_pnp(X, x, LINEMOD_K, **kw)
                errs[name][0].append(rotation_error_deg(res.R, R))
                errs[name][1].append(translation_error(res.t, t))
            s = np.full(num_points, max(sigma, 1e-3))
            s[0] *= noisy_factor
            x2 = clean + rng.normal(size=clean.shape) * s[:, None]
            for name, kw in [
                ("EPnP + LM (1 noisy kp)", dict(refine=True)),
                ("weighted (1 noisy kp)", dict(weights=(s**2)[:, None, None] * np.eye(2))),
            ]:
                res = solve_pnp(X, x2, LINEMOD_K, **kw)
                errs[name][0].append(rotation_error_deg(res.R, R))
                errs[name][1].append(translation_error(res.t, t))
        for name, (r, tr) in errs.items():
            rows.append(
                {
                    "sigma_px": float(sigma),
                    "method": name,
                    "rot_err_deg_mean": float(np.mean(r)),
                    "rot_err_deg_median": float(np.median(r)),
                    "trans_err_mm_mean": float(np.mean(tr)),
                }
            )
    return rows


def plot_noise_study(rows, path) -> None:
    """Rotation and translation error vs σ, one line per method (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for name in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == name]
        style = "--" if "noisy" in name else "-"
        sig = [r["sigma_px"] for r in sel]
        axes[0].plot(sig, [r["rot_err_deg_mean"] for r in sel], style, marker="o", label=name)
        axes[1].plot(sig, [r["trans_err_mm_mean"] for r in sel], style, marker="o", label=name)
    axes[0].set(
        xlabel="keypoint noise σ (px)", ylabel="mean rotation error (°)", title="PnP rotation error, 9 keypoints"
    )
    axes[1].set(xlabel="keypoint noise σ (px)", ylabel="mean translation error (mm)", title="PnP translation error")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
