"""PoseEstimator and the frame: the stored camera only for its own image size, huge frames shrunk
to the model's working resolution (K scaled exactly), a memory-bound size limit.

The model is tests/runtime/dot_model.py's hand-made ONNX graph (keypoints = centroids of coloured
dots), so the runtime runs end to end on an onnxruntime session without a trained network."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from dot_model import K0, R0, SIZE, T0, dot_image, scale_camera, write_dot_model

from hvnet.runtime import PoseEstimator
from hvnet.runtime.estimator import BYTES_PER_PIXEL, MAX_FRAME_SIDE
from hvnet.runtime.metadata import camera_image_size
from hvnet.runtime.scaling import FrameScale


def rotation_error_deg(R1, R2) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_dot_model(tmp_path_factory.mktemp("dots") / "dots.onnx")


@pytest.fixture(scope="module")
def est(model):
    return PoseEstimator(model, threads=1, min_mask_pixels=0)


def test_the_dot_model_recovers_its_pose(est):
    r = est.estimate(dot_image())
    assert r.status == "ok" and r.valid.all() and "network_size" not in r.extra
    assert rotation_error_deg(r.R, R0) < 2.0 and np.linalg.norm(r.t - T0) < 0.02 * T0[2]  # dots of a 96×128 image


# ----------------------------------------------------------------------------- item: the stored camera


def test_without_K_another_image_size_is_an_error_that_says_to_pass_K(est):
    assert est.camera_size == SIZE  # older file: inferred from input_size (whole-frame model, centred camera)
    big = cv2.resize(dot_image(), (4000, 3000), interpolation=cv2.INTER_NEAREST)
    with pytest.raises(ValueError, match=r"3000x4000.*96x128 images; pass this camera's K"):
        est.estimate(big)
    with pytest.raises(ValueError, match="pass this camera's K"):
        est.estimate(dot_image((90, 128)))
    assert est.estimate(big, scale_camera(K0, 4000 / 128)).status == "ok"  # with its K: fine


def test_stored_camera_size_recorded_inferred_or_unknown(tmp_path):
    recorded = PoseEstimator(write_dot_model(tmp_path / "rec.onnx", camera_size=[192, 256]), threads=1)
    assert recorded.camera_size == (192, 256)
    with pytest.raises(ValueError, match="for 192x256 images"):
        recorded.estimate(dot_image())
    # a crop-trained model (input 64×64, the camera's principal point far outside it): size unknown …
    crop = PoseEstimator(write_dot_model(tmp_path / "crop.onnx", input_size=[64, 64]), threads=1)
    assert crop.camera_size is None
    assert crop.estimate(dot_image()).status == "ok"
    # … but a frame that cannot hold the stored camera's principal point is still refused
    with pytest.raises(ValueError, match="principal point .* outside"):
        crop.estimate(dot_image((40, 48)))
    assert camera_image_size(dataclasses.replace(recorded.info, camera_K=None)) is None  # no camera, no size


# ----------------------------------------------------------------------------- item: a given K for another size


def test_a_given_K_whose_principal_point_is_off_the_frame_is_refused_naming_both_sizes(est, tmp_path):
    """A 96x128 frame with the K of a 480x640 camera (the frame resized, its K not): refused, not a wrong pose;
    in a batch every frame's K is checked; crops of a frame (check_principal_point=False) take such a K."""
    K_big = scale_camera(K0, 5.0)  # principal point (319.5, 239.5): the camera of 480x640 images
    with pytest.raises(ValueError, match=r"principal point \(319.5, 239.5\) lies outside this 96x128 image.*480x640"):
        est.estimate(dot_image(), K_big)
    with pytest.raises(ValueError, match="lies outside this 96x128 image"):
        est.estimate_batch([dot_image(), dot_image()], [K0, K_big])
    edge = K0.copy()
    edge[0, 2] = 127.5  # the pixel edge of a 128-wide image (the 256-wide camera's centre): off its pixels
    with pytest.raises(ValueError, match="outside"):
        est.camera(edge, SIZE)
    assert est.estimate(dot_image(), K0).status == "ok" and est.camera_size == SIZE  # the stored camera: as before
    # a crop 300 px right of a frame's principal point: its K has cx = -236.5, the pose is the frame's
    K_crop, t = K0.copy(), T0 + np.array([300.0 * T0[2] / K0[0, 0], 0.0, 0.0])
    K_crop[0, 2] -= 300.0
    crop = dot_image(K=K_crop, t=t)
    with pytest.raises(ValueError, match=r"principal point \(-236.5, 47.5\) lies outside"):
        est.estimate(crop, K_crop)
    crops = PoseEstimator(est.path, threads=1, min_mask_pixels=0, check_principal_point=False)
    r = crops.estimate(crop, K_crop)
    assert r.status == "ok" and rotation_error_deg(r.R, R0) < 2.0 and np.linalg.norm(r.t - t) < 0.02 * t[2]
    with pytest.raises(ValueError, match="check_principal_point"):
        PoseEstimator(est.path, threads=1, check_principal_point="no")


def test_a_too_small_image_says_so_before_any_camera_check(est, tmp_path):
    for K in (None, K0):
        with pytest.raises(ValueError, match=r"image size 1x1 is smaller than the model's minimum \(16 px"):
            est.estimate(np.zeros((1, 1, 3), np.uint8), K)


# ----------------------------------------------------------------------------- item: huge frames


def test_frame_scale_keeps_pixel_centres():
    s = FrameScale((300, 400), (96, 128))
    assert (s.sx, s.sy) == (400 / 128, 300 / 96)
    np.testing.assert_allclose(s.points_to_frame([[-0.5, -0.5], [127.5, 95.5]]), [[-0.5, -0.5], [399.5, 299.5]])
    K = scale_camera(K0, 3.125)
    np.testing.assert_allclose(s.camera_to_network(K), K0, atol=1e-12)
    np.testing.assert_allclose(s.covariances_to_frame(np.eye(2)[None]), [np.diag([s.sx**2, s.sy**2])])
    with pytest.raises(ValueError, match="network"):
        FrameScale((300, 400), (0, 128))


@pytest.mark.parametrize("k", [4, 31.25])
def test_an_upscaled_frame_with_its_camera_gives_the_original_pose(est, k):
    """×k nearest-neighbour upscaling (k = 31.25: 4000×3000) shrunk back by INTER_AREA is the
    original frame, so the network sees the same pixels: the same pose, keypoints (x + 0.5)·k − 0.5."""
    img = dot_image()
    small = est.estimate(img, K0)
    h, w = round(SIZE[0] * k), round(SIZE[1] * k)
    if k == int(k):
        big = cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)
    else:  # 4000×3000: the dots drawn at that size with the scaled camera
        big = dot_image((h, w), scale_camera(K0, k), radius=int(3 * k))
    got = est.estimate(big, scale_camera(K0, k))
    assert got.status == "ok" and got.extra["network_size"] == list(SIZE)
    if k == int(k):
        np.testing.assert_allclose(got.R, small.R, atol=1e-9)
        np.testing.assert_allclose(got.t, small.t, atol=1e-6)
        np.testing.assert_allclose(got.keypoints, (small.keypoints + 0.5) * k - 0.5, atol=1e-6)
        np.testing.assert_allclose(got.covariances, small.covariances * k * k)
        assert got.reprojection_error == pytest.approx(small.reprojection_error * k, rel=1e-6)
    else:  # the dots' centres were rounded to whole pixels in the small frame, not in this one
        assert rotation_error_deg(got.R, R0) < 2.0 and np.linalg.norm(got.t - T0) < 0.02 * T0[2]
        assert np.abs(got.keypoints - ((small.keypoints + 0.5) * k - 0.5)).max() < 1.0 * k


def test_a_zoomed_camera_at_the_training_size_is_shrunk_too(est):
    """The working resolution is the training camera's focal length: a frame of the training size
    seen through a 2× focal length runs at half size (never enlarged for a shorter one)."""
    K2 = K0.copy()
    K2[:2, :2] *= 2
    img = dot_image(SIZE, K2, radius=6)
    r = est.estimate(img, K2)
    assert r.status == "ok" and r.extra["network_size"] == [48, 64]
    assert rotation_error_deg(r.R, R0) < 2.0 and np.linalg.norm(r.t - T0) < 0.02 * T0[2]
    for f in (0.5, 1.2):  # a shorter focal length, or one within the training's scale augmentation
        Kf = K0.copy()
        Kf[:2, :2] *= f
        assert "network_size" not in est.estimate(dot_image(SIZE, Kf), Kf).extra, f
    off = PoseEstimator(est.path, threads=1, min_mask_pixels=0, downscale=False)
    assert "network_size" not in off.estimate(img, K2).extra


def test_the_frame_size_limit_comes_from_memory(model, est):
    assert est.max_network_pixels == int(est.memory_limit_mb * 2**20 // BYTES_PER_PIXEL)
    small = PoseEstimator(model, threads=1, memory_limit_mb=2.0)  # 1398 network pixels at 1500 B/px
    with pytest.raises(ValueError, match=r"96x128 frame \(at full size.*over memory_limit_mb = 2"):
        small.estimate(dot_image(), K0)
    # the same frame 30× larger with its camera is shrunk to the working resolution: over the limit too,
    big_K = scale_camera(K0, 30)
    with pytest.raises(ValueError, match=r"2880x3840 frame \(shrunk to 96x128"):
        small.estimate(np.zeros((2880, 3840, 3), np.uint8), big_K)
    # … and without shrinking a huge frame is refused before the network runs
    off = PoseEstimator(model, threads=1, downscale=False)
    with pytest.raises(ValueError, match="memory_limit_mb"):
        off.estimate(np.zeros((3000, 4000, 3), np.uint8), scale_camera(K0, 31.25))
    with pytest.raises(ValueError, match=f"each side 16…{MAX_FRAME_SIDE} px"):
        est.check_image(np.zeros((16, MAX_FRAME_SIDE + 1, 3), np.uint8))
    with pytest.raises(ValueError, match="memory_limit_mb"):
        PoseEstimator(model, threads=1, memory_limit_mb=0)


def test_a_static_graph_takes_its_size_or_a_larger_frame_of_its_aspect(tmp_path):
    est = PoseEstimator(write_dot_model(tmp_path / "static.onnx", static=True), threads=1, min_mask_pixels=0)
    assert est.estimate(dot_image(), K0).status == "ok"
    big = cv2.resize(dot_image(), (256, 192), interpolation=cv2.INTER_NEAREST)
    got = est.estimate(big, scale_camera(K0, 2))
    assert got.status == "ok" and got.extra["network_size"] == list(SIZE)
    with pytest.raises(ValueError, match="exported for 96x128 only"):
        est.estimate(dot_image((96, 160)), K0)
    with pytest.raises(ValueError, match="exported for 96x128 only"):
        PoseEstimator(est.path, threads=1, downscale=False).estimate(big, scale_camera(K0, 2))


# ----------------------------------------------------------------------------- item: the post-processing settings


def test_configure_takes_a_pnp_variant_or_spec_and_the_shared_mask_rule(model):
    from hvnet.pose import MIN_MASK_PIXELS, PNP_VARIANTS, PnPSpec
    from hvnet.runtime.cli import _parser

    e = PoseEstimator(model, threads=1)
    assert e.pnp_spec == PNP_VARIANTS["weighted"] and e.min_mask_pixels == MIN_MASK_PIXELS
    assert e.mask_threshold == 0.5
    for name, spec in PNP_VARIANTS.items():
        if spec.uses_mask:  # a whole-frame file carries no surface points to fit to its mask (checked first)
            with pytest.raises(ValueError, match=rf"^pnp: '{name}' fits the pose to the network's mask.* dots\.onnx"):
                e.configure(pnp=name)
            continue
        if spec.calibrated:  # the dots' file has no keypoint_sigma_px to weigh by
            with pytest.raises(
                ValueError,
                match=rf"^pnp: '{name}' weighs keypoints .* dots\.onnx \(metadata keypoint_sigma_px\) "
                r"lacks",
            ):
                e.configure(pnp=name)
            continue
        e.configure(pnp=name)
        assert e.pnp_spec == spec
    e.configure(pnp=PnPSpec(method="sqpnp", refine=True))
    assert e.pnp_spec == PnPSpec(method="sqpnp", refine=True)
    e.configure(weighted=False)  # the former keyword options replace the variant's fields
    assert e.pnp_spec == PNP_VARIANTS["epnp"]
    e.configure(pnp="epnp", ransac=True, refine=True, ransac_threshold_px=4.0)
    assert e.pnp_spec == PnPSpec(ransac=True, refine=True, ransac_threshold_px=4.0)
    with pytest.raises(ValueError, match="unknown variant"):
        e.configure(pnp="dlt")
    assert e.estimate(dot_image()).status == "ok"
    e.configure(voting={"mask_threshold": 1.0})  # the dots' mask is 1: nothing above the threshold
    r = e.estimate(dot_image())
    assert e.mask_threshold == 1.0 and r.status == "no_object" and r.mask_pixels == 0
    pnp = next(a for a in _parser()._actions if a.dest == "pnp")
    assert pnp.choices == sorted(PNP_VARIANTS) and pnp.default is None  # None: the file's own (metadata pnp)
