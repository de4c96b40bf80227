"""hvnet.pose.postprocess: the keypoints → pose policy, the PnP vocabulary and the RANSAC parameters.

Truth: exact projections of a known pose (round trips) and OpenCV's solvers called directly.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from hvnet.geometry import project, solve_pnp
from hvnet.geometry.maskfit import mask_evidence
from hvnet.pose import (
    COVARIANCE_FLOOR_PX2,
    INVALID_VARIANCE_PX2,
    MASK_FIT_COPLANAR,
    MASK_THRESHOLD,
    MIN_MASK_PIXELS,
    PNP_VARIANTS,
    STATUSES,
    PnPSpec,
    RansacParams,
    count_mask_pixels,
    floor_covariance,
    keypoints_to_pose,
    mask_threshold,
    pnp_covariances,
    pnp_spec,
)
from hvnet.pose.postprocess import DEGENERATE_VARIANCE_PX2

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def _scene(seed=0, n=9):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-60, 60, size=(n, 3))
    R, _ = cv2.Rodrigues(np.array([0.3, -0.4, 0.2]))
    t = np.array([15.0, -20.0, 700.0])
    return X, R, t, project(X, K, R, t)


def _exact_mask(X, R, t):
    """The mask evidence of points X seen at (R, t): a disc around each projection, in the frame's pixels."""
    mask = np.zeros((480, 640), np.uint8)
    for u, v in project(X, K, R, t):  # centred to 1/16 px
        cv2.circle(mask, (int(round(16 * u)), int(round(16 * v))), 48, 1, -1, shift=4)
    return mask_evidence(mask, np.hstack([np.eye(2), np.zeros((2, 1))]), X)


@pytest.mark.parametrize("name", sorted(PNP_VARIANTS))
def test_every_variant_recovers_an_exact_pose(name):
    X, R, t, x = _scene()
    mask = None
    if pnp_spec(name).uses_mask:  # the one-sided mask fit is for coplanar keypoints: the scene flattened
        X[:, 2] = 0.0
        x = project(X, K, R, t)
        mask = _exact_mask(X, R, t)
    cov = np.tile(np.eye(2) * 0.5, (len(X), 1, 1))
    est = keypoints_to_pose(x, X, K, covariance=cov, spec=name, mask=mask)
    assert est.status == "ok" and est.success and est.message == ""
    # the coverage term pulls each point towards its disc's outline pixels, which the pixel grid centres on the
    # projection only to a fraction of a pixel: on this 120 mm patch at 700 mm, to about 0.5° and 0.2 % of depth
    exact = not pnp_spec(name).coverage_weight > 0
    np.testing.assert_allclose(est.R, R, atol=1e-6 if exact else 1e-2)
    np.testing.assert_allclose(est.t, t, atol=1e-3 if exact else 1.5)
    assert est.reprojection_error < (1e-3 if exact else 0.1)
    assert est.used.all() and est.time_pnp_s >= 0


def test_the_mask_fit_refuses_keypoints_that_are_not_coplanar():
    """Its mask term only pulls points into the mask, which a solid object's shrunken pose satisfies: for keypoints
    off one plane the variant says so instead of fitting."""
    X, R, t, x = _scene()
    cov = np.tile(np.eye(2) * 0.5, (len(X), 1, 1))
    est = keypoints_to_pose(x, X, K, covariance=cov, spec="weighted_mask", mask=_exact_mask(X, R, t))
    assert est.status == "pnp_failed" and est.message == f"mask fit: {MASK_FIT_COPLANAR}" and est.R is None


def test_epnp_equals_solve_pnp_on_the_used_points():
    X, R, t, x = _scene(seed=3)
    x = x + np.random.default_rng(1).normal(0, 1.0, x.shape)
    valid = np.ones(len(X), bool)
    valid[[1, 4]] = False
    est = keypoints_to_pose(x, X, K, valid=valid, spec="epnp")
    ref = solve_pnp(X[valid], x[valid], K, method="epnp")
    np.testing.assert_array_equal(est.used, valid)
    np.testing.assert_allclose(est.R, ref.R, atol=1e-12)
    np.testing.assert_allclose(est.t, ref.t, atol=1e-9)
    assert est.reprojection_error == pytest.approx(ref.reprojection_error)


def test_statuses_before_pnp():
    X, _, _, x = _scene()
    est = keypoints_to_pose(x, X, K, mask_pixels=3, min_mask_pixels=10)
    assert est.status == "no_object" and est.R is None and "3 object pixels" in est.message
    conf = np.array([0.9, 0.9, 0.9, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
    est = keypoints_to_pose(x, X, K, confidence=conf, min_confidence=0.5)
    assert est.status == "too_few_keypoints" and est.used.sum() == 3 and "PnP needs 4" in est.message
    x_nan = x.copy()
    x_nan[:6] = np.nan
    est = keypoints_to_pose(x_nan, X, K)
    assert est.status == "too_few_keypoints" and not est.used[:6].any()
    assert set(STATUSES) == {"ok", "no_object", "too_few_keypoints", "pnp_failed"}


def test_collinear_points_fail_with_the_reason():
    X = np.stack([np.linspace(-50, 50, 6), np.zeros(6), np.zeros(6)], 1)
    x = project(X, K, np.eye(3), np.array([0.0, 0.0, 600.0]))
    est = keypoints_to_pose(x, X, K)
    assert est.status == "pnp_failed" and est.R is None and est.message
    assert est.reprojection_error == np.inf


def test_weighted_needs_covariance_and_bad_shapes_are_named():
    X, _, _, x = _scene()
    with pytest.raises(ValueError, match="covariance"):
        keypoints_to_pose(x, X, K, spec="weighted")
    with pytest.raises(ValueError, match="keypoints_3d"):
        keypoints_to_pose(x, X[:5], K)
    with pytest.raises(ValueError, match="keypoints_2d"):
        keypoints_to_pose(x[:, :1], X, K)
    with pytest.raises(ValueError, match="pnp"):
        keypoints_to_pose(x, X, K, spec="dlt")


def test_floor_covariance():
    cov = np.stack([np.zeros((2, 2)), np.diag([4.0, 1e-6]), np.array([[2.0, 1.0], [0.0, 2.0]])])
    out = floor_covariance(cov)
    np.testing.assert_allclose(out[0], COVARIANCE_FLOOR_PX2 * np.eye(2), atol=1e-15)
    np.testing.assert_allclose(np.linalg.eigvalsh(out[1]), [COVARIANCE_FLOOR_PX2, 4.0])
    np.testing.assert_allclose(out[2], out[2].T)  # symmetrised
    np.testing.assert_allclose(np.linalg.eigvalsh(out[2]), np.linalg.eigvalsh([[2.0, 0.5], [0.5, 2.0]]))


def test_pnp_vocabulary():
    assert pnp_spec("weighted") is PNP_VARIANTS["weighted"] and PNP_VARIANTS["weighted"].weighted
    assert PNP_VARIANTS["ransac"].solver_args() == {
        "method": "epnp",
        "refine": True,
        "ransac": True,
        "ransac_threshold_px": 8.0,
    }
    spec = PnPSpec(method="sqpnp")
    assert pnp_spec(spec) is spec
    with pytest.raises(ValueError, match="pnp"):
        PnPSpec(method="ippe")
    with pytest.raises(ValueError, match="refine"):
        PnPSpec(refine="yes")
    with pytest.raises(ValueError, match="ransac_threshold_px"):
        PnPSpec(ransac_threshold_px=0)
    with pytest.raises(ValueError, match="coverage_weight: expected a number ≥ 0"):
        PnPSpec(weighted=True, mask_weight=1.0, coverage_weight=-1.0)
    with pytest.raises(ValueError, match="coverage_weight: the coverage term belongs to the mask fit"):
        PnPSpec(weighted=True, coverage_weight=1.0)
    # only the one-sided fit asks for coplanar keypoints
    assert pnp_spec("weighted_mask").needs_coplanar and not pnp_spec("ransac_weighted_mask").needs_coplanar
    assert not pnp_spec("weighted").needs_coplanar


def test_ransac_params():
    p = RansacParams()
    assert RansacParams.from_mapping(p.to_dict()) == p
    assert RansacParams.from_mapping({"num_hypotheses": 64}, seed=3) == dataclasses.replace(
        p, num_hypotheses=64, seed=3
    )
    # min_rounds above max_rounds raises max_rounds to it (the request for more rounds wins; the
    # default cap, and so the default keypoints, stay as they were)
    assert RansacParams(min_rounds=32, max_rounds=32).min_rounds == 32
    assert RansacParams(min_rounds=32) == RansacParams(min_rounds=32, max_rounds=32)
    assert RansacParams.from_mapping({"max_rounds": 20}, min_rounds=32).max_rounds == 32
    assert p.max_rounds == 20 and p.uncertainty_hypotheses == 4096  # PVNet's separate 4096-hypothesis set
    assert RansacParams(uncertainty_hypotheses=0).uncertainty_hypotheses == 0
    with pytest.raises(ValueError, match="uncertainty_hypotheses"):
        RansacParams(uncertainty_hypotheses=-1)
    with pytest.raises(ValueError, match="min_rounds"):
        RansacParams(min_rounds=0)
    with pytest.raises(ValueError, match="unknown RANSAC voting parameter.*'hypotheses'"):
        RansacParams.from_mapping({"hypotheses": 64})
    with pytest.raises(ValueError, match="inlier_threshold"):
        RansacParams(inlier_threshold=1.0)
    with pytest.raises(ValueError, match="num_hypotheses"):
        RansacParams(num_hypotheses=2.5)
    with pytest.raises(ValueError, match="seed"):
        RansacParams(seed=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.seed = 1


def test_resolve_params_and_overrides():
    assert RansacParams.resolve() == RansacParams() and RansacParams.resolve(seed=2).seed == 2
    p = RansacParams(seed=4)
    assert RansacParams.resolve(p) is p
    assert RansacParams.resolve(p, max_rounds=2) == RansacParams(seed=4, max_rounds=2)
    with pytest.raises(ValueError, match="params.*from_mapping"):
        RansacParams.resolve({"seed": 1})
    with pytest.raises(ValueError, match="unknown"):
        RansacParams.resolve(rounds=3)


def test_a_covariance_without_spread_gets_no_weight():
    """PVNet's evaluator: a (near-)zero variance → weight 0.  The floor alone would make such a
    keypoint the most trusted one (weight 12 px⁻², every measured one less)."""
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    cov = np.stack(
        [
            np.zeros((2, 2)),
            np.full((2, 2), 1e-9),
            rot @ np.diag([4.0, 0.0]) @ rot.T,
            np.diag([0.01, 0.02]),
            np.diag([1.0, 2.0]),
            np.full((2, 2), np.nan),
        ]
    )
    out = pnp_covariances(cov)
    for i in (0, 1, 5):  # no spread at all, or not finite: ignored
        np.testing.assert_array_equal(out[i], INVALID_VARIANCE_PX2 * np.eye(2))
    np.testing.assert_allclose(out[2:5], floor_covariance(cov[2:5]))  # measured spreads: floored only
    assert DEGENERATE_VARIANCE_PX2 < COVARIANCE_FLOOR_PX2
    with pytest.raises(ValueError, match="covariance"):
        pnp_covariances(np.eye(2))


def test_weighted_pnp_does_not_trust_a_degenerate_keypoint():
    """A keypoint 25 px off whose covariance collapsed to zero (one surviving hypothesis) must not
    drag the weighted pose: it gets no weight, the others (2 px noise, 4 px² covariance) decide."""
    X, R, t, x = _scene(seed=5)
    noisy = x + np.random.default_rng(2).normal(0, 2.0, x.shape)
    noisy[3] += [25.0, -18.0]
    cov = np.tile(4.0 * np.eye(2), (len(X), 1, 1))
    cov[3] = 0.0
    est = keypoints_to_pose(noisy, X, K, covariance=cov, spec="weighted")
    clean = keypoints_to_pose(
        np.delete(noisy, 3, 0), np.delete(X, 3, 0), K, covariance=np.delete(cov, 3, 0), spec="weighted"
    )
    assert est.status == "ok" and est.used.all()
    np.testing.assert_allclose(est.t, clean.t, atol=0.05)  # as if the keypoint were not there
    floored = solve_pnp(X, noisy, K, weights=floor_covariance(cov))  # the former weighting
    assert np.linalg.norm(floored.t - t) > 2 * np.linalg.norm(est.t - t)
    # every keypoint degenerate (an ideal field): equal weights, the unweighted refinement's pose
    exact = keypoints_to_pose(x, X, K, covariance=np.zeros((len(X), 2, 2)), spec="weighted")
    np.testing.assert_allclose(exact.t, t, atol=1e-3)


def test_one_mask_rule_for_both_callers():
    """The object-pixel count and its threshold are hvnet.pose's: eval and the runtime both call them."""
    prob = np.array([[0.2, 0.5, 0.51], [0.9, 1.0, 0.0]])
    assert count_mask_pixels(prob) == 3 and count_mask_pixels(prob, 0.95) == 1
    assert count_mask_pixels(prob[None]) == 3  # (1, H, W) too
    assert count_mask_pixels(np.array([[True, False], [True, True]]), 0.99) == 3  # a bool mask as it is
    assert mask_threshold(None) == mask_threshold({}) == MASK_THRESHOLD == RansacParams().mask_threshold
    assert mask_threshold({"mask_threshold": 0.7}) == 0.7
    with pytest.raises(ValueError, match="mask_threshold"):
        mask_threshold({"mask_threshold": "high"})
    X, _, _, x = _scene()
    few = keypoints_to_pose(x, X, K, mask_pixels=MIN_MASK_PIXELS - 1, min_mask_pixels=MIN_MASK_PIXELS)
    assert few.status == "no_object"
    assert keypoints_to_pose(x, X, K, mask_pixels=MIN_MASK_PIXELS, min_mask_pixels=MIN_MASK_PIXELS).success
