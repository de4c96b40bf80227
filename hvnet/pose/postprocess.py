"""Post-processing shared by ``hvnet eval`` (torch) and the onboard runtime (numpy): voting parameters,
the PnP vocabulary and the keypoints → pose policy.

* :class:`RansacParams`: PVNet's RANSAC voting parameters (Peng et al., CVPR 2019, §3.1–3.2)
  and the constants both implementations use (:data:`INVALID_VARIANCE_PX2`,
  :data:`PARALLEL_EPS`, :data:`ZERO_VECTOR_EPS`, :data:`DET_EPS`):
  :func:`hvnet.voting.ransac_voting` (torch) and :func:`hvnet.runtime.ransac.ransac_voting_np`
  take exactly these fields.
* :class:`PnPSpec` and :data:`PNP_VARIANTS`: one name per way of turning keypoints into a
  pose (``"epnp"``, ``"epnp_refine"``, ``"weighted"``, ``"weighted_mask"``, ``"sqpnp"``, ``"ransac"``,
  ``"ransac_weighted"``, ``"ransac_weighted_mask"``); a ``calibrated`` spec weighs the keypoints by the model's
  per-keypoint calibration instead of the voting covariances (:func:`calibrated_covariances`); a spec with
  ``mask_weight`` > 0 then fits the pose to the keypoints and the network's object mask together
  (:func:`hvnet.geometry.maskfit.fit_pose_to_mask`, from the PnP pose and, for coplanar keypoints, its
  planar mirror: the docking ring's two-fold ambiguity) — one-sided (``weighted_mask``: coplanar keypoints
  only, :data:`MASK_FIT_COPLANAR`) or, with ``coverage_weight`` > 0, two-sided (``ransac_weighted_mask``: any
  object).
* :func:`keypoints_to_pose`: the policy — ``"no_object"`` when the mask has fewer than
  ``min_mask_pixels`` (default of both callers: :data:`MIN_MASK_PIXELS`) object pixels
  (:func:`count_mask_pixels` with the voting's :func:`mask_threshold`), ``"too_few_keypoints"``
  when fewer than 4 keypoints are ``valid``, finite and at least ``min_confidence`` confident, then
  :func:`hvnet.geometry.solve_pnp` (when weighted: covariances floored at
  :data:`COVARIANCE_FLOOR_PX2`, a covariance without spread — below
  :data:`DEGENERATE_VARIANCE_PX2` — giving its keypoint no weight, :func:`pnp_covariances`);
  a solver error, failure or a pose behind
  the camera is ``"pnp_failed"`` with the reason in ``message``.  Given keypoint covariances (any
  spec), an ok estimate carries the pose's first-order 6×6 covariance
  (:func:`hvnet.geometry.pose_covariance` of the keypoints PnP used, with the covariances
  :func:`pnp_covariances` makes: the weighted PnP's ``(Jᵀ W J)⁻¹``, an unweighted one's sandwich); a
  keypoint without a measured spread counts as unknown (no weight; an unweighted PnP's covariance grows
  with it) and without any measured spread there is none.

Conventions: docs/ARCHITECTURE.md §1 (pixels (x, y), mm, ``X_cam = R_m2c X_model + t_m2c``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from hvnet.geometry.maskfit import MaskEvidence, fit_pose_to_mask
from hvnet.geometry.pnp import is_coplanar, planar_mirror_pose, pose_covariance, reprojection_errors, solve_pnp

__all__ = [
    "STATUSES",
    "MIN_MASK_PIXELS",
    "MASK_THRESHOLD",
    "COVARIANCE_FLOOR_PX2",
    "DEGENERATE_VARIANCE_PX2",
    "INVALID_VARIANCE_PX2",
    "PARALLEL_EPS",
    "ZERO_VECTOR_EPS",
    "DET_EPS",
    "RansacParams",
    "PnPSpec",
    "PNP_VARIANTS",
    "MASK_FIT_WEIGHT",
    "MASK_COVERAGE_WEIGHT",
    "MASK_FIT_COPLANAR",
    "DEFAULT_PNP_VARIANT",
    "recommended_pnp",
    "pnp_spec",
    "calibrated_covariances",
    "check_keypoint_sigma",
    "require_calibration",
    "mask_threshold",
    "count_mask_pixels",
    "PoseEstimate",
    "floor_covariance",
    "pnp_covariances",
    "keypoints_to_pose",
]

#: Every status a pose estimate can have; only ``"ok"`` carries a pose.
STATUSES = ("ok", "no_object", "too_few_keypoints", "pnp_failed")
#: Fewer object pixels than this → ``"no_object"`` (``min_mask_pixels`` of ``hvnet eval`` and the onboard runtime).
MIN_MASK_PIXELS = 10
#: Object pixels are those whose mask probability exceeds this, unless the voting says otherwise
#: (the default ``mask_threshold`` of Hough and RANSAC voting).
MASK_THRESHOLD = 0.5
#: Smallest covariance eigenvalue (px²) used as a PnP weight: a position uniform within one pixel.
COVARIANCE_FLOOR_PX2 = 1.0 / 12.0
#: Variance (px²) on the diagonal of an invalid keypoint's covariance: large enough that an
#: uncertainty-weighted solver ignores it, finite so nothing NaNs.
INVALID_VARIANCE_PX2 = 1e8
#: A covariance whose largest eigenvalue is below this (px²) measured no spread at all (every
#: weighted hypothesis on one point: a single surviving hypothesis, a tiny or ideal field): it
#: says nothing about the keypoint, so the weighted PnP gives that keypoint no weight (PVNet's
#: evaluator: ``var[0, 0] < 1e-6`` → weight 0) instead of the floor's, the largest there is.
DEGENERATE_VARIANCE_PX2 = 1e-6
#: |v_i × v_j| below this: a pair's lines are parallel (sine of the angle, < 0.06°).
PARALLEL_EPS = 1e-3
#: A predicted vector shorter than this has no direction and does not vote.
ZERO_VECTOR_EPS = 1e-6
#: Relative singularity guard of the 2×2 least-squares normal equations: det < DET_EPS · (tr/2)².
DET_EPS = 1e-6

_MIN_PNP_POINTS = 4


def _int_field(obj, name: str, minimum: int) -> None:
    v = getattr(obj, name)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        raise ValueError(f"{name}: expected an integer ≥ {minimum}, got {v!r}")
    object.__setattr__(obj, name, int(v))


def _open_unit(obj, name: str, what: str) -> None:
    v = getattr(obj, name)
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {what} in (0, 1), got {v!r}") from None
    if not 0.0 < f < 1.0:
        raise ValueError(f"{name}: expected {what} in (0, 1), got {v!r}")
    object.__setattr__(obj, name, f)


@dataclass(frozen=True)
class RansacParams:
    """PVNet's RANSAC voting parameters (algorithm: :mod:`hvnet.voting.ransac`).

    num_hypotheses: hypotheses per keypoint and round.  inlier_threshold: cosine in (0, 1)
    a pixel's direction must reach towards a hypothesis.  seed: the random generator's seed.
    max_rounds / min_rounds: bounds on the rounds per keypoint (≥ 1); a ``min_rounds`` above
    ``max_rounds`` raises ``max_rounds`` to it (an explicit request for at least that many
    rounds wins over the cap; the default cap stays 20, so the default keypoints do not change).
    confidence: RANSAC stopping confidence in (0, 1).  max_pixels: object pixels (random
    subsample) that score hypotheses.  min_pixels: fewest voting pixels of a valid keypoint;
    min_inliers: fewest inliers of the winning hypothesis.  refine_iters: least-squares
    passes.  mask_threshold: object where the mask probability exceeds it.
    uncertainty_hypotheses: hypotheses of the separate set drawn, once the keypoint is known,
    for its covariance (PVNet's ``estimate_voting_distribution_with_mean`` draws 4096); 0: the
    covariance comes from the hypotheses of the rounds (too few to be steady when a keypoint
    stops after one round).  uncertainty_pixels: object pixels (a random subsample of their
    own) that score that set: its weights need inlier ratios to about ±0.02 (the binomial
    spread at 512), not the winner's precision, and scoring costs
    ``uncertainty_hypotheses · uncertainty_pixels`` tests per keypoint.  weight_margin:
    hypotheses whose inlier ratio is more than this below the best get no weight in the
    covariance (PVNet: 0.1).
    """

    num_hypotheses: int = 128
    inlier_threshold: float = 0.99
    seed: int = 0
    max_rounds: int = 20
    min_rounds: int = 1
    confidence: float = 0.99
    max_pixels: int = 2048
    min_pixels: int = 5
    min_inliers: int = 3
    refine_iters: int = 1
    mask_threshold: float = MASK_THRESHOLD
    weight_margin: float = 0.1
    uncertainty_hypotheses: int = 4096
    uncertainty_pixels: int = 512

    def __post_init__(self):
        for name, lo in (
            ("num_hypotheses", 1),
            ("seed", 0),
            ("max_rounds", 1),
            ("min_rounds", 1),
            ("max_pixels", 2),
            ("min_pixels", 0),
            ("min_inliers", 0),
            ("refine_iters", 0),
            ("uncertainty_hypotheses", 0),
            ("uncertainty_pixels", 2),
        ):
            _int_field(self, name, lo)
        if self.min_rounds > self.max_rounds:
            object.__setattr__(self, "max_rounds", self.min_rounds)
        _open_unit(self, "inlier_threshold", "a cosine")
        _open_unit(self, "confidence", "a probability")
        for name in ("mask_threshold", "weight_margin"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite number ≥ 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    @classmethod
    def from_mapping(cls, m: Mapping | None = None, **overrides) -> RansacParams:
        """From a mapping of field values (a config block, ONNX metadata); unknown keys are an error."""
        from hvnet.common.checks import dataclass_from_mapping

        given = {**dict(m or {}), **overrides}
        return dataclass_from_mapping(cls, given, "voting", partial=True, noun="RANSAC voting parameters")

    @classmethod
    def resolve(cls, params: RansacParams | None = None, **overrides) -> RansacParams:
        """The parameters of one voting call: ``params`` (None: the defaults) with ``overrides``
        (field values) applied; unknown or invalid values raise ``ValueError``.

        :func:`hvnet.voting.ransac_voting` and :func:`hvnet.runtime.ransac.ransac_voting_np` both
        resolve their arguments here, so ``ransac_voting(m, v, num_hypotheses=64, seed=1)`` and
        ``ransac_voting(m, v, RansacParams(num_hypotheses=64, seed=1))`` are the same call."""
        if params is None:
            return cls.from_mapping(overrides)
        if not isinstance(params, cls):
            hint = " (a mapping: RansacParams.from_mapping(m) or **m)" if isinstance(params, Mapping) else ""
            raise ValueError(f"params: expected a RansacParams or None, got {type(params).__name__}{hint}")
        return cls.from_mapping(params.to_dict(), **overrides) if overrides else params

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PnPSpec:
    """How keypoints become a pose (:func:`hvnet.geometry.solve_pnp`).

    method: ``"epnp"`` | ``"sqpnp"`` | ``"iterative"``.  refine: LM refinement (unweighted).
    weighted: minimise the Mahalanobis reprojection error under the voting covariances
    (PVNet §3.2; replaces ``refine``).  ransac: RANSAC over the keypoints with
    ``ransac_threshold_px``.  calibrated (with ``weighted``): the covariances are the model's
    per-keypoint calibration, σ_k² I in the network's pixels mapped to the frame's
    (:func:`calibrated_covariances`: each keypoint's error spread on the validation samples),
    not the voting's own; the caller passes those as ``covariance``.  mask_weight (> 0, with ``weighted``):
    the PnP pose is then fitted to the network's mask too, with this weight λ
    (:func:`hvnet.geometry.maskfit.fit_pose_to_mask`); coverage_weight (> 0, with ``mask_weight``): that fit's
    coverage term μ, which makes it two-sided (:attr:`needs_coplanar` false).
    """

    method: str = "epnp"
    refine: bool = False
    weighted: bool = False
    ransac: bool = False
    ransac_threshold_px: float = 8.0
    calibrated: bool = False
    mask_weight: float = 0.0
    coverage_weight: float = 0.0

    def __post_init__(self):
        if self.method not in ("epnp", "sqpnp", "iterative"):
            raise ValueError(f"pnp: expected 'epnp', 'sqpnp' or 'iterative', got {self.method!r}")
        for name in ("refine", "weighted", "ransac", "calibrated"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name}: expected true or false, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        thr = float(self.ransac_threshold_px)
        if not (math.isfinite(thr) and thr > 0):
            raise ValueError(f"ransac_threshold_px: expected a positive number, got {self.ransac_threshold_px!r}")
        object.__setattr__(self, "ransac_threshold_px", thr)
        if self.calibrated and not self.weighted:
            raise ValueError("calibrated: a calibrated PnP spec weighs keypoints, so it needs weighted=true")
        mw = self.mask_weight
        if isinstance(mw, bool) or not (isinstance(mw, (int, float)) and math.isfinite(mw) and mw >= 0):
            raise ValueError(f"mask_weight: expected a number ≥ 0, got {mw!r}")
        object.__setattr__(self, "mask_weight", float(mw))
        if self.mask_weight > 0 and not self.weighted:
            raise ValueError(
                "mask_weight: the mask fit weighs the keypoints by their covariances, so it needs weighted=true"
            )
        cw = self.coverage_weight
        if isinstance(cw, bool) or not (isinstance(cw, (int, float)) and math.isfinite(cw) and cw >= 0):
            raise ValueError(f"coverage_weight: expected a number ≥ 0, got {cw!r}")
        object.__setattr__(self, "coverage_weight", float(cw))
        if self.coverage_weight > 0 and not self.mask_weight > 0:
            raise ValueError("coverage_weight: the coverage term belongs to the mask fit, so it needs mask_weight > 0")

    @property
    def uses_mask(self) -> bool:
        """The pose is fitted to the network's mask too (``mask_weight`` > 0; :func:`keypoints_to_pose`'s ``mask``)."""
        return self.mask_weight > 0

    @property
    def needs_coplanar(self) -> bool:
        """The mask fit is one-sided (no coverage term), so it applies to coplanar keypoints only
        (:data:`MASK_FIT_COPLANAR`)."""
        return self.uses_mask and not self.coverage_weight > 0

    def solver_args(self) -> dict:
        """Keyword arguments of :func:`hvnet.geometry.solve_pnp` (weights added by the caller)."""
        return {
            "method": self.method,
            "refine": self.refine,
            "ransac": self.ransac,
            "ransac_threshold_px": self.ransac_threshold_px,
        }


#: Why a mask-fitting spec needs coplanar keypoints (the message of every refusal).
MASK_FIT_COPLANAR = (
    "the one-sided mask fit is for coplanar keypoints (a planar set's mirror pose, e.g. the docking ring's); its "
    "mask term only pulls projected points into the mask, which shrinks a solid object's pose (measured: "
    "docs/RESULTS.md §0b); a variant with the coverage term (coverage_weight > 0) fits any object"
)

#: λ of the ``"weighted_mask"`` variant: the mask term's weight against the keypoints' Mahalanobis cost
#: (:mod:`hvnet.geometry.maskfit`; chosen on renders apart from the reported ones: docs/RESULTS.md §0b).
MASK_FIT_WEIGHT = 45.0

#: μ of the ``"ransac_weighted_mask"`` variant: the coverage term's weight (:mod:`hvnet.geometry.maskfit`: the
#: silhouette must also cover the mask's outline, which lets the fit run on a solid object; chosen on validation
#: frames apart from the reported ones: docs/RESULTS.md §0a-4).
MASK_COVERAGE_WEIGHT = 10.0

#: The named PnP variants (``hvnet eval pnp=[...]`` columns; the first given is the default).
PNP_VARIANTS: dict[str, PnPSpec] = {
    "epnp": PnPSpec(),
    "epnp_refine": PnPSpec(refine=True),
    "weighted": PnPSpec(weighted=True),
    # the weighted PnP's pose, then fitted to the keypoints and the network's mask together
    "weighted_mask": PnPSpec(weighted=True, mask_weight=MASK_FIT_WEIGHT),
    "sqpnp": PnPSpec(method="sqpnp"),
    "ransac": PnPSpec(ransac=True, refine=True),
    # RANSAC at a tighter threshold, then LM weighted by the validation-calibrated per-keypoint spread
    # (docs/RESULTS.md §0a-4 for the choice)
    "ransac_weighted": PnPSpec(ransac=True, weighted=True, calibrated=True, ransac_threshold_px=6.0),
    # that pose, then fitted to its inliers and the network's mask from both sides (leaving it, not covering
    # its outline): for any object, solid ones included
    "ransac_weighted_mask": PnPSpec(
        ransac=True,
        weighted=True,
        calibrated=True,
        ransac_threshold_px=6.0,
        mask_weight=MASK_FIT_WEIGHT,
        coverage_weight=MASK_COVERAGE_WEIGHT,
    ),
}


#: The PnP variant a recipe, checkpoint or exported file stands for when it names none.
DEFAULT_PNP_VARIANT = "weighted"


def recommended_pnp(name: str | None, where: str) -> str:
    """A recommended PnP variant (a training config's ``pnp``, an export's, a file's metadata ``pnp``): ``name``
    when it is one of :data:`PNP_VARIANTS`, :data:`DEFAULT_PNP_VARIANT` for None; ``ValueError`` naming ``where``."""
    if name is None:
        return DEFAULT_PNP_VARIANT
    if name not in PNP_VARIANTS:
        raise ValueError(f"{where}: unknown PnP variant {name!r}; choose from {sorted(PNP_VARIANTS)}")
    return str(name)


def pnp_spec(spec: str | PnPSpec) -> PnPSpec:
    """A :class:`PnPSpec` from a variant name of :data:`PNP_VARIANTS` (or a spec, returned as is)."""
    if isinstance(spec, PnPSpec):
        return spec
    if spec not in PNP_VARIANTS:
        raise ValueError(f"pnp: unknown variant {spec!r}; choose from {sorted(PNP_VARIANTS)}")
    return PNP_VARIANTS[spec]


def check_keypoint_sigma(sigma, num_keypoints: int, where: str) -> tuple[float, ...]:
    """A per-keypoint calibration (``keypoint_sigma_px``: K error spreads σ_k, px of the network's input) checked:
    K finite numbers > 0, else ``ValueError`` naming ``where``."""
    try:
        values = tuple(float(v) for v in sigma)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected {num_keypoints} numbers (px), got {sigma!r}") from None
    if len(values) != int(num_keypoints) or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"{where}: expected {num_keypoints} finite numbers > 0 (px), got {list(values)}")
    return values


def require_calibration(pnp: str | PnPSpec, sigma, where: str, lacking: str, instead: str) -> None:
    """``ValueError`` when ``pnp`` is a ``calibrated`` variant and ``sigma`` (the per-keypoint calibration) is None:
    ``"{where}: {pnp!r} weighs keypoints by their calibration, which {lacking} lacks; {instead}"``."""
    if sigma is None and pnp_spec(pnp).calibrated:
        raise ValueError(f"{where}: {pnp!r} weighs keypoints by their calibration, which {lacking} lacks; {instead}")


def calibrated_covariances(sigma_px) -> np.ndarray:
    """(K,) per-keypoint error spreads σ_k px → (K, 2, 2) covariances σ_k² I px², in the pixels σ is given in
    (a caller maps them to the frame's as it maps the voting covariances)."""
    sig = np.asarray(sigma_px, dtype=np.float64).reshape(-1)
    return sig[:, None, None] ** 2 * np.eye(2)


def mask_threshold(voting: Mapping | None) -> float:
    """The object-pixel threshold of a voting configuration (a model's or an export's ``voting``
    keyword arguments, Hough or RANSAC): its ``mask_threshold``, else :data:`MASK_THRESHOLD`."""
    value = (voting or {}).get("mask_threshold", MASK_THRESHOLD)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"mask_threshold: expected a number, got {value!r}") from None


def count_mask_pixels(mask, threshold: float = MASK_THRESHOLD) -> int:
    """Object pixels of one mask: a bool mask's true pixels, else those with probability > ``threshold``
    (the ``mask_pixels`` of :func:`keypoints_to_pose`)."""
    m = np.asarray(mask)
    return int(np.count_nonzero(m if m.dtype == bool else m > float(threshold)))


def floor_covariance(cov, floor: float = COVARIANCE_FLOOR_PX2) -> np.ndarray:
    """(N, 2, 2) covariances → symmetric, eigenvalues ≥ ``floor`` (a zero RANSAC spread stays usable)."""
    c = np.asarray(cov, dtype=np.float64)
    sym = 0.5 * (c + np.swapaxes(c, -1, -2))
    vals, vecs = np.linalg.eigh(sym)
    return np.einsum("nij,nj,nkj->nik", vecs, np.maximum(vals, floor), vecs)


def pnp_covariances(
    cov, floor: float = COVARIANCE_FLOOR_PX2, degenerate: float = DEGENERATE_VARIANCE_PX2
) -> np.ndarray:
    """The covariances an uncertainty-weighted PnP is given: (N, 2, 2) px² → (N, 2, 2) px².

    A covariance that measured no spread (largest eigenvalue below ``degenerate``
    (:data:`DEGENERATE_VARIANCE_PX2`), or not finite) becomes ``INVALID_VARIANCE_PX2 · I``: its
    keypoint gets (practically) no weight, as in PVNet's evaluator, instead of the floor's
    ``1 / floor``, the largest weight any keypoint can have.  The others are floored
    (:func:`floor_covariance`).  When every keypoint is degenerate they all get the same tiny
    weight, so the weighted PnP is the unweighted one."""
    c = np.asarray(cov, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (2, 2):
        raise ValueError(f"covariance: expected (N, 2, 2) px², got shape {c.shape}")
    finite = np.all(np.isfinite(c), axis=(1, 2))
    c = np.where(finite[:, None, None], c, 0.0)
    sym = 0.5 * (c + np.swapaxes(c, -1, -2))
    no_spread = ~finite | (np.linalg.eigvalsh(sym)[:, -1] < float(degenerate))
    return np.where(no_spread[:, None, None], INVALID_VARIANCE_PX2 * np.eye(2), floor_covariance(sym, floor))


@dataclass
class PoseEstimate:
    """What :func:`keypoints_to_pose` returns.

    status: one of :data:`STATUSES`; message: why, when not ``"ok"``.  R, t: ``R_m2c`` (3, 3),
    ``t_m2c`` (3,) mm, None unless ok.  reprojection_error: px (inf unless ok).
    used: (K,) bool, the keypoints PnP was given.  time_pnp_s: seconds spent in PnP.
    covariance: (6, 6) the pose's first-order covariance, ``[rx, ry, rz, tx, ty, tz]`` (rad, mm) as
    the perturbation ``R = exp([δr]×) · R̂``, ``t = t̂ + δt`` in the camera frame
    (:func:`hvnet.geometry.pose_covariance`, docs/ARCHITECTURE.md §1), propagated from the keypoint
    covariances PnP was given (:func:`pnp_covariances`; after RANSAC its inliers'); None without
    keypoint covariances, unless ok, or when the pose is not observable from them.
    mask_fit: a mask-fitted spec's ok estimate: ``{"start": 0 (the PnP pose) | 1 (its planar mirror),
    "keypoint_cost", "mask_cost", "iterations"}`` (:class:`hvnet.geometry.maskfit.MaskFit`); else None.
    """

    status: str
    R: np.ndarray | None
    t: np.ndarray | None
    reprojection_error: float
    used: np.ndarray
    message: str = ""
    time_pnp_s: float = 0.0
    covariance: np.ndarray | None = None
    mask_fit: dict | None = None

    @property
    def success(self) -> bool:
        return self.status == "ok"


def keypoints_to_pose(
    keypoints_2d,
    keypoints_3d,
    K,
    *,
    valid=None,
    confidence=None,
    covariance=None,
    spec: str | PnPSpec = "epnp",
    min_confidence: float = 0.0,
    mask_pixels: int | None = None,
    min_mask_pixels: int = 0,
    mask: MaskEvidence | None = None,
) -> PoseEstimate:
    """One object's pose from its K voted keypoints (module docstring for the policy).

    keypoints_2d: (K, 2) px [x, y].  keypoints_3d: (K, 3) mm, model frame.  K: (3, 3).
    valid: (K,) the voting's flag (None: all).  confidence: (K,) in [0, 1] (None: all 1).
    covariance: (K, 2, 2) px², needed when ``spec`` is weighted.  spec: a :class:`PnPSpec`
    or a name of :data:`PNP_VARIANTS`.  mask_pixels: the object pixels the network found
    (None: not checked).  mask: the network's mask (:class:`~hvnet.geometry.maskfit.MaskEvidence`, mapped
    from the pixels of ``keypoints_2d``), read by a spec with ``mask_weight`` > 0 only: the PnP pose and its
    planar mirror start :func:`~hvnet.geometry.maskfit.fit_pose_to_mask` (on the keypoints PnP kept), whose
    pose is the estimate (the mirror for coplanar keypoints only); such a spec is ``"pnp_failed"`` without
    ``mask``, and a one-sided one (:attr:`PnPSpec.needs_coplanar`) for keypoints that are not coplanar
    (:data:`MASK_FIT_COPLANAR`).  The pose covariance is the keypoints' at that pose (the mask's
    information is not in it).
    """
    spec = pnp_spec(spec)
    kp = np.asarray(keypoints_2d, dtype=np.float64)
    kp3 = np.asarray(keypoints_3d, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 2:
        raise ValueError(f"keypoints_2d: expected (K, 2) px, got shape {kp.shape}")
    if kp3.shape != (len(kp), 3):
        raise ValueError(f"keypoints_3d: expected ({len(kp)}, 3) mm to match keypoints_2d, got shape {kp3.shape}")
    if not 0.0 <= float(min_confidence) <= 1.0:
        raise ValueError(f"min_confidence: expected a value in [0, 1], got {min_confidence}")
    n = len(kp)
    used = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(n).copy()
    if confidence is not None:
        used &= np.asarray(confidence, dtype=np.float64).reshape(n) >= float(min_confidence)
    used &= np.all(np.isfinite(kp), axis=1)

    def failed(status: str, message: str, dt: float = 0.0) -> PoseEstimate:
        return PoseEstimate(status, None, None, math.inf, used, message, dt)

    if mask_pixels is not None and int(mask_pixels) < int(min_mask_pixels):
        return failed("no_object", f"{int(mask_pixels)} object pixels (< min_mask_pixels = {int(min_mask_pixels)})")
    n_used = int(used.sum())
    if n_used < _MIN_PNP_POINTS:
        return failed(
            "too_few_keypoints",
            f"{n_used} of {n} keypoints valid with confidence ≥ {float(min_confidence):g}"
            f" (PnP needs {_MIN_PNP_POINTS})",
        )
    if spec.weighted and covariance is None:
        raise ValueError("covariance: required (K, 2, 2) px² for a weighted PnP spec")
    given = None if covariance is None else pnp_covariances(np.asarray(covariance, np.float64).reshape(n, 2, 2)[used])
    weights = given if spec.weighted else None
    t0 = time.perf_counter()
    try:
        res = solve_pnp(kp3[used], kp[used], K, weights=weights, **spec.solver_args())
    except ValueError as exc:  # e.g. the used keypoints' 3D points are collinear
        return failed("pnp_failed", str(exc), time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    if not res.success:
        return failed("pnp_failed", res.status, dt)
    pose_cov = None
    inl = np.asarray(res.inliers, dtype=bool)
    R, t, reproj, fitted = res.R, res.t, float(res.reprojection_error), None
    if spec.uses_mask:
        if mask is None:
            return failed(
                "pnp_failed", "mask: the PnP spec fits the pose to the network's mask, and none was given", dt
            )
        X, x = kp3[used][inl], kp[used][inl]
        coplanar = is_coplanar(X)
        if spec.needs_coplanar and not coplanar:
            return failed("pnp_failed", f"mask fit: {MASK_FIT_COPLANAR}", dt)
        mirror = planar_mirror_pose(R, t, X, K) if coplanar else None
        starts = [(R, t)] + ([] if mirror is None else [mirror])
        fit = fit_pose_to_mask(
            X, x, K, starts, given[inl], mask, spec.mask_weight, coverage_weight=spec.coverage_weight
        )
        dt = time.perf_counter() - t0
        if fit is None:
            return failed("pnp_failed", "mask fit: every start puts a point behind the camera", dt)
        R, t = fit.R, fit.t
        reproj = float(reprojection_errors(X, x, K, R, t).mean())
        fitted = {
            "start": fit.start,
            "keypoint_cost": fit.keypoint_cost,
            "mask_cost": fit.mask_cost,
            "iterations": fit.iterations,
        }
    if given is not None and np.any(given[inl][:, 0, 0] < INVALID_VARIANCE_PX2):  # some spread was measured
        pose_cov = pose_covariance(kp3[used][inl], K, R, t, given[inl], weighted=spec.weighted)
    return PoseEstimate("ok", R, t, reproj, used, "", dt, pose_cov, fitted)
