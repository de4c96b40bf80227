"""The original LINEMOD layout as PVNet distributes it: :class:`LinemodReader`.

Layout of one object folder (``ROOT/{obj_name}/``, e.g. ``LINEMOD/cat/``)::

    JPEGImages/{i:06d}.jpg     RGB images
    mask/{i:04d}.png           object mask (non-zero = object; 3-channel in PVNet's copy)
    pose/pose{i}.npy           (3, 4) [R | t], t in METRES
    {obj_name}.ply             PVNet's model, in METRES
    farthest.txt               optional: PVNet's 8 FPS keypoints, METRES (no centre)
    camera.txt                 optional: (3, 3) K; otherwise the standard LINEMOD K
    train.txt, test.txt        image ids or paths (``.../JPEGImages/000123.jpg``), one per line

What the files mean, from reading PVNet (zju3dv/clean-pvnet: ``lib/datasets/linemod/
linemod_to_coco.py``, ``lib/utils/linemod/opengl_renderer.py``, ``linemod_config.py``;
and the original pvnet's ``PoseTransformer`` / ``ModelAligner``):

* **Units.** PVNet's renderer multiplies the ``{obj_name}.ply`` vertices by 1000 and
  the pose translation by 1000 before rendering in mm, and ``linemod_to_coco``
  divides the loaded (mm) vertices by 1000 again before projecting with the npy
  pose: both the model and ``t`` are in metres.  Object diameters in
  ``linemod_config.diameters`` are in cm (e.g. cat 15.26).
* **Frame.** ``pose{i}.npy`` maps *this* ``{obj_name}.ply`` (the "blender" model
  frame PVNet rendered its synthetic data with) to the camera: PVNet projects
  ``K (R X + t)`` with ``linemod_K`` directly, i.e. OpenCV axes (x right, y down,
  z forward) and ``X_cam = R X_model + t``.  The original LINEMOD release
  (``LINEMOD_ORIG``: ``mesh.ply`` / ``OLDmesh.ply`` with ``data/rot*.rot`` and
  ``tra*.tra`` in cm) uses a different model frame: PVNet converts those poses
  with ``R_blender = R_orig · diag(1, −1, −1)``, ``t_blender = t_orig + R_orig ·
  offset`` (an object-specific offset between the two models' centres).  This
  reader reads only PVNet's copy, whose pose files and ``{obj_name}.ply`` already
  agree, and does not assume that either matches the BOP LM models.
* **Camera.** ``linemod_K`` = :data:`hvnet.geometry.LINEMOD_K` (640×480) for the
  real images; PVNet's ``blender_K`` (fx = fy = 700, c = (320, 240)) belongs to
  its rendered images, which this reader does not read.

Conversion to docs/ARCHITECTURE.md §1 (mm, ``X_cam = R_m2c @ X_model + t_m2c``):
``R_m2c = R``, ``t_m2c = 1000 · t`` (``pose_scale``), model vertices ×
``model_scale`` (None: 1000 when the model's bounding box is under 10 units
across, as a metre-sized object is, else 1: already mm).

numpy + OpenCV (no torch).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix, check_rotation
from hvnet.data.io.bop import read_image, read_mask
from hvnet.data.io.mesh import Mesh, load_mesh
from hvnet.data.io.records import Sample
from hvnet.geometry import LINEMOD_K

__all__ = [
    "LinemodReader",
    "LINEMOD_OBJ_IDS",
    "read_pose_npy",
    "read_camera_txt",
    "read_id_list",
    "guess_model_scale",
]

#: BOP object ids of the LINEMOD objects (bop_toolkit's LM numbering).
LINEMOD_OBJ_IDS = {
    "ape": 1,
    "benchvise": 2,
    "bowl": 3,
    "cam": 4,
    "can": 5,
    "cat": 6,
    "cup": 7,
    "driller": 8,
    "duck": 9,
    "eggbox": 10,
    "glue": 11,
    "holepuncher": 12,
    "iron": 13,
    "lamp": 14,
    "phone": 15,
}


def read_pose_npy(path, pose_scale: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """``pose{i}.npy`` (3, 4) [R | t] -> (R_m2c (3, 3), t_m2c (3,) mm = t · pose_scale).

    Raises FileNotFoundError, or ValueError naming the file (not a .npy, wrong
    shape, non-finite, R not a rotation within ``ROTATION_ATOL``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "pose file not found", str(path))
    try:
        P = np.load(path, allow_pickle=False)
    except Exception as exc:  # numpy raises several types for a bad file
        raise ValueError(f"{path}: not a readable .npy file ({type(exc).__name__}: {exc})") from None
    if P.shape != (3, 4) or P.dtype.kind not in "fiu":
        raise ValueError(f"{path}: expected a (3, 4) numeric [R | t] array, got shape {P.shape} dtype {P.dtype}")
    P = P.astype(np.float64)
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{path}: pose must be finite, got {P.tolist()}")
    try:
        R = check_rotation(P[:, :3], "R")
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return R.copy(), P[:, 3] * float(pose_scale)


def read_camera_txt(path) -> np.ndarray:
    """``camera.txt``: a (3, 3) intrinsic matrix (whitespace separated) -> K (3, 3)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "camera file not found", str(path))
    try:
        K = np.loadtxt(path, dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{path}: not a numeric 3x3 matrix ({exc})") from None
    if K.size != 9:
        raise ValueError(f"{path}: expected 9 numbers (3x3 K), got {K.size}")
    try:
        return check_camera_matrix(K.reshape(3, 3), "K")
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def read_id_list(path) -> list[int]:
    """``train.txt`` / ``test.txt``: one image id or image path per line -> ids (file order).

    ``123``, ``000123.jpg`` and ``data/linemod/cat/JPEGImages/000123.jpg`` all give 123."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "split file not found", str(path))
    ids = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        stem = Path(line.replace("\\", "/")).stem
        try:
            ids.append(int(stem))
        except ValueError:
            raise ValueError(f"{path}: line {lineno}: expected an image id or path, got {line!r}") from None
    return ids


def guess_model_scale(vertices) -> float:
    """1000.0 when the model's bounding box is under 10 units across (metres), else 1.0 (mm)."""
    V = np.asarray(vertices, dtype=np.float64)
    extent = float(np.max(V.max(axis=0) - V.min(axis=0)))
    return 1000.0 if extent < 10.0 else 1.0


def _object_dir(root: Path, obj_name: str) -> Path:
    if (root / obj_name / "JPEGImages").is_dir():
        return root / obj_name
    if (root / "JPEGImages").is_dir():
        return root
    raise FileNotFoundError(
        2, f"no LINEMOD object folder for {obj_name!r} (expected JPEGImages/)", str(root / obj_name)
    )


class LinemodReader:
    """One object of the PVNet LINEMOD layout as a :class:`~hvnet.data.io.records.SampleSource`.

    root: the LINEMOD folder holding ``{obj_name}/`` (or the object folder itself).
    obj_name: e.g. "cat".  split: "train" / "test" (ids from ``{split}.txt``) or
    None (every image in JPEGImages/).  obj_id: the Sample's object id (default:
    :data:`LINEMOD_OBJ_IDS`; required for other names).  camera: (3, 3) K
    overriding ``camera.txt`` / :data:`LINEMOD_K`.  model_scale: factor to mm for the
    model (None: :func:`guess_model_scale`).  pose_scale: factor to mm for the pose
    translation (PVNet: metres, 1000).

    Samples: rgb (H, W, 3) uint8, mask (the mask file; LINEMOD has one mask per
    image, ``mask_full`` is None), R_m2c, t_m2c mm, K.  See the module docstring
    for the frames and units.
    """

    def __init__(
        self,
        root,
        obj_name: str,
        split: str | None = "train",
        obj_id: int | None = None,
        camera=None,
        model_scale: float | None = None,
        pose_scale: float = 1000.0,
    ):
        self.root = Path(root)
        self.obj_name = str(obj_name)
        self.obj_dir = _object_dir(self.root, self.obj_name)
        if obj_id is None:
            if self.obj_name not in LINEMOD_OBJ_IDS:
                raise ValueError(f"obj_id: required for object {self.obj_name!r} (not a LINEMOD name)")
            obj_id = LINEMOD_OBJ_IDS[self.obj_name]
        self.obj_id = int(obj_id)
        if camera is not None:
            self.K = check_camera_matrix(camera, "camera")
        elif (self.obj_dir / "camera.txt").is_file():
            self.K = read_camera_txt(self.obj_dir / "camera.txt")
        else:
            self.K = LINEMOD_K.copy()
        self.pose_scale = float(pose_scale)
        if not (np.isfinite(self.pose_scale) and self.pose_scale > 0):
            raise ValueError(f"pose_scale: must be a finite number > 0, got {pose_scale}")
        if model_scale is not None:
            model_scale = float(model_scale)
            if not (np.isfinite(model_scale) and model_scale > 0):
                raise ValueError(f"model_scale: must be a finite number > 0, got {model_scale}")
        self._model_scale = model_scale
        self._mesh: Mesh | None = None
        self._keypoints: np.ndarray | None = None
        if split is None:
            self.image_ids = sorted(
                int(p.stem) for p in (self.obj_dir / "JPEGImages").glob("*.jpg") if p.stem.isdigit()
            )
        else:
            if split not in ("train", "test"):
                raise ValueError(f"split: expected 'train', 'test' or None, got {split!r}")
            self.image_ids = read_id_list(self.obj_dir / f"{split}.txt")
        self.split = split

    # ------------------------------------------------------------------ files

    def rgb_path(self, im_id: int) -> Path:
        return self.obj_dir / "JPEGImages" / f"{int(im_id):06d}.jpg"

    def mask_path(self, im_id: int) -> Path:
        p = self.obj_dir / "mask" / f"{int(im_id):04d}.png"
        if not p.is_file():
            alt = self.obj_dir / "mask" / f"{int(im_id):06d}.png"
            if alt.is_file():
                return alt
        return p

    def pose_path(self, im_id: int) -> Path:
        return self.obj_dir / "pose" / f"pose{int(im_id)}.npy"

    def pose(self, im_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_m2c (3, 3), t_m2c (3,) mm) of image ``im_id``."""
        return read_pose_npy(self.pose_path(im_id), self.pose_scale)

    @property
    def model_scale(self) -> float:
        if self._model_scale is None:
            self.mesh()
        return float(self._model_scale)

    def mesh(self) -> Mesh:
        """``{obj_name}.ply`` converted to mm (loaded once)."""
        if self._mesh is None:
            raw = load_mesh(self.obj_dir / f"{self.obj_name}.ply")
            if self._model_scale is None:
                self._model_scale = guess_model_scale(raw.vertices)
            s = self._model_scale
            self._mesh = Mesh(raw.vertices * s, raw.faces, raw.colors, raw.normals) if s != 1.0 else raw
        return self._mesh

    # ------------------------------------------------------------------ SampleSource

    def __len__(self) -> int:
        return len(self.image_ids)

    def get_sample(self, index: int) -> Sample:
        n = len(self.image_ids)
        if not -n <= index < n:
            raise IndexError(f"index {index} out of range for {n} images")
        im_id = self.image_ids[index]
        path = self.rgb_path(im_id)
        bgr = read_image(path, cv2.IMREAD_COLOR)
        m = read_mask(self.mask_path(im_id), bgr.shape[:2])
        R, t = self.pose(im_id)
        return Sample(
            rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
            mask=m,
            K=self.K,
            R_m2c=R,
            t_m2c=t,
            obj_id=self.obj_id,
            source=str(path),
            meta={"im_id": im_id, "obj_name": self.obj_name},
        )

    def keypoints_3d(self, obj_id: int | None = None) -> np.ndarray:
        """(9, 3) mm: PVNet's ``farthest.txt`` (× model_scale) + the 3D bbox centre (last);
        without farthest.txt, 8 farthest-point samples of the model + centre."""
        if obj_id is not None and int(obj_id) != self.obj_id:
            raise ValueError(f"obj_id: this reader holds object {self.obj_id}, got {obj_id}")
        if self._keypoints is None:
            from hvnet.data.io.mesh import bbox_center
            from hvnet.keypoints import fps_keypoints

            mesh = self.mesh()
            fp = self.obj_dir / "farthest.txt"
            if fp.is_file():
                pts = np.loadtxt(fp, dtype=np.float64).reshape(-1, 3) * self.model_scale
                if not np.all(np.isfinite(pts)):
                    raise ValueError(f"{fp}: keypoints must be finite")
                self._keypoints = np.vstack([pts, bbox_center(mesh.vertices)[None]])
            else:
                self._keypoints = fps_keypoints(mesh.vertices)
        return self._keypoints.copy()
