"""Pose-error metrics, one short function each (bop_toolkit ``pose_error.py`` style).

numpy + scipy only (no torch).  Conventions: docs/ARCHITECTURE.md §1 — millimetres,
``X_cam = R_m2c @ X_model + t_m2c``, pixels ``(x, y)``.  Every ``R_*`` below is an
``R_m2c`` (3, 3) and every ``t_*`` a ``t_m2c`` (3,) in mm.  All inputs are checked
once at the boundary; a bad one raises ``ValueError`` naming the argument.

Contents
--------
* per-pose errors: :func:`add`, :func:`adds` (+ :class:`ModelPointIndex` cache),
  :func:`add_or_adds`, :func:`proj2d`, :func:`rotation_error_deg`,
  :func:`translation_error`;
* recalls over a test set: :func:`add_recall`, :func:`proj2d_recall`,
  :func:`cm_degree_recall`;
* the papers' table statistics: :func:`translation_sequence_errors`,
  :func:`euler_sequence_errors` (the HVNet paper, Information 2022, §4.2, Tables 1–2),
  :func:`relative_error_percent`, :func:`mape` (the L–V paper, Sensors 2021, §4.2, Tables 2–5);
* the pose covariance's calibration: :func:`pose_mahalanobis_sq` (an error against its propagated 6×6
  covariance), :data:`SIGMA_PROBABILITIES` and :data:`CHI2_6DOF_SIGMA` (the 1σ / 2σ / 3σ ellipsoids);
* :func:`nearest_distances`: the exact, memory-bounded nearest-neighbour kernel of
  ``adds(method="brute")``.

The HVNet paper: Zhang, Xiao, Li, "Satellite Pose Estimation via Only a Single Spatial
Circle", Information 2022, 13, 95.  The L–V paper: Cao, Peng, Liu, "State Estimation of
Axisymmetric Target Based on Beacon Linear Features and View Relation", Sensors 2021, 21, 5750.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from scipy.stats import chi2

from hvnet.common.checks import (
    as_float_array,
    check_camera_matrix,
    check_finite,
    check_points,
    check_positive,
    check_rotation,
    check_shape,
    check_translation,
)
from hvnet.geometry.camera import project
from hvnet.geometry.pnp import pose_perturbation
from hvnet.geometry.rotations import matrix_to_euler

__all__ = [
    "ModelPointIndex",
    "add",
    "adds",
    "add_or_adds",
    "is_symmetric",
    "proj2d",
    "rotation_error_deg",
    "translation_error",
    "ADD_RECALL_FRACTION",
    "PROJ2D_RECALL_PX",
    "add_recall",
    "proj2d_recall",
    "cm_degree_recall",
    "translation_sequence_errors",
    "euler_sequence_errors",
    "relative_error_percent",
    "mape",
    "nearest_distances",
    "SIGMA_PROBABILITIES",
    "CHI2_6DOF_SIGMA",
    "pose_mahalanobis_sq",
]

#: The ADD(-S) recall threshold as a fraction of the object diameter (ADD < 0.1·d).
ADD_RECALL_FRACTION = 0.1
#: The 2D projection recall threshold in pixels (2D < 5 px).
PROJ2D_RECALL_PX = 5.0

#: The probability mass within 1σ, 2σ, 3σ of a 1-D Gaussian: erf(k / √2).
SIGMA_PROBABILITIES = tuple(math.erf(k / math.sqrt(2.0)) for k in (1, 2, 3))
#: The 6-dof ellipsoids holding those probabilities: χ²₆ quantiles of a squared Mahalanobis distance.
CHI2_6DOF_SIGMA = tuple(float(chi2.ppf(p, 6)) for p in SIGMA_PROBABILITIES)

#: Memory for one block of the brute-force distance matrix (float64 entries).
#: The peak of ``adds(method="brute")`` is about this plus the posed points.
_BRUTE_BLOCK_BYTES = 32 * 2**20
#: Memory for the query points of one :meth:`ModelPointIndex.adds_batch` chunk.
_BATCH_QUERY_BYTES = 64 * 2**20

_AXES = ("x", "y", "z")
_EULER_NAMES = ("pitch", "yaw", "roll")


# --------------------------------------------------------------------------- checks


def _pose(R, t, R_name: str, t_name: str) -> tuple[np.ndarray, np.ndarray]:
    return check_rotation(R, R_name), check_translation(t, t_name)


def _pose_batch(R, t, R_name: str, t_name: str, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 3) rotations and (N, 3) translations with matching N (= ``n`` if given)."""
    R = check_rotation(check_shape(as_float_array(R, R_name), (None, 3, 3), R_name), R_name, batch=True)
    t = check_translation(check_shape(as_float_array(t, t_name), (None, 3), t_name), t_name, batch=True)
    if t.shape[0] != R.shape[0]:
        raise ValueError(f"{t_name}: expected shape ({R.shape[0]}, 3) to match {R_name}, got {t.shape}")
    if n is not None and R.shape[0] != n:
        raise ValueError(f"{R_name}: expected {n} poses, got {R.shape[0]}")
    return R, t


def _errors_1d(x, name: str, allow_inf: bool = False) -> np.ndarray:
    """Non-empty 1-D float array without NaN (and without inf unless ``allow_inf``)."""
    arr = as_float_array(x, name)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    check_shape(arr, (None,), name)
    if arr.size == 0:
        raise ValueError(f"{name}: empty input, need at least one value")
    if allow_inf:
        if np.any(np.isnan(arr)):
            raise ValueError(
                f"{name}: must not contain NaN, found one at index {int(np.flatnonzero(np.isnan(arr))[0])}"
            )
        if np.any(arr == -np.inf):
            raise ValueError(f"{name}: must not contain -inf (errors are >= 0)")
    else:
        check_finite(arr, name)
    return arr


def _model_points(pts) -> np.ndarray:
    if isinstance(pts, ModelPointIndex):
        return pts.pts
    return check_points(pts, 3, "pts", min_count=1)


# --------------------------------------------------------------------------- ADD / ADD-S


def add(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD, average distance of model points (Hinterstoisser et al., ACCV 2012).

    ``mean_i ‖(R_est x_i + t_est) − (R_gt x_i + t_gt)‖``.
    R_est, R_gt: (3, 3); t_est, t_gt: (3,) mm; pts: (N, 3) mm, model frame (N ≥ 1),
    or a :class:`ModelPointIndex`.  Returns mm.
    """
    R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
    R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
    pts = _model_points(pts)
    diff = pts @ (R_est - R_gt).T + (t_est - t_gt)  # (N, 3)
    return float(np.linalg.norm(diff, axis=1).mean())


class ModelPointIndex:
    """A k-d tree over model points in the MODEL frame, built once, reused for every pose.

    ADD-S needs, for each GT-posed point ``y_i = R_gt x_i + t_gt``, the nearest
    estimated point ``R_est x_j + t_est``.  Because rotations preserve distances,
    ``‖y_i − (R_est x_j + t_est)‖ = ‖R_estᵀ (y_i − t_est) − x_j‖``, so the query points
    are mapped into the model frame and the tree never changes.  Exact for
    orthonormal ``R_est``, as every PnP estimate is (a matrix within ``check_rotation``'s tolerance δ
    scales distances by at most that relative amount).

    pts: (M, 3) mm, model frame, M ≥ 1.  ``workers`` is passed to
    ``cKDTree.query`` (-1: all cores).
    """

    def __init__(self, pts, workers: int = 1):
        self.pts = check_points(pts, 3, "pts", min_count=1)
        if not isinstance(workers, (int, np.integer)) or workers == 0 or workers < -1:
            raise ValueError(f"workers: expected a positive int or -1, got {workers!r}")
        self.workers = int(workers)
        self.tree = cKDTree(self.pts)

    def __len__(self) -> int:
        return self.pts.shape[0]

    def _mean_nn(self, queries: np.ndarray) -> np.ndarray:
        """queries: (B, M, 3) model frame → (B,) mean nearest-neighbour distance."""
        dist, _ = self.tree.query(queries.reshape(-1, 3), k=1, workers=self.workers)
        return dist.reshape(queries.shape[:-1]).mean(axis=-1)

    def adds(self, R_est, t_est, R_gt, t_gt) -> float:
        """ADD-S (mm) of one pose: see :func:`adds`."""
        R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
        R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
        # rows: R_estᵀ (R_gt x + t_gt − t_est)
        q = self.pts @ (R_gt.T @ R_est) + (t_gt - t_est) @ R_est
        return float(self._mean_nn(q[None])[0])

    def adds_batch(self, R_est, t_est, R_gt, t_gt) -> np.ndarray:
        """ADD-S (mm) of N poses at once.

        R_est: (N, 3, 3); t_est: (N, 3) mm; R_gt: (N, 3, 3) or one (3, 3) shared by
        all; t_gt: (N, 3) or (3,).  Returns (N,) mm.  Poses are processed in chunks
        so the query points stay under ~64 MB.
        """
        R_est, t_est = _pose_batch(R_est, t_est, "R_est", "t_est")
        n = R_est.shape[0]
        if n == 0:
            raise ValueError("R_est: empty batch, need at least one pose")
        R_gt_arr = as_float_array(R_gt, "R_gt")
        if R_gt_arr.shape == (3, 3):
            R_gt_arr = np.broadcast_to(check_rotation(R_gt_arr, "R_gt"), (n, 3, 3))
        else:
            R_gt_arr = check_rotation(check_shape(R_gt_arr, (n, 3, 3), "R_gt"), "R_gt", batch=True)
        t_gt_arr = as_float_array(t_gt, "t_gt")
        if t_gt_arr.shape in ((3,), (3, 1)):
            t_gt_arr = np.broadcast_to(check_translation(t_gt_arr, "t_gt"), (n, 3))
        else:
            t_gt_arr = check_translation(check_shape(t_gt_arr, (n, 3), "t_gt"), "t_gt", batch=True)

        A = np.swapaxes(R_gt_arr, -1, -2) @ R_est  # (N, 3, 3): R_gtᵀ R_est
        b = ((t_gt_arr - t_est)[:, None, :] @ R_est)[:, 0]  # (N, 3)
        chunk = max(1, _BATCH_QUERY_BYTES // (len(self) * 3 * 8))
        out = np.empty(n, dtype=np.float64)
        for s in range(0, n, chunk):
            q = self.pts[None] @ A[s : s + chunk] + b[s : s + chunk, None, :]  # (c, M, 3)
            out[s : s + chunk] = self._mean_nn(q)
        return out


def nearest_distances(queries: np.ndarray, pts: np.ndarray, block_bytes: int = _BRUTE_BLOCK_BYTES) -> np.ndarray:
    """Exact nearest-neighbour distance of each query (Q, 3) to pts (M, 3), tiled.

    The (Q, M) distance matrix is computed in blocks of at most ``block_bytes``
    (rows × columns, with a running minimum over column blocks), so memory stays
    bounded for any Q and M.  Returns (Q,).
    """
    n_elem = max(1, block_bytes // 8)
    col = min(pts.shape[0], n_elem)
    row = max(1, n_elem // col)
    best = np.full(queries.shape[0], np.inf)
    for c0 in range(0, pts.shape[0], col):
        P = np.ascontiguousarray(pts[c0 : c0 + col])
        for r0 in range(0, queries.shape[0], row):
            d2 = cdist(queries[r0 : r0 + row], P, "sqeuclidean")  # (row, col)
            np.minimum(best[r0 : r0 + row], d2.min(axis=1), out=best[r0 : r0 + row])
            del d2
    return np.sqrt(best)


def adds(R_est, t_est, R_gt, t_gt, pts, method: str = "kdtree") -> float:
    """ADD-S, average closest-point distance for symmetric objects (Hinterstoisser et al., ACCV 2012).

    ``mean_i min_j ‖(R_gt x_i + t_gt) − (R_est x_j + t_est)‖``: the mean over the
    GT-posed model points of the distance to the nearest estimated point, exact
    nearest neighbour (the direction of bop_toolkit's ``adi`` and PVNet's
    evaluator, so numbers are comparable with theirs).

    R_est, R_gt: (3, 3); t_est, t_gt: (3,) mm; pts: (N, 3) mm model frame
    (N ≥ 1) or a :class:`ModelPointIndex` (its tree is reused: build one per
    object when evaluating many poses).
    method: ``"kdtree"`` (model-frame k-d tree) or ``"brute"`` (tiled exact brute
    force in the camera frame, memory bounded by ~32 MB blocks; the independent
    cross-check, O(N²) time).  Returns mm; always ``adds ≤ add``.
    """
    if method not in ("kdtree", "brute"):
        raise ValueError(f"method: expected 'kdtree' or 'brute', got {method!r}")
    if method == "kdtree":
        index = pts if isinstance(pts, ModelPointIndex) else ModelPointIndex(pts)
        return index.adds(R_est, t_est, R_gt, t_gt)
    R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
    R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
    pts = _model_points(pts)
    pts_est = pts @ R_est.T + t_est  # (N, 3) camera frame
    pts_gt = pts @ R_gt.T + t_gt
    return float(nearest_distances(pts_gt, pts_est).mean())


def is_symmetric(model_info: Mapping) -> bool:
    """Whether a BOP ``models_info.json`` entry declares a symmetry (Hodaň et al., BOP, ECCV 2018).

    True when ``symmetries_discrete`` or ``symmetries_continuous`` is present and non-empty.
    """
    if not isinstance(model_info, Mapping):
        raise ValueError(f"model_info: expected a models_info.json entry (dict), got {type(model_info).__name__}")
    return any(len(model_info.get(k) or ()) > 0 for k in ("symmetries_discrete", "symmetries_continuous"))


def add_or_adds(R_est, t_est, R_gt, t_gt, pts, model_info: Mapping) -> float:
    """ADD(-S): ADD-S for symmetric objects, ADD otherwise (Hinterstoisser et al., ACCV 2012).

    Symmetry from the BOP ``models_info.json`` entry ``model_info`` (see
    :func:`is_symmetric`).  Arguments as in :func:`adds`; returns mm.
    """
    if is_symmetric(model_info):
        return adds(R_est, t_est, R_gt, t_gt, pts)
    return add(R_est, t_est, R_gt, t_gt, pts)


# --------------------------------------------------------------------------- 2D / R / t


def proj2d(R_est, t_est, R_gt, t_gt, pts, K) -> float:
    """2D projection error, mean pixel distance of projected model points (Brachmann et al., CVPR 2016).

    ``mean_i ‖π(K(R_est x_i + t_est)) − π(K(R_gt x_i + t_gt))‖``.
    R_*: (3, 3); t_*: (3,) mm; pts: (N, 3) mm model frame or a
    :class:`ModelPointIndex`; K: (3, 3).  Returns pixels.  Points at z ≤ 0 are
    projected as :func:`hvnet.geometry.project` does (no clipping).
    """
    R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
    R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
    pts = _model_points(pts)
    K = check_camera_matrix(K, "K")
    uv_est = project(pts, K, R_est, t_est)  # (N, 2)
    uv_gt = project(pts, K, R_gt, t_gt)
    return float(np.linalg.norm(uv_est - uv_gt, axis=1).mean())


def rotation_error_deg(R_est, R_gt):
    """Rotation error, angle of ``R_est R_gtᵀ`` in degrees (Hodaň et al., ECCV 2016 workshops).

    ``arccos((tr(R_est R_gtᵀ) − 1) / 2)``, evaluated as
    ``atan2(‖vee(E − Eᵀ)‖ / 2, (tr E − 1) / 2)`` — the same angle for rotations,
    never NaN, and accurate near 0° and 180° where arccos loses digits.
    R_est, R_gt: (3, 3) → float, or (N, 3, 3) each → (N,).  Range [0, 180].
    """
    R_est = as_float_array(R_est, "R_est")
    batched = R_est.ndim == 3
    R_est = check_rotation(R_est, "R_est", batch=batched)
    R_gt = check_rotation(R_gt, "R_gt", batch=batched)
    if R_gt.shape != R_est.shape:
        raise ValueError(f"R_gt: expected shape {R_est.shape} to match R_est, got {R_gt.shape}")
    E = R_est @ np.swapaxes(R_gt, -1, -2)
    cos = (np.trace(E, axis1=-2, axis2=-1) - 1.0) / 2.0
    vee = np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], axis=-1)
    sin = np.linalg.norm(vee, axis=-1) / 2.0
    ang = np.degrees(np.arctan2(sin, np.clip(cos, -1.0, 1.0)))
    return ang if batched else float(ang)


def translation_error(t_est, t_gt):
    """Translation error ``‖t_est − t_gt‖`` in mm (Hodaň et al., ECCV 2016 workshops).

    t_est, t_gt: (3,) → float, or (N, 3) each → (N,).
    """
    t_est = as_float_array(t_est, "t_est")
    batched = t_est.ndim == 2 and t_est.shape != (3, 1)
    t_est = check_translation(t_est, "t_est", batch=batched)
    t_gt = check_translation(t_gt, "t_gt", batch=batched)
    if t_gt.shape != t_est.shape:
        raise ValueError(f"t_gt: expected shape {t_est.shape} to match t_est, got {t_gt.shape}")
    err = np.linalg.norm(t_est - t_gt, axis=-1)
    return err if batched else float(err)


# --------------------------------------------------------------------------- recalls


def add_recall(errors_mm, diameter_mm, threshold: float = ADD_RECALL_FRACTION) -> float:
    """ADD(-S) recall: fraction with error < ``threshold`` · diameter (Hinterstoisser et al., ACCV 2012).

    errors_mm: (N,) ADD or ADD-S errors, N ≥ 1 (``inf`` allowed: a failed
    estimate, counted as a miss; NaN rejected).  diameter_mm: a positive number
    or (N,) per-sample diameters.  Returns a fraction in [0, 1].
    """
    errors = _errors_1d(errors_mm, "errors_mm", allow_inf=True)
    diam = as_float_array(diameter_mm, "diameter_mm")
    if diam.ndim == 0:
        diam = np.full(errors.shape, check_positive(diam, "diameter_mm"))
    else:
        check_finite(check_shape(diam, errors.shape, "diameter_mm"), "diameter_mm")
        if np.any(diam <= 0):
            raise ValueError(f"diameter_mm: must be positive, found {diam[diam <= 0][0]}")
    thr = check_positive(threshold, "threshold")
    return float(np.mean(errors < thr * diam))


def proj2d_recall(errors_px, threshold_px: float = PROJ2D_RECALL_PX) -> float:
    """2D projection recall: fraction with error < ``threshold_px`` (Brachmann et al., CVPR 2016).

    errors_px: (N,) pixels, N ≥ 1 (``inf`` = failed estimate, a miss).  Returns [0, 1].
    """
    errors = _errors_1d(errors_px, "errors_px", allow_inf=True)
    return float(np.mean(errors < check_positive(threshold_px, "threshold_px")))


def cm_degree_recall(rot_err_deg, trans_err_mm, max_deg: float = 5.0, max_mm: float = 50.0) -> float:
    """n°, n cm recall: fraction with rotation error < ``max_deg`` and translation error < ``max_mm``
    (Shotton et al., CVPR 2013).

    rot_err_deg, trans_err_mm: (N,) each, N ≥ 1 (``inf`` = failed estimate).
    Default 5°, 5 cm.  Returns [0, 1].
    """
    rot = _errors_1d(rot_err_deg, "rot_err_deg", allow_inf=True)
    trans = _errors_1d(trans_err_mm, "trans_err_mm", allow_inf=True)
    if trans.shape != rot.shape:
        raise ValueError(f"trans_err_mm: expected shape {rot.shape} to match rot_err_deg, got {trans.shape}")
    ok = (rot < check_positive(max_deg, "max_deg")) & (trans < check_positive(max_mm, "max_mm"))
    return float(np.mean(ok))


# --------------------------------------------------------------------------- the HVNet paper, §4.2


def _stats(values: np.ndarray) -> tuple[float, float, float]:
    """max, mean, population std (ddof = 0) of a non-empty 1-D array."""
    return float(values.max()), float(values.mean()), float(values.std())


def translation_sequence_errors(t_est, offsets_real) -> dict:
    """Position error of a translation sequence, the HVNet paper's Table 1 (Zhang, Xiao, Li, Information 2022, §4.2.1).

    t_est: (N, 3) mm, estimated ``t_m2c`` at positions 0 … N−1 (N ≥ 2).
    offsets_real: (N, 3) mm, true displacement of the object in the camera frame
    relative to position 0 (row 0 is normally 0; it is subtracted, so absolute
    true positions work too).  E.g. a camera stepping 10 mm along +Z_c gives
    offsets ``(0, 0, −10 i)``.

    For i ≥ 1 and each axis: ``ΔT_m,i = t_est,i − t_est,0``, absolute error
    ``Δ_i = |ΔT_real,i − ΔT_m,i|`` and, only where ``|ΔT_real,i| > 0``, relative
    error ``δ_i = Δ_i / |ΔT_real,i| · 100 %``.
    Returns ``{"x"|"y"|"z": {"delta_max", "delta_mean", "delta_std"}`` (mm),
    ``"rel_max", "rel_mean", "rel_std"`` (%, ``None`` for an axis whose true
    displacement is always 0 — the paper's '-'), ``"delta"`` ((N−1,) mm)``}``.
    std is the population std (ddof = 0).
    """
    t_est = check_translation(check_shape(as_float_array(t_est, "t_est"), (None, 3), "t_est"), "t_est", batch=True)
    n = t_est.shape[0]
    if n < 2:
        raise ValueError(f"t_est: need at least 2 positions (a start and one move), got {n}")
    off = as_float_array(offsets_real, "offsets_real")
    check_finite(check_shape(off, (n, 3), "offsets_real"), "offsets_real")
    d_real = (off - off[0])[1:]  # (N−1, 3)
    d_model = (t_est - t_est[0])[1:]
    delta = np.abs(d_real - d_model)
    out = {}
    for k, axis in enumerate(_AXES):
        dmax, dmean, dstd = _stats(delta[:, k])
        moved = np.abs(d_real[:, k]) > 0
        if np.any(moved):
            rmax, rmean, rstd = _stats(delta[moved, k] / np.abs(d_real[moved, k]) * 100.0)
        else:
            rmax = rmean = rstd = None
        out[axis] = {
            "delta_max": dmax,
            "delta_mean": dmean,
            "delta_std": dstd,
            "rel_max": rmax,
            "rel_mean": rmean,
            "rel_std": rstd,
            "delta": delta[:, k].copy(),
        }
    return out


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (−180, 180]."""
    return 180.0 - np.mod(180.0 - a, 360.0)


def euler_sequence_errors(R_est, R_real=None) -> dict:
    """Rotation-angle error of a sequence, the HVNet paper's Table 2 (Zhang, Xiao, Li, Information 2022, §4.2.2).

    R_est: (N, 3, 3) estimated ``R_m2c`` at positions 0 … N−1 (N ≥ 2).
    R_real: (N, 3, 3) true ``R_m2c``, or None when the true orientation is
    constant (the paper's case: the camera only translates).
    Euler angles in the HVNet paper's order ``R = Rz(γ) Ry(β) Rx(α)`` (pitch α,
    yaw β, roll γ; degrees).  For i ≥ 1:
    ``Δ_i = |wrap((θ_i − θ_0) − (θ_real,i − θ_real,0))|``, wrap to (−180, 180].
    Returns ``{"pitch"|"yaw"|"roll": {"max", "mean", "std", "delta" ((N−1,))}}``
    (degrees, population std).
    """
    R_est = check_rotation(check_shape(as_float_array(R_est, "R_est"), (None, 3, 3), "R_est"), "R_est", batch=True)
    n = R_est.shape[0]
    if n < 2:
        raise ValueError(f"R_est: need at least 2 positions (a start and one move), got {n}")
    ang = matrix_to_euler(R_est)  # (N, 3)
    d = ang[1:] - ang[0]
    if R_real is not None:
        R_real = check_rotation(
            check_shape(as_float_array(R_real, "R_real"), (n, 3, 3), "R_real"), "R_real", batch=True
        )
        ang_real = matrix_to_euler(R_real)
        d = d - (ang_real[1:] - ang_real[0])
    delta = np.abs(_wrap_deg(d))  # (N−1, 3)
    out = {}
    for k, name in enumerate(_EULER_NAMES):
        vmax, vmean, vstd = _stats(delta[:, k])
        out[name] = {"max": vmax, "mean": vmean, "std": vstd, "delta": delta[:, k].copy()}
    return out


# --------------------------------------------------------------------------- the L–V paper (Sensors 2021), §4.2


def relative_error_percent(est, true):
    """Signed relative error ``(est − true) / true · 100`` (Cao, Peng, Liu, Sensors 2021, §4.2, Tables 2–5).

    est, true: scalars or arrays of the same shape (degrees, mm, …).  A true
    value of 0 raises ``ValueError`` naming its index.  E.g. est −10.220,
    true −10 → 2.20.  Returns a float for scalars, else an array.
    """
    est_a = check_finite(as_float_array(est, "est"), "est")
    true_a = check_finite(as_float_array(true, "true"), "true")
    if true_a.shape != est_a.shape:
        raise ValueError(f"true: expected shape {est_a.shape} to match est, got {true_a.shape}")
    if np.any(true_a == 0):
        idx = tuple(int(i) for i in np.argwhere(true_a == 0)[0]) if true_a.ndim else ()
        raise ValueError(f"true: relative error undefined for a true value of 0 (at index {idx})")
    e = (est_a - true_a) / true_a * 100.0
    return float(e) if e.ndim == 0 else e


def mape(est, true) -> float:
    """Mean absolute percentage error ``mean |relative_error_percent|`` (Cao, Peng, Liu, Sensors 2021, §4.2, e_MAPE).

    est, true: (N,) or any matching non-empty shapes.  Returns %.
    """
    e = np.atleast_1d(relative_error_percent(est, true))
    if e.size == 0:
        raise ValueError("est: empty input, need at least one value")
    return float(np.mean(np.abs(e)))


def pose_mahalanobis_sq(R_est, t_est, covariance, R_gt, t_gt) -> float:
    """Squared Mahalanobis distance of an estimate's error under its 6×6 pose covariance.

    The error is the ground truth as a perturbation of the estimate, ``R_gt = exp([δr]×) · R_est``,
    ``t_gt = t_est + δt`` (rad, mm: :func:`hvnet.geometry.pose_perturbation`, the parameterisation of
    :func:`hvnet.geometry.pose_covariance`); ``δᵀ Σ⁻¹ δ`` follows χ² with 6 degrees of freedom when the
    covariance is right.  NaN without an estimate or a covariance (or a singular one)."""
    if R_est is None or covariance is None:
        return math.nan
    C = np.asarray(covariance, dtype=np.float64)
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        return math.nan
    e = pose_perturbation(R_est, t_est, R_gt, t_gt)
    try:
        return float(e @ np.linalg.solve(C, e))
    except np.linalg.LinAlgError:
        return math.nan
