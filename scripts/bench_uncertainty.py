#!/usr/bin/env python
"""PVNet uncertainty benchmark: what the separate hypothesis set for the keypoint covariances
(``RansacParams.uncertainty_hypotheses``, default 4096; 0 = the covariance from the voting
rounds' own hypotheses) and the zero-spread rule of :func:`hvnet.pose.pnp_covariances` (vs plain
:func:`hvnet.pose.floor_covariance`) do to the uncertainty-weighted PnP.

Synthetic PVNet vector fields (numpy runtime voting, :func:`hvnet.runtime.ransac_voting_np`):
a 200 × 150 × 100 mm box with 8 random keypoints + its centre at a random pose, its silhouette
(convex hull of 2000 model points) carrying the ideal field with, per keypoint, U(0.1, 0.6) of
the pixels random and the rest rotated by N(0, σ), σ ~ U(1°, 6°); 240 × 320 image, near objects
(t_z 700–1000 mm) and far ones (2500–4000 mm).  Both votings run on every field with the same
seed (their keypoints are identical; only the covariances differ).  Prints the machine and one
Markdown table per distance range (docs/BENCHMARKS.md, "PVNet uncertainty").

    python scripts/bench_uncertainty.py             # 60 trials per range (docs/BENCHMARKS.md)
    python scripts/bench_uncertainty.py --quick     # 4 trials per range: a smoke run
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np
from tqdm.auto import tqdm

from hvnet.common.machine import cpu_model, machine_info
from hvnet.data.samples.targets import vector_field
from hvnet.eval.metrics import add, add_recall, rotation_error_deg, translation_error
from hvnet.geometry import axis_angle_to_matrix, project, solve_pnp
from hvnet.pose.postprocess import (
    COVARIANCE_FLOOR_PX2,
    DEGENERATE_VARIANCE_PX2,
    PNP_VARIANTS,
    floor_covariance,
    keypoints_to_pose,
    pnp_covariances,
)
from hvnet.runtime.ransac import ransac_voting_np

HEIGHT, WIDTH = 240, 320
CAMERA_K = np.array([[286.0, 0.0, 159.5], [0.0, 286.0, 119.5], [0.0, 0.0, 1.0]])
BOX_MM = np.array([200.0, 150.0, 100.0])
DIAMETER_MM = float(np.linalg.norm(BOX_MM))
RANGES_MM = {"near": (700.0, 1000.0), "far": (2500.0, 4000.0)}
VOTINGS = {"rounds": {"uncertainty_hypotheses": 0}, "separate": {}}  # {} = RansacParams() defaults
#: (row label, voting whose covariances it uses (None: unweighted), weighting rule)
ROWS = [
    ("EPnP (unweighted)", None, None),
    ("weighted, covariance from the rounds' hypotheses (`uncertainty_hypotheses=0`)", "rounds", "zero_spread"),
    ("weighted, covariance from the separate 4096-hypothesis set (default)", "separate", "zero_spread"),
    ("… rounds' covariance, plain `floor_covariance` (no zero-spread rule)", "rounds", "floor"),
    ("… separate set, plain `floor_covariance` (no zero-spread rule)", "separate", "floor"),
]


def make_object(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(9, 3) keypoints (8 uniform in the box + its centre) and (2000, 3) model points, mm."""
    g = np.random.default_rng(seed)
    kp = np.concatenate([g.uniform(-BOX_MM / 2, BOX_MM / 2, size=(8, 3)), np.zeros((1, 3))])
    return kp, g.uniform(-BOX_MM / 2, BOX_MM / 2, size=(2000, 3))


def make_scene(seed: int, z_range: tuple[float, float], keypoints_3d, model_points) -> dict:
    """One noisy field: mask (H, W) bool, vectors (18, H, W) float32, the true pose and keypoints."""
    g = np.random.default_rng(seed)
    R = axis_angle_to_matrix(g.normal(size=3) * 0.6)
    t = np.array([g.uniform(-60, 60), g.uniform(-40, 40), g.uniform(*z_range)])
    kp2 = project(keypoints_3d, CAMERA_K, R, t)
    hull = cv2.convexHull(np.round(project(model_points, CAMERA_K, R, t)).astype(np.int32))
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    mask = mask > 0
    v = vector_field(mask, kp2).reshape(len(kp2), 2, HEIGHT, WIDTH).astype(np.float64)
    outliers = g.uniform(0.1, 0.6, size=len(kp2))
    sigma = np.radians(g.uniform(1.0, 6.0, size=len(kp2)))
    for k in range(len(kp2)):
        a = g.normal(size=(HEIGHT, WIDTH)) * sigma[k]
        vx = np.cos(a) * v[k, 0] - np.sin(a) * v[k, 1]
        vy = np.sin(a) * v[k, 0] + np.cos(a) * v[k, 1]
        bad = g.random((HEIGHT, WIDTH)) < outliers[k]
        ang = g.random((HEIGHT, WIDTH)) * 2 * np.pi
        v[k, 0] = np.where(bad, np.cos(ang), vx) * mask
        v[k, 1] = np.where(bad, np.sin(ang), vy) * mask
    return {"mask": mask, "vectors": v.reshape(-1, HEIGHT, WIDTH).astype(np.float32), "R": R, "t": t, "kp2": kp2}


def solve(vote: dict, keypoints_3d, rule: str | None):
    """(R, t) or None.  None / "zero_spread": the library's policy (:func:`keypoints_to_pose`,
    ``"epnp"`` / ``"weighted"``); "floor": the same weighted solve with plain floored covariances
    (keypoints_to_pose has no argument choosing the rule, so its weighting step is done here)."""
    if rule != "floor":
        est = keypoints_to_pose(
            vote["keypoints"],
            keypoints_3d,
            CAMERA_K,
            valid=vote["valid"],
            covariance=vote["covariance"],
            spec="epnp" if rule is None else "weighted",
        )
        return (est.R, est.t) if est.success else None
    used = vote["valid"] & np.all(np.isfinite(vote["keypoints"]), axis=1)
    if used.sum() < 4:
        return None
    res = solve_pnp(
        keypoints_3d[used],
        vote["keypoints"][used],
        CAMERA_K,
        weights=floor_covariance(vote["covariance"][used]),
        **PNP_VARIANTS["weighted"].solver_args(),
    )
    return (res.R, res.t) if res.success else None


def run_range(name: str, trials: int, seed: int, keypoints_3d, model_points, bar) -> dict:
    errors = {label: [] for label, _, _ in ROWS}
    vote_s = {v: 0.0 for v in VOTINGS}
    no_spread = {v: 0 for v in VOTINGS}
    below_floor = {v: 0 for v in VOTINGS}
    rule_changed = {v: 0 for v in VOTINGS}
    kp_err, pixels = [], []
    for i in range(trials):
        s = make_scene(
            seed * 100_003 + i + (0 if name == "near" else 50_000), RANGES_MM[name], keypoints_3d, model_points
        )
        pixels.append(int(s["mask"].sum()))
        votes = {}
        for v, kw in VOTINGS.items():
            t0 = time.perf_counter()
            votes[v] = ransac_voting_np(s["mask"], s["vectors"], seed=i, **kw)
            vote_s[v] += time.perf_counter() - t0
            cov = votes[v]["covariance"][votes[v]["valid"]]
            top = np.linalg.eigvalsh(cov)[:, -1]
            no_spread[v] += int((top < DEGENERATE_VARIANCE_PX2).sum())
            below_floor[v] += int((top < COVARIANCE_FLOOR_PX2).sum())
            rule_changed[v] += int(not np.array_equal(pnp_covariances(cov), floor_covariance(cov)))
        if not np.array_equal(votes["rounds"]["keypoints"], votes["separate"]["keypoints"]):
            raise AssertionError("the separate hypothesis set changed the keypoints")
        ok = votes["rounds"]["valid"]
        kp_err.append(np.linalg.norm(votes["rounds"]["keypoints"][ok] - s["kp2"][ok], axis=1))
        for label, v, rule in ROWS:
            pose = solve(votes[v or "rounds"], keypoints_3d, rule)
            if pose is None:
                errors[label].append((math.inf, math.inf, math.inf))
            else:
                R, t = pose
                errors[label].append(
                    (
                        rotation_error_deg(R, s["R"]),
                        translation_error(t, s["t"]),
                        add(R, t, s["R"], s["t"], model_points),
                    )
                )
        bar.update(1)
    kp_err = np.concatenate(kp_err)
    return {
        "name": name,
        "trials": trials,
        "errors": errors,
        "vote_ms": {v: 1e3 * total / trials for v, total in vote_s.items()},
        "no_spread": no_spread,
        "below_floor": below_floor,
        "rule_changed": rule_changed,
        "kp_err_median": float(np.median(kp_err)),
        "kp_err_mean": float(np.mean(kp_err)),
        "pixels_median": int(np.median(pixels)),
        "covariances": 9 * trials,
    }


def format_range(r: dict) -> str:
    lo, hi = RANGES_MM[r["name"]]
    lines = [
        f"### {r['name']}: t_z {lo:g}–{hi:g} mm, {r['trials']} trials, object pixels median {r['pixels_median']}",
        "",
        f"- keypoint error (valid keypoints): median {r['kp_err_median']:.2f} px, mean {r['kp_err_mean']:.2f} px",
        *(
            f"- {v} covariances: {r['no_spread'][v]} of {r['covariances']} without spread "
            f"(largest eigenvalue < {DEGENERATE_VARIANCE_PX2:g} px²), {r['below_floor'][v]} below the floor "
            f"({COVARIANCE_FLOOR_PX2:.4g} px²); the zero-spread rule changed the weights in "
            f"{r['rule_changed'][v]} of {r['trials']} trials"
            for v in VOTINGS
        ),
        "",
        "| PnP | median rot err (°) | median trans err (mm) | mean ADD (% d) | ADD < 10 % d | voting ms / image |",
        "|---|---|---|---|---|---|",
    ]
    for label, v, _ in ROWS:
        e = np.array(r["errors"][label])
        failed = int(np.sum(~np.isfinite(e[:, 0])))
        add_pct = 100 * np.mean(e[:, 2]) / DIAMETER_MM
        lines.append(
            f"| {label}{f' ({failed} failed)' if failed else ''} | {np.median(e[:, 0]):.3f} | "
            f"{np.median(e[:, 1]):.2f} | {add_pct:.2f} | {100 * add_recall(e[:, 2], DIAMETER_MM):.0f} % | "
            f"{r['vote_ms'][v or 'rounds']:.0f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=60, help="fields per distance range")
    ap.add_argument("--quick", action="store_true", help="4 trials per range (smoke run)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the object and the scenes")
    ap.add_argument("--ranges", nargs="+", choices=sorted(RANGES_MM), default=list(RANGES_MM))
    args = ap.parse_args(argv)
    trials = min(args.trials, 4) if args.quick else args.trials
    if trials < 1:
        ap.error("--trials: expected ≥ 1")
    keypoints_3d, model_points = make_object(args.seed)
    results = []
    with tqdm(total=trials * len(args.ranges), desc="bench_uncertainty", unit="field") as bar:
        for name in args.ranges:
            results.append(run_range(name, trials, args.seed, keypoints_3d, model_points, bar))
    m = machine_info()
    print(
        f"Machine: {cpu_model()} ({m['cores']} cores), Python {m['python']}, numpy {m['numpy']}, "
        f"OpenCV {m['opencv']}, {m['os']}"
    )
    print(
        f"{HEIGHT}x{WIDTH}, 9 keypoints, diameter {DIAMETER_MM:.1f} mm, seed {args.seed}; voting: RansacParams() "
        "defaults (numpy), the rounds' covariance with uncertainty_hypotheses=0; PnP: EPnP, weighted = "
        "EPnP + Mahalanobis refinement\n"
    )
    print("\n\n".join(format_range(r) for r in results))
    return results


if __name__ == "__main__":
    main()
