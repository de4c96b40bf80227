"""Targets: keypoint projection, visibility, PVNet vector field, Gaussian heatmaps."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hvnet.benchmarks.dataloader import heatmap_sigma_study
from hvnet.data.samples.targets import (
    DEFAULT_SIGMA_PX,
    HVNET_PAPER_SIGMA_PX,
    SEED001_SIGMA_PX,
    heatmaps,
    keypoints_2d,
    soft_argmax,
    vector_field,
    visibility,
)
from hvnet.geometry import LINEMOD_K, axis_angle_to_matrix


def _blob_mask(h=40, w=52):
    yy, xx = np.mgrid[0:h, 0:w]
    return ((xx - 25.3) ** 2 / 18.0**2 + (yy - 19.7) ** 2 / 12.0**2) <= 1.0


def test_keypoints_2d_matches_opencv_and_rejects_points_behind_camera():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(9, 3)) * 60.0
    rvec = rng.normal(size=3)
    t = np.array([20.0, -15.0, 700.0])
    uv = keypoints_2d(X, LINEMOD_K, axis_angle_to_matrix(rvec), t)
    ref, _ = cv2.projectPoints(X, rvec, t, LINEMOD_K, None)
    assert uv.shape == (9, 2)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)
    with pytest.raises(ValueError, match="behind the camera"):
        keypoints_2d(X, LINEMOD_K, np.eye(3), np.array([0.0, 0.0, 30.0]))


def test_visibility_uses_nearest_pixel_bounds_margin_and_mask():
    kp = np.array([[-0.5, 3.0], [-0.51, 3.0], [9.49, 3.0], [9.5, 3.0], [4.0, 7.49], [4.0, 7.5], [2.0, 2.0]])
    np.testing.assert_array_equal(visibility(kp, 10, 8), [True, False, True, False, True, False, True])
    # a margin of 1 px shrinks the rectangle on every side
    np.testing.assert_array_equal(visibility(kp, 10, 8, margin=1.0), [False, False, False, False, False, False, True])
    mask = np.zeros((8, 10), bool)
    mask[2, 2] = True  # only the last keypoint's nearest pixel
    np.testing.assert_array_equal(visibility(kp, 10, 8, mask=mask), [False] * 6 + [True])
    with pytest.raises(ValueError, match="mask"):
        visibility(kp, 10, 8, mask=np.zeros((8, 9), bool))


def test_vector_field_points_at_keypoints_unit_on_mask_zero_off():
    mask = _blob_mask()
    h, w = mask.shape
    kp = np.array([[10.25, 30.6], [60.0, -5.5], [25.0, 20.0], [-3.3, 12.1]])  # [2] sits on an object pixel centre
    assert mask[20, 25]
    vf = vector_field(mask, kp)
    assert vf.shape == (8, h, w) and vf.dtype == np.float32
    assert not np.any(np.isnan(vf))
    # independent per-pixel truth: the angle of (x_k − p)
    for r, c in zip(*np.nonzero(mask), strict=True):
        for k, (kx, ky) in enumerate(kp):
            vx, vy = vf[2 * k, r, c], vf[2 * k + 1, r, c]
            if (c, r) == (kx, ky):
                assert vx == 0 and vy == 0  # the keypoint's own pixel: zero vector, not NaN
                continue
            ang = math.atan2(ky - r, kx - c)
            assert abs(vx - math.cos(ang)) < 1e-4 and abs(vy - math.sin(ang)) < 1e-4
    norms = np.hypot(vf[0::2], vf[1::2])
    on = np.broadcast_to(mask, norms.shape).copy()
    on[2, 20, 25] = False
    np.testing.assert_allclose(norms[on], 1.0, atol=1e-6)
    assert np.all(vf[:, ~mask] == 0)
    assert norms[2, 20, 25] == 0


def test_vector_field_empty_mask_and_bad_input():
    assert not vector_field(np.zeros((5, 6), bool), np.array([[1.0, 2.0]])).any()
    with pytest.raises(ValueError, match="kp_2d"):
        vector_field(np.ones((5, 6), bool), np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="mask"):
        vector_field(np.ones((5, 6, 2), bool), np.array([[1.0, 2.0]]))


@pytest.mark.parametrize("sigma", [HVNET_PAPER_SIGMA_PX, 1.0, DEFAULT_SIGMA_PX, 2.5])
def test_heatmaps_match_analytic_gaussian(sigma):
    h, w = 30, 41
    kp = np.array([[12.3, 7.8], [30.0, 20.0], [0.4, 29.2], [50.0, 10.0]])  # the last is outside the image
    hm = heatmaps(kp, h, w, sigma)
    assert hm.shape == (4, h, w) and hm.dtype == np.float32
    yy, xx = np.mgrid[0:h, 0:w]
    for k, (kx, ky) in enumerate(kp):
        truth = np.exp(-((xx - kx) ** 2 + (yy - ky) ** 2) / (2.0 * sigma**2))
        np.testing.assert_allclose(hm[k], truth, rtol=1e-5, atol=1e-7)
    for k in range(3):  # arg-max at the nearest pixel centre, peak value from the residual
        r, c = np.unravel_index(np.argmax(hm[k]), (h, w))
        assert (c, r) == (round(kp[k, 0]), round(kp[k, 1]))
        d2 = (c - kp[k, 0]) ** 2 + (r - kp[k, 1]) ** 2
        assert hm[k, r, c] == pytest.approx(math.exp(-d2 / (2 * sigma**2)), rel=1e-5)
    # integer keypoint: peak exactly 1 and a symmetric fall-off
    g = hm[1]
    assert g[20, 30] == pytest.approx(1.0)
    for d in range(1, 6):
        assert g[20, 30 - d] == pytest.approx(g[20, 30 + d], abs=1e-7)
        assert g[20 - d, 30] == pytest.approx(g[20 + d, 30], abs=1e-7)
        assert g[20, 30 + d] == pytest.approx(math.exp(-d * d / (2 * sigma**2)), rel=1e-4, abs=1e-12)


def test_heatmap_support_and_the_hvnet_paper_sigma_is_one_hot():
    kp = np.array([[10.0, 10.0]])
    assert SEED001_SIGMA_PX == HVNET_PAPER_SIGMA_PX  # the older public name keeps working
    hm = heatmaps(kp, 20, 20, HVNET_PAPER_SIGMA_PX)[0]
    assert hm[10, 10] == pytest.approx(1.0)
    assert hm[10, 11] < 0.005 and np.sum(hm > 0.01) == 1
    support = np.zeros((20, 20), bool)
    support[5:15, 5:12] = True
    hs = heatmaps(kp, 20, 20, 2.0, support=support)[0]
    full = heatmaps(kp, 20, 20, 2.0)[0]
    np.testing.assert_array_equal(hs[support], full[support])
    assert np.all(hs[~support] == 0)
    with pytest.raises(ValueError, match="sigma_px"):
        heatmaps(kp, 20, 20, 0.0)


def test_soft_argmax_recovers_sub_pixel_keypoints_at_default_sigma():
    rng = np.random.default_rng(0)
    for kx, ky in rng.uniform(10, 30, size=(10, 2)):
        hm = heatmaps(np.array([[kx, ky]]), 40, 40, DEFAULT_SIGMA_PX)[0]
        xy, peak = soft_argmax(hm, radius=int(math.ceil(3 * DEFAULT_SIGMA_PX)))
        assert np.hypot(xy[0] - kx, xy[1] - ky) < 0.01
        assert 0.7 < peak <= 1.0


def test_heatmap_sigma_study_shows_the_hvnet_paper_sigma_cannot_encode_sub_pixel_positions():
    rows = {
        (r["sigma"], r["noise_std"]): r
        for r in heatmap_sigma_study(sigmas=(0.3, 1.0), noise_stds=(0.0,), num=30, size=48)
    }
    for r in rows.values():
        assert 0.2 < r["argmax_err_px"] < 0.6  # uniform rounding error, about 0.38 px on average
    assert rows[(0.3, 0.0)]["soft_err_px"] > 0.1 > 0.01 > rows[(1.0, 0.0)]["soft_err_px"]
    assert rows[(0.3, 0.0)]["support_px"] < 5 < rows[(1.0, 0.0)]["support_px"]


def test_the_recommended_sigma_is_the_config_value():
    from hvnet.common.config import load_config

    assert load_config("train").data.sigma_px == DEFAULT_SIGMA_PX  # configs/data/bop.yaml
