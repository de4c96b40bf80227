"""A real LM-O frame through a lens: ``hvnet infer --camera`` with the lens's coefficients gives the pose of
the undistorted frame, in both ``--undistort`` modes; without them it does not.

The frame is LM-O's (scene 2) with the dot model's keypoints painted at their projections under an object's
ground-truth pose (tests/runtime/dot_model.py: a hand-made ONNX file whose keypoints are the dots' centroids);
the lens is applied with ``cv2.remap`` on a map built here from ``cv2.undistortPoints`` (not hvnet's)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from dot_model import CODES, KEYPOINTS_3D, write_dot_model

from hvnet.geometry import project
from hvnet.geometry.camera_model import Camera
from hvnet.runtime import PoseEstimator
from hvnet.runtime.cli import main


#: A wide-angle lens's barrel distortion, k1 k2 p1 p2 k3 (about 10 px at the frame's corners).
def rotation_angle_deg(Ra, Rb) -> float:
    c = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


DIST = np.array([-0.3, 0.12, 0.0015, -0.001, -0.02])


def _lens(rgb, K, dist):
    """The frame this lens takes of the pinhole frame ``rgb`` (each output pixel samples ``rgb`` where the
    pinhole camera sees the ray the lens puts there)."""
    h, w = rgb.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w]
    grid = np.c_[xs.ravel(), ys.ravel()].astype(np.float64).reshape(-1, 1, 2)
    src = cv2.undistortPoints(grid, K, dist, P=K).reshape(h, w, 2).astype(np.float32)
    return cv2.remap(rgb, src[..., 0], src[..., 1], cv2.INTER_LINEAR, borderValue=0)


@pytest.fixture(scope="module")
def scene(lmo_root, tmp_path_factory):
    d = tmp_path_factory.mktemp("lens")
    sdir = lmo_root / "test/000002"
    cam = json.loads((sdir / "scene_camera.json").read_text())
    gt = json.loads((sdir / "scene_gt.json").read_text())
    im_id = int(sorted(gt, key=int)[0])
    K = np.asarray(cam[str(im_id)]["cam_K"], np.float64).reshape(3, 3)
    rgb = cv2.cvtColor(cv2.imread(str(sdir / "rgb" / f"{im_id:06d}.png")), cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    # the object nearer the frame's corner than any LM-O object sits, so that the lens matters
    R = np.asarray(gt[str(im_id)][0]["cam_R_m2c"], np.float64).reshape(3, 3)
    t = np.array([-230.0, -150.0, 800.0])
    for k, p in enumerate(project(KEYPOINTS_3D, K, R, t)):  # the dots on the real frame
        cv2.circle(rgb, (int(round(p[0])), int(round(p[1]))), 6, (int(CODES[k]), 255, 90), -1)
    cv2.imwrite(str(d / "pinhole.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "lens.png"), cv2.cvtColor(_lens(rgb, K, DIST), cv2.COLOR_RGB2BGR))
    (d / "K.json").write_text(json.dumps({"K": K.tolist()}))
    ros = (
        f"image_width: {w}\nimage_height: {h}\ncamera_name: lmo\n"
        f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {json.dumps(K.ravel().tolist())}\n"
        "distortion_model: plumb_bob\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {json.dumps(DIST.tolist())}\n"
    )
    (d / "camera_info.yaml").write_text(ros)
    model = write_dot_model(d / "dots.onnx", camera_K=K, input_size=[h, w], camera_size=[h, w])
    return {"dir": d, "model": model, "K": K, "R": R, "t": t}


def _infer(capsys, scene, image, camera, *more):
    d = scene["dir"]
    code = main(["--model", scene["model"], "--image", str(d / image), "--camera", str(d / camera), *more])
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    return np.asarray(out["R_m2c"]), np.asarray(out["t_m2c"]), out


def test_a_distorted_lmo_frame_through_its_camera_gives_the_undistorted_frames_pose(scene, capsys):
    R0, t0, _ = _infer(capsys, scene, "pinhole.png", "K.json")
    assert rotation_angle_deg(R0, scene["R"]) < 1.0  # the dots give the pose they were drawn with
    errors = {}
    for mode in ("keypoints", "frame"):
        R, t, out = _infer(capsys, scene, "lens.png", "camera_info.yaml", "--undistort", mode)
        errors[mode] = (rotation_angle_deg(R, R0), float(np.linalg.norm(t - t0)))
        assert errors[mode][0] < 0.3 and errors[mode][1] < 0.005 * np.linalg.norm(t0), (mode, errors)
        assert out["dist_coeffs"] == DIST.tolist()
    # the keypoints are reported in the given (distorted) frame's pixels in both modes
    R_k, t_k, out_k = _infer(capsys, scene, "lens.png", "camera_info.yaml")
    _, _, out_f = _infer(capsys, scene, "lens.png", "camera_info.yaml", "--undistort", "frame")
    np.testing.assert_allclose(out_k["keypoints"], out_f["keypoints"], atol=0.5)
    # the lens ignored: a pose off by more than the tolerance above (the test sees the distortion)
    R_x, t_x, _ = _infer(capsys, scene, "lens.png", "K.json")
    assert rotation_angle_deg(R_x, R0) > 1.0 or np.linalg.norm(t_x - t0) > 0.02 * np.linalg.norm(t0)


def test_a_camera_without_distortion_gives_the_same_results_bit_for_bit(scene):
    est = PoseEstimator(scene["model"])
    rgb = cv2.cvtColor(cv2.imread(str(scene["dir"] / "pinhole.png")), cv2.COLOR_BGR2RGB)
    a = est.estimate(rgb, scene["K"])
    for cam in (Camera(scene["K"]), Camera(scene["K"], np.zeros(5), rgb.shape[:2])):
        b = est.estimate(rgb, cam)
        assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t) and np.array_equal(a.keypoints, b.keypoints)
        assert np.array_equal(a.pose_covariance, b.pose_covariance)


def test_a_camera_for_another_image_size_is_refused(scene, tmp_path):
    est = PoseEstimator(scene["model"])
    rgb = cv2.cvtColor(cv2.imread(str(scene["dir"] / "pinhole.png")), cv2.COLOR_BGR2RGB)
    with pytest.raises(ValueError, match="calibrated for 240x320"):
        est.estimate(rgb, Camera(scene["K"], DIST, (240, 320)))
    with pytest.raises(ValueError, match="undistort"):
        PoseEstimator(scene["model"], undistort="fisheye")
