"""Where the export's parity and calibration images come from, and loading them.

An export checks its ONNX graph against PyTorch on real images of the checkpoint's object
(:mod:`hvnet.export.parity`).  :func:`plan_images` decides where they come from, first
that works:

1. ``parity.dataset`` when given (a BOP folder; a failure to read it is an error);
2. the dataset the checkpoint was trained on — its config's ``data.root`` (and ``data.split``,
   ``data.obj_id``) — when that BOP folder (or LINEMOD-layout object folder) still exists;
3. renders of the object with ``hvnet synth``'s pipeline
   (:func:`hvnet.data.synth.smoke.make_smoke_dataset`): its mesh when the training dataset's
   ``models/`` still holds it, else the ``mesh`` given to the export, else the built-in
   object of the checkpoint's object name;
4. none of these: a ``ValueError`` that names the ``parity.dataset=`` (and ``mesh=``) override.

A recorded dataset that exists but yields no image of the object (e.g. its images were
deleted) falls back to the renders, and the reason is kept in the images' description.
:func:`load_planned` loads a plan; :func:`load_images` is the direct form (a dataset, else a
built-in object or a PLY rendered).  :func:`load_planned_frames` loads whole frames with the
object's box in each (the bounding box of its visible ground-truth mask, as training draws
it): a zoom-in export checks its keypoint branch on the crops of those boxes and its
localiser on the frames.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hvnet.common.checks import check_int
from hvnet.data.io.bop import BopReader, read_image
from hvnet.data.io.linemod import LinemodReader
from hvnet.data.spec import source_kind
from hvnet.data.synth.objects import BUILTIN_OBJECTS
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.geometry.zoom import box_from_mask
from hvnet.pose import ObjectInfo

__all__ = [
    "ImagePlan",
    "LoadedImages",
    "RecordedData",
    "SPLITS",
    "load_images",
    "load_planned",
    "load_planned_frames",
    "plan_images",
    "recorded_dataset",
]

#: Split folders looked for, in this order, when none is named.
SPLITS = ("test", "val", "train", "train_pbr")


@dataclass(frozen=True)
class ImagePlan:
    """Where the images come from (:func:`plan_images`).

    dataset / split / obj_id: a BOP folder to read images of ``obj_id`` from (split None:
    the first of :data:`SPLITS` present) — linemod: a LINEMOD object folder instead (split:
    ``train`` / ``test``, else every image); explicit: the dataset was given (``parity.dataset``),
    so a failure to read it is an error rather than a reason to render.  render: a built-in
    object name or a PLY path (mm) to render when there is no dataset or it yields nothing;
    models_root: a BOP folder whose ``models/`` may hold the object's mesh (the overlay box).
    problem: why no images can be had (then ``dataset`` and ``render`` are None).  notes: what
    was tried and passed over (shown in the images' description).
    """

    dataset: Path | None = None
    split: str | None = None
    obj_id: int = 0
    explicit: bool = False
    linemod: bool = False
    render: str | None = None
    models_root: Path | None = None
    problem: str | None = None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class LoadedImages:
    """(H, W, 3) uint8 RGB images, the camera of the first one and the (H, W) px it belongs to,
    and where they came from (a sentence); boxes: the object's (4,) box (x0, y0, x1, y1) in each
    image (:func:`load_planned_frames`), or None."""

    images: list
    camera_K: np.ndarray
    camera_size: tuple[int, int]
    where: str
    boxes: list | None = None


def _is_bop_folder(root: Path) -> bool:
    return root.is_dir() and any((root / s).is_dir() for s in SPLITS)


@dataclass(frozen=True)
class RecordedData:
    """The training data a checkpoint's config records (``data.root`` / ``split`` / ``obj_id``;
    ``obj_name`` of a LINEMOD-layout source).  kind: ``"bop"`` or ``"linemod"``, the folder the
    source function that ``data._target_`` / ``data.type`` names reads
    (:func:`hvnet.data.spec.source_kind`), or ``""``: no root recorded, or (``problem`` says why) a
    source that reads neither."""

    root: Path | None = None
    split: str | None = None
    obj_id: int | None = None
    kind: str = ""
    obj_name: str | None = None
    problem: str | None = None


def recorded_dataset(config: Mapping | None) -> RecordedData:
    """:class:`RecordedData` of a checkpoint's training config (its ``data`` block)."""
    data = (config or {}).get("data") if isinstance(config, Mapping) else None
    if not isinstance(data, Mapping) or data.get("root") in (None, ""):
        return RecordedData()
    try:
        kind, problem = source_kind(data, "config data"), None
    except ValueError as exc:
        kind, problem = "", str(exc)
    split, obj_id, obj_name = data.get("split"), data.get("obj_id"), data.get("obj_name")
    return RecordedData(
        root=Path(str(data["root"])).expanduser(),
        split=None if split in (None, "") else str(split),
        obj_id=None if obj_id is None else int(obj_id),
        kind=kind,
        obj_name=None if obj_name in (None, "") else str(obj_name),
        problem=problem,
    )


def _linemod_dir(rec: RecordedData) -> Path | None:
    """The LINEMOD object folder (holding ``JPEGImages/``) of a recorded LINEMOD source, if it exists."""
    for d in ((rec.root / rec.obj_name) if rec.obj_name else None, rec.root):
        if d is not None and (d / "JPEGImages").is_dir():
            return d
    return None


def _mesh_in(root: Path | None, obj_id: int) -> Path | None:
    if root is None:
        return None
    p = root / "models" / f"obj_{int(obj_id):06d}.ply"
    return p if p.is_file() else None


def _render_target(obj: ObjectInfo, models_root: Path | None, mesh) -> tuple[str | None, list[str]]:
    """What to render (the training dataset's mesh, the given mesh, the built-in object) and
    why the others were passed over."""
    why = []
    found = _mesh_in(models_root, obj.obj_id)
    if found is not None:
        return str(found), why
    if models_root is not None:
        why.append(f"no mesh models/obj_{obj.obj_id:06d}.ply in {models_root}")
    if mesh not in (None, ""):
        if Path(str(mesh)).is_file():
            return str(mesh), why
        why.append(f"the mesh {mesh} does not exist")
    if obj.name in BUILTIN_OBJECTS:
        return obj.name, why
    why.append(f"{obj.name!r} is not a built-in object ({', '.join(sorted(BUILTIN_OBJECTS))})")
    return None, why


def plan_images(
    obj: ObjectInfo, config: Mapping | None = None, *, dataset=None, split: str | None = None, mesh=None
) -> ImagePlan:
    """Where the parity images of ``obj`` come from (module docstring).

    config: the checkpoint's training config (its ``data`` block).  dataset / split: the
    export's ``parity.dataset`` / ``parity.split``.  mesh: the export's ``mesh`` (a PLY in mm).
    Never raises for a missing source: the plan's ``problem`` says why there is none."""
    if dataset not in (None, ""):
        root = Path(str(dataset)).expanduser()
        return ImagePlan(dataset=root, split=split, obj_id=obj.obj_id, explicit=True, models_root=root)
    rec = recorded_dataset(config)
    notes = []
    if rec.root is None:
        notes.append("the checkpoint records no training dataset (config data.root)")
    elif rec.problem is not None:
        notes.append(f"the training dataset {rec.root} cannot be read for parity: {rec.problem}")
    elif rec.kind == "linemod":
        if _linemod_dir(rec) is None:
            notes.append(
                f"the LINEMOD training data {rec.root} (config data.root, obj_name {rec.obj_name!r}) "
                + ("has no JPEGImages/" if rec.root.is_dir() else "no longer exists")
            )
    elif not _is_bop_folder(rec.root):
        notes.append(
            f"the training dataset {rec.root} (config data.root) "
            + ("has no split folder" if rec.root.is_dir() else "no longer exists")
        )
    models_root = rec.root if rec.kind == "bop" and rec.root.is_dir() else None
    render, why = _render_target(obj, models_root, mesh)
    if rec.root is not None and not notes:
        obj_id = obj.obj_id if rec.obj_id is None else rec.obj_id
        if rec.kind == "linemod":
            return ImagePlan(
                dataset=_linemod_dir(rec), split=split or rec.split, obj_id=obj_id, linemod=True, render=render
            )
        use_split = split or (rec.split if rec.split and (rec.root / rec.split).is_dir() else None)
        return ImagePlan(dataset=rec.root, split=use_split, obj_id=obj_id, render=render, models_root=rec.root)
    if render is None:
        problem = (
            f"parity.dataset: no images of object {obj.obj_id} ({obj.name!r}) to check the export on: "
            + "; ".join(notes + why)
            + ". Give a BOP folder with its images (parity.dataset=DIR) or its mesh in mm (mesh=PLY)"
        )
        return ImagePlan(obj_id=obj.obj_id, models_root=models_root, problem=problem, notes=tuple(notes + why))
    return ImagePlan(obj_id=obj.obj_id, render=render, models_root=models_root, notes=tuple(notes))


# ----------------------------------------------------------------------------- loading


def _dataset_images(root: Path, split: str | None, obj_id: int, n: int, seed: int) -> LoadedImages:
    """``n`` images of ``obj_id`` from a BOP folder (chosen with ``seed``; those of the first
    one's size)."""
    if not root.is_dir():
        raise FileNotFoundError(2, "dataset folder not found", str(root))
    splits = [split] if split else [s for s in SPLITS if (root / s).is_dir()]
    if not splits:
        raise FileNotFoundError(2, f"no split folder ({', '.join(SPLITS)}) in the dataset", str(root))
    reader = BopReader(root, split=splits[0], obj_ids=[int(obj_id)])
    idx = sorted({i for i, _ in reader.samples})
    if not idx:
        raise ValueError(f"dataset: {root}/{splits[0]} has no image of object {obj_id}")
    pick = sorted(np.random.default_rng(seed).permutation(len(idx))[:n])
    records = [reader.images[idx[j]] for j in pick]
    images = [cv2.cvtColor(read_image(r.rgb_path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for r in records]
    h, w = images[0].shape[:2]
    images = [im for im in images if im.shape[:2] == (h, w)]
    return LoadedImages(images, np.asarray(records[0].K, dtype=np.float64), (h, w), str(root / splits[0]))


def _linemod_images(obj_dir: Path, split: str | None, obj_id: int, n: int, seed: int) -> LoadedImages:
    """``n`` images (chosen with ``seed``; those of the first one's size) of a LINEMOD object folder."""
    reader = LinemodReader(obj_dir, obj_dir.name, split=split if split in ("train", "test") else None, obj_id=obj_id)
    ids = [i for i in reader.image_ids if reader.rgb_path(i).is_file()]
    if not ids:
        raise ValueError(f"dataset: {obj_dir}/JPEGImages has no image of the {split or 'whole'} split")
    pick = sorted(np.random.default_rng(seed).permutation(len(ids))[:n])
    images = [cv2.cvtColor(read_image(reader.rgb_path(ids[j]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for j in pick]
    h, w = images[0].shape[:2]
    images = [im for im in images if im.shape[:2] == (h, w)]
    return LoadedImages(images, np.asarray(reader.K, dtype=np.float64), (h, w), str(obj_dir / "JPEGImages"))


@contextmanager
def _rendered_reader(target: str, n: int, size: tuple[int, int], seed: int, workdir=None):
    """A :class:`BopReader` of ``n`` fresh renders of ``target`` (a built-in object name or a PLY path
    in mm) with ``hvnet synth``'s pipeline (background, lighting, distractors, noise) at ``size``
    (H, W), in a temporary folder that is removed on exit."""
    h, w = size
    with tempfile.TemporaryDirectory(prefix="hvnet_export_images_", dir=workdir) as tmp:
        root = make_smoke_dataset(
            Path(tmp) / "data",
            target,
            num_images=n,
            width=w,
            height=h,
            seed=seed,
            sequence=False,
            split="test",
            distractors=True,
        )
        yield BopReader(root, split="test")


def _rendered_where(target: str, size: tuple[int, int], seed: int) -> str:
    what = target if target in BUILTIN_OBJECTS else f"the mesh {target}"
    return f"synthetic images of {what} ({size[0]}x{size[1]}, seed {seed})"


def _rendered_images(target: str, n: int, size: tuple[int, int], seed: int, workdir=None) -> LoadedImages:
    """``n`` renders of ``target`` (:func:`_rendered_reader`)."""
    with _rendered_reader(target, n, size, seed, workdir) as reader:
        images = [cv2.cvtColor(read_image(im.rgb_path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for im in reader.images]
        K = np.asarray(reader.images[0].K, dtype=np.float64)
    return LoadedImages(images, K, (int(size[0]), int(size[1])), _rendered_where(target, size, seed))


def _render_size(size) -> tuple[int, int]:
    if size is None or len(tuple(size)) != 2:
        raise ValueError(f"size: synthetic images need their size [H, W], got {size!r}")
    h, w = (check_int(v, "size", 16) for v in size)
    return h, w


def load_planned(
    plan: ImagePlan, n: int, *, size: Sequence[int] | None = None, seed: int = 0, workdir=None
) -> LoadedImages:
    """``n`` images as ``plan`` says (a rendered fallback when a recorded dataset yields none).

    size: (H, W) of renders.  Raises ``ValueError`` (the plan's problem, or a recorded dataset
    that yields nothing with nothing to render) or, for a given dataset, its own error."""
    n = check_int(n, "n", 1)
    if plan.problem is not None:
        raise ValueError(plan.problem)
    notes = list(plan.notes)
    if plan.dataset is not None:
        try:
            read = _linemod_images if plan.linemod else _dataset_images
            got = read(plan.dataset, plan.split, plan.obj_id, n, seed)
        except (FileNotFoundError, ValueError) as exc:
            if plan.explicit:
                raise
            reason = f"the training dataset {plan.dataset} gave no images ({exc})"
            if plan.render is None:
                raise ValueError(
                    f"parity.dataset: {reason}; give a BOP folder with images of object {plan.obj_id} "
                    "(parity.dataset=DIR) or its mesh in mm (mesh=PLY)"
                ) from None
            notes.append(reason)
        else:
            source = "parity.dataset" if plan.explicit else "the checkpoint's training dataset"
            return LoadedImages(got.images, got.camera_K, got.camera_size, f"{got.where} ({source})")
    got = _rendered_images(plan.render, n, _render_size(size), seed, workdir)
    where = got.where + (f" — {'; '.join(notes)}" if notes else "")
    return LoadedImages(got.images, got.camera_K, got.camera_size, where)


def load_images(
    n: int,
    *,
    obj_id: int,
    object_name: str,
    size: Sequence[int] | None = None,
    dataset=None,
    split: str | None = None,
    seed: int = 0,
    workdir=None,
    mesh=None,
) -> tuple[list[np.ndarray], np.ndarray, str]:
    """``n`` real (H, W, 3) uint8 RGB images of an object for parity / calibration.

    dataset: a BOP folder (its ``split``, default the first of test, val, train, train_pbr;
    images of ``obj_id`` chosen at random with ``seed``), else ``n`` renders (``hvnet synth``'s
    pipeline: background, lighting, noise) at ``size`` (H, W) of ``mesh`` (a PLY in mm) or of
    the built-in object ``object_name``.  Returns ``(images, K of the first image, where they
    came from)``.
    """
    n = check_int(n, "n", 1)
    if dataset not in (None, ""):
        got = _dataset_images(Path(str(dataset)), split, check_int(obj_id, "obj_id"), n, seed)
        return got.images, got.camera_K, got.where
    if mesh not in (None, ""):
        if not Path(str(mesh)).is_file():
            raise FileNotFoundError(2, "mesh not found", str(mesh))
        target = str(mesh)
    else:
        target = str(object_name or "")
        if target not in BUILTIN_OBJECTS:
            raise ValueError(
                f"dataset: the object {target!r} is not a built-in object ({sorted(BUILTIN_OBJECTS)}); "
                "give a BOP dataset folder holding its images, or its mesh"
            )
    got = _rendered_images(target, n, _render_size(size), seed, workdir)
    return got.images, got.camera_K, got.where


# ----------------------------------------------------------------------------- frames with boxes


def _sample_frames(reader, n: int, seed: int) -> tuple[list, list, np.ndarray | None]:
    """``n`` samples of a reader (``get_sample``; chosen with ``seed``, distinct images where it can,
    those of the first one's size) as (frames, boxes of their visible masks, K of the first)."""
    frames, boxes, K, seen, tried = [], [], None, set(), set()
    order = [int(j) for j in np.random.default_rng(seed).permutation(len(reader))]
    samples = getattr(reader, "samples", None)
    image_of = (lambda j: samples[j][0]) if samples is not None else (lambda j: j)
    for distinct in (True, False):  # one sample per image first
        for j in order:
            if len(frames) == n:
                break
            if j in tried or (distinct and image_of(j) in seen):
                continue
            tried.add(j)
            s = reader.get_sample(j)
            box = box_from_mask(s.mask)
            if box is None or (frames and s.rgb.shape != frames[0].shape):
                continue
            seen.add(image_of(j))
            frames.append(s.rgb)
            boxes.append(box)
            K = s.K if K is None else K
    return frames, boxes, None if K is None else np.asarray(K, dtype=np.float64)


def _reader_frames(plan: ImagePlan, n: int, seed: int) -> LoadedImages:
    """``n`` frames with boxes from the plan's dataset (BOP or LINEMOD layout)."""
    root = plan.dataset
    if plan.linemod:
        reader = LinemodReader(
            root, root.name, split=plan.split if plan.split in ("train", "test") else None, obj_id=plan.obj_id
        )
        where = str(root / "JPEGImages")
    else:
        if not root.is_dir():
            raise FileNotFoundError(2, "dataset folder not found", str(root))
        splits = [plan.split] if plan.split else [s for s in SPLITS if (root / s).is_dir()]
        if not splits:
            raise FileNotFoundError(2, f"no split folder ({', '.join(SPLITS)}) in the dataset", str(root))
        reader = BopReader(root, split=splits[0], obj_ids=[int(plan.obj_id)])
        where = str(root / splits[0])
    frames, boxes, K = _sample_frames(reader, n, seed) if len(reader) else ([], [], None)
    if not frames:
        raise ValueError(f"dataset: {where} has no image of object {plan.obj_id} with a visible mask")
    return LoadedImages(frames, K, frames[0].shape[:2], where, boxes)


def _rendered_frames(target: str, n: int, size: tuple[int, int], seed: int, workdir=None) -> LoadedImages:
    """``n`` renders of ``target`` (:func:`_rendered_reader`) with the object's boxes."""
    with _rendered_reader(target, n, size, seed, workdir) as reader:
        frames, boxes, K = _sample_frames(reader, n, seed)
    return LoadedImages(frames, K, (int(size[0]), int(size[1])), _rendered_where(target, size, seed), boxes)


def load_planned_frames(
    plan: ImagePlan, n: int, *, size: Sequence[int] | None = None, seed: int = 0, workdir=None
) -> LoadedImages:
    """:func:`load_planned` for a zoom-in export: ``n`` whole frames and the object's box in each
    (``boxes``: the bounding box of its visible ground-truth mask); size: (H, W) of renders."""
    n = check_int(n, "n", 1)
    if plan.problem is not None:
        raise ValueError(plan.problem)
    notes = list(plan.notes)
    if plan.dataset is not None:
        try:
            got = _reader_frames(plan, n, seed)
        except (FileNotFoundError, ValueError) as exc:
            if plan.explicit:
                raise
            reason = f"the training dataset {plan.dataset} gave no frames ({exc})"
            if plan.render is None:
                raise ValueError(
                    f"parity.dataset: {reason}; give a BOP folder with images of object {plan.obj_id} "
                    "(parity.dataset=DIR) or its mesh in mm (mesh=PLY)"
                ) from None
            notes.append(reason)
        else:
            source = "parity.dataset" if plan.explicit else "the checkpoint's training dataset"
            return LoadedImages(got.images, got.camera_K, got.camera_size, f"{got.where} ({source})", got.boxes)
    got = _rendered_frames(plan.render, n, _render_size(size), seed, workdir)
    where = got.where + (f" — {'; '.join(notes)}" if notes else "")
    return LoadedImages(got.images, got.camera_K, got.camera_size, where, got.boxes)
