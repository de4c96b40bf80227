"""The calibrated camera (hvnet.geometry.camera_model): OpenCV as the independent truth, every file format."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hvnet.geometry import euler_to_matrix, project
from hvnet.geometry.camera_model import Camera, load_camera

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
DISTS = {
    4: [-0.21, 0.05, 0.001, -0.0015],
    5: [-0.28, 0.11, 0.0012, -0.0008, -0.03],
    8: [0.4, -0.2, 0.001, 0.0005, 0.05, 0.7, -0.1, 0.08],
    12: [-0.2, 0.05, 0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.001, 0.0, -0.001, 0.0],
    14: [-0.2, 0.05, 0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.002, -0.001],
}


def _pose():
    return euler_to_matrix([20.0, -30.0, 15.0]), np.array([30.0, -20.0, 700.0])


def _grid(step=32):
    ys, xs = np.mgrid[0:480:step, 0:640:step]
    return np.c_[xs.ravel(), ys.ravel()].astype(np.float64)


@pytest.mark.parametrize("n", sorted(DISTS))
def test_project_and_undistort_agree_with_opencv(n):
    cam = Camera(K, DISTS[n], (480, 640))
    R, t = _pose()
    X = np.random.default_rng(0).uniform(-60, 60, (50, 3))
    uv_cv, _ = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K, np.asarray(DISTS[n]))
    np.testing.assert_allclose(cam.project(X, R, t), uv_cv.reshape(-1, 2), atol=1e-9)
    # undistort ∘ distort = identity on pinhole pixels, and the undistorted points are the pinhole projection
    np.testing.assert_allclose(cam.undistort_points(cam.project(X, R, t)), project(X, K, R, t), atol=1e-6)
    p = _grid()
    np.testing.assert_allclose(cam.distort_points(cam.undistort_points(p)), p, atol=1e-6)


def test_no_distortion_is_the_pinhole_camera_bit_for_bit():
    R, t = _pose()
    X = np.random.default_rng(1).uniform(-60, 60, (20, 3))
    for dist in ([], [0.0] * 5):
        cam = Camera(K, dist)
        assert not cam.has_distortion
        assert np.array_equal(cam.project(X, R, t), project(X, K, R, t))
        assert np.array_equal(cam.undistort_points(_grid()), _grid())
        img = np.random.default_rng(2).integers(0, 255, (48, 64, 3), dtype=np.uint8)
        assert cam.undistort_image(img) is img and cam.distort_image(img) is img
    assert np.array_equal(np.asarray(Camera(K, DISTS[5])), K)  # where only K is needed


def test_undistorted_covariances_follow_the_maps_jacobian():
    cam = Camera(K, DISTS[5])
    p = np.array([[600.0, 440.0], [320.0, 240.0]])
    S = np.array([[[4.0, 1.0], [1.0, 2.0]]] * 2)
    out = cam.undistort_covariances(p, S)
    # the Jacobian of the inverse map is the inverse of the distortion's (finite differences of distort_points)
    u, h = cam.undistort_points(p), 1e-3
    Jd = np.stack(
        [
            (cam.distort_points(u + [h, 0]) - cam.distort_points(u - [h, 0])) / (2 * h),
            (cam.distort_points(u + [0, h]) - cam.distort_points(u - [0, h])) / (2 * h),
        ],
        axis=-1,
    )
    Ju = np.linalg.inv(Jd)
    np.testing.assert_allclose(out, Ju @ S @ np.swapaxes(Ju, -1, -2), rtol=1e-3)


def test_image_maps_are_each_others_inverse():
    cam = Camera(K, DISTS[5])
    ys, xs = np.mgrid[0:480, 0:640]
    smooth = np.stack([xs * 255 / 640, ys * 255 / 480, (xs + ys) * 255 / 1120], -1).astype(np.uint8)
    back = cam.undistort_image(cam.distort_image(smooth))
    inner = (slice(120, 360), slice(160, 480))
    assert np.abs(back[inner].astype(int) - smooth[inner].astype(int)).max() <= 2


def test_refused_coefficient_counts():
    for n in (1, 3, 6, 7, 9, 13, 15):
        with pytest.raises(ValueError, match="4, 5, 8, 12 or 14"):
            Camera(K, [0.1] * n)


# ---------------------------------------------------------------------- files


def _check(cam, dist, size=(480, 640)):
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, np.asarray(dist, np.float64))
    assert cam.size == size


@pytest.mark.parametrize("ext", [".yaml", ".xml"])
@pytest.mark.parametrize("shape", [(1, 5), (5, 1)])
def test_opencv_file_storage(tmp_path, ext, shape):
    path = tmp_path / f"calib{ext}"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.asarray(DISTS[5]).reshape(shape))
    fs.write("avg_reprojection_error", 0.3)
    fs.release()
    _check(load_camera(path), DISTS[5])


@pytest.mark.parametrize("model,n", [("plumb_bob", 5), ("rational_polynomial", 8)])
def test_ros_camera_info_yaml(tmp_path, model, n):
    text = (
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\n"
        f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {json.dumps(K.ravel().tolist())}\n"
        f"distortion_model: {model}\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: {n}\n  data: {json.dumps(DISTS[n])}\n"
        "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
        f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {json.dumps(np.c_[K, np.zeros(3)].ravel().tolist())}\n"
    )
    (tmp_path / "ost.yaml").write_text(text)
    _check(load_camera(tmp_path / "ost.yaml"), DISTS[n])


def test_speedplus_and_bop_json(tmp_path):
    # SPEED+'s camera.json: fx / fy in metres beside the pixel cameraMatrix, Nu / Nv the image size
    speed = {
        "Nu": 640,
        "Nv": 480,
        "ppx": 5.86e-06,
        "ppy": 5.86e-06,
        "fx": 0.0176,
        "fy": 0.0176,
        "ccx": 960,
        "ccy": 600,
        "cameraMatrix": K.tolist(),
        "distCoeffs": DISTS[5],
    }
    (tmp_path / "camera.json").write_text(json.dumps(speed))
    _check(load_camera(tmp_path / "camera.json"), DISTS[5])
    bop = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 640, "height": 480, "depth_scale": 0.1}
    (tmp_path / "bop.json").write_text(json.dumps(bop))
    cam = load_camera(tmp_path / "bop.json")
    _check(cam, [])
    assert not cam.has_distortion


@pytest.mark.parametrize(
    "text,name,match",
    [
        (
            "distortion_model: equidistant\ncamera_matrix: {rows: 3, cols: 3, data: [1,0,0,0,1,0,0,0,1]}\n",
            "f.yaml",
            "equidistant",
        ),
        ("distortion_model: fisheye\nK: [1,0,0,0,1,0,0,0,1]\nD: [0.1, 0.0, 0.0, 0.0]\n", "f.yaml", "fisheye"),
        ('{"K": [1,0,0,0,1,0,0,0,1], "distortion_model": "kannala_brandt"}', "f.json", "kannala_brandt"),
        (
            "distortion_model: plumb_bob\ncamera_matrix: {rows: 3, cols: 3, data: [1,0,0,0,1,0,0,0,1]}\n"
            "distortion_coefficients: {rows: 1, cols: 4, data: [0.1, 0, 0, 0]}\n",
            "f.yaml",
            "plumb_bob has 5",
        ),
        ('{"K": [1,0,0,0,1,0,0,0,1], "distCoeffs": [0.1, 0.2, 0.3]}', "f.json", "4, 5, 8, 12 or 14"),
        ("a: [1, 2\n", "f.yaml", "not valid YAML"),
    ],
)
def test_refused_models_name_the_file_and_the_model(tmp_path, text, name, match):
    (tmp_path / name).write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        load_camera(tmp_path / name)
    assert str(tmp_path / name) in str(info.value)
