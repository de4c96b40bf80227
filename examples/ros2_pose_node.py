#!/usr/bin/env python3
"""A minimal ROS 2 node: camera images in, the object's pose with its covariance out.

::

    python examples/ros2_pose_node.py --ros-args -p model:=model.onnx \\
        -p image_topic:=/camera/image_raw -p camera_info_topic:=/camera/camera_info

Subscribes to ``sensor_msgs/msg/Image`` (``rgb8`` or ``bgr8``; converted with numpy, so
``cv_bridge`` is not needed) and ``sensor_msgs/msg/CameraInfo`` (the camera matrix from ``k``),
runs ``hvnet.runtime.PoseEstimator(model).track(rgb, K)`` on every image and publishes
``geometry_msgs/msg/PoseWithCovarianceStamped`` for every frame whose status is ``ok`` (other
statuses are logged at debug level and publish nothing).

Parameters: ``model`` (the ``hvnet export`` file, required), ``image_topic`` (``image``),
``camera_info_topic`` (``camera_info``), ``pose_topic`` (``pose``), ``frame_id`` (empty: the
image's own ``header.frame_id``), ``rectified`` (false: the camera is ``k`` and ``d`` must be zero;
true: the camera is the left 3×3 of ``p``, the rectified camera of an ``image_rect`` topic).

What is published, in the image's header (its stamp; its frame, unless ``frame_id`` is set):

* ``pose.position``: ``t_m2c`` in metres, the object's origin in the camera frame;
* ``pose.orientation``: ``R_m2c`` as a ROS quaternion ``(x, y, z, w)`` (hvnet's are scalar-first
  ``(w, x, y, z)``, docs/ARCHITECTURE.md §1);
* ``covariance``: hvnet's 6×6 ``pose_covariance`` over ``[rx, ry, rz, tx, ty, tz]`` (rad, mm)
  reordered to ROS's ``(x, y, z, rot_x, rot_y, rot_z)`` (m, rad), row-major: the translation block
  scaled by 10⁻⁶, the cross blocks by 10⁻³.  The blocks need no rotation: hvnet's perturbation is
  ``R = exp([δr]×) · R̂``, ``t = t̂ + δt`` with δr and δt in the camera frame, and ROS's is a
  fixed-axis rotation and a translation in the parent frame, the header's frame, which is the
  camera's.  A consumer that perturbs on the right (in the object's frame) rotates the rotation
  rows and columns by ``R̂ᵀ``.  A model without keypoint covariances gives an all-zero covariance
  (unknown).

The camera frame is OpenCV's (x right, y down, z forward), REP 103's ``*_optical_frame``.  hvnet's
pipeline takes a raw image with its lens: a ``camera_info`` with a non-zero ``d`` of the
``plumb_bob`` or ``rational_polynomial`` model becomes an :class:`hvnet.geometry.camera_model.Camera`
(the keypoints are undistorted before PnP); another model (``equidistant``, …) is refused with a
logged error (publish the rectified image and set ``rectified:=true``) and no pose is published
until a usable one arrives.

The message conversions (:func:`image_to_rgb`, :func:`camera_matrix`,
:func:`pose_with_covariance`) are plain functions on anything with the messages' fields;
``rclpy``, the message types and hvnet are imported in :func:`main` only.
"""

from __future__ import annotations

import sys

import numpy as np

#: ROS's pose covariance order (x, y, z, rot_x, rot_y, rot_z) as indices into hvnet's [rx, ry, rz, tx, ty, tz].
ROS_FROM_HVNET = (3, 4, 5, 0, 1, 2)

ENCODINGS = ("rgb8", "bgr8")


def image_to_rgb(msg) -> np.ndarray:
    """A ``sensor_msgs/msg/Image`` (``rgb8`` | ``bgr8``) → (H, W, 3) uint8 RGB, a copy.

    Reads ``height``, ``width``, ``encoding``, ``step`` (bytes per row, padding allowed) and ``data``
    (bytes, ``array.array`` or a list of ints).  Raises ValueError for another encoding or too
    little data."""
    encoding = str(msg.encoding).lower()
    if encoding not in ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r}: expected one of {list(ENCODINGS)}")
    h, w = int(msg.height), int(msg.width)
    step = int(msg.step) or 3 * w
    if step < 3 * w:
        raise ValueError(f"image step {step}: a {w}-pixel {encoding} row needs at least {3 * w} bytes")
    try:
        buf = np.frombuffer(memoryview(msg.data), np.uint8)
    except TypeError:
        buf = np.asarray(msg.data, np.uint8)
    if buf.size < step * h:
        raise ValueError(f"image data: {buf.size} bytes, {w}×{h} {encoding} with step {step} needs {step * h}")
    rows = buf[: step * h].reshape(h, step)[:, : 3 * w]
    img = rows.reshape(h, w, 3)
    return np.ascontiguousarray(img[..., ::-1] if encoding == "bgr8" else img)


def camera_matrix(info, rectified: bool = False):
    """A ``sensor_msgs/msg/CameraInfo`` → K (3, 3) float64, or a ``Camera`` (K + lens) for a raw image.

    rectified False: K is ``k`` (9 numbers, row-major); an all-zero (or empty) ``d`` gives K, a non-zero
    one of ``distortion_model`` ``plumb_bob`` / ``rational_polynomial`` a
    :class:`hvnet.geometry.camera_model.Camera` with those coefficients; True: K is the left 3×3 of
    ``p`` (3×4), the camera of the rectified image, and ``d`` describes the raw one, so it is not read.
    Raises ValueError for another distortion model, a wrong size or an uncalibrated (zero) camera."""
    name = "p" if rectified else "k"
    values = np.asarray(list(info.p if rectified else info.k), np.float64)
    if values.size != (12 if rectified else 9):
        raise ValueError(f"camera_info.{name}: expected {12 if rectified else 9} numbers, got {values.size}")
    K = values.reshape(3, 4)[:, :3].copy() if rectified else values.reshape(3, 3)
    if not rectified:
        d = np.asarray(list(info.d), np.float64)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.all(np.isfinite(K))):
        raise ValueError(f"camera_info.{name}: fx, fy must be positive (an uncalibrated camera?), got {K.tolist()}")
    if rectified or not np.any(d != 0.0):
        return K
    model = str(getattr(info, "distortion_model", "") or "")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise ValueError(
            f"camera_info.distortion_model = {model!r} with d = {d.tolist()}: hvnet takes OpenCV's plumb_bob / "
            "rational_polynomial lens; subscribe to the rectified image (image_proc) and set rectified:=true"
        )
    from hvnet.geometry.camera_model import Camera

    try:
        return Camera(K, d)
    except ValueError as e:
        raise ValueError(f"camera_info.d: {e}") from None


def pose_with_covariance(result, header, frame_id: str | None = None) -> dict | None:
    """A ``PoseResult`` → the fields of a ``geometry_msgs/msg/PoseWithCovarianceStamped``, or None
    when ``result.status`` is not ``ok``.

    ``{"header": {"stamp", "frame_id"}, "pose": {"pose": {"position": {x, y, z}, "orientation":
    {x, y, z, w}}, "covariance": [36 floats]}}``: metres and radians, the covariance reordered to
    ROS's ``(x, y, z, rot_x, rot_y, rot_z)`` (module docstring; all zero when the result has none).
    header: the image's (its ``stamp`` is passed through); frame_id overrides its ``frame_id``."""
    if result.status != "ok":
        return None
    d = result.to_dict(units="m")
    (qw, qx, qy, qz), (x, y, z) = d["q_m2c"], d["t_m2c"]
    cov = np.zeros((6, 6)) if d["pose_covariance"] is None else np.asarray(d["pose_covariance"], np.float64)
    cov = cov[np.ix_(ROS_FROM_HVNET, ROS_FROM_HVNET)]
    return {
        "header": {"stamp": header.stamp, "frame_id": frame_id or header.frame_id},
        "pose": {
            "pose": {
                "position": {"x": float(x), "y": float(y), "z": float(z)},
                "orientation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)},
            },
            "covariance": [float(v) for v in cov.ravel()],
        },
    }


def main(argv: list[str] | None = None) -> int:
    """Run the node until Ctrl-C (exit code 0); 2 with one line on stderr without rclpy or a model."""
    try:
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.node import Node
        from sensor_msgs.msg import CameraInfo, Image
    except ImportError as e:
        hint = "source a ROS 2 installation first (source /opt/ros/<distro>/setup.bash)"
        print(f"ros2_pose_node: {e}: {hint}", file=sys.stderr)
        return 2
    from hvnet.runtime import PoseEstimator

    rclpy.init(args=sys.argv if argv is None else argv)
    node = Node("hvnet_pose")
    log = node.get_logger()
    model = node.declare_parameter("model", "").value
    image_topic = node.declare_parameter("image_topic", "image").value
    info_topic = node.declare_parameter("camera_info_topic", "camera_info").value
    pose_topic = node.declare_parameter("pose_topic", "pose").value
    frame_id = node.declare_parameter("frame_id", "").value
    rectified = bool(node.declare_parameter("rectified", False).value)
    if not model:
        print("ros2_pose_node: parameter model: give the export file (-p model:=model.onnx)", file=sys.stderr)
        node.destroy_node()
        rclpy.shutdown()
        return 2
    try:
        estimator = PoseEstimator(model)
    except (OSError, ValueError, RuntimeError) as e:
        print(f"ros2_pose_node: parameter model: {e}", file=sys.stderr)
        node.destroy_node()
        rclpy.shutdown()
        return 2
    state = {"K": None, "refused": None}
    publisher = node.create_publisher(PoseWithCovarianceStamped, pose_topic, 10)

    def on_camera_info(info):
        try:
            state["K"] = camera_matrix(info, rectified=rectified)
            state["refused"] = None
        except ValueError as e:
            state["K"] = None
            if str(e) != state["refused"]:  # once per distinct refusal, not at the camera's rate
                log.error(str(e))
                state["refused"] = str(e)

    def on_image(msg):
        if state["K"] is None:
            log.warning("no usable camera_info yet: image skipped", throttle_duration_sec=5.0)
            return
        try:
            result = estimator.track(image_to_rgb(msg), state["K"])
        except ValueError as e:  # an encoding or a frame the model cannot take
            log.error(str(e), throttle_duration_sec=5.0)
            return
        fields = pose_with_covariance(result, msg.header, frame_id or None)
        if fields is None:
            log.debug(f"no pose: {result.status} {result.message}".rstrip())
            return
        out = PoseWithCovarianceStamped()
        out.header.stamp = fields["header"]["stamp"]
        out.header.frame_id = fields["header"]["frame_id"]
        pose = fields["pose"]["pose"]
        for k, v in pose["position"].items():
            setattr(out.pose.pose.position, k, v)
        for k, v in pose["orientation"].items():
            setattr(out.pose.pose.orientation, k, v)
        out.pose.covariance = fields["pose"]["covariance"]
        publisher.publish(out)

    node.create_subscription(CameraInfo, info_topic, on_camera_info, 10)
    node.create_subscription(Image, image_topic, on_image, 10)
    log.info(f"{model}: {image_topic} + {info_topic} → {pose_topic}")
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
