"""The centre point (the L–V paper §4): pixel from the mask, camera coordinates from depth."""

import numpy as np
import pytest

from hvnet.baselines.lv.center import center_from_mask, center_pixel, mask_box
from hvnet.geometry import project


def test_pixel_modes():
    m = np.zeros((30, 40), bool)
    m[10:20, 5:25] = True
    m[10:12, 25:35] = True  # a tab: moves the centroid, widens the box
    np.testing.assert_allclose(center_pixel(m, "box"), [(5 + 34) / 2, (10 + 19) / 2])
    ys, xs = np.nonzero(m)
    np.testing.assert_allclose(center_pixel(m, "centroid"), [xs.mean(), ys.mean()])
    assert mask_box(m) == (5, 10, 35, 20)
    assert center_pixel(np.zeros((5, 5), bool)) is None and mask_box(np.zeros((5, 5), bool)) is None
    with pytest.raises(ValueError, match="mode"):
        center_pixel(m, "median")


def test_back_projection_median_and_axis_offset(K):
    m = np.zeros((480, 640), bool)
    m[200:260, 300:340] = True
    depth = np.zeros((480, 640), np.float32)
    depth[m] = 700.0
    c = center_pixel(m)
    cy, cx = int(round(c[1])), int(round(c[0]))
    depth[cy, cx] = 0.0  # a dropout in the window is skipped
    depth[cy - 1, cx] = np.nan
    depth[cy + 1, cx + 1] = 9000.0  # one outlier does not move the median
    res = center_from_mask(m, depth, K, window=2)
    assert res.ok and res.depth_mm == pytest.approx(700.0)
    np.testing.assert_allclose(project(res.cam[None], K, np.eye(3), np.zeros(3))[0], c, atol=1e-9)
    assert res.cam[2] == pytest.approx(700.0)
    # The axis offset moves the point along its own ray by exactly that distance.
    off = center_from_mask(m, depth, K, window=2, axis_offset_mm=43.0)
    assert np.linalg.norm(off.cam) == pytest.approx(np.linalg.norm(res.cam) + 43.0)
    np.testing.assert_allclose(off.cam / np.linalg.norm(off.cam), res.cam / np.linalg.norm(res.cam))


def test_invalid_depth_and_empty_mask_give_a_status(K):
    m = np.zeros((50, 60), bool)
    m[10:30, 20:40] = True
    for bad in (np.zeros((50, 60)), np.full((50, 60), np.nan)):
        res = center_from_mask(m, bad, K)
        assert res.status == "no_depth" and not res.ok and np.all(np.isnan(res.cam))
    res = center_from_mask(np.zeros((50, 60), bool), np.ones((50, 60)), K)
    assert res.status == "empty_mask"
    with pytest.raises(ValueError, match="depth_mm"):
        center_from_mask(m, np.ones((5, 5)), K)
