"""A calibrated camera: the pinhole ``K`` plus OpenCV's lens distortion, and the camera-file reader.

**The model** is OpenCV's (``cv2.projectPoints`` / ``cv2.undistortPoints``): a camera-frame point
``(X, Y, Z)`` → ``(x, y) = (X/Z, Y/Z)`` → distorted ``(x', y')`` with the coefficients
``dist = (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, τx, τy]]]])`` — 4, 5 (plumb bob),
8 (rational polynomial), 12 (+ thin prism) or 14 (+ tilted sensor) numbers — → pixel ``K·(x', y', 1)``.
No coefficients, or all zero, is the pinhole camera of docs/ARCHITECTURE.md §1: every function here then
gives exactly what the pinhole functions give.  Refused, with a ``ValueError`` naming the file and the
model: fisheye / equidistant (Kannala–Brandt, ``cv2.fisheye``), and any ROS ``distortion_model`` other
than ``plumb_bob`` and ``rational_polynomial`` — those are other projections, not more coefficients.

**Distorted frames in the pipeline** can be handled two ways (``hvnet.runtime.PoseEstimator``'s
``undistort`` setting): undistort the *keypoints* the network finds on the distorted frame before PnP
(:meth:`Camera.undistort_points`, covariances through the map's Jacobian), or undistort the *frame*
(:meth:`Camera.undistort_image`, maps cached per image size) and run the pinhole pipeline on it.  The
keypoint path is the default: it was measured as accurate as the frame path and cheaper, since it maps K
points instead of resampling every pixel (docs/BENCHMARKS.md, "Lens distortion: undistorting keypoints or
frames").

**Camera files** (:func:`load_camera`): JSON with ``K`` (3×3 or 9 numbers), ``cam_K`` (BOP's
``scene_camera.json`` entry), ``cameraMatrix`` (SPEED+'s ``camera.json``), ``camera_matrix`` or
``fx, fy, cx, cy`` (BOP's ``camera.json``), with ``distCoeffs`` / ``dist_coeffs`` /
``distortion_coefficients`` / ``D`` and the image size as ``image_width`` / ``image_height``,
``width`` / ``height`` or ``Nu`` / ``Nv`` (other keys, e.g. ``depth_scale``, are ignored); OpenCV
``FileStorage`` YAML / XML (``camera_matrix``, ``distortion_coefficients``, ``image_width``,
``image_height``, as OpenCV's calibration sample writes them); ROS ``camera_info`` YAML
(``camera_matrix: {rows, cols, data}``, ``distortion_model``, ``distortion_coefficients``,
``image_width`` / ``image_height``, as ``camera_calibration`` writes it; a ``sensor_msgs/CameraInfo``
dump's ``K`` / ``D`` / ``width`` / ``height`` too).  numpy + OpenCV (PyYAML, imported only for YAML that
is not OpenCV's).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hvnet.common.checks import as_float_array, check_camera_matrix, check_finite, check_shape

__all__ = [
    "Camera",
    "DIST_LENGTHS",
    "ROS_MODELS",
    "UNDISTORT_MODES",
    "load_camera",
    "camera_from_mapping",
]

#: The coefficient counts of OpenCV's model (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]).
DIST_LENGTHS = (0, 4, 5, 8, 12, 14)
#: How a pipeline handles a distorted frame (module docstring): undistort the keypoints before PnP (the
#: default, first) or the whole frame before the network.
UNDISTORT_MODES = ("keypoints", "frame")
#: ROS ``distortion_model`` values read, and the coefficient counts each allows.
ROS_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,)}
#: Models that are another projection, named in the refusal.
_OTHER_PROJECTIONS = ("fisheye", "equidistant", "kannala_brandt", "kb4", "omni", "unified", "double_sphere")

_K_KEYS = ("K", "cam_K", "cameraMatrix", "camera_matrix")
_DIST_KEYS = ("distCoeffs", "dist_coeffs", "distortion_coefficients", "D")
_SIZE_KEYS = (("image_height", "image_width"), ("height", "width"), ("Nv", "Nu"))
#: Iterations of the undistortion's fixed point (OpenCV's default 5 leaves pixels of error at a
#: strongly distorted corner) and its stopping step (normalised coordinates).
_UNDISTORT_ITERATIONS = 100
_UNDISTORT_EPS = 1e-12
#: Step of the central differences of the undistortion's Jacobian, px.
_JACOBIAN_STEP_PX = 0.5


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole ``K`` (3, 3) with OpenCV's distortion ``dist`` (0, 4, 5, 8, 12 or 14 numbers).

    size: (H, W) of the images it was calibrated for, or None.  ``np.asarray(camera)`` is ``K``, so code
    that needs only the pinhole part (a box from projected points) takes a Camera where it takes a K.
    """

    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    size: tuple[int, int] | None = None

    def __post_init__(self):
        object.__setattr__(self, "K", check_camera_matrix(self.K, "K").copy())
        d = check_finite(as_float_array(self.dist, "dist").reshape(-1), "dist")
        if d.size not in DIST_LENGTHS:
            raise ValueError(
                f"dist: OpenCV's model has 4, 5, 8, 12 or 14 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6 …]]), got {d.size}"
            )
        object.__setattr__(self, "dist", d.copy())
        if self.size is not None:
            h, w = (int(v) for v in self.size)
            if h <= 0 or w <= 0:
                raise ValueError(f"size: expected (H, W) > 0, got {self.size}")
            object.__setattr__(self, "size", (h, w))
        object.__setattr__(self, "_maps", {})

    def __array__(self, dtype=None, copy=None):
        return self.K if dtype is None else self.K.astype(dtype)

    @property
    def has_distortion(self) -> bool:
        """Any coefficient non-zero (all zero is the pinhole camera)."""
        return bool(np.any(self.dist != 0.0))

    @property
    def pinhole(self) -> Camera:
        """The same K without distortion (the camera of :meth:`undistort_image`'s frames)."""
        return Camera(self.K, size=self.size)

    def to_dict(self) -> dict:
        """``{"K": 3×3, "dist_coeffs": [...], "size": [H, W] | None}`` (plain lists)."""
        return {
            "K": self.K.tolist(),
            "dist_coeffs": self.dist.tolist(),
            "size": None if self.size is None else list(self.size),
        }

    # ------------------------------------------------------------------ points

    def project(self, points_3d, R, t) -> np.ndarray:
        """Model points (N, 3) mm with the pose ``R_m2c`` (3, 3), ``t_m2c`` (3,) → distorted pixels (N, 2)."""
        from hvnet.geometry.camera import project

        if not self.has_distortion:
            return project(points_3d, self.K, R, t)
        import cv2

        X = check_finite(check_shape(as_float_array(points_3d, "points_3d"), (None, 3), "points_3d"), "points_3d")
        rvec, _ = cv2.Rodrigues(np.asarray(R, np.float64))
        uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, np.asarray(t, np.float64).reshape(3, 1), self.K, self.dist)
        return uv.reshape(-1, 2)

    def distort_points(self, points_2d) -> np.ndarray:
        """Pixels (N, 2) of the pinhole camera ``K`` → the pixels this lens puts them at."""
        uv = self._points(points_2d)
        if not self.has_distortion or uv.shape[0] == 0:
            return uv.copy()
        import cv2

        xy = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(self.K).T
        out, _ = cv2.projectPoints(xy.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
        return out.reshape(-1, 2)

    def undistort_points(self, points_2d) -> np.ndarray:
        """Distorted pixels (N, 2) → the pixels of the pinhole camera ``K`` (OpenCV's ``undistortPoints``
        iterated to convergence; the inverse of :meth:`distort_points`)."""
        uv = self._points(points_2d)
        if not self.has_distortion or uv.shape[0] == 0:
            return uv.copy()
        import cv2

        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _UNDISTORT_ITERATIONS, _UNDISTORT_EPS)
        src = uv.reshape(-1, 1, 2)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
            out = cv2.undistortPointsIter(src, self.K, self.dist, None, self.K, criteria)
        else:  # OpenCV 5: undistortPoints takes the criteria
            out = cv2.undistortPoints(src, self.K, self.dist, R=None, P=self.K, criteria=criteria)
        return out.reshape(-1, 2)

    def undistort_covariances(self, points_2d, covariances) -> np.ndarray:
        """Covariances (N, 2, 2) px² at distorted pixels (N, 2) → at their undistorted pixels: ``J Σ Jᵀ``,
        ``J`` the undistortion's Jacobian at each point (central differences)."""
        uv = self._points(points_2d)
        S = check_shape(as_float_array(covariances, "covariances"), (uv.shape[0], 2, 2), "covariances")
        if not self.has_distortion or uv.shape[0] == 0:
            return S.copy()
        h = _JACOBIAN_STEP_PX
        steps = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        moved = self.undistort_points((uv[:, None, :] + steps[None]).reshape(-1, 2)).reshape(-1, 4, 2)
        J = np.stack([(moved[:, 0] - moved[:, 1]) / (2 * h), (moved[:, 2] - moved[:, 3]) / (2 * h)], axis=-1)
        return J @ S @ np.swapaxes(J, -1, -2)

    @staticmethod
    def _points(points_2d) -> np.ndarray:
        return check_finite(check_shape(as_float_array(points_2d, "points_2d"), (None, 2), "points_2d"), "points_2d")

    # ------------------------------------------------------------------ images

    def undistort_image(self, image, interpolation: int | None = None) -> np.ndarray:
        """A frame of this camera → the frame the pinhole ``K`` would have taken (same size; black where the
        lens saw nothing).  The maps (``cv2.initUndistortRectifyMap``) are cached per image size."""
        import cv2

        if not self.has_distortion:
            return image
        mx, my = self._map("undistort", image.shape[:2])
        return cv2.remap(image, mx, my, cv2.INTER_LINEAR if interpolation is None else interpolation, borderValue=0)

    def distort_image(self, image, interpolation: int | None = None) -> np.ndarray:
        """A pinhole frame of ``K`` → the frame this lens takes (same size): each output pixel samples the
        pinhole frame at its :meth:`undistort_points` (the inverse map; ``cv2.remap``, maps cached per size).
        Masks and labels: ``interpolation=cv2.INTER_NEAREST``."""
        import cv2

        if not self.has_distortion:
            return image
        mx, my = self._map("distort", image.shape[:2])
        return cv2.remap(image, mx, my, cv2.INTER_LINEAR if interpolation is None else interpolation, borderValue=0)

    def _map(self, kind: str, hw) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        h, w = int(hw[0]), int(hw[1])
        key = (kind, h, w)
        if key not in self._maps:
            if kind == "undistort":
                maps = cv2.initUndistortRectifyMap(self.K, self.dist, None, self.K, (w, h), cv2.CV_32FC1)
            else:
                ys, xs = np.mgrid[0:h, 0:w]
                src = self.undistort_points(np.c_[xs.ravel(), ys.ravel()].astype(np.float64))
                maps = (src[:, 0].reshape(h, w).astype(np.float32), src[:, 1].reshape(h, w).astype(np.float32))
            self._maps[key] = maps
        return self._maps[key]


# ---------------------------------------------------------------------- reading camera files


def load_camera(path) -> Camera:
    """The camera of a file (module docstring): JSON, OpenCV ``FileStorage`` YAML / XML or ROS
    ``camera_info`` YAML.  ``FileNotFoundError`` when it is missing; ``ValueError`` naming the file for
    anything it cannot read (bad syntax, no camera matrix, a refused distortion model)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"camera: no such file: {path}" if not path.exists() else f"camera: {path} is not a file"
        )
    suffix = path.suffix.lower()
    text = path.read_text(encoding="utf-8", errors="replace")
    head = text.lstrip()
    if suffix == ".xml" or head.startswith(("%YAML", "<?xml", "<opencv_storage")) or "!!opencv-matrix" in text:
        raw = _read_file_storage(path)
    elif suffix in (".yaml", ".yml"):
        raw = _read_yaml(path, text)
    else:
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"camera: {path} is not valid JSON ({exc})") from None
    return camera_from_mapping(raw, path)


def camera_from_mapping(raw, where) -> Camera:
    """A :class:`Camera` from a parsed camera file (module docstring's keys); ``where`` names it in errors."""
    if not isinstance(raw, dict):
        raise ValueError(
            f"camera: {where} needs a JSON object (or a YAML mapping) with fx, fy, cx, cy or K (3x3) or cam_K "
            f"or cameraMatrix, got {type(raw).__name__}"
        )
    model = raw.get("distortion_model")
    _check_model(model, raw, where)
    K = _camera_matrix(raw, where)
    dist = np.zeros(0)
    for key in _DIST_KEYS:
        if raw.get(key) is not None:
            dist = _numbers(raw[key], where, key).reshape(-1)
            break
    if isinstance(model, str) and model.lower() in ROS_MODELS and dist.size not in ROS_MODELS[model.lower()]:
        raise ValueError(
            f"camera: {where}: distortion_model {model} has {ROS_MODELS[model.lower()][0]} coefficients, "
            f"got {dist.size}"
        )
    size = None
    for kh, kw in _SIZE_KEYS:
        if raw.get(kh) is not None and raw.get(kw) is not None:
            size = (_integer(raw[kh], where, kh), _integer(raw[kw], where, kw))
            break
    try:
        return Camera(K, dist, size)
    except ValueError as exc:
        raise ValueError(f"camera {where}: {exc}") from None


def _check_model(model, raw, where) -> None:
    named = [str(model)] if model is not None else []
    for key in ("model", "camera_model", "projection_model", "distortion_type"):
        if isinstance(raw.get(key), str):
            named.append(raw[key])
    for name in named:
        low = name.lower()
        if low in ROS_MODELS or low in ("pinhole", "opencv", "radtan", "radial-tangential", "plumb bob"):
            continue
        other = any(p in low for p in _OTHER_PROJECTIONS)
        raise ValueError(
            f"camera: {where}: distortion model {name!r} is not supported"
            + (" (a fisheye / equidistant lens is another projection)" if other else "")
            + "; hvnet reads OpenCV's pinhole model with 4, 5, 8, 12 or 14 coefficients (ROS plumb_bob, "
            "rational_polynomial): calibrate with that model or give frames undistorted by your own tools"
        )


def _camera_matrix(raw: dict, where) -> np.ndarray:
    for key in _K_KEYS:
        if raw.get(key) is not None:
            K = _numbers(raw[key], where, key)
            if K.size != 9:
                raise ValueError(f"camera: {where}: {key} must have 9 numbers, got {K.size}")
            return K.reshape(3, 3)
    if all(k in raw for k in ("fx", "fy", "cx", "cy")):
        try:
            fx, fy, cx, cy = (float(raw[k]) for k in ("fx", "fy", "cx", "cy"))
        except (TypeError, ValueError):
            raise ValueError(f"camera: {where}: fx, fy, cx, cy must be numbers") from None
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    raise ValueError(
        f"camera: {where} needs a JSON object with fx, fy, cx, cy or K (3x3) or cam_K or cameraMatrix "
        f"(or an OpenCV / ROS camera_matrix), got {sorted(raw)}"
    )


def _numbers(value, where, key) -> np.ndarray:
    """A matrix or list as numbers: nested lists, or OpenCV / ROS ``{rows, cols, data}``."""
    if isinstance(value, dict):
        if "data" not in value:
            raise ValueError(f"camera: {where}: {key} must be a list of numbers or {{rows, cols, data}}")
        value = value["data"]
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"camera: {where}: {key} must hold numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"camera: {where}: {key} must hold finite numbers, got {arr.ravel().tolist()}")
    return arr


def _integer(value, where, key) -> int:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"camera: {where}: {key} must be a number of pixels, got {value!r}") from None
    if v != int(v) or v <= 0:
        raise ValueError(f"camera: {where}: {key} must be a positive whole number of pixels, got {value!r}")
    return int(v)


def _read_file_storage(path: Path) -> dict:
    """The top-level nodes of an OpenCV ``FileStorage`` file as plain values (matrices as arrays)."""
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise ValueError(f"camera: {path} is not an OpenCV FileStorage file ({str(exc).strip()})") from None
    try:
        if not fs.isOpened():
            raise ValueError(f"camera: {path} could not be opened as an OpenCV FileStorage file")
        root = fs.root()
        return {k: _node_value(root.getNode(k)) for k in root.keys()}
    finally:
        fs.release()


def _node_value(node):
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return node.real()
    if node.isString():
        return node.string()
    if node.isSeq():
        return [_node_value(node.at(i)) for i in range(node.size())]
    if node.isMap():
        mat = node.mat()
        if mat is not None:
            return np.asarray(mat, np.float64)
        return {k: _node_value(node.getNode(k)) for k in node.keys()}
    return None


def _read_yaml(path: Path, text: str) -> dict:
    try:
        import yaml
    except ImportError:
        raise ValueError(
            f"camera: {path}: reading a ROS camera_info YAML needs PyYAML (pip install pyyaml), or give the "
            "camera as JSON"
        ) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"camera: {path} is not valid YAML ({str(exc).splitlines()[0]})") from None
