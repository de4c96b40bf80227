"""PoseEstimator with a zoom-in file: the whole frame → localiser → crop → keypoints back in the
frame → PnP with the frame's K, exactly; tracking; the metadata of zoom-in files.

The models are tests/runtime/zoom_dot_model.py's hand-made ONNX graphs (no training, no torch);
the exactness checks replace pass 2 by the projected ground truth in crop pixels."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from dot_model import KEYPOINTS_3D, write_dot_model
from zoom_dot_model import CROP, FRAME, K_FRAME, LOC_SIZE, PADDING, R1, T1, write_zoom_dot_model, zoom_frame

from hvnet.geometry import euler_to_matrix, project
from hvnet.geometry.rotations import rot_z
from hvnet.geometry.zoom import (
    affine_points,
    box_from_mask,
    crop_camera,
    derotation_deg,
    projected_box,
    zoom_affine,
)
from hvnet.runtime import PoseEstimator, Tracker, parse_metadata
from hvnet.runtime.estimator import DUMMY_SIDE
from hvnet.runtime.metadata import FORMAT_VERSION, camera_image_size, encode_metadata


def rotation_error_deg(R1_, R2_) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R1_.T @ R2_) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("zoom")
    return {
        "hvnet": write_zoom_dot_model(d / "zoom.onnx"),
        "pvnet": write_zoom_dot_model(d / "zoom_pvnet.onnx", variant="pvnet"),
        "float": write_zoom_dot_model(d / "zoom_float.onnx", input_format="float32"),
        "whole": write_dot_model(d / "whole.onnx"),
    }


@pytest.fixture(scope="module")
def est(models):
    return PoseEstimator(models["hvnet"], threads=1)


class GroundTruth(PoseEstimator):
    """Pass 2 replaced by the truth: the keypoints are the ground-truth keypoints projected with
    the crop's camera (the frame's projection through the crop map A the estimator made; ``crop_camera(K, A)``
    for an unrolled crop), with a known anisotropic covariance; pass 1 is the file's own localiser."""

    COV = np.diag([0.5, 2.0])

    def __init__(self, path, R, t, K, **settings):
        super().__init__(path, threads=1, **settings)
        self.truth = (R, t, K)
        self.affines, self.thetas = [], []
        self.fail_turned = False  # True: no valid keypoint on a turned crop
        self.gain = None  # set: the keypoints are those of a camera rolled by gain × the crop's residual roll

    def crop(self, image_rgb, box, K=None, theta_deg=0.0):
        crop, A = super().crop(image_rgb, box, K, theta_deg)
        self.affines.append(A)
        self.thetas.append(theta_deg)
        return crop, A

    def predict_batch(self, images):  # the pipeline's network call: one result per crop, crops in order
        n = len(images)
        return [self._one(img, A, th) for img, A, th in zip(images, self.affines[-n:], self.thetas[-n:], strict=True)]

    def _one(self, image_rgb, A, theta):
        R, t, K_frame = self.truth
        assert image_rgb.shape == (CROP, CROP, 3)
        if self.gain is not None:  # a roll error proportional to how far the crop is from upright
            residual = (theta - derotation_deg(R, [1.0, 0.0, 0.0]) + 180.0) % 360.0 - 180.0
            Rz = rot_z(self.gain * residual)
            R, t = Rz @ R, Rz @ t
        if theta == 0.0 and self.gain is None:
            kp = project(self.info.keypoints_3d, crop_camera(K_frame, A), R, t)
        else:
            kp = affine_points(A, project(self.info.keypoints_3d, K_frame, R, t))
        n = len(kp)
        return {
            "keypoints": kp,
            "confidence": np.ones(n),
            "covariance": np.tile(self.COV, (n, 1, 1)),
            "valid": np.full(n, not (self.fail_turned and theta != 0.0)),
            "mask": np.ones((CROP, CROP), np.float32),
            "timings": {"preprocess": 0.0, "network": 0.0, "voting": 0.0},
        }


# ----------------------------------------------------------------------------- the pipeline, exactly


@pytest.mark.parametrize("pnp", ["epnp", "weighted"])
def test_crop_keypoints_map_back_to_the_exact_frame_pose(models, pnp):
    """Keypoints exact in crop pixels → the exact pose in the frame, box localised or given (a box
    reaching outside the frame too), with the frame's own K (another camera than the stored one)."""
    R, t = euler_to_matrix([25.0, -15.0, 40.0]), np.array([-40.0, 25.0, 1100.0])
    K = K_FRAME.copy()
    K[0, 0], K[1, 1], K[0, 2] = 480.0, 470.0, 120.0
    frame = zoom_frame(R, t, K=K)
    est = GroundTruth(models["hvnet"], R, t, K)
    est.configure(pnp=pnp)
    kp_true = project(KEYPOINTS_3D, K, R, t)
    for box in (None, [-30.0, -20.0, 60.0, 40.0], [100.0, 60.0, 170.0, 130.0]):
        r = est.estimate(frame, K, box=box)
        assert r.status == "ok" and r.box_source == ("localizer" if box is None else "given")
        np.testing.assert_allclose(r.keypoints, kp_true, atol=1e-9)
        s = est.affines[-1][0, 0]
        assert r.extra["crop_scale"] == pytest.approx(s)
        np.testing.assert_allclose(r.covariances, np.tile(GroundTruth.COV / s**2, (9, 1, 1)), rtol=1e-12)
        np.testing.assert_allclose(r.R, R, atol=1e-7)
        np.testing.assert_allclose(r.t, t, atol=1e-4)
        assert r.reprojection_error < 1e-6
    # the localised box is the object's box (the localiser sees the frame at a quarter of its size)
    loc = est.localize(frame)
    truth = box_from_mask(frame.any(axis=2))
    assert np.max(np.abs(loc.box - truth)) <= 4.0 and loc.pixels > 10


def test_roll_normalised_files_run_a_second_pass_on_the_turned_crop(models, tmp_path):
    """zoom.roll_axis in the metadata: the first pass's pose turns the second crop so that the axis points up
    (derotation_deg), its keypoints come back exactly, and the turn settles there (the turned pass's pose asks for
    the same turn); a given rotation turns the first crop (a 10° error costs one more pass, tracking by the last
    exact pose none); roll_passes bounds the turned passes."""
    axis = [1.0, 0.0, 0.0]
    path = write_zoom_dot_model(tmp_path / "roll.onnx", zoom={"size": CROP, "padding": PADDING, "roll_axis": axis})
    R, t = euler_to_matrix([20.0, -10.0, 130.0]), np.array([-30.0, 20.0, 1000.0])
    frame = zoom_frame(R, t)
    est = GroundTruth(path, R, t, K_FRAME)
    assert est.info.zoom.roll_axis == (1.0, 0.0, 0.0)
    r = est.estimate(frame, K_FRAME)
    want = derotation_deg(R, axis)
    assert abs(want) > 90.0  # the plain crop is far from the canonical roll
    assert est.thetas == [0.0, pytest.approx(want, abs=1e-6)] and r.extra["roll_deg"] == pytest.approx(want)
    assert r.extra["roll_passes"] == 2
    np.testing.assert_allclose(r.keypoints, project(KEYPOINTS_3D, K_FRAME, R, t), atol=1e-8)
    np.testing.assert_allclose(r.R, R, atol=1e-7)
    assert r.extra["crop_scale"] == pytest.approx(est.affines[0][0, 0], rel=0.02)
    # a given rotation 10° off: the first crop turned by it, then by its exact pose (settled there)
    est.thetas.clear()
    R_prior = euler_to_matrix([20.0, -10.0, 120.0])
    r = est.estimate(frame, K_FRAME, rotation=R_prior)
    prior = derotation_deg(R_prior, axis)
    assert abs((prior - want + 180.0) % 360.0 - 180.0) > 5.0
    assert est.thetas == [pytest.approx(prior), pytest.approx(want, abs=1e-6)] and r.status == "ok"
    assert r.extra["roll_passes"] == 2 and r.extra["roll_deg"] == pytest.approx(want, abs=1e-6)
    np.testing.assert_allclose(r.R, R, atol=1e-7)
    # the exact rotation settles at once: one pass
    est.thetas.clear()
    r = est.estimate(frame, K_FRAME, rotation=R)
    assert est.thetas == [pytest.approx(want, abs=1e-6)] and r.extra["roll_passes"] == 1
    # tracking: the first frame localises and runs two passes, a tracked one runs one, turned by the last pose
    # (exact here, so settled at once)
    est.thetas.clear()
    first, second = est.track(frame, K_FRAME), est.track(frame, K_FRAME)
    assert first.box_source == "localizer" and second.tracked
    assert est.thetas == [0.0, pytest.approx(want, abs=1e-6), pytest.approx(want, abs=1e-6)]
    # the real dot graph (rotation-blind) through the same two passes
    real = PoseEstimator(path, threads=1).estimate(frame)
    assert real.status == "ok" and rotation_error_deg(real.R, R) < 2.0 and "roll_deg" in real.extra
    # a turned crop without a pose keeps the first pass's (the times of both count)
    est.thetas.clear()
    est.fail_turned = True
    r = est.estimate(frame, K_FRAME)
    assert est.thetas == [0.0, pytest.approx(want, abs=1e-6)] and r.status == "ok" and r.extra["roll_deg"] == 0.0
    np.testing.assert_allclose(r.R, R, atol=1e-7)
    est.fail_turned = False
    # files without roll normalisation ignore a rotation; whole-frame files refuse one
    plain = GroundTruth(models["hvnet"], R, t, K_FRAME)
    plain.estimate(frame, K_FRAME, rotation=R_prior)
    assert plain.thetas == [0.0]
    with pytest.raises(ValueError, match="rotation: .*whole-frame model"):
        PoseEstimator(models["whole"], threads=1).estimate(np.zeros((96, 128, 3), np.uint8), rotation=R)
    with pytest.raises(ValueError, match="rotation"):
        est.estimate(frame, K_FRAME, rotation=np.ones((3, 3)))


def test_turned_passes_repeat_until_the_roll_settles_or_roll_passes_is_reached(tmp_path):
    """A pass 2 whose roll error is half its crop's residual roll: every turned pass halves the next crop's
    residual; roll_passes bounds them (extra["roll_passes"] counts every pass), and an unbounded run stops once
    a pose asks for a turn within ROLL_SETTLED_DEG of its crop's."""
    from hvnet.geometry.zoom import ROLL_PASSES, ROLL_SETTLED_DEG, roll_settled

    axis = [1.0, 0.0, 0.0]
    path = write_zoom_dot_model(tmp_path / "roll.onnx", zoom={"size": CROP, "padding": PADDING, "roll_axis": axis})
    R, t = euler_to_matrix([20.0, -10.0, 130.0]), np.array([-30.0, 20.0, 1000.0])
    frame = zoom_frame(R, t)
    want = derotation_deg(R, axis)
    errors = {}
    for passes in (1, 2, ROLL_PASSES, 30):
        est = GroundTruth(path, R, t, K_FRAME, roll_passes=passes)
        est.gain = 0.5
        r = est.estimate(frame, K_FRAME)
        res = [abs((th - want + 180.0) % 360.0 - 180.0) for th in est.thetas]
        assert r.status == "ok" and r.extra["roll_passes"] == len(est.thetas)
        assert r.extra["roll_deg"] == pytest.approx(est.thetas[-1])
        for a, b in zip(res, res[1:], strict=False):
            assert b == pytest.approx(a / 2.0, rel=1e-3)  # each turned crop half as far from upright
        if passes < 30:
            assert len(est.thetas) == passes + 1
        else:  # stopped by the settle rule, not the bound: the last pose asks for (almost) its crop's turn
            assert len(est.thetas) < 31
            assert roll_settled(est.thetas[-1], derotation_deg(r.R, axis))
            assert not roll_settled(est.thetas[-2], est.thetas[-1])
        errors[passes] = rotation_error_deg(r.R, R)
    assert errors[1] > errors[2] > errors[ROLL_PASSES] > errors[30]
    assert errors[30] <= ROLL_SETTLED_DEG
    with pytest.raises(ValueError, match="roll_passes"):
        PoseEstimator(path, threads=1, roll_passes=0)


def test_the_crop_is_trainings_crop(est):
    """The runtime's crop is hvnet.data.samples.augment.warp_image with zoom_affine (what training feeds
    the network), black outside the frame."""
    from hvnet.data.samples.augment import warp_image

    frame = zoom_frame()
    for box in ([110.0, 70.0, 160.0, 112.0], [-40.0, -10.0, 30.0, 50.0]):
        crop, A = est.crop(frame, box)
        np.testing.assert_array_equal(A, zoom_affine(box, CROP, PADDING))
        np.testing.assert_array_equal(crop, warp_image(frame, A, (CROP, CROP)))
    assert crop.shape == (CROP, CROP, 3) and not crop[:10, :10].any()


@pytest.mark.parametrize("key", ["hvnet", "pvnet", "float"])
def test_zoom_files_end_to_end(models, key):
    """A real session: localise → crop → the dot graph (or its vectors + numpy RANSAC) → pose."""
    est = PoseEstimator(models[key], threads=1)
    assert est.info.is_zoom and est.info.zoom.size == CROP and est.info.localizer.input_size == LOC_SIZE
    r = est.estimate(zoom_frame())
    assert r.status == "ok" and r.box_source == "localizer" and not r.tracked
    assert rotation_error_deg(r.R, R1) < 2.0 and np.linalg.norm(r.t - T1) < 0.01 * T1[2]
    assert set(r.timings) == {"localize", "crop", "preprocess", "network", "voting", "pnp", "total"}
    if key == "pvnet":
        assert r.timings["voting"] > 0
    d = json.loads(json.dumps(r.to_dict()))
    assert d["box_source"] == "localizer" and len(d["box"]) == 4


def test_no_object_in_the_frame(est):
    black = np.zeros((*FRAME, 3), np.uint8)
    assert est.localize(black) is None
    r = est.estimate(black)
    assert r.status == "no_object" and r.box is None and r.R is None and "localiser" in r.message
    assert r.keypoints.shape == (0, 2) and r.covariances.shape == (0, 2, 2)
    d = json.loads(json.dumps(r.to_dict()))  # strict JSON: no NaN
    assert d["keypoints"] == [] and d["box"] is None and d["box_source"] == "localizer"
    assert r.timings["network"] == 0.0 and r.timings["total"] >= r.timings["localize"] > 0


def test_dummy_inputs_and_the_fixed_network_memory(est, models, tmp_path, capfd):
    # the pass that does not use an input feeds it an empty batch …
    empty = (0, 3, DUMMY_SIDE, DUMMY_SIDE)
    assert est.dummy_shapes == {"frame": empty, "image": empty}
    # … or, where the graph refuses one (probed quietly when the file is opened), one 2×2 image
    capfd.readouterr()
    strict = PoseEstimator(write_zoom_dot_model(tmp_path / "strict.onnx", empty_batch=False), threads=1)
    assert strict.dummy_shapes == {"frame": (1, 3, DUMMY_SIDE, DUMMY_SIDE), "image": (1, 3, DUMMY_SIDE, DUMMY_SIDE)}
    assert capfd.readouterr().err == ""
    a, b = strict.estimate(zoom_frame()), est.estimate(zoom_frame())
    assert a.status == b.status == "ok"
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    assert PoseEstimator(models["whole"], threads=1).dummy_shapes == {}
    # a huge frame costs the network nothing more: crop and localiser input are fixed …
    big = np.zeros((3000, 4000, 3), np.uint8)
    big[1000:1400, 1500:2100] = 30
    assert est.localize(big) is not None
    # … so the memory limit is checked once, on those pixels
    with pytest.raises(ValueError, match=r"memory_limit_mb: .*64x64 crop \+ 48x64 localiser input"):
        PoseEstimator(models["hvnet"], threads=1, memory_limit_mb=1)


def test_whole_frame_models_take_no_box(models):
    est = PoseEstimator(models["whole"], threads=1)
    assert not est.info.is_zoom
    from dot_model import dot_image

    with pytest.raises(ValueError, match="box: .*whole-frame model"):
        est.estimate(dot_image(), box=[0, 0, 10, 10])
    for call in (lambda: est.localize(dot_image()), lambda: est.crop(dot_image(), [0, 0, 10, 10])):
        with pytest.raises(ValueError, match="whole-frame model"):
            call()
    r = est.track(dot_image())  # plain estimate
    assert r.status == "ok" and r.box is None and r.box_source is None and not r.tracked
    assert "box" not in r.to_dict()  # the whole-frame JSON is unchanged


def test_bad_boxes_and_settings(est):
    frame = zoom_frame()
    for box, match in (([1, 2, 3], "box"), ([10, 10, 5, 20], "x0 <= x1"), ([0, 0, np.nan, 4], "finite")):
        with pytest.raises(ValueError, match=match):
            est.estimate(frame, box=box)
    with pytest.raises(ValueError, match="localizer_threshold"):
        est.configure(localizer_threshold=1.5)
    with pytest.raises(ValueError, match="localizer_min_pixels"):
        est.configure(localizer_min_pixels=0)
    est.configure(localizer_min_pixels=10_000)  # larger than the object: nothing is found
    assert est.estimate(frame).status == "no_object"
    est.configure()
    assert est.estimate(frame).status == "ok"
    with pytest.raises(ValueError, match="pass this camera's K"):
        est.estimate(np.zeros((100, 120, 3), np.uint8))


# ----------------------------------------------------------------------------- tracking


def test_tracking_uses_the_last_pose_and_relocalises_when_lost(models):
    # each frame's own pose: the object turns 20 degrees between frames, more than the pose filter's walk
    # (its own test: tests/runtime/test_tracking_filter.py)
    est = PoseEstimator(models["hvnet"], threads=1, track_filter=False)
    R2, t2 = euler_to_matrix([3.0, -4.0, 20.0]), T1 + np.array([8.0, 5.0, 20.0])
    black = np.zeros((*FRAME, 3), np.uint8)
    frames = [zoom_frame(), zoom_frame(R2, t2), black, zoom_frame(R2, t2), zoom_frame()]
    res = [est.track(f) for f in frames]
    assert [r.box_source for r in res] == ["localizer", "track", "track", "localizer", "track"]
    assert [r.status for r in res] == ["ok", "ok", "no_object", "ok", "ok"]
    assert [r.tracked for r in res] == [False, True, True, False, True]
    # the tracked box is the previous pose's projected model box (the file's track points)
    np.testing.assert_allclose(res[1].box, projected_box(KEYPOINTS_3D, K_FRAME, res[0].R, res[0].t), atol=1e-9)
    assert rotation_error_deg(res[1].R, R2) < 2.0 and np.linalg.norm(res[1].t - t2) < 0.01 * t2[2]
    # reset: the next frame localises
    est.reset()
    assert est.track(frames[0]).box_source == "localizer"
    # a pose whose box lies outside the frame (or behind the camera) is lost: the localiser runs
    tracker = est.tracker
    assert isinstance(tracker, Tracker)
    for t_far in (np.array([5000.0, 0.0, 900.0]), np.array([0.0, 0.0, -900.0])):
        tracker.last_pose = (R1, t_far)
        assert tracker.next_box(FRAME, K_FRAME) is None
        assert est.track(frames[0]).box_source == "localizer"
    # partly outside: clipped to the frame, as the localiser's and training's boxes are
    tracker.last_pose = (R1, np.array([-560.0, 0.0, 900.0]))
    box = tracker.next_box(FRAME, K_FRAME)
    assert box is not None and box[0] == 0.0


def test_track_points_fall_back_to_the_box_corners(models, tmp_path):
    from hvnet.runtime.tracking import track_points

    est = PoseEstimator(write_zoom_dot_model(tmp_path / "m.onnx", track_points_3d=None), threads=1)
    assert est.info.track_points_3d is None
    pts = track_points(est.info)
    assert pts.shape == (8, 3)
    np.testing.assert_allclose(pts.min(0), KEYPOINTS_3D.min(0))
    np.testing.assert_allclose(pts.max(0), KEYPOINTS_3D.max(0))


# ----------------------------------------------------------------------------- metadata


def _zoom_props(**over):
    base = {
        "hvnet_format": "hvnet-onnx",
        "hvnet_format_version": 2,
        "model_name": "HVNet",
        "variant": "hvnet",
        "precision": "fp32",
        "num_keypoints": 2,
        "keypoints_3d": [[0.0, 1.0, 2.0], [3.0, 4.0, 5.5]],
        "obj_id": 7,
        "diameter_mm": 12.5,
        "symmetric": False,
        "input_size": [64, 64],
        "input_format": "uint8",
        "normalize": {"mean": [0.1, 0.2, 0.3], "std": [0.5, 0.5, 0.5]},
        "outputs": ["keypoints", "mask", "loc_logits"],
        "camera_K": [[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]],
        "zoom": {"size": 64, "padding": 0.5},
        "localizer": {"input_size": [30, 40], "threshold": 0.5, "min_pixels": 4},
        "track_points_3d": [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]],
    }
    base.update(over)
    return encode_metadata({k: v for k, v in base.items() if v is not None})


def test_zoom_metadata_round_trip_and_errors():
    assert FORMAT_VERSION == 2
    info = parse_metadata(_zoom_props())
    assert info.is_zoom and info.zoom.size == 64 and info.zoom.padding == 0.5
    assert info.localizer.input_size == (30, 40) and info.localizer.input == "frame"
    assert info.localizer.output == "loc_logits" and info.track_points_3d.shape == (2, 3)
    # a crop-sized input_size is never taken for the camera's image size, even with a centred camera
    assert camera_image_size(info) is None
    assert camera_image_size(dataclasses.replace(info, camera_size=(480, 640))) == (480, 640)
    for over, match in (
        ({"localizer": None}, "needs the metadata zoom"),
        ({"zoom": {"size": 64}}, "malformed zoom"),
        ({"localizer": {"input_size": [30, 40]}}, "malformed zoom"),
        ({"zoom": {"size": 64, "padding": -1}}, "zoom.padding: expected a finite number >= 0"),
        ({"zoom": {"size": 4, "padding": 0.5}}, "zoom.size: must be >= 8"),
        ({"localizer": {"input_size": [0, 40], "threshold": 0.5, "min_pixels": 4}}, "input_size .* out of range"),
        ({"track_points_3d": [[1.0, 2.0]]}, "track_points_3d"),
        ({"hvnet_format_version": 3}, "reads ≤ 2"),
    ):
        with pytest.raises(ValueError, match=match):
            parse_metadata(_zoom_props(**over))
    assert not parse_metadata(_zoom_props(zoom=None, localizer=None, track_points_3d=None)).is_zoom


def test_a_zoom_file_must_have_both_inputs_and_the_localiser_output(tmp_path):
    # metadata says zoom-in, graph has one input: refused with what is wrong
    path = write_dot_model(
        tmp_path / "one_input.onnx",
        zoom={"size": 64, "padding": 0.5},
        localizer={"input_size": [24, 32], "threshold": 0.5, "min_pixels": 4},
        outputs=["keypoints", "confidence", "covariance", "valid", "mask", "loc_logits"],
    )
    with pytest.raises(ValueError, match="lacks the output 'loc_logits'"):
        PoseEstimator(path)
    import onnx

    m = onnx.load(write_zoom_dot_model(tmp_path / "z.onnx"))
    m.graph.input[1].name = "not_frame"
    for node in m.graph.node:
        node.input[:] = ["not_frame" if i == "frame" else i for i in node.input]
    onnx.save(m, str(tmp_path / "renamed.onnx"))
    with pytest.raises(ValueError, match="no input 'frame'"):
        PoseEstimator(tmp_path / "renamed.onnx")


def test_tracking_relocalises_a_pose_that_disagrees_with_its_box_and_at_an_interval(models):
    """The object jumps by 40 % of its box between frames: the tracked crop (1.5× the box) still holds it and
    the pose is right, but the box that pose projects overlaps the tracked box by IoU < 0.5 — the tracker
    would feed on a box that no longer fits, so that frame is estimated again from the localiser's box.
    min_iou=0 keeps the tracked result; relocalize_every=N localises after N tracked frames in a row."""
    from hvnet.geometry.zoom import box_iou

    est = PoseEstimator(models["hvnet"], threads=1)
    b0 = projected_box(KEYPOINTS_3D, K_FRAME, R1, T1)
    dx_mm = 0.4 * (b0[2] - b0[0]) * T1[2] / K_FRAME[0, 0]
    t_jump = T1 + np.array([dx_mm, 0.0, 0.0])
    f0, f1 = zoom_frame(), zoom_frame(R1, t_jump)
    first = est.track(f0)
    tracked_box = projected_box(KEYPOINTS_3D, K_FRAME, first.R, first.t)
    assert box_iou(projected_box(KEYPOINTS_3D, K_FRAME, R1, t_jump), tracked_box) < 0.5  # the jump is a doubt
    jumped = est.track(f1)
    assert jumped.status == "ok" and jumped.box_source == "localizer" and not jumped.tracked
    assert "IoU" in jumped.extra["relocalized"]
    np.testing.assert_allclose(jumped.box, est.localize(f1).box)  # the localiser's box of this very frame
    assert np.linalg.norm(jumped.t - t_jump) < 0.01 * t_jump[2]
    # no doubt allowed: the tracked result stands (right pose, stale box)
    lax = PoseEstimator(models["hvnet"], threads=1, track_min_iou=0.0)
    lax.track(f0)
    kept = lax.track(f1)
    assert kept.tracked and "relocalized" not in kept.extra
    np.testing.assert_allclose(kept.box, tracked_box, atol=1e-6)
    # the interval: after 2 tracked frames in a row the localiser runs again
    every = PoseEstimator(models["hvnet"], threads=1, track_relocalize_every=2)
    sources = [every.track(f0).box_source for _ in range(6)]
    assert sources == ["localizer", "track", "track", "localizer", "track", "track"]
    never = PoseEstimator(models["hvnet"], threads=1, track_relocalize_every=0)
    assert [never.track(f0).box_source for _ in range(4)] == ["localizer", "track", "track", "track"]
    with pytest.raises(ValueError, match="relocalize_every"):
        PoseEstimator(models["hvnet"], threads=1, track_relocalize_every=-1)
    with pytest.raises(ValueError, match="min_iou"):
        PoseEstimator(models["hvnet"], threads=1, track_min_iou=1.5)


# ----------------------------------------------------------------------------- recentring


class Recentred(GroundTruth):
    """:class:`GroundTruth` whose network call takes ``NET_MS`` per crop (so the passes' times can be counted)
    and, from network call ``fail_from`` on (1: the first call), finds no valid keypoint."""

    NET_MS = 5.0

    def __init__(self, path, R, t, K, **settings):
        super().__init__(path, R, t, K, **settings)
        self.calls, self.fail_from = 0, None

    def predict_batch(self, images):
        out = super().predict_batch(images)
        self.calls += 1
        for r in out:
            r["timings"] = dict(r["timings"], network=self.NET_MS)
            if self.fail_from is not None and self.calls >= self.fail_from:
                r["valid"] = np.zeros_like(r["valid"])
        return out


def _frame_box(points, K, R, t, size) -> np.ndarray:
    """The box of ``points`` projected with (K, R, t), clipped to a frame of ``size`` (H, W): by hand."""
    uv = project(points, K, R, t)
    H, W = size
    box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    return np.clip(box, 0.0, [W - 1.0, H - 1.0, W - 1.0, H - 1.0])


def test_recentre_passes_zero_is_the_pipeline_without_them(models):
    """recentre_passes=0 (the default) runs one crop and adds nothing to the result: the same result, field
    for field, as the estimator configured without the setting; the real dot graph with one recentre pass
    still finds the pose, and says so."""
    frame = zoom_frame()
    base = PoseEstimator(models["hvnet"], threads=1)
    zero = PoseEstimator(models["hvnet"], threads=1, recentre_passes=0)
    assert base.recentre_passes == 0
    for box in (None, [100.0, 60.0, 170.0, 130.0]):
        a, b = base.estimate(frame, box=box), zero.estimate(frame, box=box)
        da, db = a.to_dict(), b.to_dict()
        da.pop("timings_ms"), db.pop("timings_ms")
        assert da == db and not any(k.startswith("recentre") for k in b.extra)
        assert set(a.timings) == set(b.timings)
    counted = Recentred(models["hvnet"], R1, T1, K_FRAME)
    counted.estimate(frame, K_FRAME)
    assert len(counted.affines) == 1 and counted.calls == 1
    one = PoseEstimator(models["hvnet"], threads=1, recentre_passes=1).estimate(frame)
    assert one.status == "ok" and one.extra["recentre_passes"] == 1 and one.extra["recentre_kept"] == 1
    assert rotation_error_deg(one.R, R1) < 2.0 and np.linalg.norm(one.t - T1) < 0.01 * T1[2]


def test_a_recentre_pass_crops_the_box_the_first_pose_projects(models):
    """recentre_passes=1: the second crop is exactly the zoom-in crop of the first pose's projected tracking
    points' box (clipped to the frame), the result is that pass's (its crop scale), the network times of both
    passes are summed, ``extra`` lists the box; PoseResult.box stays the first crop's box."""
    R, t = euler_to_matrix([25.0, -15.0, 40.0]), np.array([-40.0, 25.0, 1100.0])
    frame = zoom_frame(R, t)
    first = Recentred(models["hvnet"], R, t, K_FRAME)
    est = Recentred(models["hvnet"], R, t, K_FRAME, recentre_passes=1)
    for box, source in ((None, "localizer"), ([60.0, 40.0, 200.0, 150.0], "given")):
        r0 = first.estimate(frame, K_FRAME, box=box)
        est.affines.clear()
        r = est.estimate(frame, K_FRAME, box=box)
        assert r0.status == r.status == "ok" and r.box_source == source
        np.testing.assert_array_equal(r.box, r0.box)  # the first crop's box, where box_source says
        np.testing.assert_array_equal(est.affines[0], first.affines[-1])  # the same first pass
        want = _frame_box(KEYPOINTS_3D, K_FRAME, r0.R, r0.t, FRAME)
        np.testing.assert_allclose(want, np.clip(projected_box(KEYPOINTS_3D, K_FRAME, r0.R, r0.t), 0, None))
        assert len(est.affines) == 2
        np.testing.assert_allclose(est.affines[1], zoom_affine(want, CROP, PADDING), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(r.extra["recentre_boxes"], [want], atol=1e-9)
        assert r.extra["recentre_passes"] == 1 and r.extra["recentre_kept"] == 1
        assert r.extra["crop_scale"] == pytest.approx(est.affines[1][0, 0])
        assert r.timings["network"] == pytest.approx(2 * Recentred.NET_MS)
        assert r0.timings["network"] == pytest.approx(Recentred.NET_MS)
        np.testing.assert_allclose(r.R, R, atol=1e-7)
        np.testing.assert_allclose(r.t, t, atol=1e-4)
    # a given box far too large: the recentred crop is the object's own box (tighter, centred)
    r = est.estimate(frame, K_FRAME, box=[0.0, 0.0, 255.0, 191.0])
    assert est.affines[-1][0, 0] > 1.5 * est.affines[-2][0, 0]


def test_a_recentre_pass_without_a_pose_keeps_the_first_result(models):
    """The recentred crop gives no pose: the first pass's result stands (its pose, keypoints and crop scale),
    with both passes' times; recentring stops there (recentre_passes=3 runs one pass).  A first pass without a
    pose runs no recentre pass."""
    frame = zoom_frame()
    est = Recentred(models["hvnet"], R1, T1, K_FRAME, recentre_passes=3)
    r_all = est.estimate(frame, K_FRAME)
    assert r_all.extra["recentre_passes"] == 3 and r_all.extra["recentre_kept"] == 3
    assert r_all.timings["network"] == pytest.approx(4 * Recentred.NET_MS)
    plain = Recentred(models["hvnet"], R1, T1, K_FRAME).estimate(frame, K_FRAME)
    est.fail_from, est.calls = 2, 0
    est.affines.clear()
    r = est.estimate(frame, K_FRAME)
    assert r.status == "ok" and est.calls == 2
    assert r.extra["recentre_passes"] == 1 and r.extra["recentre_kept"] == 0 and len(r.extra["recentre_boxes"]) == 1
    np.testing.assert_array_equal(r.R, plain.R)
    np.testing.assert_array_equal(r.keypoints, plain.keypoints)
    assert r.extra["crop_scale"] == pytest.approx(est.affines[0][0, 0])
    assert r.timings["network"] == pytest.approx(2 * Recentred.NET_MS)
    est.fail_from, est.calls = 1, 0
    r = est.estimate(frame, K_FRAME)
    assert r.status == "too_few_keypoints" and est.calls == 1
    assert r.extra["recentre_passes"] == 0 and r.extra["recentre_boxes"] == []


def test_recentring_after_roll_normalisation_reuses_the_settled_turn(tmp_path):
    """A roll-normalised file: the recentre pass comes after the turned passes, its crop turned by the settled
    roll (the rolled zoom map of the recentred box)."""
    axis = [1.0, 0.0, 0.0]
    path = write_zoom_dot_model(tmp_path / "roll.onnx", zoom={"size": CROP, "padding": PADDING, "roll_axis": axis})
    R, t = euler_to_matrix([20.0, -10.0, 130.0]), np.array([-30.0, 20.0, 1000.0])
    frame = zoom_frame(R, t)
    want = derotation_deg(R, axis)
    before = GroundTruth(path, R, t, K_FRAME)
    r0 = before.estimate(frame, K_FRAME)
    est = GroundTruth(path, R, t, K_FRAME, recentre_passes=1)
    r = est.estimate(frame, K_FRAME)
    assert est.thetas == [0.0, pytest.approx(want, abs=1e-6), pytest.approx(want, abs=1e-6)]
    assert r.extra["roll_passes"] == 2 and r.extra["recentre_passes"] == 1 and r.extra["recentre_kept"] == 1
    box = _frame_box(KEYPOINTS_3D, K_FRAME, r0.R, r0.t, FRAME)
    np.testing.assert_allclose(est.affines[2], zoom_affine(box, CROP, PADDING, K_FRAME, est.thetas[1]), atol=1e-9)
    assert r.extra["roll_deg"] == pytest.approx(want, abs=1e-6)
    np.testing.assert_allclose(r.R, R, atol=1e-7)


def test_tracking_with_recentring_keeps_the_filter(models):
    """track(): a tracked frame's box is the previous pose's, then the recentre pass runs on it as on any
    box; the pose filter still fuses the frames' poses and the next box is projected from the filtered pose."""
    est = Recentred(models["hvnet"], R1, T1, K_FRAME, recentre_passes=1)
    frame = zoom_frame()
    first, second = est.track(frame, K_FRAME), est.track(frame, K_FRAME)
    assert first.box_source == "localizer" and second.tracked
    for r in (first, second):
        assert r.status == "ok" and r.extra["recentre_passes"] == 1 and r.extra["recentre_kept"] == 1
    assert first.extra["filter"] == {"fused": False, "d2": None} and second.extra["filter"]["fused"]
    np.testing.assert_allclose(second.box, projected_box(KEYPOINTS_3D, K_FRAME, first.R, first.t), atol=1e-9)
    np.testing.assert_allclose(second.R, R1, atol=1e-6)
    assert len(est.affines) == 4  # two crops per frame


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1", None])
def test_bad_recentre_passes_are_refused_by_name(models, bad):
    with pytest.raises(ValueError, match="recentre_passes"):
        PoseEstimator(models["hvnet"], threads=1, recentre_passes=bad)


# ----------------------------------------------------------------------------- the mask fit


class GroundTruthMask(GroundTruth):
    """:class:`GroundTruth` whose mask, at half the crop's resolution, is a disc around each surface point's true
    projection: what the mask fit reads, in the mask's own pixels (pixel centres kept)."""

    def _one(self, image_rgb, A, theta):
        out = super()._one(image_rgb, A, theta)
        R, t, K_frame = self.truth
        uv = affine_points(A, project(self.info.surface_points_3d, K_frame, R, t))
        half = (uv + 0.5) / 2.0 - 0.5
        mask = np.zeros((CROP // 2, CROP // 2), np.float32)
        ii, jj = np.mgrid[0 : CROP // 2, 0 : CROP // 2]
        for u, v in half:
            mask[(jj - u) ** 2 + (ii - v) ** 2 <= 1.5**2] = 1.0
        out["mask"] = mask
        if self._calibrated is not None:  # what the runtime's predict_batch adds for a calibrated file
            out["calibrated_covariance"] = self._calibrated.copy()
        return out


def test_the_mask_fit_reads_the_crops_mask_in_frame_pixels(tmp_path):
    """A file with mesh surface points and pnp weighted_mask: the result carries the crop's mask as the fit reads
    it (the truth's surface points land on its object pixels through ``to_mask``), the fit keeps the exact pose
    that keypoints and mask agree on, and ``keypoints_to_pose`` with that evidence — what ``hvnet eval`` calls —
    gives the runtime's pose."""
    from hvnet.geometry.maskfit import sample_distance
    from hvnet.pose import keypoints_to_pose

    rng = np.random.default_rng(0)
    surface = rng.uniform(KEYPOINTS_3D.min(0), KEYPOINTS_3D.max(0), (64, 3))
    flat = KEYPOINTS_3D * [1.0, 1.0, 0.0]  # the mask fit is for coplanar keypoints (the crop stays the dots')
    path = write_zoom_dot_model(
        tmp_path / "mesh.onnx", keypoints_3d=flat, track_points_3d=surface, track_points_source="mesh"
    )
    R, t = euler_to_matrix([25.0, -15.0, 40.0]), np.array([-40.0, 25.0, 1100.0])
    est = GroundTruthMask(path, R, t, K_FRAME, pnp="weighted_mask")
    r = est.estimate(zoom_frame(R, t), K_FRAME)
    assert r.status == "ok" and r.mask_evidence is not None and r.extra["mask_fit"]["start"] == 0
    uv = project(surface, K_FRAME, R, t) @ r.mask_evidence.to_mask[:, :2].T + r.mask_evidence.to_mask[:, 2]
    assert sample_distance(r.mask_evidence.distance, uv)[0].max() < 0.5
    np.testing.assert_allclose(r.R, R, atol=1e-6)
    np.testing.assert_allclose(r.t, t, atol=1e-3)
    again = keypoints_to_pose(
        r.keypoints, flat, K_FRAME, covariance=r.covariances, spec="weighted_mask", mask=r.mask_evidence
    )
    np.testing.assert_allclose(again.R, r.R, atol=1e-12)
    np.testing.assert_allclose(again.t, r.t, atol=1e-9)
    # a file whose tracking points are not a mesh's cannot fit a mask, nor one whose keypoints are off one plane
    with pytest.raises(ValueError, match=r"^pnp: 'weighted_mask' fits the pose to the network's mask.* zoom\.onnx"):
        PoseEstimator(write_zoom_dot_model(tmp_path / "zoom.onnx"), threads=1, pnp="weighted_mask")
    solid = write_zoom_dot_model(
        tmp_path / "solid.onnx",
        track_points_3d=surface,
        track_points_source="mesh",
        keypoint_sigma_px=[2.0] * len(KEYPOINTS_3D),
    )
    with pytest.raises(
        ValueError, match=r"^pnp: 'weighted_mask': the one-sided mask fit is for coplanar keypoints.* solid\.onnx"
    ):
        PoseEstimator(solid, threads=1, pnp="weighted_mask")
    # the two-sided fit runs on keypoints off one plane (from the PnP pose alone: no planar mirror) and is what
    # hvnet eval computes (its accuracy against a true silhouette: tests/geometry/test_maskfit.py)
    two = GroundTruthMask(solid, R, t, K_FRAME, pnp="ransac_weighted_mask").estimate(zoom_frame(R, t), K_FRAME)
    assert two.status == "ok" and two.mask_evidence is not None and two.extra["mask_fit"]["start"] == 0
    again = keypoints_to_pose(
        two.keypoints,
        KEYPOINTS_3D,
        K_FRAME,
        covariance=two.calibrated_covariances,
        spec="ransac_weighted_mask",
        mask=two.mask_evidence,
    )
    np.testing.assert_allclose(again.R, two.R, atol=1e-12)
    np.testing.assert_allclose(again.t, two.t, atol=1e-9)
    # a file without mesh surface points: its frames carry no mask evidence (nothing could read it)
    plain = GroundTruth(write_zoom_dot_model(tmp_path / "z2.onnx"), R, t, K_FRAME).estimate(zoom_frame(R, t), K_FRAME)
    assert plain.status == "ok" and plain.mask_evidence is None
