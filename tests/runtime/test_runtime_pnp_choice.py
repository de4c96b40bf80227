"""A file that recommends the ransac PnP (metadata ``pnp``, ``experiment=lmo_cpu``'s) runs it by default:
on the zoom-in dot model (its keypoints are the dots' centroids, so the truth is the pose the frame was
drawn with), one dot drawn in the wrong place is rejected by RANSAC and the pose stays exact, where the
weighted PnP is pulled off; the pose is OpenCV's RANSAC EPnP + LM on the runtime's own keypoints; the
reference consumer, written from docs/ONNX.md alone, gives the runtime's statuses, keypoints and poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from dot_model import CODES, KEYPOINTS_3D
from zoom_dot_model import BODY, K_FRAME, write_zoom_dot_model, zoom_frame

from hvnet.eval.metrics import rotation_error_deg
from hvnet.geometry import euler_to_matrix, project, solve_pnp
from hvnet.pose import PNP_VARIANTS
from hvnet.runtime import PoseEstimator

R_TRUE = euler_to_matrix([20.0, -10.0, 35.0])
T_TRUE = np.array([-20.0, 15.0, 650.0])
MOVED = 2  # the keypoint whose dot is drawn in the wrong place


def _frame_with_a_misplaced_dot(shift=(-18, 14)) -> np.ndarray:
    """The dots under (R_TRUE, T_TRUE), dot MOVED painted over with the body and drawn ``shift`` px away."""
    img = zoom_frame(R_TRUE, T_TRUE)
    p = np.round(project(KEYPOINTS_3D, K_FRAME, R_TRUE, T_TRUE)[MOVED]).astype(int)
    cv2.circle(img, (int(p[0]), int(p[1])), 6, BODY, -1)
    cv2.circle(img, (int(p[0] + shift[0]), int(p[1] + shift[1])), 4, (int(CODES[MOVED]), 255, 90), -1)
    return img


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("pnp")
    return {
        "ransac": write_zoom_dot_model(d / "ransac.onnx", pnp="ransac"),
        "weighted": write_zoom_dot_model(d / "weighted.onnx"),  # names no pnp: an older file
    }


def test_ransac_rejects_the_misplaced_keypoint_that_pulls_the_weighted_pose_off(files):
    frame = _frame_with_a_misplaced_dot()
    ransac = PoseEstimator(files["ransac"], threads=1)
    weighted = PoseEstimator(files["weighted"], threads=1)
    assert ransac.pnp_spec == PNP_VARIANTS["ransac"] and weighted.pnp_spec == PNP_VARIANTS["weighted"]
    r, w = ransac.estimate(frame, K_FRAME), weighted.estimate(frame, K_FRAME)
    assert r.status == w.status == "ok"
    kp_true = project(KEYPOINTS_3D, K_FRAME, R_TRUE, T_TRUE)
    err = np.linalg.norm(r.keypoints - kp_true, axis=1)
    assert err[MOVED] > 15.0 and np.delete(err, MOVED).max() < 1.5  # dots drawn at whole pixels
    np.testing.assert_allclose(w.keypoints, r.keypoints)
    # the clean frame's pose is about 1.5° / 2 mm off (a ~100 px object, its dots at whole pixels): ransac stays
    # at that level with the misplaced dot, the weighted PnP moves far beyond it
    rot_r, rot_w = rotation_error_deg(r.R, R_TRUE), rotation_error_deg(w.R, R_TRUE)
    tr_r, tr_w = np.linalg.norm(r.t - T_TRUE), np.linalg.norm(w.t - T_TRUE)
    assert rot_r < 2.0 and tr_r < 8.0
    assert rot_w > 5 * rot_r and tr_w > 5 * tr_r
    # the pose is OpenCV's RANSAC EPnP + LM on the inliers of the runtime's keypoints
    used = np.asarray(r.used, bool)
    truth = solve_pnp(KEYPOINTS_3D[used], r.keypoints[used], K_FRAME, ransac=True, refine=True)
    assert truth.success and not truth.inliers[MOVED]
    np.testing.assert_allclose(r.R, truth.R, atol=1e-9)
    np.testing.assert_allclose(r.t, truth.t, atol=1e-6)


def test_the_consumer_runs_the_files_ransac_as_the_runtime(files, load_example):
    consumer = load_example("onnx_consumer")
    model = consumer.Model(files["ransac"])
    assert model.pnp == "ransac" and consumer.Model(files["weighted"]).pnp == "weighted"
    est = PoseEstimator(files["ransac"], threads=1)
    for frame in (_frame_with_a_misplaced_dot(), zoom_frame(R_TRUE, T_TRUE), _frame_with_a_misplaced_dot((25, -5))):
        mine, ref = consumer.estimate(model, frame, K_FRAME), est.estimate(frame, K_FRAME)
        assert mine["status"] == ref.status == "ok", (mine["message"], ref.message)
        np.testing.assert_allclose(np.reshape(mine["keypoints"], (-1, 2)), ref.keypoints, atol=1e-6)
        np.testing.assert_allclose(np.asarray(mine["R_m2c"]), ref.R, atol=1e-6)
        np.testing.assert_allclose(np.asarray(mine["t_m2c"]), ref.t, atol=1e-4)


SIGMA = [1.0] * len(CODES)
SIGMA[MOVED] = 40.0  # the calibration says: keypoint MOVED is far less precise than the others


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    d = tmp_path_factory.mktemp("calibrated")
    return write_zoom_dot_model(d / "cal.onnx", pnp="ransac_weighted", keypoint_sigma_px=SIGMA)


def test_ransac_weighted_weighs_a_keypoint_by_its_calibration_where_ransac_keeps_it_at_full_weight(calibrated, files):
    """A dot 5 px off (inside both RANSAC thresholds, so neither drops it): the plain ransac LM is pulled by it;
    the calibrated PnP, which trusts that keypoint 1 600× less, gives the pose of the other keypoints alone
    (OpenCV's iterative PnP on them); the calibrated covariances are σ² I of the crop mapped to the frame."""
    frame = _frame_with_a_misplaced_dot((4, -3))
    cal = PoseEstimator(calibrated, threads=1)
    assert cal.pnp_spec == PNP_VARIANTS["ransac_weighted"]
    c, r = cal.estimate(frame, K_FRAME), PoseEstimator(files["ransac"], threads=1).estimate(frame, K_FRAME)
    assert c.status == r.status == "ok"
    np.testing.assert_allclose(c.keypoints, r.keypoints)
    assert np.asarray(c.used, bool).all()
    s = c.extra["crop_scale"]
    np.testing.assert_allclose(c.calibrated_covariances, (np.array(SIGMA) / s)[:, None, None] ** 2 * np.eye(2))
    others = np.arange(len(CODES)) != MOVED
    ok, rvec, tvec = cv2.solvePnP(KEYPOINTS_3D[others], c.keypoints[others], K_FRAME, None, flags=cv2.SOLVEPNP_EPNP)
    rvec, tvec = cv2.solvePnPRefineLM(KEYPOINTS_3D[others], c.keypoints[others], K_FRAME, None, rvec, tvec)
    R_others, t_others = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
    assert rotation_error_deg(c.R, R_others) < 0.05 and np.linalg.norm(c.t - t_others) < 0.3
    assert rotation_error_deg(r.R, R_others) > 10 * rotation_error_deg(c.R, R_others)


def test_the_consumer_runs_the_files_ransac_weighted_as_the_runtime(calibrated, load_example):
    consumer = load_example("onnx_consumer")
    model = consumer.Model(calibrated)
    assert model.pnp == "ransac_weighted"
    est = PoseEstimator(calibrated, threads=1)
    for frame in (_frame_with_a_misplaced_dot((4, -3)), zoom_frame(R_TRUE, T_TRUE), _frame_with_a_misplaced_dot()):
        mine, ref = consumer.estimate(model, frame, K_FRAME), est.estimate(frame, K_FRAME)
        assert mine["status"] == ref.status == "ok", (mine["message"], ref.message)
        np.testing.assert_allclose(np.asarray(mine["R_m2c"]), ref.R, atol=1e-6)
        np.testing.assert_allclose(np.asarray(mine["t_m2c"]), ref.t, atol=1e-4)


def _hull_surface_points(step_mm: float = 6.0) -> np.ndarray:
    """Points spread over the faces of the dots' 3D convex hull: the dot model's mask (every non-black pixel: the
    body, the projected hull) is their silhouette."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(KEYPOINTS_3D)
    pts = []
    for a, b, c in KEYPOINTS_3D[hull.simplices]:
        n = max(2, int(np.ceil(max(np.linalg.norm(b - a), np.linalg.norm(c - a)) / step_mm)))
        for i in range(n + 1):
            for j in range(n + 1 - i):
                pts.append(a + (b - a) * i / n + (c - a) * j / n)
    return np.unique(np.round(np.asarray(pts), 6), axis=0)


def test_the_consumer_fits_the_calibrated_ransac_pose_to_the_mask_as_the_runtime(tmp_path, load_example):
    """lmo_cpu's PnP (``ransac_weighted_mask``) on the dot model with the hull's surface points as the file's mesh
    tracking points.  Its mask is their silhouette grown by the dots' discs, which stick out of the hull by up to
    their 4 px radius: the two-sided fit follows the mask's size, so it brings the calibrated RANSAC pose nearer
    than the truth (at the same rotation, within the truth's level) and lowers the fit's cost.  The reference
    consumer, written from docs/ONNX.md §10 alone, gives the runtime's pose."""
    from hvnet.geometry.maskfit import mask_fit_cost
    from hvnet.pose import MASK_COVERAGE_WEIGHT, MASK_FIT_WEIGHT

    consumer = load_example("onnx_consumer")
    path = write_zoom_dot_model(
        tmp_path / "mask.onnx",
        pnp="ransac_weighted_mask",
        keypoint_sigma_px=SIGMA,
        track_points_3d=_hull_surface_points(),
        track_points_source="mesh",
    )
    model, est = consumer.Model(path), PoseEstimator(path, threads=1)
    assert model.pnp == "ransac_weighted_mask" and est.pnp_spec == PNP_VARIANTS["ransac_weighted_mask"]
    plain = PoseEstimator(path, threads=1, pnp="ransac_weighted")
    for frame in (zoom_frame(R_TRUE, T_TRUE), _frame_with_a_misplaced_dot((4, -3)), _frame_with_a_misplaced_dot()):
        mine, ref, before = (
            consumer.estimate(model, frame, K_FRAME),
            est.estimate(frame, K_FRAME),
            plain.estimate(frame, K_FRAME),
        )
        assert mine["status"] == ref.status == before.status == "ok", (mine["message"], ref.message)
        assert ref.extra["mask_fit"]["iterations"] >= 1
        assert rotation_error_deg(ref.R, R_TRUE) < 3.0 and ref.t[2] < T_TRUE[2] - 5.0 < before.t[2]
        inl = np.asarray(ref.used, bool)
        costs = [
            mask_fit_cost(
                KEYPOINTS_3D[inl],
                ref.keypoints[inl],
                K_FRAME,
                R,
                t,
                ref.calibrated_covariances[inl],
                ref.mask_evidence,
                MASK_FIT_WEIGHT,
                coverage_weight=MASK_COVERAGE_WEIGHT,
            )[0]
            for R, t in ((before.R, before.t), (ref.R, ref.t))
        ]
        assert costs[1] < costs[0]
        np.testing.assert_allclose(np.asarray(mine["R_m2c"]), ref.R, atol=1e-6)
        np.testing.assert_allclose(np.asarray(mine["t_m2c"]), ref.t, atol=1e-4)
