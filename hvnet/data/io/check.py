"""``hvnet check-dataset PATH``: find what is wrong with a dataset before training on it.

:func:`check_dataset` autodetects the layout of PATH:

* BOP: a dataset root (``models/`` and/or split folders holding scene folders with
  ``scene_gt.json``), one split folder, or one scene folder;
* LINEMOD / PVNet: an object folder with ``JPEGImages/``, or a folder of such
  object folders;

and returns a list of :class:`Problem` (``str(problem)`` is one line ``FILE: FIELD:
message``, FILE relative to PATH).  It reports, without stopping at the first:

* missing files: rgb / depth / mask images of every image (and instance) the
  JSON names, models folder, ``models_info.json``, model PLYs;
* unreadable or corrupt images (every image is decoded), PLYs without a valid
  header (``load_models=True`` parses them fully);
* malformed JSON, entries of the wrong type or length, NaN / inf values;
* rotations that are not orthonormal within ``hvnet.common.checks.ROTATION_ATOL``
  (2e-2: LM-O's real GT rotations deviate by up to 9.4e-3 and pass);
* objects behind the camera (``t_z <= 0``) or whose model (its 3D bounding box)
  projects entirely outside the image, unless ``scene_gt_info.json`` says nothing
  of it is visible (``px_count_visib = 0``): BOP annotates objects out of view too
  (LM-O scene 2, image 97, gt 5);
* image / camera mismatches: an rgb size different from ``camera.json``'s
  width × height (or, without one, from the size most of the scene's images have),
  depth / mask sizes different from the rgb, a principal point outside the image;
* orphaned files: rgb / depth / mask images of a scene that no ``scene_gt.json``
  entry names (an image id it does not have, a mask of an instance it does not
  have, a second rgb file of an image), e.g. what an overwritten dataset leaves;
* object ids without a model (not in ``models_info.json``, or no PLY).

numpy + OpenCV (no torch).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hvnet.data.io.bop import (
    DEPTH_EXTS,
    RGB_EXTS,
    BopFormatError,
    consensus_size,
    find_image,
    mask_filename,
    parse_camera_entry,
    parse_gt_entry,
    parse_gt_info_entry,
    read_camera_json,
    scene_images,
)
from hvnet.data.io.linemod import guess_model_scale, read_camera_txt, read_id_list, read_pose_npy
from hvnet.data.io.mesh import load_mesh, load_models_info
from hvnet.geometry import LINEMOD_K

__all__ = ["Problem", "CheckReport", "check_dataset", "run_checks", "main"]


@dataclass(frozen=True)
class Problem:
    """One problem: ``file`` (relative to the checked path), ``field`` (where in it), ``message``."""

    file: str
    field: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.field}: {self.message}"


@dataclass
class CheckReport:
    """What :func:`run_checks` found: the layout ("bop" / "linemod"), problems and counts."""

    path: Path
    layout: str | None = None
    problems: list[Problem] = field(default_factory=list)
    num_images: int = 0
    num_instances: int = 0


class _Collector:
    def __init__(self, base: Path):
        self.base = base
        self.problems: list[Problem] = []

    def rel(self, p) -> str:
        p = Path(p)
        try:
            return str(p.relative_to(self.base)) or "."
        except ValueError:
            return str(p)

    def add(self, file, fld: str, message: str) -> None:
        self.problems.append(Problem(self.rel(file), fld, message))

    def add_error(self, exc: BopFormatError) -> None:
        self.add(exc.file, exc.field, exc.message)


# --------------------------------------------------------------------------- helpers


def _load_json(path: Path, col: _Collector):
    """Parsed JSON, or None after reporting a missing / malformed file."""
    if not path.is_file():
        col.add(path, "file", "missing")
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        col.add(path, "json", f"not valid JSON ({exc})")
        return None


def read_image(path: Path, col: _Collector, what: str) -> np.ndarray | None:
    im = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if im is None:
        col.add(path, "image", f"not a readable {what} image (corrupt or unknown format)")
    return im


def _ply_header_problem(path: Path) -> str | None:
    """None when ``path`` starts with a PLY header that declares > 0 vertices, else what is wrong."""
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError as exc:
        return f"cannot read ({exc})"
    lines = head.split(b"\n")
    if not lines or lines[0].strip() != b"ply":
        return "not a PLY file (first line is not 'ply')"
    n_vert = None
    fmt = None
    for line in lines[1:]:
        words = line.strip().split()
        if not words:
            continue
        if words[0] == b"format":
            fmt = words[1] if len(words) > 1 else b""
        elif words[0] == b"element" and len(words) == 3 and words[1] == b"vertex":
            try:
                n_vert = int(words[2])
            except ValueError:
                return f"bad vertex count {words[2]!r}"
        elif words[0] == b"end_header":
            if fmt not in (b"ascii", b"binary_little_endian", b"binary_big_endian"):
                return f"unknown PLY format {fmt!r}"
            if not n_vert:
                return "PLY header declares no vertices"
            return None
    return "PLY header has no end_header"


def _corners_from_info(info: dict) -> np.ndarray | None:
    try:
        lo = np.array([float(info[f"min_{c}"]) for c in "xyz"])
        size = np.array([float(info[f"size_{c}"]) for c in "xyz"])
    except (KeyError, TypeError, ValueError):
        return None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(size))):
        return None
    bits = (np.arange(8)[:, None] >> np.array([2, 1, 0])[None, :]) & 1
    return lo[None, :] + bits * size[None, :]


def _pose_problem(R, t, K, corners, width, height) -> tuple[str, str] | None:
    """(field suffix, message) for a pose behind the camera or a model outside the image."""
    if t[2] <= 0:
        return "cam_t_m2c", f"object behind the camera (t_z = {t[2]:g} mm <= 0)"
    if corners is None or K is None or width is None:
        return None
    X = corners @ R.T + t
    if np.any(X[:, 2] <= 0):  # the box crosses the camera plane: part of it may be visible
        return None
    uv = (X @ K.T)[:, :2] / X[:, 2:3]
    x0, y0 = uv.min(axis=0)
    x1, y1 = uv.max(axis=0)
    if x1 < -0.5 or y1 < -0.5 or x0 > width - 0.5 or y0 > height - 0.5:
        return "pose", (
            f"model projects entirely outside the {width}x{height} image "
            f"(x {x0:.0f}..{x1:.0f}, y {y0:.0f}..{y1:.0f} px)"
        )
    return None


def _principal_point_problem(K, width, height) -> str | None:
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        return f"principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image"
    return None


# --------------------------------------------------------------------------- BOP


def _is_scene(d: Path) -> bool:
    return (d / "scene_gt.json").is_file()


def _is_split(d: Path) -> bool:
    return d.is_dir() and any(c.is_dir() and _is_scene(c) for c in d.iterdir())


@dataclass
class _Scene:
    """One BOP scene folder as :meth:`_BopChecker.check_scene` reads it.

    gts / infos: ``{im_id: [parsed entry or None]}`` (infos None without
    scene_gt_info.json).  cams: ``{im_id: parsed entry or None}``.  cams_given: whether
    scene_camera.json is an object keyed by image id.  raw_gt: scene_gt.json as loaded.
    """

    sdir: Path
    gt_path: Path
    cam_path: Path
    info_path: Path
    raw_gt: object
    cams_given: bool
    gts: dict
    cams: dict
    infos: dict | None
    mask_dirs: list

    @property
    def rgb_dir(self) -> Path:
        return self.sdir / "rgb"

    @property
    def depth_dir(self) -> Path:
        return self.sdir / "depth"


class _BopChecker:
    def __init__(self, root: Path, col: _Collector, report: CheckReport, load_models: bool):
        self.root = root
        self.col = col
        self.report = report
        self.load_models = load_models
        self.camera = None
        cam_path = root / "camera.json"
        if cam_path.is_file():
            try:
                self.camera = read_camera_json(cam_path)
            except BopFormatError as exc:
                col.add_error(exc)
        self.models_dir = root / "models"
        self.models_info: dict[int, dict] | None = None
        self.used_objects: dict[int, tuple[Path, str]] = {}  # obj_id -> first use (file, field)
        self._check_models_info()

    # ------------------------------------------------------------------ models

    def _check_models_info(self) -> None:
        col = self.col
        if not self.models_dir.is_dir():
            col.add(self.models_dir, "folder", "missing (object models are needed to render masks and evaluate)")
            return
        path = self.models_dir / "models_info.json"
        raw = _load_json(path, col)
        if raw is None:
            return
        if not isinstance(raw, dict):
            col.add(path, "json", f"expected an object keyed by object id, got {type(raw).__name__}")
            return
        info: dict[int, dict] = {}
        for key, entry in raw.items():
            try:
                obj_id = int(key)
            except ValueError:
                col.add(path, f"object {key!r}", "object id is not an integer")
                continue
            info[obj_id] = entry if isinstance(entry, dict) else {}
        try:
            parsed = load_models_info(path)
        except ValueError as exc:
            msg = str(exc).removeprefix(f"{path}: ")
            fld, _, rest = msg.partition(": ")
            if fld.startswith("object ") and rest:
                col.add(path, fld, rest)
            else:
                col.add(path, "json", msg)
        else:
            info = parsed
        self.models_info = info

    def check_models_used(self) -> None:
        col = self.col
        if not self.models_dir.is_dir():
            return
        for obj_id, (file, fld) in sorted(self.used_objects.items()):
            if self.models_info is not None and obj_id not in self.models_info:
                col.add(file, fld, f"object {obj_id} has no model (not in models/models_info.json)")
            ply = self.models_dir / f"obj_{obj_id:06d}.ply"
            if not ply.is_file():
                col.add(ply, "file", f"missing (object {obj_id} is used in {col.rel(file)})")
                continue
            problem = _ply_header_problem(ply)
            if problem is None and self.load_models:
                try:
                    load_mesh(ply, require_faces=True)
                except ValueError as exc:
                    problem = str(exc).removeprefix(f"{ply}: ")
            if problem is not None:
                col.add(ply, "ply", problem)

    def _corners(self, obj_id: int) -> np.ndarray | None:
        if self.models_info is None or obj_id not in self.models_info:
            return None
        return _corners_from_info(self.models_info[obj_id])

    # ------------------------------------------------------------------ scenes

    def check_scene(self, sdir: Path) -> None:
        """Every problem of one scene folder: its JSON files, each image's files and instances."""
        sc = self._read_scene(sdir)
        self.report.num_images += len(sc.gts)
        self.report.num_instances += sum(len(v) for v in sc.gts.values())
        if not sc.rgb_dir.is_dir():
            self.col.add(sc.rgb_dir, "folder", f"missing ({len(sc.gts)} images in scene_gt.json)")
        rgb_files = scene_images(sc.rgb_dir, RGB_EXTS)
        scene_size = consensus_size([rgb_files[i] for i in sorted(sc.gts) if i in rgb_files])
        for im in sorted(sc.gts):
            self._check_image(sc, im, scene_size)
        if isinstance(sc.raw_gt, dict):  # else reported already: cross-checks against it are noise
            self._check_extra_images(sc)
            self._check_orphans(sc)

    def _read_scene(self, sdir: Path) -> _Scene:
        """The scene's three JSON files parsed entry by entry (a bad entry is reported, kept as None)."""
        col = self.col
        gt_path, cam_path, info_path = sdir / "scene_gt.json", sdir / "scene_camera.json", sdir / "scene_gt_info.json"
        raw_gt = _load_json(gt_path, col)
        raw_cam = _load_json(cam_path, col)
        raw_info = _load_json(info_path, col) if info_path.is_file() else None
        gts = self._instances(raw_gt, gt_path, parse_gt_entry) if raw_gt is not None else {}
        infos = self._instances(raw_info, info_path, parse_gt_info_entry) if raw_info is not None else None
        mask_dirs = [d for d in (sdir / "mask", sdir / "mask_visib") if d.is_dir()]
        return _Scene(
            sdir=sdir,
            gt_path=gt_path,
            cam_path=cam_path,
            info_path=info_path,
            raw_gt=raw_gt,
            cams_given=isinstance(raw_cam, dict),
            gts=gts,
            cams=self._cameras(raw_cam, cam_path),
            infos=infos,
            mask_dirs=mask_dirs,
        )

    def _cameras(self, raw_cam, cam_path: Path) -> dict[int, dict | None]:
        """scene_camera.json parsed per image (None: a malformed entry, reported)."""
        cams: dict[int, dict | None] = {}
        if isinstance(raw_cam, dict):
            for key, entry in raw_cam.items():
                im = self._im_key(key, cam_path)
                if im is None:
                    continue
                try:
                    cams[im] = parse_camera_entry(entry, cam_path, im)
                except BopFormatError as exc:
                    self.col.add_error(exc)
                    cams[im] = None
        elif raw_cam is not None:
            self.col.add(cam_path, "json", f"expected an object keyed by image id, got {type(raw_cam).__name__}")
        return cams

    def _check_image(self, sc: _Scene, im: int, scene_size) -> None:
        """One image of scene_gt.json: its JSON entries elsewhere, rgb, K, depth, instances and
        masks.  scene_size: the size most of the scene's rgb images have (None: unknown)."""
        col, entries, cam = self.col, sc.gts[im], sc.cams.get(im)
        if sc.cams_given and im not in sc.cams:
            col.add(sc.cam_path, f"image {im}", "missing (the image is in scene_gt.json)")
        if sc.infos is not None:
            if im not in sc.infos:
                col.add(sc.info_path, f"image {im}", "missing (the image is in scene_gt.json)")
            elif len(sc.infos[im]) != len(entries):
                col.add(sc.info_path, f"image {im}", f"{len(sc.infos[im])} entries, scene_gt.json has {len(entries)}")
        size = None
        if sc.rgb_dir.is_dir():
            size = self._check_rgb(sc.rgb_dir, im, scene_size)
        if size is None and self.camera is not None and self.camera["width"] and self.camera["height"]:
            size = (self.camera["width"], self.camera["height"])
        K = cam["K"] if cam else None
        if K is not None and size is not None:
            msg = _principal_point_problem(K, *size)
            if msg:
                col.add(sc.cam_path, f"image {im}, cam_K", msg)
        if sc.depth_dir.is_dir():
            self._check_depth(sc.depth_dir, im, size, cam, sc.cam_path)
        for g, gt in enumerate(entries):
            if gt is not None:
                self._check_instance(sc, im, g, gt, K, size)

    def _check_rgb(self, rgb_dir: Path, im: int, scene_size) -> tuple[int, int] | None:
        """The rgb image of ``im``: present, readable, of the scene's size; returns its (W, H)."""
        rgb = find_image(rgb_dir, im, RGB_EXTS)
        if rgb is None:
            self.col.add(rgb_dir / f"{im:06d}.png", "file", f"missing (image {im} of scene_gt.json)")
            return None
        img = read_image(rgb, self.col, "rgb")
        if img is None:
            return None
        size = (img.shape[1], img.shape[0])
        self._check_rgb_size(rgb, size, scene_size)
        return size

    def _check_instance(self, sc: _Scene, im: int, g: int, gt: dict, K, size) -> None:
        """Instance ``g`` of image ``im``: its model is recorded as used, its pose must put the
        model in view (unless scene_gt_info.json says nothing is visible), its masks exist."""
        where = f"image {im}, gt {g}"
        self.used_objects.setdefault(gt["obj_id"], (sc.gt_path, f"{where}, obj_id"))
        prob = _pose_problem(
            gt["R_m2c"], gt["t_m2c"], K, self._corners(gt["obj_id"]), *(size if size is not None else (None, None))
        )
        if prob is not None and prob[0] == "pose":
            # BOP annotates objects out of view too (LM-O image 97, gt 5): fine when
            # scene_gt_info.json agrees that nothing of it is visible.
            inf = sc.infos.get(im) if sc.infos is not None else None
            inf = inf[g] if inf is not None and g < len(inf) else None
            if inf is not None and inf.get("px_count_visib", inf.get("visib_fract", 1)) == 0:
                prob = None
            elif inf is not None and inf.get("px_count_visib"):
                prob = (prob[0], prob[1] + f", but scene_gt_info.json has px_count_visib = {inf['px_count_visib']}")
        if prob is not None:
            self.col.add(sc.gt_path, f"{where}, {prob[0]}", prob[1])
        for mdir in sc.mask_dirs:
            self._check_mask(mdir / mask_filename(im, g), size, im, g)

    def _check_extra_images(self, sc: _Scene) -> None:
        """Images only in scene_camera.json / scene_gt_info.json."""
        for im in sorted(set(sc.cams) - set(sc.gts)):
            self.col.add(sc.cam_path, f"image {im}", "not in scene_gt.json")
        if sc.infos is not None:
            for im in sorted(set(sc.infos) - set(sc.gts)):
                self.col.add(sc.info_path, f"image {im}", "not in scene_gt.json")

    def _im_key(self, key, file) -> int | None:
        try:
            return int(key)
        except ValueError:
            self.col.add(file, f"image {key!r}", "image id is not an integer")
            return None

    def _instances(self, raw, path: Path, parse) -> dict[int, list]:
        col = self.col
        out: dict[int, list] = {}
        if not isinstance(raw, dict):
            col.add(path, "json", f"expected an object keyed by image id, got {type(raw).__name__}")
            return out
        for key, entries in raw.items():
            im = self._im_key(key, path)
            if im is None:
                continue
            if not isinstance(entries, list):
                col.add(path, f"image {im}", f"expected a list of instances, got {type(entries).__name__}")
                out[im] = []
                continue
            parsed = []
            for g, e in enumerate(entries):
                try:
                    parsed.append(parse(e, path, im, g))
                except BopFormatError as exc:
                    col.add_error(exc)
                    parsed.append(None)
            out[im] = parsed
        return out

    def _check_rgb_size(self, path: Path, size, scene_size) -> None:
        cam = self.camera
        if cam is not None and cam["width"] and cam["height"]:
            if size != (cam["width"], cam["height"]):
                self.col.add(
                    path, "size", f"{size[0]}x{size[1]} != camera.json width x height {cam['width']}x{cam['height']}"
                )
        elif scene_size is not None and size != scene_size:
            self.col.add(
                path,
                "size",
                f"{size[0]}x{size[1]} != {scene_size[0]}x{scene_size[1]}, the size of most of the scene's images",
            )

    def _check_orphans(self, sc: _Scene) -> None:
        """Image files of the scene that no scene_gt.json entry names."""
        gts = sc.gts
        for sub, exts in (("rgb", RGB_EXTS), ("depth", DEPTH_EXTS)):
            folder = sc.sdir / sub
            read = scene_images(folder, exts)
            for p in sorted(folder.iterdir()) if folder.is_dir() else ():
                if not (p.is_file() and p.stem.isdigit() and p.suffix.lower() in exts):
                    continue
                im = int(p.stem)
                if im not in gts:
                    self.col.add(p, "file", f"orphaned: no scene_gt.json entry names image {im}")
                elif read.get(im) != p:
                    self.col.add(p, "file", f"orphaned: image {im}'s {sub} is {read[im].name}")
        for folder in sc.mask_dirs:
            for p in sorted(folder.glob("*.png")):
                im_s, _, g_s = p.stem.partition("_")
                if not (im_s.isdigit() and g_s.isdigit()):
                    continue
                im, g = int(im_s), int(g_s)
                if im not in gts:
                    self.col.add(p, "file", f"orphaned: no scene_gt.json entry names image {im}")
                elif g >= len(gts[im]):
                    self.col.add(p, "file", f"orphaned: image {im} has {len(gts[im])} instance(s) in scene_gt.json")

    def _check_depth(self, depth_dir: Path, im: int, size, cam, cam_path: Path) -> None:
        col = self.col
        p = find_image(depth_dir, im, DEPTH_EXTS)
        if p is None:
            col.add(depth_dir / f"{im:06d}.png", "file", f"missing (image {im}; the scene has a depth folder)")
            return
        d = read_image(p, col, "depth")
        if d is None:
            return
        if d.ndim != 2:
            col.add(p, "image", f"depth must be single-channel, got {d.shape[2]} channels")
        elif size is not None and (d.shape[1], d.shape[0]) != size:
            col.add(p, "size", f"{d.shape[1]}x{d.shape[0]} != rgb {size[0]}x{size[1]}")
        if (
            cam is not None
            and cam["depth_scale"] is None
            and (self.camera is None or self.camera["depth_scale"] is None)
        ):
            col.add(cam_path, f"image {im}, depth_scale", "missing (the image has depth)")

    def _check_mask(self, p: Path, size, im: int, g: int) -> None:
        if not p.is_file():
            self.col.add(
                p, "file", f"missing (image {im}, gt {g} of scene_gt.json; the scene has a {p.parent.name} folder)"
            )
            return
        m = read_image(p, self.col, "mask")
        if m is not None and size is not None and (m.shape[1], m.shape[0]) != size:
            self.col.add(p, "size", f"{m.shape[1]}x{m.shape[0]} != rgb {size[0]}x{size[1]}")


def _check_bop(root: Path, scene_dirs: list[Path], col: _Collector, report: CheckReport, load_models: bool) -> None:
    checker = _BopChecker(root, col, report, load_models)
    for sdir in scene_dirs:
        checker.check_scene(sdir)
    checker.check_models_used()


# --------------------------------------------------------------------------- LINEMOD


def _linemod_camera(obj_dir: Path, col: _Collector) -> tuple[np.ndarray | None, Path]:
    """``(K, camera.txt path)``: the object's camera.txt, LINEMOD's K without one, None when malformed."""
    cam_txt = obj_dir / "camera.txt"
    if not cam_txt.is_file():
        return LINEMOD_K, cam_txt
    try:
        return read_camera_txt(cam_txt), cam_txt
    except ValueError as exc:
        col.add(cam_txt, "K", str(exc).removeprefix(f"{cam_txt}: "))
        return None, cam_txt


def _linemod_model_corners(obj_dir: Path, col: _Collector) -> np.ndarray | None:
    """(8, 3) mm corners of the object model's bounding box, None when it is missing or broken (reported)."""
    ply = obj_dir / f"{obj_dir.name}.ply"
    if not ply.is_file():
        col.add(ply, "file", "missing (the object model)")
        return None
    corners = None
    problem = _ply_header_problem(ply)
    if problem is None:
        try:
            mesh = load_mesh(ply)
        except ValueError as exc:
            problem = str(exc).removeprefix(f"{ply}: ")
        else:
            V = mesh.vertices * guess_model_scale(mesh.vertices)
            lo, hi = V.min(axis=0), V.max(axis=0)
            bits = (np.arange(8)[:, None] >> np.array([2, 1, 0])[None, :]) & 1
            corners = np.where(bits == 1, hi[None, :], lo[None, :])
    if problem is not None:
        col.add(ply, "ply", problem)
    return corners


def _check_linemod_lists(obj_dir: Path, ids: set[int], col: _Collector) -> None:
    """train.txt / test.txt: well-formed, and every listed image exists."""
    for split in ("train", "test"):
        sp = obj_dir / f"{split}.txt"
        if not sp.is_file():
            continue
        try:
            listed = read_id_list(sp)
        except ValueError as exc:
            msg = str(exc).removeprefix(f"{sp}: ")
            fld, _, rest = msg.partition(": ")
            col.add(sp, fld if rest else "line", rest or msg)
            continue
        for i in listed:
            if i not in ids:
                col.add(sp, f"image {i}", f"listed but JPEGImages/{i:06d}.jpg is missing")


def _check_linemod_image(obj_dir: Path, i: int, K, cam_txt: Path, corners, col: _Collector) -> bool:
    """Image ``i``: readable, K's principal point inside it, its mask and pose.  Returns
    False when a principal-point problem was reported (the caller reports it once)."""
    img_path = obj_dir / "JPEGImages" / f"{i:06d}.jpg"
    img = read_image(img_path, col, "rgb")
    size = None if img is None else (img.shape[1], img.shape[0])
    k_ok = True
    if size is not None and K is not None:
        msg = _principal_point_problem(K, *size)
        if msg:
            col.add(cam_txt if cam_txt.is_file() else img_path, "K", msg)
            k_ok = False
    mp = obj_dir / "mask" / f"{i:04d}.png"
    if not mp.is_file() and (obj_dir / "mask" / f"{i:06d}.png").is_file():
        mp = obj_dir / "mask" / f"{i:06d}.png"
    if not mp.is_file():
        col.add(mp, "file", f"missing (mask of image {i})")
    else:
        m = read_image(mp, col, "mask")
        if m is not None and size is not None and (m.shape[1], m.shape[0]) != size:
            col.add(mp, "size", f"{m.shape[1]}x{m.shape[0]} != image {size[0]}x{size[1]}")
    pp = obj_dir / "pose" / f"pose{i}.npy"
    if not pp.is_file():
        col.add(pp, "file", f"missing (pose of image {i})")
        return k_ok
    try:
        R, t = read_pose_npy(pp)
    except ValueError as exc:
        col.add(pp, "pose", str(exc).removeprefix(f"{pp}: "))
        return k_ok
    prob = _pose_problem(R, t, K if k_ok else None, corners, *(size if size is not None else (None, None)))
    if prob is not None:
        col.add(pp, "t" if prob[0] == "cam_t_m2c" else "pose", prob[1])
    return k_ok


def _check_linemod_object(obj_dir: Path, col: _Collector, report: CheckReport, load_models: bool) -> None:
    """One LINEMOD / PVNet object folder: camera, model, image lists, then every image."""
    K, cam_txt = _linemod_camera(obj_dir, col)
    corners = _linemod_model_corners(obj_dir, col)
    ids = {int(p.stem) for p in (obj_dir / "JPEGImages").glob("*.jpg") if p.stem.isdigit()}
    _check_linemod_lists(obj_dir, ids, col)
    report.num_images += len(ids)
    report.num_instances += len(ids)
    for i in sorted(ids):
        if not _check_linemod_image(obj_dir, i, K, cam_txt, corners, col):
            K = None  # a principal point outside the image: reported once


# --------------------------------------------------------------------------- entry points


def run_checks(path, load_models: bool = False) -> CheckReport:
    """Check the dataset at ``path`` (layout autodetected, see the module docstring).

    load_models: parse every model PLY fully (slow for ASCII PLYs) instead of
    checking its header.  Returns a :class:`CheckReport`."""
    # Corrupt images are reported as problems; OpenCV's own decoder messages would be noise.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return _run_checks(Path(path), load_models)
    finally:
        cv2.utils.logging.setLogLevel(level)


def _run_checks(path: Path, load_models: bool) -> CheckReport:
    report = CheckReport(path=path)
    col = _Collector(path)
    report.problems = col.problems
    if not path.exists():  # the path itself: named in full, not relative to itself (".")
        col.problems.append(Problem(str(path), "path", "not found"))
        return report
    if not path.is_dir():
        col.problems.append(
            Problem(str(path), "path", "not a folder (give a dataset, split, scene or LINEMOD object folder)")
        )
        return report
    if (path / "JPEGImages").is_dir():
        report.layout = "linemod"
        _check_linemod_object(path, col, report, load_models)
        return report
    if _is_scene(path):
        report.layout = "bop"
        root = path.parent.parent
        col.base = path
        _check_bop(root, [path], col, report, load_models)
        return report
    subdirs = sorted(d for d in path.iterdir() if d.is_dir())
    scenes_here = [d for d in subdirs if _is_scene(d)]
    if scenes_here:  # a split folder
        report.layout = "bop"
        _check_bop(path.parent, scenes_here, col, report, load_models)
        return report
    splits = [d for d in subdirs if d.name != "models" and _is_split(d)]
    if splits or (path / "models").is_dir():
        report.layout = "bop"
        scenes = [s for sp in splits for s in sorted(c for c in sp.iterdir() if c.is_dir() and _is_scene(c))]
        if not scenes:
            col.add(path, "layout", "BOP root without any split/scene folder holding a scene_gt.json")
        _check_bop(path, scenes, col, report, load_models)
        return report
    objects = [d for d in subdirs if (d / "JPEGImages").is_dir()]
    if objects:
        report.layout = "linemod"
        for d in objects:
            _check_linemod_object(d, col, report, load_models)
        return report
    col.add(path, "layout", "not a BOP dataset/split/scene folder nor a LINEMOD object folder")
    return report


def check_dataset(path, load_models: bool = False) -> list[Problem]:
    """The problems :func:`run_checks` finds in the dataset at ``path`` (empty list: all good)."""
    return run_checks(path, load_models=load_models).problems


def main(argv: list[str] | None = None) -> int:
    """``hvnet check-dataset PATH [--load-models]``: one line per problem, exit code 1 if any."""
    parser = argparse.ArgumentParser(
        prog="hvnet check-dataset",
        description="Check a BOP or LINEMOD dataset folder: files, images, JSON fields, poses, cameras, models.",
    )
    parser.add_argument("path", help="BOP dataset root, split or scene folder; or LINEMOD object folder")
    parser.add_argument("--load-models", action="store_true", help="parse every model PLY fully (slower)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    report = run_checks(args.path, load_models=args.load_models)
    for p in report.problems:
        print(p)
    if report.problems:
        print(f"{len(report.problems)} problem(s) in {args.path}", file=sys.stderr)
        return 1
    print(f"OK: {report.num_images} images, {report.num_instances} instances checked")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
