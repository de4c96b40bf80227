"""Labels from clicked keypoints: photos of a real object + 2D clicks of its known 3D keypoints
→ one pose per photo (PnP) → a BOP scene (`hvnet import-labels`).

Inputs (read and checked before anything is written; bad input is a ``ValueError`` /
``FileNotFoundError`` naming the file or key and the fix):

* the points file, one of
  - hvnet's JSON ``{"keypoints_3d": [[x, y, z], …] (mm, model frame), "images": {"name.png":
    [[u, v] or null, …], …}}``, one ``[u, v]`` (pixels, docs/ARCHITECTURE.md §1) or ``null`` per
    3D keypoint;
  - a labelme JSON file (one image) or a folder of them: ``point`` shapes whose ``label`` is the
    keypoint's index (0-based), the image named by ``imagePath``;
  - a CVAT XML export ("CVAT for images"): ``<image name=…>`` elements holding ``<points
    label="INDEX" points="u,v">`` (a ``<skeleton>``'s points too);
  labelme and CVAT carry no 3D keypoints: they come from ``keypoints_3d`` (a JSON list of
  ``[x, y, z]`` mm, or an object with a ``keypoints_3d`` key);
* the photos (``images/NAME``), the mesh (mm) and the pinhole camera ``K`` with optional OpenCV
  distortion coefficients ``dist``: with them the clicks are undistorted before PnP and the
  photos are undistorted (same ``K``) before they are copied, so the scene is pinhole.

Per image (:func:`solve_label_pose`): at least 4 clicked points; RANSAC (six points or more)
then Levenberg–Marquardt refinement on the inliers; the mean reprojection error over the
inliers.  A pose is refused (one line naming the image and why) when its error is above
``max_reproj_px``, fewer than ``min_inlier_fraction`` of the clicks agree with it, the mesh is
not wholly in front of the camera, its distance is outside ``distance_mm``, or it leaves no
pixel of the object in the image.

Output: a BOP dataset (``models/`` + ``models_info.json`` + ``keypoints_3d.json``,
``camera.json``, ``SPLIT/SCENE/{rgb,mask,mask_visib}/`` and the three scene JSON files) written
with :class:`~hvnet.data.io.bop_writer.BopWriter`, ``overlays/`` (the projected mesh outline,
bounding box and keypoints on each photo, the clicks as crosses) and ``import_labels.json`` (each
imported image's id, clicks, inliers, error).  The masks are the rendered silhouette: ``mask_visib``
equals ``mask`` (occluders in the photo are not known).  An existing import of the same mesh and
keypoints is appended to (images already imported are skipped with a line); any other non-empty
folder is refused; no file of an earlier import is rewritten except the scene's JSON files, which
gain the new entries.
"""

from __future__ import annotations

import hashlib
import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix, dataclass_from_mapping
from hvnet.common.io import file_lock
from hvnet.common.tables import rows_table
from hvnet.data.io.bop_writer import BopWriter, write_camera_json, write_json_atomic, write_models
from hvnet.data.io.mesh import Mesh, load_mesh, units_factor
from hvnet.data.render.api import render
from hvnet.data.synth.scenes import draw_overlay
from hvnet.geometry.pnp import reprojection_errors, solve_pnp

__all__ = [
    "ClickedPoints",
    "ImportLabelsConfig",
    "LabelPose",
    "RECORD_NAME",
    "import_labels",
    "read_points_file",
    "read_keypoints_3d",
    "solve_label_pose",
    "undistort_points",
]

#: The record of an import at the dataset root (what makes a folder one that can be appended to).
RECORD_NAME = "import_labels.json"
#: RANSAC needs more points than the solver's minimal set to tell an outlier; below this, all are used.
MIN_RANSAC_POINTS = 6


@dataclass(frozen=True)
class ImportLabelsConfig:
    """``configs/import_labels.yaml`` less the camera (the adapter reads it into ``K`` / ``dist``)."""

    images: str
    points: str
    mesh: str
    units: str
    out_dir: str
    keypoints_3d: str | None
    obj_id: int
    split: str
    scene_id: int
    max_reproj_px: float
    ransac_threshold_px: float
    min_inlier_fraction: float
    distance_mm: tuple[float, float]
    render_backend: str
    overlays: bool

    def __post_init__(self) -> None:
        units_factor(self.units)  # an unknown unit: named before anything is read
        for key in ("images", "points", "mesh", "out_dir"):
            if not getattr(self, key):
                raise ValueError(
                    f"{key}: required (hvnet import-labels images=DIR points=FILE mesh=PATH camera=FILE out_dir=DIR)"
                )
        if int(self.obj_id) < 1:
            raise ValueError(f"obj_id: must be >= 1 (BOP), got {self.obj_id}")
        if not (float(self.max_reproj_px) > 0 and float(self.ransac_threshold_px) > 0):
            raise ValueError("max_reproj_px, ransac_threshold_px: must be > 0 pixels")
        if not 0.0 < float(self.min_inlier_fraction) <= 1.0:
            raise ValueError(f"min_inlier_fraction: must be in (0, 1], got {self.min_inlier_fraction}")
        near, far = (float(v) for v in self.distance_mm)
        if not 0 < near < far:
            raise ValueError(
                f"distance_mm: expected [near, far] with 0 < near < far (mm), got {list(self.distance_mm)}"
            )
        object.__setattr__(self, "distance_mm", (near, far))

    @classmethod
    def from_mapping(cls, m) -> ImportLabelsConfig:
        return dataclass_from_mapping(cls, m, "import-labels", source="configs/import_labels.yaml")


@dataclass(frozen=True)
class ClickedPoints:
    """keypoints_3d: (K, 3) mm, model frame.  images: ``{name: (K, 2) px}``, NaN where not clicked."""

    keypoints_3d: np.ndarray
    images: dict[str, np.ndarray]
    source: Path


@dataclass(frozen=True)
class LabelPose:
    """The pose of one labelled image.  status: ``"ok"`` or why it is refused (``message``).

    R, t: ``R_m2c``, ``t_m2c`` mm (identity / zero when none).  clicked: (K,) bool, the keypoints
    with a click.  inliers: (K,) bool, the clicks the pose agrees with.  errors_px: (K,) reprojection
    error of each click (NaN where none).  reprojection_px: mean over the inliers (inf when none).
    """

    R: np.ndarray
    t: np.ndarray
    status: str
    message: str
    clicked: np.ndarray
    inliers: np.ndarray
    errors_px: np.ndarray
    reprojection_px: float

    @property
    def ok(self) -> bool:
        return self.status == "ok"


# ----------------------------------------------------------------------------- reading


def _load_json(path: Path, key: str):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{key}: {path} is not valid JSON ({exc}); give a JSON file") from None


def _keypoints_array(raw, where: str) -> np.ndarray:
    try:
        kp = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        kp = np.zeros((0,))
    if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < 4 or not np.all(np.isfinite(kp)):
        raise ValueError(f"{where}: expected a list of at least 4 [x, y, z] (mm, model frame), got {_short(raw)}")
    return kp


def _short(value) -> str:
    text = json.dumps(value) if not isinstance(value, np.ndarray) else repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def read_keypoints_3d(path) -> np.ndarray:
    """(K, 3) mm from a JSON list of ``[x, y, z]`` or an object with a ``keypoints_3d`` key."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "keypoints_3d file not found", str(path))
    raw = _load_json(path, "keypoints_3d")
    if isinstance(raw, dict):
        if "keypoints_3d" not in raw:
            raise ValueError(f"keypoints_3d: {path} has no 'keypoints_3d' key (keys {sorted(raw)})")
        raw = raw["keypoints_3d"]
    return _keypoints_array(raw, f"keypoints_3d: {path}")


def _clicks(raw, num: int, where: str) -> np.ndarray:
    """One image's clicks (list of [u, v] or null) → (num, 2), NaN where null."""
    if not isinstance(raw, list):
        raise ValueError(f"{where}: expected a list of [u, v] or null (one per 3D keypoint), got {_short(raw)}")
    if len(raw) != num:
        raise ValueError(
            f"{where}: {len(raw)} points, but keypoints_3d has {num}; give one [u, v] or null per 3D keypoint, in order"
        )
    out = np.full((num, 2), np.nan)
    for k, p in enumerate(raw):
        if p is None:
            continue
        ok = (
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
        )
        if not ok or not all(math.isfinite(v) for v in p):
            raise ValueError(f"{where}[{k}]: expected [u, v] pixels or null, got {_short(p)}")
        out[k] = p
    return out


def _read_hvnet_json(raw: dict, path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    kp3d = _keypoints_array(raw["keypoints_3d"], f"points: {path}: keypoints_3d")
    images = raw.get("images")
    if not isinstance(images, dict) or not images:
        raise ValueError(
            f"points: {path}: 'images' must be an object {{\"name.png\": [[u, v] or null, ...]}}, not empty"
        )
    clicks = {str(n): _clicks(v, len(kp3d), f"points: {path}: images[{n!r}]") for n, v in images.items()}
    return kp3d, clicks


def _index_label(label, num: int, where: str) -> int:
    try:
        k = int(str(label).strip())
    except ValueError:
        k = -1
    if not 0 <= k < num:
        raise ValueError(
            f"{where}: label {label!r} is not a keypoint index 0..{num - 1}; label each point by its index"
        )
    return k


def _read_labelme(files: Sequence[Path], num: int) -> dict[str, np.ndarray]:
    out = {}
    for f in files:
        raw = _load_json(f, "points")
        if not isinstance(raw, dict) or not isinstance(raw.get("shapes"), list) or "imagePath" not in raw:
            raise ValueError(f"points: {f} is not a labelme file (needs 'shapes' and 'imagePath')")
        name = Path(str(raw["imagePath"]).replace("\\", "/")).name
        pts = np.full((num, 2), np.nan)
        for s in raw["shapes"]:
            if s.get("shape_type", "point") != "point":
                continue
            k = _index_label(s.get("label"), num, f"points: {f}")
            p = s.get("points")
            pts[k] = _clicks([p[0] if isinstance(p, list) and p else p], 1, f"points: {f}: label {k}")[0]
        out[name] = pts
    return out


def _read_cvat(path: Path, num: int) -> dict[str, np.ndarray]:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"points: {path} is not valid XML ({exc}); give a CVAT XML export") from None
    out = {}
    for im in root.iter("image"):
        name = Path(im.get("name", "")).name
        pts = np.full((num, 2), np.nan)
        for p in im.iter("points"):
            k = _index_label(p.get("label"), num, f"points: {path}: image {name!r}")
            try:
                u, v = (float(c) for c in p.get("points", "").split(";")[0].split(","))
            except ValueError:
                raise ValueError(f"points: {path}: image {name!r}: points {p.get('points')!r} is not 'u,v'") from None
            pts[k] = (u, v)
        out[name] = pts
    if not out:
        raise ValueError(f"points: {path} has no <image> elements; give a CVAT for images XML export")
    return out


def read_points_file(path, keypoints_3d=None) -> ClickedPoints:
    """The clicks of a points file (hvnet JSON, labelme JSON file or folder, CVAT XML; module
    docstring).  keypoints_3d: a file for :func:`read_keypoints_3d` (labelme / CVAT: required;
    hvnet JSON: refused, it has its own)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "points file not found", str(path))
    kp3d = read_keypoints_3d(keypoints_3d) if keypoints_3d else None
    if path.is_dir() or path.suffix.lower() == ".xml":
        if kp3d is None:
            raise ValueError(f"points: {path} (labelme / CVAT) has no 3D keypoints; give keypoints_3d=FILE.json")
        if path.is_dir():
            files = sorted(path.glob("*.json"))
            if not files:
                raise ValueError(f"points: {path} holds no labelme .json files")
            return ClickedPoints(kp3d, _read_labelme(files, len(kp3d)), path)
        return ClickedPoints(kp3d, _read_cvat(path, len(kp3d)), path)
    raw = _load_json(path, "points")
    if isinstance(raw, dict) and "shapes" in raw:
        if kp3d is None:
            raise ValueError(f"points: {path} (labelme) has no 3D keypoints; give keypoints_3d=FILE.json")
        return ClickedPoints(kp3d, _read_labelme([path], len(kp3d)), path)
    if not isinstance(raw, dict) or "keypoints_3d" not in raw or "images" not in raw:
        raise ValueError(
            f'points: {path} needs {{"keypoints_3d": [[x, y, z], ...], '
            '"images": {"name.png": [[u, v] or null, ...]}} (or a labelme / CVAT export)'
        )
    if kp3d is not None:
        raise ValueError(f"points: {path} has its own keypoints_3d; leave keypoints_3d=null")
    kp3d, clicks = _read_hvnet_json(raw, path)
    return ClickedPoints(kp3d, clicks, path)


def _image_path(images_dir: Path, name: str) -> Path:
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts or not name:
        raise ValueError(f"points: image name {name!r} must be a path inside images={images_dir}")
    path = images_dir / rel
    if not path.is_file():
        raise FileNotFoundError(
            2, f"points: image {name!r} is not in images= (fix the name or add the photo)", str(path)
        )
    return path


def _read_photo(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; ValueError naming the file when OpenCV cannot decode it."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"images: {path} is not an image OpenCV can read; give PNG or JPEG photos")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


# ----------------------------------------------------------------------------- the pose


def undistort_points(points_2d, K, dist=None) -> np.ndarray:
    """(N, 2) pixels of the distorted photo → the pixels the pinhole camera ``K`` sees
    (``cv2.undistortPoints`` with ``P = K``); unchanged when ``dist`` is None or all zero."""
    x = np.asarray(points_2d, np.float64).reshape(-1, 2)
    if dist is None or not np.any(np.asarray(dist, np.float64)):
        return x
    d = np.asarray(dist, np.float64).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise ValueError(f"dist: expected 4, 5, 8, 12 or 14 finite OpenCV coefficients, got {d.size}")
    K = check_camera_matrix(K, "K")
    return cv2.undistortPoints(x.reshape(-1, 1, 2), K, d, P=K).reshape(-1, 2)


def _refused(n: int, clicked, status: str, message: str, errors=None, inliers=None, R=None, t=None) -> LabelPose:
    return LabelPose(
        R=np.eye(3) if R is None else R,
        t=np.zeros(3) if t is None else t,
        status=status,
        message=message,
        clicked=clicked,
        inliers=np.zeros(n, bool) if inliers is None else inliers,
        errors_px=np.full(n, np.nan) if errors is None else errors,
        reprojection_px=math.inf,
    )


def solve_label_pose(
    points_3d,
    points_2d,
    K,
    dist=None,
    *,
    ransac_threshold_px: float = 8.0,
    max_reproj_px: float = math.inf,
    min_inlier_fraction: float = 0.0,
) -> LabelPose:
    """The pose of one image from its clicks.

    points_3d: (K, 3) mm.  points_2d: (K, 2) pixels of the photo, NaN rows = not clicked.
    K: (3, 3).  dist: OpenCV distortion coefficients of the photo or None (the clicks are
    undistorted first, :func:`undistort_points`).  With :data:`MIN_RANSAC_POINTS` clicks or more,
    RANSAC (threshold ``ransac_threshold_px``) then LM refinement on the inliers; with 4–5, all of
    them, refined.  Refused (status ≠ ``"ok"``): fewer than 4 clicks (``too_few_points``), no pose
    (``pnp_failed``), fewer inliers than ``min_inlier_fraction`` of the clicks (``few_inliers``),
    a mean inlier error above ``max_reproj_px`` (``reprojection``).
    """
    X = np.asarray(points_3d, np.float64)
    x = np.asarray(points_2d, np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or x.shape != (X.shape[0], 2):
        raise ValueError(f"points_2d: expected ({len(X)}, 2) to match points_3d (K, 3), got {x.shape} and {X.shape}")
    n = X.shape[0]
    clicked = np.all(np.isfinite(x), axis=1)
    m = int(clicked.sum())
    if m < 4:
        return _refused(n, clicked, "too_few_points", f"{m} clicked points; PnP needs at least 4")
    xu = np.full_like(x, np.nan)
    xu[clicked] = undistort_points(x[clicked], K, dist)
    use_ransac = m >= MIN_RANSAC_POINTS
    try:
        res = solve_pnp(
            X[clicked],
            xu[clicked],
            K,
            method="epnp" if use_ransac else "sqpnp",
            ransac=use_ransac,
            refine=True,
            ransac_threshold_px=float(ransac_threshold_px),
            ransac_iterations=200,
        )
    except ValueError as exc:
        return _refused(n, clicked, "pnp_failed", str(exc))
    if not res.success:
        why = "no pose agrees with enough of the clicks" if res.status == "ransac_no_consensus" else "no pose"
        return _refused(n, clicked, "pnp_failed", f"{why} ({res.status}); check the clicks and their keypoint order")
    errors = np.full(n, np.nan)
    errors[clicked] = reprojection_errors(X[clicked], xu[clicked], K, res.R, res.t)
    inliers = np.zeros(n, bool)
    inliers[clicked] = res.inliers
    err = float(np.mean(errors[inliers]))
    pose = dict(errors=errors, inliers=inliers, R=res.R, t=res.t)
    n_in = int(inliers.sum())
    if n_in < max(4, math.ceil(min_inlier_fraction * m)):
        return _refused(n, clicked, "few_inliers", f"only {n_in} of {m} clicks agree with one pose", **pose)
    if err > max_reproj_px:
        return _refused(
            n, clicked, "reprojection", f"reprojection error {err:.2f} px > max_reproj_px {max_reproj_px:g}", **pose
        )
    return LabelPose(res.R, res.t, "ok", "", clicked, inliers, errors, err)


def _plausibility(pose: LabelPose, mesh: Mesh, distance_mm: tuple[float, float]) -> str | None:
    """Why an ``ok`` pose is implausible for this mesh (behind the camera, too near or far), or None."""
    z = (mesh.vertices @ pose.R.T + pose.t)[:, 2]
    if float(z.min()) <= 0:
        return "the pose puts the object (partly) behind the camera"
    near, far = distance_mm
    if not near <= float(pose.t[2]) <= far:
        return f"object distance {pose.t[2]:.0f} mm is outside distance_mm [{near:g}, {far:g}]"
    return None


# ----------------------------------------------------------------------------- the output folder


@dataclass
class _Output:
    root: Path
    record: dict
    existing: dict = field(default_factory=dict)  # name -> record entry


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _plan_output(config: ImportLabelsConfig, mesh_path: Path, kp3d: np.ndarray) -> _Output:
    """The output folder: new / empty, or an earlier import of the same mesh, keypoints, object,
    split and scene (appended to); anything else refused naming the difference."""
    root = Path(config.out_dir)
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(20, "out_dir is a file; give a folder", str(root))
    record = {
        "obj_id": int(config.obj_id),
        "split": config.split,
        "scene_id": int(config.scene_id),
        "mesh_sha256": _sha256(mesh_path),
        "units": config.units,
        "keypoints_3d": kp3d.tolist(),
        "images": {},
    }
    if not root.is_dir() or not any(p.name != ".import_labels.lock" for p in root.iterdir()):
        return _Output(root, record)
    rec_path = root / RECORD_NAME
    if not rec_path.is_file():
        raise ValueError(
            f"out_dir: {root} holds files and is not an hvnet import-labels dataset (no {RECORD_NAME}); "
            "give a new or empty folder (nothing was written)"
        )
    old = _load_json(rec_path, "out_dir")
    checks = (("obj_id", "obj_id"), ("split", "split"), ("scene_id", "scene_id"), ("mesh_sha256", "mesh"))
    for key, what in (*checks, ("units", "units")):
        if old.get(key, "mm" if key == "units" else None) != record[key]:
            raise ValueError(
                f"out_dir: {root} was imported with another {what} ({old.get(key)!r}); give a new out_dir "
                "to import these labels (nothing was written)"
            )
    old_kp = np.asarray(old.get("keypoints_3d", []), dtype=np.float64)
    if old_kp.shape != kp3d.shape or not np.allclose(old_kp, kp3d):
        raise ValueError(
            f"out_dir: {root} was imported with other keypoints_3d; give a new out_dir (nothing was written)"
        )
    return _Output(root, old, dict(old.get("images", {})))


def _read_scene(scene_dir: Path) -> tuple[dict, dict, dict]:
    files = ("scene_camera.json", "scene_gt.json", "scene_gt_info.json")
    if not (scene_dir / files[0]).is_file():
        return {}, {}, {}
    cam, gt, info = (json.loads((scene_dir / f).read_text()) for f in files)
    return cam, gt, info


def _mask_outline(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return cv2.drawContours(img, contours, -1, (0, 255, 0), 1, cv2.LINE_AA)


def _overlay(rgb, K, pose: LabelPose, clicks_px, kp3d, mesh: Mesh, mask) -> np.ndarray:
    """The photo with the pose's silhouette (tinted, outlined), box and keypoints, and the clicks
    as crosses (white: inliers, magenta: outliers)."""
    img = _mask_outline(draw_overlay(rgb, K, pose.R, pose.t, kp3d, mesh.vertices, mask), mask)
    for k in np.flatnonzero(pose.clicked):
        colour = (255, 255, 255) if pose.inliers[k] else (255, 0, 255)
        centre = (int(round(clicks_px[k, 0])), int(round(clicks_px[k, 1])))
        cv2.drawMarker(img, centre, colour, cv2.MARKER_CROSS, 9, 1, cv2.LINE_AA)
    return img


# ----------------------------------------------------------------------------- the import


def _prepare(config: ImportLabelsConfig, K, dist):
    """Every input read and checked (nothing written yet): (clicks, mesh, photos, output plan)."""
    K = check_camera_matrix(K, "camera")
    images_dir = Path(config.images)
    if not images_dir.is_dir():
        raise NotADirectoryError(20, "images folder not found", str(images_dir))
    clicks = read_points_file(config.points, config.keypoints_3d)
    mesh_path = Path(config.mesh)
    if not mesh_path.is_file():
        raise FileNotFoundError(2, "mesh file not found", str(mesh_path))
    mesh = load_mesh(mesh_path, require_faces=True, units=config.units)
    plan = _plan_output(config, mesh_path, clicks.keypoints_3d)
    photos = {name: _read_photo(_image_path(images_dir, name)) for name in clicks.images if name not in plan.existing}
    if dist is not None and np.any(np.asarray(dist, np.float64)):
        undistort_points(np.zeros((1, 2)), K, dist)  # checks dist
        photos = {name: cv2.undistort(rgb, K, np.asarray(dist, np.float64).reshape(-1)) for name, rgb in photos.items()}
    return K, clicks, mesh, photos, plan


def import_labels(config: ImportLabelsConfig, K, dist=None, log: Callable[[str], None] = print) -> dict:
    """Import the clicked labels ``config`` names (module docstring); returns the summary
    ``{"root", "scene_dir", "rows": [...], "imported": [names], "refused": [names], "skipped": [names]}``.

    K: (3, 3) the photos' camera.  dist: its OpenCV distortion coefficients or None.  log: where
    the per-image lines and the table go.  Bad input raises before anything is written; an image
    that is refused is left out with a line naming it; ``ValueError`` when no image is left to import.
    """
    K, clicks, mesh, photos, plan = _prepare(config, K, dist)
    rows, imported, refused = [], {}, []
    skipped = [n for n in clicks.images if n in plan.existing]
    for name in skipped:
        log(f"hvnet import-labels: {name}: already imported (image {plan.existing[name]['im_id']}); skipped")
    for name, rgb in photos.items():
        row, result = _label_one(config, name, rgb, clicks, mesh, K, dist)
        rows.append(row)
        if result is None:
            refused.append(name)
            log(f"hvnet import-labels: {name}: refused: {row['status']}")
        else:
            imported[name] = result
    if not imported:
        if rows:
            log(rows_table(rows))
        if refused:
            raise ValueError(
                f"points: none of the {len(refused)} new images could be imported (each refused above: fix its "
                "clicks); nothing was written"
            )
        log(f"hvnet import-labels: nothing new to import into {plan.root}")
        return {"root": str(plan.root), "rows": rows, "imported": [], "refused": refused, "skipped": skipped}
    scene_dir = _write(config, plan, imported, clicks.keypoints_3d, mesh, K, photos)
    for row in rows:
        if row["image"] in imported:
            row["im_id"] = imported[row["image"]]["im_id"]
    log(rows_table(rows, ["image", "im_id", "points", "inliers", "reproj_px", "status"]))
    log(f"hvnet import-labels: {len(imported)} images imported into {scene_dir}; overlays in {plan.root / 'overlays'}")
    return {
        "root": str(plan.root),
        "scene_dir": str(scene_dir),
        "rows": rows,
        "imported": list(imported),
        "refused": refused,
        "skipped": skipped,
    }


def _label_one(config, name, rgb, clicks: ClickedPoints, mesh, K, dist):
    """(summary row, the image's result or None when refused)."""
    pts = clicks.images[name]
    pose = solve_label_pose(
        clicks.keypoints_3d,
        pts,
        K,
        dist,
        ransac_threshold_px=config.ransac_threshold_px,
        max_reproj_px=config.max_reproj_px,
        min_inlier_fraction=config.min_inlier_fraction,
    )
    row = {
        "image": name,
        "im_id": None,
        "points": int(pose.clicked.sum()),
        "inliers": int(pose.inliers.sum()),
        "reproj_px": round(pose.reprojection_px, 3) if math.isfinite(pose.reprojection_px) else None,
        "status": "ok" if pose.ok else f"{pose.status}: {pose.message}",
    }
    if not pose.ok:
        return row, None
    why = _plausibility(pose, mesh, config.distance_mm)
    h, w = rgb.shape[:2]
    if why is None:
        mask = render(mesh, K, pose.R, pose.t, w, h, backend=config.render_backend)["mask"]
        if not mask.any():
            why = "the pose leaves no pixel of the object in the image"
    if why is not None:
        row["status"] = f"implausible: {why} (reprojection {pose.reprojection_px:.2f} px)"
        return row, None
    clicks_px = np.full_like(pts, np.nan)
    clicks_px[pose.clicked] = undistort_points(pts[pose.clicked], K, dist)
    return row, {"pose": pose, "mask": mask, "clicks": pts, "clicks_px": clicks_px}


def _write(config, plan: _Output, imported: dict, kp3d, mesh, K, photos) -> Path:
    """The new images into the scene (old entries kept), the models, camera, overlays and record."""
    root = plan.root
    root.mkdir(parents=True, exist_ok=True)
    with file_lock(root / ".import_labels.lock", wait=False, remove=True):
        writer = BopWriter(root, config.split, config.scene_id)
        cam, gt, info = _read_scene(writer.scene_dir)
        for key in cam:
            writer.add_entries(int(key), cam[key], gt[key], info[key])
        next_id = max([int(k) for k in cam] + [e["im_id"] for e in plan.existing.values()] + [-1]) + 1
        if not plan.existing:
            write_models(root, {config.obj_id: mesh}, keypoints={config.obj_id: kp3d})
            first = next(iter(imported))
            write_camera_json(root, K, photos[first].shape[1], photos[first].shape[0])
        (root / "overlays").mkdir(exist_ok=True)
        for name, res in imported.items():
            res["im_id"] = im_id = next_id
            next_id += 1
            pose, mask = res["pose"], res["mask"]
            rgb = photos[name]
            obj = {"obj_id": config.obj_id, "R_m2c": pose.R, "t_m2c": pose.t, "mask_full": mask, "mask_visib": mask}
            writer.write_image(im_id, rgb, K, [obj])
            over = _overlay(rgb, K, pose, res["clicks_px"], kp3d, mesh, mask)
            if config.overlays:
                cv2.imwrite(str(root / "overlays" / f"{im_id:06d}.png"), cv2.cvtColor(over, cv2.COLOR_RGB2BGR))
            plan.record["images"][name] = {
                "im_id": im_id,
                "points_2d": [None if not c else p.tolist() for p, c in zip(res["clicks"], pose.clicked, strict=True)],
                "points": int(pose.clicked.sum()),
                "inliers": int(pose.inliers.sum()),
                "reprojection_px": pose.reprojection_px,
            }
        writer.close()
        write_json_atomic(root / RECORD_NAME, plan.record)
    return writer.scene_dir
