"""examples/ros2_pose_node.py's message conversions, on stand-ins for the ROS messages (rclpy is not
needed): images in, the camera matrix, the pose with its covariance out in ROS's order and units."""

from __future__ import annotations

import array
import ast
import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hvnet.runtime import PoseResult

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "ros2_pose_node.py"


@pytest.fixture(scope="module")
def node(load_example):
    return load_example("ros2_pose_node")


def _rgb(h=3, w=4):
    return np.arange(h * w * 3, dtype=np.uint8).reshape(h, w, 3) * 7


def _image_msg(img, encoding, pad=0, data_type=bytes):
    """An Image stand-in: rows of ``step = 3·w + pad`` bytes, the padding filled with 255."""
    h, w, _ = img.shape
    rows = np.full((h, 3 * w + pad), 255, np.uint8)
    rows[:, : 3 * w] = img.reshape(h, 3 * w)
    raw = rows.tobytes()
    data = {bytes: raw, array.array: array.array("B", raw), list: list(raw)}[data_type]
    return SimpleNamespace(height=h, width=w, encoding=encoding, is_bigendian=0, step=3 * w + pad, data=data)


def test_only_main_imports_ros_and_hvnet(node):
    tree = ast.parse(EXAMPLE.read_text())
    top = {a.name.split(".")[0] for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    top |= {n.module.split(".")[0] for n in tree.body if isinstance(n, ast.ImportFrom) and n.module}
    assert top == {"__future__", "sys", "numpy"}


@pytest.mark.parametrize("data_type", [bytes, array.array, list])
@pytest.mark.parametrize("pad", [0, 2])
def test_rgb8_round_trip(node, pad, data_type):
    img = _rgb()
    out = node.image_to_rgb(_image_msg(img, "rgb8", pad, data_type))
    assert out.dtype == np.uint8 and out.shape == (3, 4, 3) and out.flags.c_contiguous
    np.testing.assert_array_equal(out, img)


@pytest.mark.parametrize("pad", [0, 2])
def test_bgr8_becomes_rgb(node, pad):
    img = _rgb()
    bgr = np.ascontiguousarray(img[..., ::-1])
    out = node.image_to_rgb(_image_msg(bgr, "bgr8", pad, array.array))
    np.testing.assert_array_equal(out, img)
    # one pixel by hand: the message's bytes (b, g, r) of pixel (row 1, col 2) → (r, g, b)
    b, g, r = bgr[1, 2]
    assert tuple(out[1, 2]) == (r, g, b)


@pytest.mark.parametrize("encoding", ["mono8", "rgba8", "rgb16", "16UC1"])
def test_other_encodings_are_refused(node, encoding):
    msg = _image_msg(_rgb(), "rgb8")
    msg.encoding = encoding
    with pytest.raises(ValueError, match=f"image encoding '{encoding}'.*rgb8"):
        node.image_to_rgb(msg)


def test_short_data_is_refused(node):
    msg = _image_msg(_rgb(), "rgb8", pad=2)
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match="image data"):
        node.image_to_rgb(msg)


def _info(k, d=(0.0, 0.0, 0.0, 0.0, 0.0), p=None, model="plumb_bob"):
    return SimpleNamespace(k=list(k), d=list(d), p=list(p if p is not None else [0.0] * 12), distortion_model=model)


K9 = (572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0)


def test_camera_info_to_K(node):
    K = node.camera_matrix(_info(K9))
    np.testing.assert_array_equal(K, [[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    assert node.camera_matrix(_info(K9, d=())).shape == (3, 3)  # no distortion model at all


def test_a_rectified_camera_comes_from_p(node):
    p = (500.0, 0.0, 320.0, -25.0, 0.0, 501.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    K = node.camera_matrix(_info(K9, d=(0.1, -0.2, 0.0, 0.0, 0.0), p=p), rectified=True)
    np.testing.assert_array_equal(K, [[500.0, 0.0, 320.0], [0.0, 501.0, 240.0], [0.0, 0.0, 1.0]])


def test_a_lens_becomes_a_camera_and_other_lens_models_are_refused(node):
    """plumb_bob / rational_polynomial coefficients give the runtime's Camera with exactly them (the runtime
    undistorts the keypoints); a fisheye (equidistant) lens is refused, naming the model and rectified:=true."""
    from hvnet.geometry.camera_model import Camera

    d5 = (0.1, -0.2, 0.001, 0.002, 0.03)
    cam = node.camera_matrix(_info(K9, d=d5, model="plumb_bob"))
    assert isinstance(cam, Camera)
    np.testing.assert_array_equal(cam.K, np.reshape(K9, (3, 3)))
    np.testing.assert_array_equal(cam.dist, d5)
    d8 = (*d5, 0.01, 0.0, 0.002)
    np.testing.assert_array_equal(node.camera_matrix(_info(K9, d=d8, model="rational_polynomial")).dist, d8)
    with pytest.raises(ValueError, match=r"distortion_model = 'equidistant'.*rectified:=true"):
        node.camera_matrix(_info(K9, d=(0.1, -0.2, 0.0, 0.0), model="equidistant"))


def test_an_uncalibrated_camera_is_refused(node):
    with pytest.raises(ValueError, match=r"camera_info\.k.*positive"):
        node.camera_matrix(_info([0.0] * 9))


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


#: hvnet's covariance over [rx, ry, rz, tx, ty, tz] (rad, mm): a distinct number in every place, the
#: rotation–translation block B not symmetric, so a swapped block or a missed transpose shows.
RR = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 5.0], [3.0, 5.0, 6.0]])
B = np.array([[7.0, 8.0, 9.0], [10.0, 11.0, 12.0], [13.0, 14.0, 15.0]])  # cov(r_i, t_j), rad·mm
TT = np.array([[16.0, 17.0, 18.0], [17.0, 19.0, 20.0], [18.0, 20.0, 21.0]])
COV_HVNET = np.block([[RR, B], [B.T, TT]])

#: The same in ROS's (x, y, z, rot_x, rot_y, rot_z), m and rad, written out by hand: row x holds
#: cov(tx, t·) (×10⁻⁶) then cov(tx, r·) = B's first column (×10⁻³).
COV_ROS = [
    16e-6, 17e-6, 18e-6, 7e-3, 10e-3, 13e-3,
    17e-6, 19e-6, 20e-6, 8e-3, 11e-3, 14e-3,
    18e-6, 20e-6, 21e-6, 9e-3, 12e-3, 15e-3,
    7e-3, 8e-3, 9e-3, 1.0, 2.0, 3.0,
    10e-3, 11e-3, 12e-3, 2.0, 4.0, 5.0,
    13e-3, 14e-3, 15e-3, 3.0, 5.0, 6.0,
]  # fmt: skip


def _result(R, status="ok", cov=COV_HVNET):
    return PoseResult(
        R=R,
        t=np.array([100.0, -200.0, 1500.0]),
        keypoints=np.zeros((0, 2)),
        confidences=np.zeros(0),
        status=status,
        timings={},
        pose_covariance=cov,
    )


HEADER = SimpleNamespace(stamp=SimpleNamespace(sec=12, nanosec=345), frame_id="camera_optical_frame")
S30, C30 = 0.5, math.sqrt(3.0) / 2.0  # sin, cos of 30°: a 60° rotation's quaternion


@pytest.mark.parametrize(
    "axis, xyzw",
    [("x", (S30, 0.0, 0.0, C30)), ("y", (0.0, S30, 0.0, C30)), ("z", (0.0, 0.0, S30, C30))],
)
def test_pose_quaternion_is_ros_order_and_position_in_metres(node, axis, xyzw):
    msg = node.pose_with_covariance(_result(_rot(axis, 60.0)), HEADER)
    assert msg["header"] == {"stamp": HEADER.stamp, "frame_id": "camera_optical_frame"}
    p, q = msg["pose"]["pose"]["position"], msg["pose"]["pose"]["orientation"]
    assert [p["x"], p["y"], p["z"]] == pytest.approx([0.1, -0.2, 1.5], abs=1e-12)
    assert [q["x"], q["y"], q["z"], q["w"]] == pytest.approx(list(xyzw), abs=1e-12)


def test_covariance_is_reordered_and_scaled(node):
    cov = node.pose_with_covariance(_result(np.eye(3)), HEADER)["pose"]["covariance"]
    assert len(cov) == 36 and all(isinstance(v, float) for v in cov)
    np.testing.assert_allclose(cov, COV_ROS, rtol=1e-12, atol=0)


def test_frame_id_override_and_no_covariance(node):
    msg = node.pose_with_covariance(_result(np.eye(3), cov=None), HEADER, frame_id="cam")
    assert msg["header"]["frame_id"] == "cam" and msg["header"]["stamp"] is HEADER.stamp
    assert msg["pose"]["covariance"] == [0.0] * 36


@pytest.mark.parametrize("status", ["no_object", "too_few_keypoints", "pnp_failed"])
def test_nothing_without_a_pose(node, status):
    assert node.pose_with_covariance(_result(None, status=status, cov=None), HEADER) is None


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is not None, reason="rclpy is installed here")
def test_main_without_rclpy_says_so(node, capsys):
    assert node.main(["ros2_pose_node"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rclpy" in err and "setup.bash" in err


def _fake_ros(monkeypatch, events):
    """rclpy, rclpy.node, geometry_msgs.msg and sensor_msgs.msg stand-ins: ``spin`` plays ``events``
    (topic, message) into the node's subscriptions, then ends as Ctrl-C does."""
    subs, published, logs = {}, [], []

    class Node:
        def __init__(self, name):
            pass

        def get_logger(self):
            return SimpleNamespace(**{lvl: (lambda m, _l=lvl, **kw: logs.append((_l, m))) for lvl in
                                      ("debug", "info", "warning", "error")})  # fmt: skip

        def declare_parameter(self, name, default):
            return SimpleNamespace(value={"model": "model.onnx"}.get(name, default))

        def create_publisher(self, cls, topic, depth):
            return SimpleNamespace(publish=lambda msg: published.append((topic, msg)))

        def create_subscription(self, cls, topic, callback, depth):
            subs[topic] = callback

        def destroy_node(self):
            pass

    def spin(node):
        for topic, msg in events:
            subs[topic](msg)
        raise KeyboardInterrupt

    def pose_msg():
        pose = SimpleNamespace(position=SimpleNamespace(), orientation=SimpleNamespace())
        return SimpleNamespace(header=SimpleNamespace(), pose=SimpleNamespace(pose=pose, covariance=None))

    rclpy = SimpleNamespace(init=lambda args: None, spin=spin, ok=lambda: True, shutdown=lambda: None)
    modules = {
        "rclpy": rclpy,
        "rclpy.node": SimpleNamespace(Node=Node),
        "geometry_msgs": SimpleNamespace(),
        "geometry_msgs.msg": SimpleNamespace(PoseWithCovarianceStamped=pose_msg),
        "sensor_msgs": SimpleNamespace(),
        "sensor_msgs.msg": SimpleNamespace(CameraInfo=object, Image=object),
    }
    for name, mod in modules.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return published, logs


def test_main_wires_topics_to_the_estimator(node, monkeypatch):
    import hvnet.runtime

    statuses, seen = iter(["ok", "no_object"]), []

    class Estimator:
        def __init__(self, path):
            assert path == "model.onnx"

        def track(self, rgb, K):
            seen.append((rgb.shape, K[0, 0]))
            return _result(_rot("z", 60.0), status=next(statuses))

    monkeypatch.setattr(hvnet.runtime, "PoseEstimator", Estimator)
    img = _image_msg(_rgb(), "bgr8")
    img.header = SimpleNamespace(stamp="t1", frame_id="camera_optical_frame")
    bad = _info(K9, d=(0.1, 0.0, 0.0, 0.0), model="equidistant")  # a lens model hvnet refuses
    events = [("image", img), ("camera_info", bad), ("camera_info", bad), ("camera_info", _info(K9))]
    published, logs = _fake_ros(monkeypatch, [*events, ("image", img), ("image", img)])
    assert node.main(["ros2_pose_node"]) == 0
    assert seen == [((3, 4, 3), 572.4)] * 2  # the image before any camera_info is skipped
    assert [lvl for lvl, m in logs if lvl != "info" and "camera_info" in m] == [
        "warning",
        "error",
    ]  # a refusal logged once
    assert ("debug", "no pose: no_object") in logs
    assert len(published) == 1  # the no_object frame publishes nothing
    topic, msg = published[0]
    assert topic == "pose" and (msg.header.stamp, msg.header.frame_id) == ("t1", "camera_optical_frame")
    assert (msg.pose.pose.orientation.z, msg.pose.pose.orientation.w) == pytest.approx((S30, C30))
    assert msg.pose.pose.position.z == pytest.approx(1.5)
    np.testing.assert_allclose(msg.pose.covariance, COV_ROS, rtol=1e-12, atol=0)
