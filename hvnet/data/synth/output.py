"""Where ``hvnet synth`` writes: the rules that keep it from overwriting a dataset.

:func:`plan_output` looks at ``out_dir`` before anything is rendered and returns an
:class:`OutputPlan`, or raises ValueError naming the folder and the way out:

* a missing or empty ``out_dir`` (no file anywhere below it): a **new** dataset;
* an hvnet synth dataset (``hvnet_synth.json`` at its root, written by every run; or,
  from runs before it, ``preview.png`` + ``keypoints_3d.json`` + ``models/models_info.json``)
  whose models include every object of the run (the PLY it would write is byte for byte
  the one there): the run **replaces** the scene ``{split}/{scene_id:06d}`` (rendered
  into a staging folder, swapped in only when complete; a rerun reproduces it), its
  other scenes and models stay;
* with ``append=true``, an hvnet synth dataset of the same camera: the run **appends**
  to the scene (image ids after its last one, ``scene_gt`` / ``scene_camera`` /
  ``scene_gt_info`` extended), objects not yet in it get the next free object ids
  (``models_info.json`` and ``keypoints_3d.json`` merged);
* anything else (a non-empty folder that is not an hvnet synth dataset, one of other
  objects, a scene rendered with another camera) is refused, nothing written.

:func:`finish_output` writes the root files (models merged, ``camera.json``, the
``hvnet_synth.json`` record) once the images are in place.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hvnet.data.io.bop_reader import read_camera_json, read_keypoints_json
from hvnet.data.io.bop_writer import write_json_atomic, write_models
from hvnet.data.io.mesh import save_mesh
from hvnet.data.synth.config import SynthConfig
from hvnet.data.synth.objects import PoseObject

__all__ = ["SYNTH_RECORD", "OutputPlan", "is_synth_dataset", "plan_output", "finish_output", "discard_scene"]

#: The record every ``hvnet synth`` run writes at the dataset root: objects and runs.
SYNTH_RECORD = "hvnet_synth.json"


@dataclass
class OutputPlan:
    """What one ``hvnet synth`` run does in ``root``.

    mode: ``new`` | ``replace`` | ``append``.  obj_ids: the object id of each of the run's
    objects (in ``config.object`` order).  new_obj_ids: those not yet in the dataset.
    first_im_id: the first image id the run writes.  scene_dir: the scene's final folder;
    render_dir: where its images are rendered (a staging folder with ``replace``).
    camera, gt, gt_info: the scene's existing ``{im_id: entry}`` (``append``; else empty).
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


def _has_files(root: Path) -> bool:
    """Whether any file (not just empty folders) lies below ``root``."""
    return any(p.is_file() or p.is_symlink() for p in root.rglob("*"))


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


def plan_output(config: SynthConfig, objects: list[PoseObject]) -> OutputPlan:
    """Decide how the run ``config`` of ``objects`` writes into ``config.out_dir`` (module
    docstring); ValueError naming the folder and the way out when it must not.  Writes nothing."""
    root = Path(config.out_dir)
    scene_dir = root / config.split / f"{config.scene_id:06d}"
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_dir: {root} is a file, not a folder")
    if not root.exists() or not _has_files(root):
        n = len(objects)
        return OutputPlan("new", root, list(range(1, n + 1)), list(range(1, n + 1)), 0, scene_dir, scene_dir)
    if not is_synth_dataset(root):
        raise ValueError(
            f"out_dir: {root} is not empty and is not an hvnet synth dataset (no {SYNTH_RECORD}); "
            "nothing was written: give a new or empty out_dir"
        )
    ids, new = _match_objects(objects, _existing_models(root))
    if config.append:
        return _plan_append(config, root, scene_dir, ids, new)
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
    staging = scene_dir.with_name(f".{scene_dir.name}.partial")
    if staging.exists():
        shutil.rmtree(staging)  # a run killed before its swap
    return OutputPlan("replace", root, ids, [], 0, scene_dir, staging)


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


def finish_output(
    plan: OutputPlan, config: SynthConfig, objects: list[tuple[int, PoseObject]], K, depth_scale: float
) -> None:
    """Swap a replaced scene in, then write the root files: the models not yet there
    (``models_info.json`` and ``keypoints_3d.json`` merged), ``camera.json`` (unless the
    dataset has one that other scenes use; its ``depth_scale``: the largest of the run's
    per-image scales, and of the one there when appending) and the ``hvnet_synth.json``
    record."""
    root = plan.root
    if plan.mode == "replace":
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
    """``hvnet_synth.json``: ``{"objects": {obj_id: name}, "runs": [{mode, scene, first_im_id, config}, ...]}``."""
    path = root / SYNTH_RECORD
    record = {"objects": {}, "runs": []}
    if path.is_file() and plan.mode != "new":
        try:
            record = json.loads(path.read_text())
        except ValueError:
            pass
    names = record.setdefault("objects", {})
    for i, o in objects:
        names.setdefault(str(i), o.name)
    scene = f"{config.split}/{config.scene_id:06d}"
    runs = [r for r in record.setdefault("runs", []) if plan.mode != "replace" or r.get("scene") != scene]
    runs.append({"mode": plan.mode, "scene": scene, "first_im_id": plan.first_im_id, "config": asdict(config)})
    record["runs"] = runs
    write_json_atomic(path, record)


def discard_scene(plan: OutputPlan, im_ids, num_objects: int) -> None:
    """Remove what a failed run rendered: the staging folder, a new scene's folder, or the
    appended images' files (``im_ids``, ``num_objects`` masks each)."""
    if plan.mode == "replace" or (plan.mode == "new" and plan.render_dir.exists()):
        shutil.rmtree(plan.render_dir, ignore_errors=True)
        return
    d = plan.render_dir
    for im in im_ids:
        names = [d / "rgb" / f"{im:06d}.png", d / "depth" / f"{im:06d}.png"]
        names += [d / sub / f"{im:06d}_{g:06d}.png" for sub in ("mask", "mask_visib") for g in range(num_objects)]
        for p in names:
            p.unlink(missing_ok=True)
