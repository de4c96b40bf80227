"""The pose accuracy a keypoint precision allows: ground-truth keypoints plus isotropic Gaussian noise
of σ px through the pipeline's keypoints → pose step and ``hvnet eval``'s metrics (no network).

For each σ and PnP variant: the ground-truth keypoints of every sample, projected with its camera,
plus N(0, σ²) px per coordinate, through :func:`hvnet.pose.keypoints_to_pose` (``weighted`` gets the
true covariance σ² I) and ADD(-S) < 0.1 d, 2D projection < 5 px, 5°5 cm (a failed solve counts as
a miss).  A measured keypoint error then reads off as an accuracy ceiling: the mean error of
isotropic noise is σ·√(π/2) ≈ 1.25 σ.  ``scripts/pnp_noise_floor.py`` prints the table.
(:func:`hvnet.benchmarks.geometry.noise_study` compares the solvers on random keypoints of an
LM-sized object; this is one dataset's own poses, keypoints and recalls.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from hvnet.eval.metrics import (
    add,
    add_recall,
    adds,
    cm_degree_recall,
    proj2d,
    proj2d_recall,
    rotation_error_deg,
    translation_error,
)
from hvnet.geometry import project
from hvnet.pose.postprocess import keypoints_to_pose

__all__ = ["DEFAULT_SIGMAS", "PosedView", "noise_floor", "object_samples"]

DEFAULT_SIGMAS = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0)


@dataclass(frozen=True)
class PosedView:
    """One instance's camera and ground-truth pose: K (3, 3), R_m2c (3, 3), t_m2c (3,) mm."""

    K: np.ndarray
    R_m2c: np.ndarray
    t_m2c: np.ndarray


def object_samples(reader, obj_id: int, limit: int | None = None) -> list[PosedView]:
    """The instances of ``obj_id`` in a :class:`~hvnet.data.io.bop.BopReader` (the first ``limit``; None:
    all) as :class:`PosedView` (no image is read)."""
    out = []
    for i, a in reader.samples:
        im = reader.images[i]
        ann = im.annotations[a]
        if int(ann.obj_id) == int(obj_id):
            out.append(
                PosedView(
                    np.asarray(im.K, np.float64),
                    np.asarray(ann.R_m2c, np.float64),
                    np.asarray(ann.t_m2c, np.float64).reshape(3),
                )
            )
        if limit is not None and len(out) >= limit:
            break
    if not out:
        raise ValueError(f"obj_id: the split has no instance of object {obj_id}")
    return out


def noise_floor(samples, obj, sigmas, variants, draws: int, seed: int = 0, progress: bool = True) -> list[dict]:
    """One row per (σ, variant): ADD(-S), 2D projection and 5°5 cm recalls over ``draws`` noise draws
    of every sample (a failed solve counts as a miss)."""
    rng = np.random.default_rng(seed)
    score = adds if obj.symmetric else add
    rows = []
    total = len(sigmas) * len(samples) * draws
    bar = tqdm(total=total, disable=not progress, desc="noise floor")
    for sigma in sigmas:
        errs = {v: {"add": [], "p2d": [], "rot": [], "tr": []} for v in variants}
        cov = np.tile(np.eye(2) * max(float(sigma), 1e-6) ** 2, (len(obj.keypoints_3d), 1, 1))
        for s in samples:
            x = project(obj.keypoints_3d, s.K, s.R_m2c, s.t_m2c.reshape(3))
            for _ in range(draws):
                xn = x + rng.normal(0.0, float(sigma), x.shape)
                for v in variants:
                    est = keypoints_to_pose(xn, obj.keypoints_3d, s.K, covariance=cov, spec=v)
                    e = errs[v]
                    if est.status != "ok":
                        e["add"].append(math.inf), e["p2d"].append(math.inf)
                        e["rot"].append(math.inf), e["tr"].append(math.inf)
                        continue
                    e["add"].append(score(est.R, est.t, s.R_m2c, s.t_m2c, obj.model_points))
                    e["p2d"].append(proj2d(est.R, est.t, s.R_m2c, s.t_m2c, obj.model_points, s.K))
                    e["rot"].append(float(rotation_error_deg(est.R, s.R_m2c)))
                    e["tr"].append(float(translation_error(est.t, s.t_m2c)))
                bar.update(1)
        for v in variants:
            e = errs[v]
            rows.append(
                {
                    "sigma_px": float(sigma),
                    "kp_err_px": float(sigma) * math.sqrt(math.pi / 2.0),
                    "pnp": v,
                    "add_s": add_recall(e["add"], obj.diameter_mm),
                    "proj2d": proj2d_recall(e["p2d"]),
                    "cm5deg5": cm_degree_recall(e["rot"], e["tr"]),
                    "add_median_mm": float(np.median(e["add"])),
                    "n": len(e["add"]),
                }
            )
    bar.close()
    return rows
