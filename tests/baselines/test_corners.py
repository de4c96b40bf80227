"""Corner baselines (the L–V paper §4.2): C–H, C–IPPE, C–EPnP from exact corners; corner
detection on drawn and rendered beacons; ordering; failure statuses."""

import cv2
import numpy as np
import pytest

from hvnet.baselines.lv.corners import (
    detect_beacon_corners,
    homography_dlt,
    order_corners,
    pose_from_corners,
)
from hvnet.baselines.lv.extraction import ExtractionParams, segment_beacon
from hvnet.baselines.lv.pipeline import detector_box
from hvnet.baselines.lv.sim import plug_rotation
from hvnet.data.render import Light
from hvnet.data.synth.objects import shore_plug_beacon_corners
from hvnet.geometry import matrix_to_axis_angle, project

X = shore_plug_beacon_corners()


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        th, ph = rng.uniform(-50, 50), rng.uniform(-30, 30)
        t = np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(480, 1100)])
        yield th, ph, plug_rotation(th, ph), t


def rot_err_deg(Ra, Rb):
    return float(np.degrees(np.linalg.norm(matrix_to_axis_angle(Ra @ Rb.T))))


@pytest.mark.parametrize("method", ["homography", "ippe"])
def test_homography_and_ippe_recover_the_pose_from_exact_corners(method, K):
    for th, ph, R, t in random_poses(60):
        res = pose_from_corners(project(X, K, R, t), X, K, method)
        assert res.ok
        assert rot_err_deg(res.R, R) < 1e-6 and np.abs(res.t - t).max() < 1e-6
        assert res.theta_deg == pytest.approx(th, abs=1e-6) and res.phi_deg == pytest.approx(ph, abs=1e-6)
        assert abs(res.psi_deg) < 1e-6 and res.reprojection_error < 1e-6


def test_epnp_on_four_coplanar_corners(K):
    """OpenCV's EPnP recovers most exact poses; the rest are its mirrored planar solution,
    which shows as a reprojection error well above zero (documented in corners.py)."""
    exact = 0
    for _th, _ph, R, t in random_poses(200, seed=1):
        res = pose_from_corners(project(X, K, R, t), X, K, "epnp")
        assert res.ok
        if rot_err_deg(res.R, R) < 0.01:
            exact += 1
        else:
            assert res.reprojection_error > 0.1
    assert exact >= 180


def test_homography_dlt_maps_the_points():
    rng = np.random.default_rng(2)
    src = rng.uniform(-50, 50, (6, 2))
    H = np.array([[1.1, 0.2, 30.0], [-0.1, 0.9, 20.0], [1e-3, -2e-3, 1.0]])
    h = np.c_[src, np.ones(6)] @ H.T
    np.testing.assert_allclose(homography_dlt(src, h[:, :2] / h[:, 2:]), H, atol=1e-9)
    assert homography_dlt(np.zeros((4, 2)), np.zeros((4, 2))) is None  # degenerate


def test_order_corners_is_permutation_invariant(K):
    R, t = plug_rotation(25.0, -18.0), np.array([20.0, 10.0, 700.0])
    x = project(X, K, R, t)
    for perm in ([3, 1, 0, 2], [1, 2, 3, 0], [2, 0, 3, 1]):
        np.testing.assert_allclose(order_corners(x[perm]), x)


def test_detect_corners_of_a_drawn_quadrilateral():
    quad = np.array([[40.3, 20.6], [55.8, 22.1], [47.2, 141.4], [31.7, 139.9]])  # (−x,−y), (+x,−y), (+x,+y), (−x,+y)
    # Rasterise by pixel centres (the renderer's rule): inside all four edges of the convex quad.
    yy, xx = np.mgrid[0:170, 0:100].astype(np.float64)
    inside = np.ones((170, 100), bool)
    for a, b in zip(quad, np.roll(quad, -1, axis=0), strict=True):
        inside &= (b[0] - a[0]) * (yy - a[1]) - (b[1] - a[1]) * (xx - a[0]) >= 0
    # A hard mask's boundary pixel centres lie half a pixel inside its edges on average.
    res = detect_beacon_corners(inside, offset=(100, 50), edge_offset_px=0.5)
    assert res.ok
    assert np.linalg.norm(res.corners - (quad + [100, 50]), axis=1).max() < 0.45
    shrunk = detect_beacon_corners(inside, offset=(100, 50), edge_offset_px=0.0)
    c = quad.mean(axis=0) + [100, 50]
    assert np.all(np.linalg.norm(shrunk.corners - c, axis=1) < np.linalg.norm(quad + [100, 50] - c, axis=1))


def test_rendered_beacon_corners(plug_scene, grey_background, K):
    for th, ph, z in ((10.0, 0.0, 600.0), (-25.0, 12.0, 800.0)):
        R, t = plug_rotation(th, ph), np.array([-20.0, 15.0, z])
        out = plug_scene.render(R, t, Light(), grey_background)
        x0, y0, x1, y1 = detector_box(out["mask"], 0.05, 4, out["mask"].shape)
        m = segment_beacon(out["rgb"][y0:y1, x0:x1], ExtractionParams())
        res = detect_beacon_corners(m, offset=(x0, y0))
        assert res.ok
        err = np.linalg.norm(res.corners - project(X, K, R, t), axis=1)
        assert err.max() < 1.5 and err.mean() < 1.0, err


def test_failure_statuses(K):
    assert detect_beacon_corners(np.zeros((20, 20), bool)).status == "no_beacon_pixels"
    disc = np.zeros((60, 60), np.uint8)
    cv2.circle(disc, (30, 30), 20, 1, -1)  # fills π/4 of its rectangle: not a quadrilateral
    assert detect_beacon_corners(disc > 0).status == "no_quadrilateral"
    tri = np.zeros((60, 60), np.uint8)
    cv2.fillPoly(tri, [np.array([[5, 5], [55, 5], [30, 55]], np.int32)], 1)
    assert detect_beacon_corners(tri > 0).status == "no_quadrilateral"
    for method in ("homography", "ippe", "epnp"):
        res = pose_from_corners(None, X, K, method)
        assert res.status == "no_corners" and not res.ok and np.isnan(res.theta_deg)
    collinear = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    assert pose_from_corners(collinear, X, K, "homography").status == "degenerate_homography"
    with pytest.raises(ValueError, match="method"):
        pose_from_corners(collinear, X, K, "dlt")
