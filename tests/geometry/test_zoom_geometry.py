"""hvnet.geometry.zoom: the crop map, its camera and the way back are exact (analytic truth, OpenCV)."""

import cv2
import numpy as np
import pytest

from hvnet.geometry import project
from hvnet.geometry.zoom import (
    affine_points,
    box_from_mask,
    box_iou,
    box_to_frame,
    covariance_to_frame,
    crop_camera,
    invert_affine,
    jitter_box,
    projected_box,
    resize_affine,
    zoom_affine,
)

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def test_zoom_affine_maps_box_centre_and_side():
    box = [100.0, 50.0, 199.0, 109.0]  # 100 × 60 px
    A = zoom_affine(box, 128, padding=0.5)
    s = 128 / (100 * 1.5)
    assert A[0, 0] == pytest.approx(s) and A[1, 1] == pytest.approx(s) and A[0, 1] == 0 == A[1, 0]
    c = affine_points(A, [[149.5, 79.5]])[0]
    np.testing.assert_allclose(c, [63.5, 63.5], atol=1e-12)
    # the longer side × 1.5 spans the crop's 128 pixels (outer pixel edges)
    lo, hi = affine_points(A, [[99.5 - 25.0, 0]])[0][0], affine_points(A, [[199.5 + 25.0, 0]])[0][0]
    assert lo == pytest.approx(-0.5) and hi == pytest.approx(127.5)


def test_crop_camera_projects_like_the_warp():
    rng = np.random.default_rng(0)
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    t = np.array([30.0, -20.0, 800.0])
    X = rng.uniform(-60, 60, size=(50, 3))
    uv = project(X, K, R, t)
    A = zoom_affine(projected_box(X, K, R, t), 96, 0.3)
    K2 = crop_camera(K, A)
    np.testing.assert_allclose(project(X, K2, R, t), affine_points(A, uv), atol=1e-9)
    # and back: the inverse map returns the frame pixels
    np.testing.assert_allclose(affine_points(invert_affine(A), project(X, K2, R, t)), uv, atol=1e-9)


def test_warp_of_a_dot_lands_where_the_map_says():
    img = np.zeros((240, 320), np.uint8)
    img[100, 150] = 255
    A = zoom_affine([120, 80, 180, 130], 64, 0.5)
    crop = cv2.warpAffine(img, A, (64, 64), flags=cv2.INTER_LINEAR)
    ys, xs = np.nonzero(crop)
    w = crop[ys, xs].astype(float)
    centroid = np.array([(xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()])
    np.testing.assert_allclose(centroid, affine_points(A, [[150, 100]])[0], atol=0.05)


def test_covariance_to_frame_scales_by_inverse_square():
    A = zoom_affine([0, 0, 49, 49], 100, 0.0)  # s = 2
    cov = np.array([[[4.0, 1.0], [1.0, 2.0]]])
    np.testing.assert_allclose(covariance_to_frame(cov, A), cov / 4.0)


def test_box_helpers():
    m = np.zeros((20, 30), bool)
    m[5:9, 10:20] = True
    np.testing.assert_array_equal(box_from_mask(m), [10, 5, 19, 8])
    assert box_from_mask(np.zeros((4, 4), bool)) is None
    assert box_iou([0, 0, 9, 9], [0, 0, 9, 9]) == pytest.approx(1.0)
    assert box_iou([0, 0, 9, 9], [5, 0, 14, 9]) == pytest.approx(50 / 150)
    assert box_iou([0, 0, 1, 1], [5, 5, 6, 6]) == 0.0
    assert projected_box(np.array([[0, 0, -1000.0]]), K, np.eye(3), np.zeros(3)) is None


def test_jitter_box_ranges_and_determinism():
    box = np.array([100.0, 100.0, 199.0, 149.0])
    a = [jitter_box(box, np.random.default_rng(i), 0.25, 0.25) for i in range(200)]
    b = [jitter_box(box, np.random.default_rng(i), 0.25, 0.25) for i in range(200)]
    np.testing.assert_array_equal(a, b)
    a = np.array(a)
    c = (a[:, :2] + a[:, 2:]) / 2
    assert np.all(np.abs(c[:, 0] - 149.5) <= 25.0 + 1e-9) and np.all(np.abs(c[:, 1] - 124.5) <= 12.5 + 1e-9)
    w = a[:, 2] - a[:, 0] + 1
    assert w.min() >= 75 - 1e-9 and w.max() <= 125 + 1e-9 and w.max() - w.min() > 30
    np.testing.assert_array_equal(jitter_box(box, np.random.default_rng(0), 0.0, 0.0), box)


def test_resize_map_matches_cv2_and_box_round_trip():
    img = np.zeros((480, 640), np.float32)
    img[200:260, 300:420] = 1.0
    small = cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA)
    A = resize_affine((480, 640), (120, 160))
    box_small = box_from_mask(small > 0.5)
    np.testing.assert_array_equal(box_small, [75, 50, 104, 64])
    np.testing.assert_allclose(box_to_frame(box_small, A), [300, 200, 419, 259])


@pytest.mark.parametrize(
    "bad",
    [[0, 0, 1], [5, 0, 1, 4], [0, 0, np.nan, 3], "abcd"],
)
def test_bad_boxes_are_refused(bad):
    with pytest.raises(ValueError, match="box"):
        zoom_affine(bad, 64)


def test_bad_arguments():
    with pytest.raises(ValueError, match="size"):
        zoom_affine([0, 0, 9, 9], 0)
    with pytest.raises(ValueError, match="padding"):
        zoom_affine([0, 0, 9, 9], 32, -1)
    with pytest.raises(ValueError, match="scale, shift"):
        jitter_box([0, 0, 9, 9], np.random.default_rng(0), 1.5, 0.1)
    with pytest.raises(ValueError, match="scale \\+ translation"):
        crop_camera(K, np.array([[1.0, 0.2, 0], [0, 1.0, 0]]))
