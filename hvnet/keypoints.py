"""3D keypoints: farthest point sampling (PVNet) and the HVNet paper's sparse asymmetric
circle points (Zhang, Xiao, Li, "Satellite Pose Estimation via Only a Single Spatial Circle",
Information 2022).

Conventions: docs/ARCHITECTURE.md §1 (keypoints 3D are ``(K, 3)`` mm in the model frame, centre last).

Docking-ring frame: the ring lies in the model's ``z = 0`` plane, centred on the
origin; model ``+z`` is the ring axis.  An angle ``a`` (degrees) on the ring is
the point ``(r cos a, r sin a, 0)``, measured from model ``+x`` towards ``+y``.

numpy only.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from hvnet.common.checks import as_float_array, check_finite, check_int, check_points, check_shape

__all__ = [
    "farthest_point_sampling",
    "fps_keypoints",
    "central_angles",
    "is_asymmetric",
    "sparse_circle_angles",
    "circle_keypoints",
    "docking_ring_keypoints",
    "DOCKING_RING_ANGLES",
    "DOCKING_RING_DIAMETER_MM",
]

#: The HVNet paper (Information 2022) §2.2: the published sparse-point angles (degrees) for k = 8, α = 60°, β = 32°.
#: The rule as written gives 341 for the eighth angle (see :func:`sparse_circle_angles`);
#: these are the paper's numbers, kept because trained models and figures use them.
DOCKING_RING_ANGLES: tuple[float, ...] = (60.0, 92.0, 125.0, 160.0, 198.0, 240.0, 287.0, 342.0)

#: The HVNet paper: docking-ring diameter (mm); the sparse points lie on this circle.
DOCKING_RING_DIAMETER_MM: float = 469.0


def _bbox_center(points: np.ndarray) -> np.ndarray:
    return 0.5 * (points.min(axis=0) + points.max(axis=0))


# --------------------------------------------------------------------------- FPS


def farthest_point_sampling(points, k: int, seed: int = 0, init: str = "center", return_indices: bool = False):
    """Farthest point sampling (PVNet's keypoint selection).

    points: (N, 3) (any units; mm for models), finite.
    k: number of points to pick, 1 <= k <= number of distinct points.
    seed: seeds the numpy ``Generator`` that picks the first point when ``init="random"``
      (unused for ``init="center"``, which is fully deterministic).
    init: ``"center"`` (PVNet): the chosen set starts as the 3D bounding-box centre, so
      the first point is the one farthest from it; ``"random"``: a seeded random point.
      Each further point is the one with the largest distance to the chosen set
      (the centre included for ``"center"``).  Ties go to the lowest index.
    return_indices: also return the indices (k,) int64 into ``points``.

    Returns (k, 3) float64 points, or ``(points_k, indices)``.  Duplicated input
    points are considered once (first occurrence), so no point is picked twice.
    Cost O(N·k) time, O(N) memory.
    """
    P = check_points(points, 3, "points", min_count=1)
    if init not in ("center", "random"):
        raise ValueError(f"init: expected 'center' or 'random', got {init!r}")
    k = check_int(k, "k", 1)
    # First occurrence of each distinct point, in input order (keeps tie-breaking by index).
    _, first = np.unique(P, axis=0, return_index=True)
    uniq_idx = np.sort(first)
    if k > uniq_idx.size:
        raise ValueError(f"k: must be <= the number of distinct points ({uniq_idx.size}), got {k}")
    U = P[uniq_idx]

    chosen = np.empty(k, dtype=np.int64)
    if init == "center":
        min_d2 = np.sum((U - _bbox_center(U)) ** 2, axis=1)
        start = 0
    else:
        rng = np.random.default_rng(seed)
        chosen[0] = rng.integers(U.shape[0])
        min_d2 = np.sum((U - U[chosen[0]]) ** 2, axis=1)
        min_d2[chosen[0]] = -1.0
        start = 1
    for i in range(start, k):
        j = int(np.argmax(min_d2))
        chosen[i] = j
        np.minimum(min_d2, np.sum((U - U[j]) ** 2, axis=1), out=min_d2)
        min_d2[chosen[: i + 1]] = -1.0  # never pick a chosen point again (matters only at distance 0)
    indices = uniq_idx[chosen]
    selected = P[indices].copy()
    return (selected, indices) if return_indices else selected


def fps_keypoints(vertices, num_surface: int = 8) -> np.ndarray:
    """PVNet's default keypoints: ``num_surface`` FPS surface points + the 3D bbox centre, centre LAST.

    vertices: (N, 3) mm, model frame.  Returns (num_surface + 1, 3) float64 mm
    (K = 9 by default, docs/ARCHITECTURE.md §1).
    """
    V = check_points(vertices, 3, "vertices", min_count=1)
    num_surface = check_int(num_surface, "num_surface", 1)
    surface = farthest_point_sampling(V, num_surface, init="center")
    return np.vstack([surface, _bbox_center(V)[None]])


# ------------------------------------------------- the HVNet paper's §2.2 sparse circle points


def _check_angles(angles_deg, name: str = "angles_deg", min_count: int = 2) -> np.ndarray:
    a = check_finite(check_shape(as_float_array(angles_deg, name), (None,), name), name)
    if a.size < min_count:
        raise ValueError(f"{name}: need at least {min_count} angles, got {a.size}")
    return a


def central_angles(angles_deg) -> np.ndarray:
    """Central angle (degrees, in [0, 180]) between every pair of points on a circle.

    angles_deg: (k,) degrees, k >= 2.  Returns (C(k, 2),) in ``itertools.combinations``
    order (i < j): ``min(d, 360 − d)`` with ``d = |a_i − a_j| mod 360``.
    """
    a = _check_angles(angles_deg)
    i, j = np.array(list(itertools.combinations(range(a.size), 2))).T
    d = np.mod(np.abs(a[i] - a[j]), 360.0)
    return np.minimum(d, 360.0 - d)


def is_asymmetric(angles_deg, tol: float = 1e-6) -> bool:
    """The HVNet paper §2.2: points on a circle have no mirror symmetry if all C(k, 2)
    central angles (≤ 180°) are pairwise distinct.

    angles_deg: (k,) degrees, k >= 2.  tol: two central angles closer than ``tol``
    degrees count as equal.  Coincident points (a central angle ≤ tol) count as
    symmetric (False).  With k = 2 there is one central angle, hence True
    (the paper's notion of symmetry needs more than two points).
    """
    c = np.sort(central_angles(angles_deg))
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: must be a finite number >= 0, got {tol}")
    if c[0] <= tol:
        return False
    return bool(np.all(np.diff(c) > tol))


def sparse_circle_angles(k: int = 8, alpha: float = 60, beta: float = 32) -> list[float]:
    """The HVNet paper's §2.2 sparse point selection, implemented as written.

    The first angle is ``alpha``, the second ``alpha + beta``; the step then grows,
    ``step_i = step_{i-1} + inc``, with ``inc`` taken in order from 1, 2, 3, …
    When a candidate point makes the set not :func:`is_asymmetric`, it is skipped
    and the next increment is tried (for the same point, from the same previous
    step); an increment is never reused.

    k: number of points (>= 2).  alpha: first angle, degrees in [0, 360).
    beta: initial step, degrees > 0.  Returns k angles (degrees, increasing).
    Raises ValueError when a point would reach 360° (wrap past the circle).

    With the defaults the rule gives (60, 92, 125, 160, 198, 240, 287, 341):
    340 (step 47 + 6) is rejected — it repeats central angles (e.g. 60→160 and
    240→340 are both 100°) — and 341 (47 + 7) is accepted.  The paper publishes 342
    (:data:`DOCKING_RING_ANGLES`); both sets are asymmetric.
    """
    k = check_int(k, "k", 2)
    alpha = float(alpha)
    beta = float(beta)
    if not (math.isfinite(alpha) and 0.0 <= alpha < 360.0):
        raise ValueError(f"alpha: must be in [0, 360) degrees, got {alpha}")
    if not (math.isfinite(beta) and beta > 0.0):
        raise ValueError(f"beta: must be > 0 degrees, got {beta}")
    angles = [alpha, alpha + beta]
    if angles[1] >= 360.0:
        raise ValueError(f"alpha + beta = {angles[1]} wraps past 360 degrees")
    step = beta
    increments = itertools.count(1)
    while len(angles) < k:
        cand_step = step + next(increments)
        cand = angles[-1] + cand_step
        if cand >= 360.0:
            raise ValueError(
                f"sparse_circle_angles(k={k}, alpha={alpha}, beta={beta}): point {len(angles) + 1} "
                f"would be at {cand} degrees, past 360 (got {len(angles)} points: {angles})"
            )
        if is_asymmetric(angles + [cand]):
            angles.append(cand)
            step = cand_step
    return angles


def circle_keypoints(radius_mm: float, angles_deg: Sequence[float]) -> np.ndarray:
    """Points on a circle in the model ``z = 0`` plane plus its centre, centre LAST.

    radius_mm: > 0.  angles_deg: (k,) degrees, k >= 1.
    Returns (k + 1, 3) float64 mm: rows ``(r cos a, r sin a, 0)`` then ``(0, 0, 0)``.
    """
    r = float(radius_mm)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"radius_mm: must be a finite number > 0, got {radius_mm}")
    a = np.deg2rad(_check_angles(angles_deg, min_count=1))
    pts = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)
    return np.vstack([pts, np.zeros((1, 3))])


def docking_ring_keypoints() -> np.ndarray:
    """The HVNet paper's docking-ring keypoints: the 8 published sparse points on the
    469 mm ring + the ring centre (last), (9, 3) mm."""
    return circle_keypoints(DOCKING_RING_DIAMETER_MM / 2.0, DOCKING_RING_ANGLES)
