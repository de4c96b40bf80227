"""hvnet.pose.postprocess: the keypoints → pose policy, the PnP vocabulary and the RANSAC parameters.

Truth: exact projections of a known pose (round trips) and OpenCV's solvers called directly.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from hvnet.geometry import project, solve_pnp
from hvnet.pose import (
    COVARIANCE_FLOOR_PX2,
    PNP_VARIANTS,
    STATUSES,
    PnPSpec,
    RansacParams,
    floor_covariance,
    keypoints_to_pose,
    pnp_spec,
)

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def _scene(seed=0, n=9):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-60, 60, size=(n, 3))
    R, _ = cv2.Rodrigues(np.array([0.3, -0.4, 0.2]))
    t = np.array([15.0, -20.0, 700.0])
    return X, R, t, project(X, K, R, t)


@pytest.mark.parametrize("name", sorted(PNP_VARIANTS))
def test_every_variant_recovers_an_exact_pose(name):
    X, R, t, x = _scene()
    cov = np.tile(np.eye(2) * 0.5, (len(X), 1, 1))
    est = keypoints_to_pose(x, X, K, covariance=cov, spec=name)
    assert est.status == "ok" and est.success and est.message == ""
    np.testing.assert_allclose(est.R, R, atol=1e-6)
    np.testing.assert_allclose(est.t, t, atol=1e-3)
    assert est.reprojection_error < 1e-3
    assert est.used.all() and est.time_pnp_s >= 0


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
    assert PNP_VARIANTS["ransac"].solver_args() == {"method": "epnp", "refine": True, "ransac": True,
                                                     "ransac_threshold_px": 8.0}
    spec = PnPSpec(method="sqpnp")
    assert pnp_spec(spec) is spec
    with pytest.raises(ValueError, match="pnp"):
        PnPSpec(method="ippe")
    with pytest.raises(ValueError, match="refine"):
        PnPSpec(refine="yes")
    with pytest.raises(ValueError, match="ransac_threshold_px"):
        PnPSpec(ransac_threshold_px=0)


def test_ransac_params():
    p = RansacParams()
    assert RansacParams.from_mapping(p.to_dict()) == p
    assert RansacParams.from_mapping({"num_hypotheses": 64}, seed=3) == dataclasses.replace(p, num_hypotheses=64,
                                                                                            seed=3)
    # the uncertainty setting PVNet uses (32 rounds of 128 = 4096 hypotheses) is valid with enough rounds
    assert RansacParams(min_rounds=32, max_rounds=32).min_rounds == 32
    with pytest.raises(ValueError, match="min_rounds"):
        RansacParams(min_rounds=32)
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
