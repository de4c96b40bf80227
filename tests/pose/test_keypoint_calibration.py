"""The per-keypoint calibration of a ``calibrated`` PnP (``ransac_weighted``): each keypoint's error spread on the
validation samples (:func:`hvnet.engine.scoring.keypoint_sigma`: the median / the Rayleigh median, checked on
Gaussian errors of known σ); bad values are refused naming where they came from.  The metadata entry
(``keypoint_sigma_px``): tests/runtime/test_runtime_core.py; the checkpoint and the export:
tests/export/test_export_calibration.py; the PnP on frames: tests/runtime/test_runtime_pnp_choice.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hvnet.engine.scoring import RAYLEIGH_MEDIAN, PoseErrors, keypoint_sigma, score_batch
from hvnet.pose import PNP_VARIANTS, ObjectInfo, PnPSpec, calibrated_covariances, check_keypoint_sigma


def test_the_rayleigh_median_is_that_of_a_2d_gaussians_length():
    rng = np.random.default_rng(0)
    lengths = np.linalg.norm(rng.normal(size=(400_000, 2)), axis=1)
    assert math.isclose(np.median(lengths), RAYLEIGH_MEDIAN, rel_tol=5e-3)
    assert math.isclose(RAYLEIGH_MEDIAN, math.sqrt(2 * math.log(2)))


def test_keypoint_sigma_recovers_each_keypoints_gaussian_spread_and_ignores_far_votes():
    rng = np.random.default_rng(1)
    sigma = np.array([0.7, 2.0, 6.5])
    errors = np.linalg.norm(rng.normal(size=(20_000, 3, 2)) * sigma[None, :, None], axis=2)
    errors[:1000, 1] = 500.0  # 5 % far-off votes move a median little
    errors[::3, 2] = np.nan  # not scored on a third of the samples
    got = keypoint_sigma(errors)
    np.testing.assert_allclose(got[0], 0.7, rtol=0.03)
    np.testing.assert_allclose(got[2], 6.5, rtol=0.03)
    assert 2.0 < got[1] < 2.0 * 1.1
    assert keypoint_sigma(np.array([[1.0, np.nan], [2.0, np.nan]]))[1] is None
    with pytest.raises(ValueError, match=r"errors: expected \(N, K\) px"):
        keypoint_sigma(np.ones(3))


def _batch(kp_gt, visible, K):
    n = len(kp_gt)
    return {
        "keypoints_2d": torch.tensor(np.asarray(kp_gt)),
        "visibility": torch.tensor(visible),
        "K": torch.tensor(K)[None].expand(n, 3, 3),
        "R_m2c": torch.eye(3, dtype=torch.float64)[None].expand(n, 3, 3),
        "t_m2c": torch.tensor([[0.0, 0.0, 500.0]]).expand(n, 3),
    }


def test_validation_scoring_reports_each_keypoints_spread_over_the_samples_where_it_is_scored():
    """score_batch → PoseErrors.summary: ``kp_sigma_px`` from the visible, valid keypoints only (a keypoint
    that is out of the image or not voted on a sample does not count there); never scored → None + a reason."""
    kp3 = np.array([[-50.0, -40, 0], [60, -30, 10], [-20, 70, -10], [40, 50, 30], [0, 0, 0]])
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    obj = ObjectInfo(obj_id=1, name="five", diameter_mm=150.0, symmetric=False, keypoints_3d=kp3).with_model_points(kp3)
    h = kp3 @ K.T + np.array([0, 0, 500.0]) @ K.T
    gt = h[:, :2] / h[:, 2:]
    offsets = np.array([[1.0, 0.0], [0.0, 3.0], [4.0, 0.0], [0.0, 0.0], [0.0, 2.0]])  # one error per keypoint
    kp = np.stack([gt + offsets, gt - offsets, gt + 2 * offsets])
    visible = np.ones((3, 5), bool)
    visible[2, 1] = False  # keypoint 1 out of the image on sample 2: its 2 × error must not count
    valid = np.ones((3, 5), bool)
    valid[:, 3] = False  # keypoint 3 never voted
    errs = PoseErrors()
    score_batch(errs, {"keypoints": torch.tensor(kp), "valid": torch.tensor(valid)}, _batch([gt] * 3, visible, K), obj)
    m = errs.summary(obj.diameter_mm)
    s = m["kp_sigma_px"]
    expect = {0: 1.0, 1: 3.0, 2: 4.0, 4: 2.0}  # medians of (e, e, 2e), or of (e, e) for keypoint 1
    for k, e in expect.items():
        assert math.isclose(s[k], e / RAYLEIGH_MEDIAN, rel_tol=1e-9), k
    assert s[3] is None and "kp_sigma_px" in m["nulls"]


def test_calibrated_covariances_and_their_checks():
    np.testing.assert_allclose(calibrated_covariances([2.0, 0.5]), [[[4, 0], [0, 4]], [[0.25, 0], [0, 0.25]]])
    assert check_keypoint_sigma([1, 2.5], 2, "here") == (1.0, 2.5)
    for bad in ([1.0], [1.0, 0.0], [1.0, float("nan")], "ab", None):
        with pytest.raises(ValueError, match="^here: expected 2"):
            check_keypoint_sigma(bad, 2, "here")
    spec = PNP_VARIANTS["ransac_weighted"]
    assert spec.calibrated and spec.weighted and spec.ransac and spec.ransac_threshold_px == 6.0
    with pytest.raises(ValueError, match="calibrated: .* needs weighted=true"):
        PnPSpec(ransac=True, calibrated=True)
