"""hvnet.geometry.zoom: the crop map, its camera and the way back are exact (analytic truth, OpenCV)."""

import cv2
import numpy as np
import pytest

from hvnet.geometry import project
from hvnet.geometry.zoom import (
    ROLL_TARGET_DEG,
    affine_points,
    box_from_mask,
    box_iou,
    box_to_frame,
    check_roll_axis,
    covariance_to_frame,
    crop_camera,
    crop_to_frame,
    derotation_deg,
    invert_affine,
    jitter_box,
    projected_box,
    resize_affine,
    roll_angle_deg,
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


# ----------------------------------------------------------------------------- roll normalisation


def _random_pose(rng):
    from hvnet.geometry import euler_to_matrix

    R = euler_to_matrix(rng.uniform([-40, -40, -180], [40, 40, 180]))
    return R, np.array([*rng.uniform(-150, 150, 2), rng.uniform(700, 1500)])


def test_a_rolled_crop_is_an_exact_camera_roll():
    """zoom_affine with θ is training's map (augment.geometric_transform) and projects like the rolled camera."""
    from hvnet.data.samples.augment import geometric_transform

    rng = np.random.default_rng(3)
    K = np.array([[520.0, 0.0, 322.0], [0.0, 505.0, 236.0], [0.0, 0.0, 1.0]])  # fx != fy: H is affine, not Euclidean
    X = rng.uniform(-100, 100, size=(30, 3))
    for _ in range(10):
        R, t = _random_pose(rng)
        box = np.array([*rng.uniform(100, 300, 2), 0, 0])
        box[2:] = box[:2] + rng.uniform(20, 120, 2)
        theta = float(rng.uniform(-180, 180))
        A = zoom_affine(box, 96, 0.5, K, theta)
        side = max(box[2] - box[0] + 1, box[3] - box[1] + 1) * 1.5
        c = (box[:2] + box[2:]) / 2
        A_train, K2, R2, t2 = geometric_transform(K, R, t, theta, 96 / side, c, np.array([47.5, 47.5]))
        np.testing.assert_allclose(A, A_train, atol=1e-9)
        # the crop's pixels of every point are the rolled camera's projection (K' = S K, R' = Rz R)
        np.testing.assert_allclose(affine_points(A, project(X, K, R, t)), project(X, K2, R2, t2), atol=1e-6)
        # the box centre lands on the crop centre, and the way back is exact
        np.testing.assert_allclose(affine_points(A, c), [47.5, 47.5], atol=1e-9)
        uv = project(X, K, R, t)
        back, _ = crop_to_frame(affine_points(A, uv), np.tile(np.eye(2), (len(X), 1, 1)), A)
        np.testing.assert_allclose(back, uv, atol=1e-8)
    np.testing.assert_array_equal(zoom_affine(box, 96, 0.5, K, 0.0), zoom_affine(box, 96, 0.5))
    with pytest.raises(ValueError, match="K: a rolled crop"):
        zoom_affine(box, 96, 0.5, None, 10.0)
    with pytest.raises(ValueError, match="theta_deg"):
        zoom_affine(box, 96, 0.5, K, float("nan"))


def test_derotation_turns_the_roll_axis_up():
    from hvnet.geometry import rot_z

    rng = np.random.default_rng(4)
    axis = np.array([1.0, 0.0, 0.0])
    for _ in range(20):
        R, _ = _random_pose(rng)
        theta = derotation_deg(R, axis)
        assert -180.0 < theta <= 180.0
        assert roll_angle_deg(rot_z(theta) @ R, axis) == pytest.approx(ROLL_TARGET_DEG, abs=1e-9)
        # a camera roll adds exactly its angle (mod 360)
        d = float(rng.uniform(-90, 90))
        diff = (roll_angle_deg(rot_z(d) @ R, axis) - roll_angle_deg(R, axis) - d + 180.0) % 360.0 - 180.0
        assert abs(diff) < 1e-9
    # by hand: the ring's tab axis (model +x) seen head-on with the ring rolled by 30° points 30° below +x
    assert roll_angle_deg(rot_z(30.0), axis) == pytest.approx(30.0)
    assert derotation_deg(rot_z(30.0), axis) == pytest.approx(-120.0)
    # an axis along the optical axis has no roll to read; the axis is normalised and checked
    assert roll_angle_deg(np.eye(3), [0.0, 0.0, 1.0]) is None and derotation_deg(np.eye(3), [0.01, 0.0, 1.0]) is None
    np.testing.assert_allclose(check_roll_axis([0.0, 3.0, 4.0]), [0.0, 0.6, 0.8])
    assert check_roll_axis(None) is None
    for bad in ([0.0, 0.0, 0.0], [1.0, 2.0], "x", [1.0, float("inf"), 0.0]):
        with pytest.raises(ValueError, match="roll_axis"):
            check_roll_axis(bad)


def test_roll_settled_is_a_distance_on_the_circle_and_roll_passes_is_checked():
    from hvnet.geometry.zoom import ROLL_SETTLED_DEG, check_roll_passes, roll_settled

    assert roll_settled(179.5, -179.5) and roll_settled(-90.0, -90.0 + ROLL_SETTLED_DEG)
    assert not roll_settled(0.0, 2.5 * ROLL_SETTLED_DEG) and not roll_settled(170.0, -170.0)
    assert check_roll_passes(3) == 3 and check_roll_passes(np.int64(2)) == 2
    for bad in (0, -1, 1.5, True, "2", None):
        with pytest.raises(ValueError, match="roll_passes"):
            check_roll_passes(bad)


def test_settle_roll_skips_what_it_cannot_refine_and_keeps_a_result_whose_turn_fails():
    """Items without a result or a pose are left alone; a failed turned pass keeps the result before it (merged
    with use_new False); a whole failed batch (run → None) stops the loop; the rest turn until settled."""
    from hvnet.geometry.zoom import settle_roll

    calls, merges = [], []

    def run(todo, thetas):
        calls.append((list(todo), [round(t, 6) for t in thetas]))
        return [{"pose": None if i == 2 else "R", "turn": th} for i, th in zip(todo, thetas, strict=True)]

    def pose_of(i, r):
        return None if r.get("pose") is None else r

    def turn_of(r):  # the pose asks for its crop's turn + 10°, up to 30° (then settled)
        return min(r["turn"] + 10.0, 30.0)

    def merge(old, new, use_new):
        merges.append((old, new, use_new))
        return new if use_new else old

    first = [None, {"pose": None, "turn": 0.0}, {"pose": "R", "turn": 0.0}, {"pose": "R", "turn": 0.0}]
    out, thetas = settle_roll(first, [0.0] * 4, run, pose_of, turn_of, merge, passes=5)
    assert calls == [([2, 3], [10.0, 10.0]), ([3], [20.0]), ([3], [30.0])]  # 3 settles at 30°
    assert out[0] is None and out[1] is first[1] and out[2] is first[2] and thetas == [0.0, 0.0, 0.0, 30.0]
    assert out[3]["turn"] == 30.0 and [m[2] for m in merges] == [False, True, True, True]  # 2's turn: no pose
    calls.clear()
    out, thetas = settle_roll(first, [0.0] * 4, lambda todo, th: None, pose_of, turn_of, merge, passes=5)
    assert out == first and thetas == [0.0] * 4
    out, _ = settle_roll(first, [0.0] * 4, run, pose_of, turn_of, merge, passes=1)
    assert calls == [([2, 3], [10.0, 10.0])] and out[3]["turn"] == 10.0


def test_check_zoom_entry_is_the_one_form_of_a_zoom_entry():
    from hvnet.geometry.zoom import ZOOM_MIN_SIZE, check_zoom_entry

    assert check_zoom_entry({"size": 64, "padding": 0.5}) == {"size": 64, "padding": 0.5}
    z = check_zoom_entry({"size": np.int64(80), "padding": 1, "roll_axis": [2.0, 0.0, 0.0]})
    assert z == {"size": 80, "padding": 1.0, "roll_axis": [1.0, 0.0, 0.0]} and type(z["size"]) is int
    assert check_zoom_entry({"size": 64, "padding": 0.5, "roll_axis": None}) == {"size": 64, "padding": 0.5}
    for bad, match in (
        (None, "ckpt.zoom: expected"),
        ({"size": 64}, "ckpt.zoom: expected"),
        ({"size": 64, "padding": 0.5, "roll": 1}, "ckpt.zoom: expected"),
        ({"size": ZOOM_MIN_SIZE - 1, "padding": 0.5}, "ckpt.zoom.size: must be >= 8"),
        ({"size": 64.0, "padding": 0.5}, "ckpt.zoom.size: expected an integer"),
        ({"size": 64, "padding": -0.1}, "ckpt.zoom.padding"),
        ({"size": 64, "padding": float("inf")}, "ckpt.zoom.padding"),
        ({"size": 64, "padding": "wide"}, "ckpt.zoom.padding"),
        ({"size": 64, "padding": True}, "ckpt.zoom.padding"),
        ({"size": 64, "padding": 0.5, "roll_axis": [0, 0, 0]}, "ckpt.zoom.roll_axis"),
    ):
        with pytest.raises(ValueError, match=match):
            check_zoom_entry(bad, "ckpt.zoom")
