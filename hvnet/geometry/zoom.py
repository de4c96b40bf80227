"""Object-centric zoom-in: box → scale-normalised square crop → and back, exactly.

Conventions: docs/ARCHITECTURE.md §1 (pixel centres at integers, x right, y down; boxes
``(x0, y0, x1, y1)`` in pixels, inclusive pixel centres, so a one-pixel box has x0 = x1).

The crop of a box is one 2D map ``A = [[s, 0, bx], [0, s, by]]`` (frame pixel → crop pixel):
the box centre c goes to the crop centre ``((S − 1) / 2, (S − 1) / 2)`` and the box's longer
side × (1 + padding) spans the crop's S pixels, ``s = S / (max(w, h) · (1 + padding))`` with
w, h the box's extent in pixels (x1 − x0 + 1).  Because A is an isotropic scale plus a
translation it is exactly a new pinhole camera, ``K' = A₃ K`` (A₃ = A with the row [0, 0, 1]):
fx, fy, cx, cy scale and shift, R and t do not change, and
``project(X, K', R, t) = A · project(X, K, R, t)`` for every point.  Keypoints found in the crop
go back with the inverse map (:func:`invert_affine`), their 2×2 covariances with
``L Σ Lᵀ``, ``L = 1 / s`` (:func:`covariance_to_frame`), and PnP runs with the frame's K.

Training draws the box from the ground-truth visible mask and jitters it the way CDPN /
GDR-Net's *dynamic zoom-in* does (:func:`jitter_box`): the centre moves by up to
``shift`` × the box size, the side scales by 1 ± ``scale``, both uniform.  At test time
the box comes from a localiser (pass 1), or, for sequences, from the previous frame's pose
(:func:`projected_box`).

**Roll normalisation** (optional, ``roll_axis`` set: objects whose only roll cue is small, such as
the docking ring's latch tab).  The crop may also turn the camera about its optical axis by θ:
``A = s · H_θ + b`` with ``H_θ = K Rz(θ) K⁻¹`` (:func:`roll_homography`, an exact camera roll:
R → Rz(θ) R, t → Rz(θ) t, so the crop's camera is ``S K`` with that pose), the box centre still
going to the crop centre.  θ is chosen so that the object's model axis ``roll_axis`` points
straight up in the crop (:func:`derotation_deg`: the direction ``R · axis`` in the camera's
x-y plane turns to −y, :data:`ROLL_TARGET_DEG`).  Training draws it from the ground-truth pose
(plus jitter) for a share of its crops; at test time a first pass without the turn gives a
pose, and pass 2 runs again on the crop turned by that pose's θ; each turned pass's own pose
turns the next crop until the turn settles (:func:`settle_roll`: at most :data:`ROLL_PASSES`
turned passes, stopping once a pose asks for a turn within :data:`ROLL_SETTLED_DEG` of its crop's).
A tracked frame starts from the previous pose's θ, and usually settles at once.  A is still
affine, so the way back (:func:`crop_to_frame`) is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hvnet.common.checks import check_camera_matrix, check_int, is_real_number
from hvnet.geometry.rotations import rot_z

__all__ = [
    "Zoom",
    "box_centre_scale",
    "ZOOM_PADDING",
    "DZI_SCALE",
    "DZI_SHIFT",
    "ZOOM_MIN_SIZE",
    "ZOOM_MAX_SIZE",
    "check_zoom_entry",
    "check_box",
    "box_from_mask",
    "projected_box",
    "box_iou",
    "jitter_box",
    "zoom_affine",
    "invert_affine",
    "affine_points",
    "crop_camera",
    "covariance_to_frame",
    "crop_to_frame",
    "resize_affine",
    "box_to_frame",
    "ROLL_TARGET_DEG",
    "check_roll_axis",
    "roll_homography",
    "roll_angle_deg",
    "derotation_deg",
    "ROLL_PASSES",
    "ROLL_SETTLED_DEG",
    "check_roll_passes",
    "RECENTRE_PASSES",
    "check_recentre_passes",
    "roll_settled",
    "settle_roll",
]

#: Padding of the crop around the box: side = max(w, h) × (1 + padding).  GDR-Net's DZI pad
#: scale 1.5 (CDPN the same): half the box again, so jittered boxes keep the whole object.
ZOOM_PADDING = 0.5
#: The smallest crop side a zoom-in model may have (px).
ZOOM_MIN_SIZE = 8
#: The largest crop side a zoom-in model may train at (px, ``data.zoom.size``).  The crop resamples the
#: object's box to S×S, and the frames of the datasets and cameras hvnet works with are 640×480
#: (LINEMOD, BOP's LM / LM-O, the beacon's camera): a side beyond 1024 px only upsamples pixels the frame
#: does not have, while the network's memory and time grow with S² (a typo such as 100000 asks for a
#: 10¹⁰-pixel crop, an allocation failure long after the data is built).  Four times the GPU
#: recipes' 256 px leaves room for high-resolution cameras.
ZOOM_MAX_SIZE = 1024
#: Dynamic zoom-in jitter (GDR-Net ``DZI_SCALE_RATIO`` / ``DZI_SHIFT_RATIO``, both 0.25).
DZI_SCALE = 0.25
DZI_SHIFT = 0.25
#: Where a roll-normalised crop turns the object's ``roll_axis``: straight up in the image (−y;
#: x right, y down, angles atan2(y, x) in degrees).
ROLL_TARGET_DEG = -90.0
#: The most turned passes of roll normalisation (:func:`settle_roll`) after the plain crop's.  The
#: first pass's roll error shrinks with each turned pass (a network trained on turned crops reads
#: the roll better the closer the crop is to upright); accuracy and latency per value: docs/RESULTS.md
#: §0b and docs/BENCHMARKS.md, "Roll normalisation's turned passes".
ROLL_PASSES = 4
#: A turned pass whose own pose asks for a turn within this many degrees of its crop's settles the
#: roll (no further pass): well inside the training crops' roll jitter (``data.zoom.roll_jitter_deg``).
ROLL_SETTLED_DEG = 2.0
#: The recentre passes after pass 2 (and after roll normalisation's turned passes): pass 2 again on the crop
#: of the box the last pose projects (:func:`projected_box` of the tracking points, as the tracker's next
#: box); 0: none, the first crop's result stands.
RECENTRE_PASSES = 0
#: ``roll_axis`` has no usable roll when it lies within this sine of the optical axis (≈ 3°).
_ROLL_MIN_SINE = 0.05


def check_zoom_entry(zoom, name: str = "zoom") -> dict:
    """A zoom-in model's ``zoom`` entry, the one form that a checkpoint, an export and its file's
    metadata carry: ``{"size": S, "padding": p[, "roll_axis": [x, y, z]]}``, S an integer ≥
    :data:`ZOOM_MIN_SIZE`, p a finite number ≥ 0, the axis a non-zero 3-vector (returned unit, the
    key left out when null).  Anything else is a ValueError naming ``name`` and the field."""
    keys = {"size", "padding", "roll_axis"}
    if not isinstance(zoom, Mapping) or not {"size", "padding"} <= set(zoom) <= keys:
        raise ValueError(f"{name}: expected {{'size': S, 'padding': p[, 'roll_axis': [x, y, z]]}}, got {zoom!r}")
    size = check_int(zoom["size"], f"{name}.size", ZOOM_MIN_SIZE)
    if not (is_real_number(zoom["padding"]) and zoom["padding"] >= 0):
        raise ValueError(f"{name}.padding: expected a finite number >= 0, got {zoom['padding']!r}")
    padding = float(zoom["padding"])
    axis = check_roll_axis(zoom.get("roll_axis"), f"{name}.roll_axis")
    return {"size": size, "padding": padding} | ({} if axis is None else {"roll_axis": [float(v) for v in axis]})


@dataclass(frozen=True, eq=False)
class Zoom:
    """THE zoom-in of a model, from ``data.zoom`` / ``model.localizer`` through the checkpoint and the ONNX
    metadata back to the runtime (docs/ARCHITECTURE.md §2.3).

    size: S, the keypoint network's S×S crop (px, ≥ :data:`ZOOM_MIN_SIZE`).  padding: p, side = max(w, h) ·
    (1 + p).  roll_axis: (3,) unit model-frame direction of roll normalisation, or None.  localizer_size:
    (h, w) the localiser's input (pass 1; None: the box is given, e.g. ``crop=gt``).  track_points: (N, 3) mm
    model points whose projected box is the next frame's while tracking, or None (a runtime then uses the
    3D box's corners or the keypoints).  The checkpoint's and the metadata's ``zoom`` entry is
    :meth:`entry` (``{"size", "padding"[, "roll_axis"]}``, :func:`check_zoom_entry`); the localiser's size and
    the tracking points travel beside it (``localizer.input_size``, ``track_points_3d``).
    """

    size: int
    padding: float
    roll_axis: tuple | None = None
    localizer_size: tuple | None = None
    track_points: np.ndarray | None = None

    def __post_init__(self):
        e = check_zoom_entry(
            {"size": self.size, "padding": self.padding}
            | ({} if self.roll_axis is None else {"roll_axis": list(self.roll_axis)}),
            "zoom",
        )
        object.__setattr__(self, "size", e["size"])
        object.__setattr__(self, "padding", e["padding"])
        object.__setattr__(self, "roll_axis", None if "roll_axis" not in e else tuple(e["roll_axis"]))
        if self.localizer_size is not None:
            loc = tuple(check_int(v, "zoom.localizer_size", 1) for v in self.localizer_size)
            if len(loc) != 2:
                raise ValueError(f"zoom.localizer_size: expected (h, w) px, got {self.localizer_size!r}")
            object.__setattr__(self, "localizer_size", loc)
        if self.track_points is not None:
            pts = np.asarray(self.track_points, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or not len(pts) or not np.isfinite(pts).all():
                raise ValueError(f"zoom.track_points: expected finite (N, 3) mm, got shape {pts.shape}")
            object.__setattr__(self, "track_points", pts)

    @classmethod
    def from_entry(cls, entry, name: str = "zoom", *, localizer_size=None, track_points=None) -> Zoom | None:
        """A checkpoint's / file's ``zoom`` entry (:func:`check_zoom_entry`; a Zoom passes through) → Zoom;
        None → None."""
        if entry is None or isinstance(entry, Zoom):
            return entry
        e = check_zoom_entry(entry, name)
        axis = e.get("roll_axis")
        return cls(e["size"], e["padding"], None if axis is None else tuple(axis), localizer_size, track_points)

    def entry(self) -> dict:
        """The ``zoom`` entry of a checkpoint and of the ONNX metadata: ``{"size", "padding"[, "roll_axis"]}``."""
        return {"size": self.size, "padding": self.padding} | (
            {} if self.roll_axis is None else {"roll_axis": list(self.roll_axis)}
        )

    def affine(self, box, K=None, theta_deg: float = 0.0) -> np.ndarray:
        """The frame → crop map of ``box`` (:func:`zoom_affine`)."""
        return zoom_affine(box, self.size, self.padding, K, theta_deg)

    def derotation(self, R_m2c) -> float | None:
        """The crop's camera roll for an object at ``R_m2c`` (:func:`derotation_deg`); None: no roll
        normalisation, or no roll to read."""
        return None if self.roll_axis is None or R_m2c is None else derotation_deg(R_m2c, self.roll_axis)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Zoom):
            return NotImplemented
        same_pts = (self.track_points is None) == (other.track_points is None) and (
            self.track_points is None or np.array_equal(self.track_points, other.track_points)
        )
        return (self.size, self.padding, self.roll_axis, self.localizer_size) == (
            other.size,
            other.padding,
            other.roll_axis,
            other.localizer_size,
        ) and same_pts

    __hash__ = None


def check_box(box, name: str = "box") -> np.ndarray:
    """(4,) float64 ``(x0, y0, x1, y1)`` with x0 ≤ x1, y0 ≤ y1, finite; else ValueError naming ``name``."""
    try:
        b = np.asarray(box, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 4 finite numbers (x0, y0, x1, y1), got {box!r}") from None
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise ValueError(f"{name}: expected 4 finite numbers (x0, y0, x1, y1), got {box!r}")
    if b[2] < b[0] or b[3] < b[1]:
        raise ValueError(f"{name}: expected x0 <= x1 and y0 <= y1, got {b.tolist()}")
    return b


def box_from_mask(mask) -> np.ndarray | None:
    """The bounding box (4,) of a bool mask's true pixels (inclusive), or None when it is empty."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W), got {m.shape}")
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(m.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1], rows[-1]], dtype=np.float64)


def projected_box(points, K, R_m2c, t_m2c) -> np.ndarray | None:
    """The box of model points (N, 3) mm projected with (K, R, t); None when any is behind the camera."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    Xc = P @ np.asarray(R_m2c, dtype=np.float64).T + np.asarray(t_m2c, dtype=np.float64).reshape(3)
    if P.shape[0] == 0 or np.any(Xc[:, 2] <= 1e-6):
        return None
    uv = Xc @ check_camera_matrix(K).T
    uv = uv[:, :2] / uv[:, 2:3]
    if not np.all(np.isfinite(uv)):
        return None
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def box_iou(a, b) -> float:
    """Intersection over union of two inclusive pixel boxes (each pixel has area 1)."""
    a, b = check_box(a, "a"), check_box(b, "b")
    iw = min(a[2], b[2]) - max(a[0], b[0]) + 1.0
    ih = min(a[3], b[3]) - max(a[1], b[1]) + 1.0
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    area = lambda x: (x[2] - x[0] + 1.0) * (x[3] - x[1] + 1.0)  # noqa: E731
    return float(inter / (area(a) + area(b) - inter))


def jitter_box(box, rng, scale: float = DZI_SCALE, shift: float = DZI_SHIFT) -> np.ndarray:
    """Dynamic zoom-in: centre + U(−shift, shift) × (w, h), size × U(1 − scale, 1 + scale)."""
    b = check_box(box)
    if not (0.0 <= float(scale) < 1.0) or not (0.0 <= float(shift) <= 1.0):
        raise ValueError(f"scale, shift: expected 0 <= scale < 1 and 0 <= shift <= 1, got {scale}, {shift}")
    w, h = b[2] - b[0] + 1.0, b[3] - b[1] + 1.0
    c = np.array([(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0])
    c = c + rng.uniform(-shift, shift, size=2) * np.array([w, h])
    f = float(rng.uniform(1.0 - scale, 1.0 + scale))
    hw, hh = (w * f - 1.0) / 2.0, (h * f - 1.0) / 2.0
    return np.array([c[0] - max(hw, 0.0), c[1] - max(hh, 0.0), c[0] + max(hw, 0.0), c[1] + max(hh, 0.0)])


def box_centre_scale(box, size: int, padding: float) -> tuple[np.ndarray, float]:
    """THE box → crop rule (module docstring), of inference's crop and of training's jittered one: the
    box's centre (2,) px and the scale ``s = S / side``, ``side = max(w, h) · (1 + padding)``."""
    b = np.asarray(box, dtype=np.float64)
    side = max(b[2] - b[0] + 1.0, b[3] - b[1] + 1.0) * (1.0 + float(padding))
    return np.array([(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0]), int(size) / side


def zoom_affine(box, size: int, padding: float = ZOOM_PADDING, K=None, theta_deg: float = 0.0) -> np.ndarray:
    """The (2, 3) frame → crop map of ``box`` into an S×S crop (module docstring); ``theta_deg`` ≠ 0
    also rolls the camera by θ about its optical axis (needs the frame's camera ``K``)."""
    b = check_box(box)
    S = int(size)
    if S < 1:
        raise ValueError(f"size: expected a positive crop side, got {size}")
    if not (float(padding) >= 0.0 and math.isfinite(float(padding))):
        raise ValueError(f"padding: expected a finite value >= 0, got {padding}")
    theta = float(theta_deg)
    if not math.isfinite(theta):
        raise ValueError(f"theta_deg: expected a finite angle, got {theta_deg!r}")
    c, s = box_centre_scale(b, S, padding)
    if theta == 0.0:
        t = (S - 1) / 2.0 - s * c
        return np.array([[s, 0.0, t[0]], [0.0, s, t[1]]])
    if K is None:
        raise ValueError("K: a rolled crop (theta_deg != 0) needs the frame's camera matrix")
    H = roll_homography(K, theta)
    c_rot = H[:, :2] @ c + H[:, 2]
    A = s * H
    A[:, 2] += (S - 1) / 2.0 - s * c_rot
    return A


def roll_homography(K, theta_deg: float) -> np.ndarray:
    """The image map of a camera roll by ``theta_deg`` about the optical axis:
    ``H = K Rz(θ) K⁻¹`` as a (2, 3) affine (its last row is exactly [0, 0, 1]).
    Positive θ turns the image clockwise on screen (x right, y down)."""
    K = check_camera_matrix(K)
    if float(theta_deg) == 0.0:
        return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    H = K @ rot_z(theta_deg) @ np.linalg.inv(K)
    return H[:2] / H[2, 2]


def check_roll_axis(axis, name: str = "roll_axis") -> np.ndarray | None:
    """None, or a unit (3,) float64 model-frame direction; else ValueError naming ``name``."""
    if axis is None:
        return None
    try:
        a = np.asarray(axis, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected null or 3 numbers (a model-frame direction), got {axis!r}") from None
    n = float(np.linalg.norm(a)) if a.shape == (3,) and np.all(np.isfinite(a)) else 0.0
    if n < 1e-9:
        raise ValueError(f"{name}: expected null or a non-zero finite 3-vector (a model-frame direction), got {axis!r}")
    return a / n


def roll_angle_deg(R_m2c, axis) -> float | None:
    """The angle (degrees, atan2(y, x)) of the object's model direction ``axis`` in the camera's
    x-y plane under ``R_m2c``; None when it is within ~3° of the optical axis (no roll to read).
    A camera roll by θ (R → Rz(θ) R) adds exactly θ."""
    a = check_roll_axis(axis, "axis")
    if a is None:
        raise ValueError("axis: expected a model-frame direction, got None")
    v = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3) @ a
    if math.hypot(v[0], v[1]) < _ROLL_MIN_SINE * float(np.linalg.norm(v)):
        return None
    return math.degrees(math.atan2(v[1], v[0]))


def derotation_deg(R_m2c, axis) -> float | None:
    """The camera roll θ in (−180°, 180°] that turns ``axis`` to :data:`ROLL_TARGET_DEG` under
    ``R_m2c`` (the roll-normalised crop's θ); None when ``axis`` has no roll (:func:`roll_angle_deg`)."""
    ang = roll_angle_deg(R_m2c, axis)
    if ang is None:
        return None
    d = (ROLL_TARGET_DEG - ang) % 360.0
    return d - 360.0 if d > 180.0 else d


def check_roll_passes(n, name: str = "roll_passes") -> int:
    """A number of turned passes, an int >= 1; else ValueError naming ``name``."""
    return check_int(n, name, 1)


def check_recentre_passes(n, name: str = "recentre_passes") -> int:
    """A number of recentre passes, an int >= 0 (0: none); else ValueError naming ``name``."""
    return check_int(n, name, 0)


def roll_settled(theta_deg: float, turn_deg: float, tol_deg: float = ROLL_SETTLED_DEG) -> bool:
    """Whether a crop turned by ``theta_deg`` is settled for a pose asking for ``turn_deg``: the two
    within ``tol_deg`` on the circle."""
    return abs((float(turn_deg) - float(theta_deg) + 180.0) % 360.0 - 180.0) <= float(tol_deg)


def settle_roll(results, thetas, run, pose_of, turn_of, merge, passes: int = ROLL_PASSES, tol_deg=ROLL_SETTLED_DEG):
    """Roll normalisation's turned passes for a batch (module docstring), shared by ``hvnet eval`` and
    the onboard runtime.

    results: one pass's result per item (None: nothing to refine); thetas: the roll (degrees) each
    result's crop was turned by.  ``run(indices, thetas) -> list`` runs pass 2 on those items' crops
    turned by those thetas (a None entry: that item's pass failed; a None list: all failed).
    ``pose_of(index, result) -> R_m2c | None``; ``turn_of(R_m2c) -> θ | None`` (no roll to read);
    ``merge(old, new, use_new) -> result``: the item's result after a turned pass (``use_new`` False:
    the turned pass gave no pose, the old result stays; both add their times).  An item stops when
    its pose asks for no turn or one within ``tol_deg`` of its crop's (:func:`roll_settled`), when a
    turned pass gives no pose, or after ``passes`` turned passes.  Returns ``(results, thetas)``
    (new lists).
    """
    results, thetas = list(results), [float(t) for t in thetas]
    poses = [None if r is None else pose_of(i, r) for i, r in enumerate(results)]
    active = [i for i, R in enumerate(poses) if R is not None]
    for _ in range(check_roll_passes(passes, "passes")):
        todo, turns = [], []
        for i in active:
            turn = turn_of(poses[i])
            if turn is not None and not roll_settled(thetas[i], turn, tol_deg):
                todo.append(i)
                turns.append(float(turn))
        if not todo:
            break
        got = run(todo, turns)
        if got is None:
            break
        active = []
        for i, turn, new in zip(todo, turns, got, strict=True):
            R = None if new is None else pose_of(i, new)
            if R is None:  # no pose from the turned crop: the item keeps its result (times added)
                if new is not None:
                    results[i] = merge(results[i], new, False)
                continue
            results[i], thetas[i], poses[i] = merge(results[i], new, True), turn, R
            active.append(i)
    return results, thetas


def invert_affine(A) -> np.ndarray:
    """The inverse (2, 3) map of an invertible (2, 3) affine."""
    A = np.asarray(A, dtype=np.float64)
    if A.shape != (2, 3):
        raise ValueError(f"A: expected shape (2, 3), got {A.shape}")
    L = A[:, :2]
    if abs(np.linalg.det(L)) < 1e-12:
        raise ValueError("A: the affine map is singular")
    Li = np.linalg.inv(L)
    return np.concatenate([Li, -(Li @ A[:, 2])[:, None]], axis=1)


def affine_points(A, points) -> np.ndarray:
    """Map points (..., 2) px with a (2, 3) affine."""
    A = np.asarray(A, dtype=np.float64)
    P = np.asarray(points, dtype=np.float64)
    if P.shape[-1:] != (2,):
        raise ValueError(f"points: expected shape (..., 2), got {P.shape}")
    return P @ A[:, :2].T + A[:, 2]


def crop_camera(K, A) -> np.ndarray:
    """``K' = A₃ K``: the pinhole camera of the crop (A: scale + translation, no rotation)."""
    K = check_camera_matrix(K)
    A = np.asarray(A, dtype=np.float64)
    if A.shape != (2, 3) or abs(A[0, 1]) > 1e-12 or abs(A[1, 0]) > 1e-12:
        raise ValueError(f"A: expected a (2, 3) scale + translation map, got {A.tolist()}")
    K2 = np.vstack([A, [0.0, 0.0, 1.0]]) @ K
    K2[1, 0] = K2[2, 0] = K2[2, 1] = 0.0
    K2[2, 2] = 1.0
    return K2


def covariance_to_frame(cov, A) -> np.ndarray:
    """2×2 keypoint covariances (..., 2, 2) px² of the crop → the frame: ``L Σ Lᵀ``, L = A⁻¹'s linear part."""
    L = invert_affine(A)[:, :2]
    C = np.asarray(cov, dtype=np.float64)
    return L @ C @ L.T


def crop_to_frame(keypoints, covariance, A) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (K, 2) px and covariances (K, 2, 2) px² of the crop → the frame's, through the inverse of
    the frame → crop map ``A`` (the one way back of eval and the runtime)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    return affine_points(invert_affine(A), kp), covariance_to_frame(covariance, A)


def resize_affine(src_size, dst_size) -> np.ndarray:
    """The map of ``cv2.resize`` from (H, W) to (H', W') (pixel centres): x' = (x + 0.5) W'/W − 0.5."""
    (h, w), (h2, w2) = (tuple(int(v) for v in s) for s in (src_size, dst_size))
    if min(h, w, h2, w2) < 1:
        raise ValueError(f"src_size, dst_size: expected positive (H, W), got {src_size}, {dst_size}")
    sx, sy = w2 / w, h2 / h
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])


def box_to_frame(box, A) -> np.ndarray:
    """A box in a resized image's pixels back to the frame through the frame → image map ``A``
    (each pixel's extent is kept: the box's outer edges ±0.5 are mapped, then ∓0.5 again)."""
    b = check_box(box)
    Ai = invert_affine(A)
    lo = affine_points(Ai, b[:2] - 0.5) + 0.5
    hi = affine_points(Ai, b[2:] + 0.5) - 0.5
    return np.concatenate([np.minimum(lo, hi), np.maximum(lo, hi)])
