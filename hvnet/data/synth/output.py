"""Where ``hvnet synth`` writes: the rules that keep it from overwriting a dataset.

One writer at a time: :func:`locked_output` creates ``out_dir`` (a read-only disk or a folder
without permission: ValueError naming it) and holds the lock ``out_dir/.hvnet_synth.lock``
(``fcntl.flock``) for the whole run; a second run on the folder is refused (ValueError naming
the folder and the lock), and a run that fails removes the folders it created.

:func:`plan_output` looks at ``out_dir`` before anything is rendered and returns an
:class:`OutputPlan`, or raises ValueError naming the folder and the way out:

* a missing or empty ``out_dir`` (no file anywhere below it): a **new** dataset;
* an hvnet synth dataset (``hvnet_synth.json`` at its root, written by every run; or,
  from runs before it, ``preview.png`` + ``keypoints_3d.json`` + ``models/models_info.json``)
  whose models include every object of the run (the PLY it would write is byte for byte
  the one there), and the scene ``{split}/{scene_id:06d}``:

  * holds no file: the run **adds** the scene (its other scenes and models stay);
  * holds the images of exactly this run (the last run recorded for the scene has the same
    config, ``out_dir`` / ``workers`` / ``progress`` aside, and the same ``poses.file``
    bytes; not with ``background.mode=folder``, whose images may have changed): the run
    leaves it **unchanged** and writes nothing;
  * with ``overwrite=true``: the run **replaces** the scene (its other scenes and models stay);
  * else it is refused, nothing written (``overwrite=true``, ``append=true`` or another
    folder or scene);

  new, added and replaced scenes are rendered into a staging folder and swapped in only when
  complete;
* with ``append=true``, an hvnet synth dataset of the same camera: the run **appends**
  to the scene (image ids after its last one, ``scene_gt`` / ``scene_camera`` /
  ``scene_gt_info`` extended), objects not yet in it get the next free object ids
  (``models_info.json`` and ``keypoints_3d.json`` merged);
* anything else (a non-empty folder that is not an hvnet synth dataset, one of other
  objects, a scene rendered with another camera) is refused, nothing written.

:func:`finish_output` writes the root files (models merged, ``camera.json``, the
``hvnet_synth.json`` record) once the images are in place.  The record keeps every run
(mode, scene, first image id, image count, config, the ``poses.file``'s SHA-256), a replaced
scene's earlier runs too, so any images can be rendered again; the images a scene holds are
those of its last run that was not an ``append`` and of the appends after it.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hvnet.common.io import file_lock, make_writable_dir
from hvnet.data.io.bop_reader import read_camera_json, read_keypoints_json
from hvnet.data.io.bop_writer import write_json_atomic, write_models
from hvnet.data.io.mesh import save_mesh
from hvnet.data.synth.config import SynthConfig
from hvnet.data.synth.objects import PoseObject

__all__ = [
    "SYNTH_LOCK",
    "SYNTH_RECORD",
    "OutputPlan",
    "is_synth_dataset",
    "locked_output",
    "plan_output",
    "open_scene",
    "finish_output",
    "discard_scene",
]

#: The record every ``hvnet synth`` run writes at the dataset root: objects and runs.
SYNTH_RECORD = "hvnet_synth.json"
#: The lock file a running ``hvnet synth`` holds in its ``out_dir`` (removed when it ends).
SYNTH_LOCK = ".hvnet_synth.lock"
#: Config keys that do not change what a run writes (an identical rerun may differ in them).
_NOT_OUTPUT = ("out_dir", "append", "overwrite", "workers", "progress")


@dataclass
class OutputPlan:
    """What one ``hvnet synth`` run does in ``root``.

    mode: ``new`` | ``add`` | ``replace`` | ``append`` | ``unchanged``.  obj_ids: the object id
    of each of the run's objects (in ``config.object`` order).  new_obj_ids: those not yet in
    the dataset.  first_im_id: the first image id the run writes.  scene_dir: the scene's final
    folder; render_dir: where its images are rendered (a staging folder, but with ``append``).
    camera, gt, gt_info: the scene's existing ``{im_id: entry}`` (``append``, ``unchanged``;
    else empty).  made: the folders :func:`open_scene` created (a failed run removes them).
    num_images: how many images the run renders.
    """

    mode: str
    root: Path
    obj_ids: list[int]
    new_obj_ids: list[int]
    first_im_id: int
    scene_dir: Path
    render_dir: Path
    camera: dict = field(default_factory=dict)
    gt: dict = field(default_factory=dict)
    gt_info: dict = field(default_factory=dict)
    made: list = field(default_factory=list)
    num_images: int = 0


def _leftovers(root: Path) -> list[Path]:
    """The staging folders (``split/.NNNNNN.partial``, ``split/.NNNNNN.old``) killed runs left below ``root``."""
    return [
        p
        for p in root.glob("*/.*")
        if p.is_dir() and p.suffix in (".partial", ".old") and p.name[1:].partition(".")[0].isdigit()
    ]


def _has_files(root: Path) -> bool:
    """Whether any file (not just empty folders) lies below ``root``, a run's lock and the
    staging folders of killed runs aside."""
    skip = [root / SYNTH_LOCK, *_leftovers(root)]
    return any(
        (p.is_file() or p.is_symlink()) and not any(p == s or s in p.parents for s in skip) for p in root.rglob("*")
    )


@contextmanager
def locked_output(out_dir) -> Iterator[Path]:
    """Create ``out_dir`` and hold its lock (``SYNTH_LOCK``) while the block runs; yields the folder.

    ValueError naming the folder: a file, a folder that cannot be written (read-only disk, no
    permission), or one another ``hvnet synth`` run holds (the lock named).  When the block
    raises, the folders this call created are removed again if they are empty."""
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_dir: {root} is a file, not a folder")
    made = make_writable_dir(root, "out_dir")
    lock = root / SYNTH_LOCK
    ok = False
    try:
        with ExitStack() as stack:
            try:
                stack.enter_context(file_lock(lock, wait=False, remove=True))
            except BlockingIOError:
                raise ValueError(
                    f"out_dir: {root} is being written by another hvnet synth run (it holds the lock {lock}); "
                    "nothing was written: wait for that run to end, or give another out_dir"
                ) from None
            except OSError as exc:
                raise ValueError(
                    f"out_dir: cannot lock {root} ({exc.strerror or type(exc).__name__}: {lock}); nothing was written"
                ) from None
            yield root
            ok = True
    finally:
        if not ok:
            _remove_empty(made)


def _remove_empty(folders) -> None:
    """rmdir ``folders`` (outermost first) from the innermost out, while they are empty."""
    for p in reversed(list(folders)):
        try:
            p.rmdir()
        except OSError:
            return


def is_synth_dataset(root) -> bool:
    """Whether ``root`` holds an ``hvnet synth`` dataset (its record, or the files older runs left)."""
    root = Path(root)
    if (root / SYNTH_RECORD).is_file():
        return True
    return all((root / rel).is_file() for rel in ("preview.png", "keypoints_3d.json", "models/models_info.json"))


def _existing_models(root: Path) -> dict[int, bytes]:
    """``{obj_id: PLY bytes}`` of ``root/models/obj_*.ply``."""
    out = {}
    for p in sorted((root / "models").glob("obj_*.ply")):
        stem = p.stem.removeprefix("obj_")
        if stem.isdigit():
            out[int(stem)] = p.read_bytes()
    return out


def _ply_bytes(objects: list[PoseObject]) -> list[bytes]:
    """The PLY files :func:`~hvnet.data.io.bop_writer.write_models` would write for ``objects``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = []
        for k, obj in enumerate(objects):
            p = Path(tmp) / f"{k}.ply"
            save_mesh(p, obj.mesh)
            out.append(p.read_bytes())
        return out


def _match_objects(objects: list[PoseObject], existing: dict[int, bytes]) -> tuple[list[int], list[int]]:
    """(obj id of each object, the ids that are new): an object whose PLY equals an existing
    model gets its id, the others the next free ids."""
    ids, new = [], []
    next_id = max(existing, default=0) + 1
    for data in _ply_bytes(objects):
        match = next((i for i, b in existing.items() if b == data and i not in ids), None)
        if match is None:
            match = next_id
            next_id += 1
            new.append(match)
        ids.append(match)
    return ids, new


def _names(root: Path) -> dict:
    """``{obj_id: name}`` from the dataset's record (empty without one)."""
    try:
        return {int(k): v for k, v in json.loads((root / SYNTH_RECORD).read_text()).get("objects", {}).items()}
    except (OSError, ValueError, AttributeError):
        return {}


def _camera_differs(root: Path, config: SynthConfig) -> str | None:
    """What differs between ``root/camera.json`` and the run's camera and image size (None: nothing)."""
    path = root / "camera.json"
    if not path.is_file():
        return None
    cam = read_camera_json(path)
    have = (cam["width"], cam["height"])
    if have != (config.width, config.height):
        return f"the image size {config.width}x{config.height} differs from camera.json's {have[0]}x{have[1]}"
    if cam["K"] is not None and not np.allclose(cam["K"], config.camera.matrix(), rtol=0, atol=1e-9):
        c = config.camera
        return (
            f"the camera (fx {c.fx:g}, fy {c.fy:g}, cx {c.cx:g}, cy {c.cy:g}) differs from camera.json's "
            f"(fx {cam['K'][0, 0]:g}, fy {cam['K'][1, 1]:g}, cx {cam['K'][0, 2]:g}, cy {cam['K'][1, 2]:g})"
        )
    return None


def _read_scene_json(scene_dir: Path) -> tuple[dict, dict, dict]:
    """The scene's scene_camera / scene_gt / scene_gt_info as ``{im_id: entry}`` (raw JSON)."""
    out = []
    for name in ("scene_camera", "scene_gt", "scene_gt_info"):
        path = scene_dir / f"{name}.json"
        out.append({int(k): v for k, v in json.loads(path.read_text()).items()} if path.is_file() else {})
    return tuple(out)


def _other_scenes(root: Path, scene_dir: Path) -> list[Path]:
    """The dataset's scene folders (``split/NNNNNN`` with a scene_gt.json) other than ``scene_dir``."""
    return [p.parent for p in root.glob("*/*/scene_gt.json") if p.parent != scene_dir]


def _record(root: Path) -> dict:
    """The dataset's ``hvnet_synth.json`` (empty lists without one, or an unreadable one)."""
    try:
        record = json.loads((root / SYNTH_RECORD).read_text())
    except (OSError, ValueError):
        return {"objects": {}, "runs": []}
    return record if isinstance(record, dict) else {"objects": {}, "runs": []}


def _scene_runs(root: Path, scene: str) -> list[dict]:
    """The recorded runs whose images ``scene`` holds: its last run that was not an append, and the appends after it."""
    runs = [r for r in _record(root).get("runs", []) if isinstance(r, dict) and r.get("scene") == scene]
    last = max((k for k, r in enumerate(runs) if r.get("mode") != "append"), default=None)
    return runs if last is None else runs[last:]


def _plain_config(config: SynthConfig) -> dict:
    """The config as the record holds it (JSON values)."""
    return json.loads(json.dumps(asdict(config)))


def _poses_digest(config: SynthConfig) -> str | None:
    """SHA-256 of ``poses.file`` (None without one)."""
    if not config.poses.file:
        return None
    return hashlib.sha256(Path(config.poses.file).read_bytes()).hexdigest()


def _same_run(root: Path, scene_dir: Path, scene: str, config: SynthConfig, num_images: int, gt: dict) -> bool:
    """Whether ``scene_dir`` holds exactly the images of the run ``config`` (module docstring)."""
    runs = _scene_runs(root, scene)
    if len(runs) != 1 or runs[0].get("mode") == "append" or config.background.mode == "folder":
        return False
    old, new = dict(runs[0].get("config") or {}), _plain_config(config)
    for key in _NOT_OUTPUT:
        old.pop(key, None)
        new.pop(key, None)
    if old != new or runs[0].get("poses_file_sha256") != _poses_digest(config):
        return False
    return sorted(gt) == list(range(num_images)) and all((scene_dir / "rgb" / f"{i:06d}.png").is_file() for i in gt)


def _scene_images(scene_dir: Path, gt: dict) -> int:
    """How many images a scene folder holds (its scene_gt.json entries, else its rgb files)."""
    return len(gt) if gt else sum(1 for p in (scene_dir / "rgb").glob("*") if p.is_file())


def plan_output(config: SynthConfig, objects: list[PoseObject], num_images: int | None = None) -> OutputPlan:
    """Decide how the run ``config`` of ``objects`` writes into ``config.out_dir`` (module
    docstring); ValueError naming the folder and the way out when it must not.  num_images: how
    many images the run renders (None: ``config.num_images``).  Call it holding
    :func:`locked_output`: a run that will write first removes the staging folders killed
    runs left; nothing else is written."""
    root = Path(config.out_dir)
    scene_dir = root / config.split / f"{config.scene_id:06d}"
    scene = f"{config.split}/{config.scene_id:06d}"
    num_images = config.num_images if num_images is None else int(num_images)
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_dir: {root} is a file, not a folder")
    staging = scene_dir.with_name(f".{scene_dir.name}.partial")
    if not root.exists() or not _has_files(root):
        _clear_leftovers(root)
        n = len(objects)
        ids = list(range(1, n + 1))
        return OutputPlan("new", root, ids, ids, 0, scene_dir, staging, num_images=num_images)
    if not is_synth_dataset(root):
        raise ValueError(
            f"out_dir: {root} is not empty and is not an hvnet synth dataset (no {SYNTH_RECORD}); "
            "nothing was written: give a new or empty out_dir"
        )
    ids, new = _match_objects(objects, _existing_models(root))
    if config.append:
        plan = _plan_append(config, root, scene_dir, ids, new)
        plan.num_images = num_images
        _clear_leftovers(root)
        return plan
    if new:
        have = _names(root)
        names = ", ".join(f"{have.get(i, 'obj')} ({i})" for i in sorted(_existing_models(root))) or "no objects"
        missing = [config.object[k] for k, i in enumerate(ids) if i in new]
        raise ValueError(
            f"out_dir: {root} holds an hvnet synth dataset of {names}, not of {', '.join(missing)}; "
            "nothing was written: append=true adds the object(s) to it, or give another out_dir"
        )
    problem = _camera_differs(root, config)
    if problem is not None and _other_scenes(root, scene_dir):
        raise ValueError(
            f"out_dir: {root}: {problem} (camera.json holds one camera for all its scenes); "
            "nothing was written: give another out_dir"
        )
    mode = "add"
    if scene_dir.exists() and _has_files(scene_dir):
        camera, gt, gt_info = _read_scene_json(scene_dir)
        if _same_run(root, scene_dir, scene, config, num_images, gt):
            return OutputPlan("unchanged", root, ids, [], 0, scene_dir, scene_dir, camera, gt, gt_info, num_images=0)
        if not config.overwrite:
            seeds = sorted({r.get("config", {}).get("seed") for r in _scene_runs(root, scene)} - {None})
            runs = f" of the run(s) with seed {', '.join(map(str, seeds))} in {SYNTH_RECORD}" if seeds else ""
            raise ValueError(
                f"out_dir: {root}: the scene {scene} already holds {_scene_images(scene_dir, gt)} images{runs}, "
                "which this run would replace; nothing was written: overwrite=true replaces them (the record "
                "keeps the earlier runs), append=true adds this run's images after them, or give another "
                "out_dir, split or scene_id"
            )
        mode = "replace"
    _clear_leftovers(root)
    return OutputPlan(mode, root, ids, [], 0, scene_dir, staging, num_images=num_images)


def _clear_leftovers(root: Path) -> None:
    """Remove the staging folders killed runs left (the caller holds the lock: no live run owns one)."""
    if root.is_dir():
        for p in _leftovers(root):
            shutil.rmtree(p)


def _plan_append(config: SynthConfig, root: Path, scene_dir: Path, ids: list[int], new: list[int]) -> OutputPlan:
    problem = _camera_differs(root, config)
    if problem is not None:
        raise ValueError(
            f"out_dir: {root}: append=true needs the dataset's camera, but {problem}; "
            "nothing was written: give the same camera and size, or another out_dir"
        )
    camera, gt, gt_info = _read_scene_json(scene_dir)
    if config.sequence and gt:
        raise ValueError(
            f"sequence: {scene_dir} already holds images; a sequence needs its own scene: "
            "give a new scene_id (nothing was written)"
        )
    first = max(gt, default=-1) + 1
    return OutputPlan("append", root, ids, new, first, scene_dir, scene_dir, camera, gt, gt_info)


def _merged_keypoints(root: Path, keypoints: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    path = root / "keypoints_3d.json"
    old = read_keypoints_json(path) if path.is_file() else {}
    return {**old, **keypoints}


def open_scene(plan: OutputPlan) -> None:
    """Create the folder the run renders into, recording in ``plan.made`` the folders it created."""
    d = plan.render_dir
    plan.made = [p for p in (d, *d.parents) if not p.exists()][::-1]
    d.mkdir(parents=True, exist_ok=True)


def finish_output(
    plan: OutputPlan, config: SynthConfig, objects: list[tuple[int, PoseObject]], K, depth_scale: float
) -> None:
    """Swap a new, added or replaced scene in, then write the root files: the models not yet there
    (``models_info.json`` and ``keypoints_3d.json`` merged), ``camera.json`` (unless the
    dataset has one that other scenes use; its ``depth_scale``: the largest of the run's
    per-image scales, and of the one there when appending) and the ``hvnet_synth.json``
    record."""
    root = plan.root
    if plan.render_dir != plan.scene_dir:
        old = plan.scene_dir.with_name(f".{plan.scene_dir.name}.old")
        if old.exists():
            shutil.rmtree(old)
        if plan.scene_dir.exists():
            plan.scene_dir.rename(old)
        plan.render_dir.rename(plan.scene_dir)
        if old.exists():
            shutil.rmtree(old)
    new = {i: o for i, o in objects if plan.mode == "new" or i in plan.new_obj_ids}
    if new:
        keypoints = _merged_keypoints(root, {i: o.keypoints_3d for i, o in new.items()})
        symmetries = {
            i: {k: o.info[k] for k in ("symmetries_continuous", "symmetries_discrete") if k in o.info}
            for i, o in new.items()
        }
        write_models(root, {i: o.mesh for i, o in new.items()}, keypoints, symmetries, merge=plan.mode != "new")
    if plan.mode == "append" and (root / "camera.json").is_file():
        depth_scale = max(depth_scale, read_camera_json(root / "camera.json")["depth_scale"] or 0.0)
    if plan.mode == "new" or not (root / "camera.json").is_file() or not _other_scenes(root, plan.scene_dir):
        write_json_atomic(
            root / "camera.json",
            {
                "fx": float(K[0, 0]),
                "fy": float(K[1, 1]),
                "cx": float(K[0, 2]),
                "cy": float(K[1, 2]),
                "width": config.width,
                "height": config.height,
                "depth_scale": float(depth_scale),
            },
        )
    _write_record(root, plan, config, objects)


def _write_record(root: Path, plan: OutputPlan, config: SynthConfig, objects) -> None:
    """``hvnet_synth.json``: ``{"objects": {obj_id: name}, "runs": [{mode, scene, first_im_id,
    num_images, config[, poses_file_sha256]}, ...]}``, this run appended to every earlier one."""
    record = {"objects": {}, "runs": []} if plan.mode == "new" else _record(root)
    names = record.setdefault("objects", {})
    for i, o in objects:
        names.setdefault(str(i), o.name)
    run = {
        "mode": plan.mode,
        "scene": f"{config.split}/{config.scene_id:06d}",
        "first_im_id": plan.first_im_id,
        "num_images": plan.num_images,
        "config": _plain_config(config),
    }
    digest = _poses_digest(config)
    if digest is not None:
        run["poses_file_sha256"] = digest
    record["runs"] = [*record.get("runs", []), run]
    write_json_atomic(root / SYNTH_RECORD, record)


def discard_scene(plan: OutputPlan, im_ids, num_objects: int) -> None:
    """Remove what a failed run wrote, nothing else: its staging folder or its appended images'
    files (``im_ids``, ``num_objects`` masks each), and the folders :func:`open_scene` created
    (the run holds the lock: what lies below them is its own)."""
    if plan.render_dir != plan.scene_dir:
        shutil.rmtree(plan.render_dir, ignore_errors=True)
    else:
        d = plan.render_dir
        for im in im_ids:
            names = [d / "rgb" / f"{im:06d}.png", d / "depth" / f"{im:06d}.png"]
            names += [d / sub / f"{im:06d}_{g:06d}.png" for sub in ("mask", "mask_visib") for g in range(num_objects)]
            for p in names:
                p.unlink(missing_ok=True)
    if plan.made:
        shutil.rmtree(plan.made[0], ignore_errors=True)
