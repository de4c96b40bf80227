"""Training and validation data made from an object's mesh alone (``experiment=synthetic_cpu``).

The dataset root holds only ``models/`` (BOP ``models_info.json`` + ``obj_{id:06d}.ply``, mm) and a
BOP ``camera.json`` (``fx fy cx cy width height``): no scene, no real image.  :func:`mesh_source`
is the run's **primary** source (``data._target_``): ``hvnet synth`` renders of the mesh
(:func:`hvnet.data.synth.scenes.synthesize`) at poses drawn over a view range (``pose_mode``:
``configs/synth.yaml``'s ``poses.mode``, ``uniform`` is every rotation) and at distances where the
object's diameter spans ``image_fraction`` of the camera's image width, with the domain
randomisation of SPNv2 (Park and D'Amico) and ZebraPose (Su et al.): procedural backgrounds, the
lighting presets in equal shares, distractors and occluders, sensor noise and blur (the load-time
colour / blur / noise / occlusion augmentation is ``data.augment``'s).  The distractors are
primitives, or (``distractor_meshes=others``) the root's other meshes in ``models/`` at their own
size and colours, as BOP's PBR renders surround each object with the dataset's others.

Two splits, each rendered once into its own folder ``cache_dir/{split}`` and reused by a later call
with the same arguments (``manifest.json``, written last; other arguments re-render): ``train``
(``num_images``) and ``val`` (``num_val_images``, ``data.val.split=val``), drawn from other seeds
(:func:`render_seed`), so best.pt is chosen on renders the network never trained on, and never on a
real frame.  The renders are relabelled as the root's object: its id, its ``models_info.json`` entry
(diameter, symmetries) and its mesh, so a checkpoint trained on them describes the object exactly as
a BOP dataset of it does (``hvnet eval`` on real frames of that object accepts it).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hvnet.common.checks import check_int
from hvnet.common.config import load_config, override_value
from hvnet.common.io import atomic_write
from hvnet.data.io.bop import BopReader
from hvnet.data.io.bop_reader import read_camera_json, read_keypoints_json
from hvnet.data.io.mesh import load_models_info
from hvnet.data.io.sources import bop_source, check_dataset_root
from hvnet.data.synth.config import LIGHTING_PRESETS, SynthConfig
from hvnet.data.synth.scenes import synthesize
from hvnet.data.synth.sources import _clear_cache, _file_stamp, _locked, _read_manifest

__all__ = [
    "DISTRACTOR_MESHES",
    "MESH_CACHE_VERSION",
    "SPLITS",
    "mesh_source",
    "other_meshes",
    "read_mesh_root",
    "render_seed",
]

log = logging.getLogger(__name__)

#: Bumped when what :func:`mesh_source` writes changes (an old cache is then re-rendered).
MESH_CACHE_VERSION = 1
#: The splits :func:`mesh_source` renders: training, and validation from other seeds.
SPLITS = ("train", "val")
#: At most this many lighting groups (each renders with its own ``hvnet synth`` seed).
MAX_GROUPS = 16
#: ``configs/synth.yaml`` ``poses.mode`` values that draw poses (``list`` reads them from a file).
POSE_MODES = ("sphere", "euler", "uniform")
#: ``distractor_meshes``: ``others`` (the root's other ``models/obj_*.ply``) or ``none`` (primitives).
DISTRACTOR_MESHES = ("others", "none")


def render_seed(seed: int, split: str, group: int) -> int:
    """The ``hvnet synth`` seed of lighting group ``group`` of ``split``: distinct for every
    ``(seed, split, group)``, so no validation render repeats a training render's draws."""
    return (int(seed) * len(SPLITS) + SPLITS.index(split)) * MAX_GROUPS + int(group)


def read_mesh_root(root, obj_id: int) -> tuple[Path, dict, dict]:
    """``(mesh path, models_info entry as in the file, camera)`` of object ``obj_id`` in a mesh-only root.

    camera: :func:`hvnet.data.io.bop_reader.read_camera_json` of ``root/camera.json``, which must give
    ``fx fy cx cy`` and ``width height``.  Each missing file or key is an error naming it."""
    path = check_dataset_root(root)
    mesh = path / "models" / f"obj_{int(obj_id):06d}.ply"
    if not mesh.is_file():
        raise FileNotFoundError(2, f"obj_id: no mesh of object {obj_id} (models/obj_{int(obj_id):06d}.ply)", str(mesh))
    info_path = path / "models" / "models_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(2, "root: models/models_info.json not found (BOP's object diameters)", str(info_path))
    info = load_models_info(info_path)  # checked: diameters, symmetries
    if int(obj_id) not in info:
        raise ValueError(f"obj_id: object {obj_id} is not in {info_path} (it lists {sorted(info)})")
    entry = json.loads(info_path.read_text())[str(int(obj_id))]
    cam_path = path / "camera.json"
    if not cam_path.is_file():
        raise FileNotFoundError(
            2, "root: camera.json not found (BOP layout: fx, fy, cx, cy, width, height)", str(cam_path)
        )
    camera = read_camera_json(cam_path)
    missing = [k for k in ("K", "width", "height") if camera[k] is None]
    if missing:
        raise ValueError(f"{cam_path}: needs fx, fy, cx, cy, width and height (BOP camera.json); {missing} missing")
    return mesh, entry, camera


def other_meshes(root, obj_id: int) -> list[Path]:
    """The meshes ``root/models/obj_*.ply`` other than object ``obj_id``'s, in id order (none: empty)."""
    own = f"obj_{int(obj_id):06d}.ply"
    return sorted(p for p in (Path(str(root)).expanduser() / "models").glob("obj_*.ply") if p.name != own)


def _check_args(split, num_images, num_val_images, seed, pose_mode, image_fraction, lighting, synth_overrides, workers):
    if split not in SPLITS:
        raise ValueError(
            f"split: expected one of {SPLITS} (renders of the mesh for training / validation), got {split!r}"
        )
    check_int(num_images, "num_images", 1)
    check_int(num_val_images, "num_val_images", 1)
    check_int(seed, "seed", 0)
    check_int(workers, "workers", 0)
    if pose_mode not in POSE_MODES:
        raise ValueError(f"pose_mode: expected one of {POSE_MODES} (configs/synth.yaml poses.mode), got {pose_mode!r}")
    fr = list(image_fraction) if isinstance(image_fraction, Sequence) and not isinstance(image_fraction, str) else []
    if (
        len(fr) != 2
        or not all(isinstance(f, (int, float)) and not isinstance(f, bool) for f in fr)
        or not (0.0 < fr[0] <= fr[1] <= 2.0)
    ):
        raise ValueError(f"image_fraction: expected [low, high] with 0 < low ≤ high ≤ 2, got {image_fraction!r}")
    names = [lighting] if isinstance(lighting, str) else list(lighting or [])
    bad = [n for n in names if n not in (*LIGHTING_PRESETS, "random")]
    if not names or bad or len(names) > MAX_GROUPS:
        raise ValueError(f"lighting: expected a list of {sorted(LIGHTING_PRESETS)} or random, got {lighting!r}")
    if isinstance(synth_overrides, str) or not all(isinstance(o, str) and "=" in o for o in synth_overrides or []):
        raise ValueError(
            f"synth_overrides: expected a list of hvnet synth key=value overrides, got {synth_overrides!r}"
        )
    return [float(f) for f in fr], names


def _relabel(dataset: Path, root: Path, obj_id: int, info: dict, mesh: Path) -> None:
    """The render dataset's object becomes the root's: ``scene_gt.json`` ids, ``models/`` (the root's mesh
    and ``models_info.json`` entry) and ``keypoints_3d.json`` (the root's, if it has one; else none, so
    both compute PVNet's FPS keypoints from the same mesh)."""
    for gt_path in sorted(dataset.glob("train/*/scene_gt.json")):
        gt = json.loads(gt_path.read_text())
        for entries in gt.values():
            for e in entries:
                e["obj_id"] = int(obj_id)
        gt_path.write_text(json.dumps(gt))
    models = dataset / "models"
    shutil.rmtree(models)
    models.mkdir()
    shutil.copyfile(mesh, models / mesh.name)
    (models / "models_info.json").write_text(json.dumps({str(int(obj_id)): info}, indent=1))
    (dataset / "keypoints_3d.json").unlink(missing_ok=True)
    for p in (root / "keypoints_3d.json", root / "models" / "keypoints_3d.json"):
        if p.is_file():
            kp = read_keypoints_json(p)
            if int(obj_id) in kp:
                (dataset / "keypoints_3d.json").write_text(json.dumps({str(int(obj_id)): kp[int(obj_id)].tolist()}))
            break


def _synth_overrides(m: dict, mesh: Path, out: Path, workers: int, progress: bool) -> list[str]:
    """The ``hvnet synth`` overrides every lighting group of one split shares."""
    K = np.asarray(m["camera"]["K"]).reshape(3, 3)
    h, w = m["camera"]["size"]
    camera = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}
    return [
        f"object={override_value(str(mesh))}",
        "units=mm",
        f"out_dir={override_value(str(out))}",
        "split=train",
        "scene_id=0",
        f"width={w}",
        f"height={h}",
        f"camera={override_value(camera)}",
        f"poses.mode={m['pose_mode']}",
        f"poses.image_fraction={override_value(m['image_fraction'])}",
        "background.mode=procedural",
        f"workers={int(workers)}",
        f"progress={override_value(bool(progress))}",
        f"distractors.meshes={override_value([d['path'] for d in m['distractor_meshes']])}",
        *m["synth_overrides"],
    ]


def _render_split(m: dict, mesh: Path, cache: Path, workers: int, progress: bool) -> dict:
    """One ``hvnet synth`` run per lighting preset (an equal share of the images each, appended into
    ``cache/dataset``), relabelled; returns ``{images, seconds}``."""
    t0, n = time.perf_counter(), 0
    common = _synth_overrides(m, mesh, cache / "dataset", workers, progress)
    groups = np.array_split(np.arange(m["num_images"]), len(m["lighting"]))
    for g, (lighting, idx) in enumerate(zip(m["lighting"], groups, strict=True)):
        if len(idx) == 0:
            continue
        over = [*common, f"num_images={len(idx)}", f"lighting={lighting}"]
        over += [f"seed={render_seed(m['seed'], m['split'], g)}", f"append={override_value(n > 0)}"]
        n += synthesize(SynthConfig.from_mapping(load_config("synth", over)))["num_images"]
    _relabel(cache / "dataset", Path(m["root"]), m["obj_id"], m["models_info"], mesh)
    return {"images": n, "seconds": time.perf_counter() - t0}


def mesh_source(
    root,
    split: str,
    obj_id: int,
    *,
    cache_dir,
    num_images: int,
    num_val_images: int,
    seed: int,
    pose_mode: str,
    image_fraction: Sequence[float],
    lighting: Sequence[str],
    synth_overrides: Sequence[str],
    workers: int,
    progress: bool,
    min_visib_fract: float,
    mask_source: str,
    distractor_meshes: str,
) -> BopReader:
    """The renders of split ``split`` (``train``: ``num_images``; ``val``: ``num_val_images``) of object
    ``obj_id`` of the mesh-only ``root`` (module docstring), rendered into ``cache_dir/{split}`` once.

    pose_mode, image_fraction: ``configs/synth.yaml``'s ``poses.mode`` and ``poses.image_fraction``
    (the object's diameter / the image width).  lighting: presets, an equal share each.
    synth_overrides: more ``hvnet synth`` overrides (distractors, noise; applied last).  workers,
    progress: the renderer's processes and bar (the output does not depend on them).
    distractor_meshes: ``others`` (the distractors are the root's other meshes, :func:`other_meshes`;
    primitives when it has none) or ``none`` (primitives).
    min_visib_fract, mask_source: the returned reader's (:func:`hvnet.data.io.sources.bop_source`;
    the renders' masks are files)."""
    fraction, names = _check_args(
        split, num_images, num_val_images, seed, pose_mode, image_fraction, lighting, synth_overrides, workers
    )
    mesh, info, camera = read_mesh_root(root, obj_id)
    if distractor_meshes not in DISTRACTOR_MESHES:
        raise ValueError(
            f"distractor_meshes: expected one of {DISTRACTOR_MESHES} (the root's other meshes as distractors, "
            f"or primitives), got {distractor_meshes!r}"
        )
    others = other_meshes(root, obj_id) if distractor_meshes == "others" else []
    if cache_dir is None or str(cache_dir) == "":
        raise ValueError("cache_dir: required (the folder the renders are cached in, e.g. ${out_dir}/renders)")
    cache = Path(str(cache_dir)).expanduser() / split
    manifest = {
        "version": MESH_CACHE_VERSION,
        "root": str(Path(str(root)).expanduser().resolve()),
        "obj_id": int(obj_id),
        "models_info": info,
        "mesh": _file_stamp(mesh),
        "camera": {"K": np.asarray(camera["K"], float).ravel().tolist(), "size": [camera["height"], camera["width"]]},
        "split": split,
        "num_images": int(num_images if split == "train" else num_val_images),
        "seed": int(seed),
        "pose_mode": str(pose_mode),
        "image_fraction": fraction,
        "lighting": names,
        "synth_overrides": list(synth_overrides or []),
        "distractor_meshes": [_file_stamp(p) for p in others],
    }
    with _locked(cache):
        old = _read_manifest(cache)
        if old is not None and {k: v for k, v in old.items() if k != "result"} == manifest:
            log.info("mesh_source: reusing %d %s renders in %s", old["result"]["images"], split, cache)
        else:
            if old is not None:
                log.info("mesh_source: %s holds renders of other arguments: re-rendering", cache)
            _clear_cache(cache)
            log.info("mesh_source: rendering %d %s images of %s into %s", manifest["num_images"], split, mesh, cache)
            result = _render_split(manifest, mesh, cache, workers, progress)
            log.info(
                "mesh_source: %d %s renders in %.0f s (%.2f images/s, not counted by trainer.time_budget_min)",
                result["images"],
                split,
                result["seconds"],
                result["images"] / max(result["seconds"], 1e-9),
            )
            atomic_write(
                cache / "manifest.json",
                lambda f: f.write(json.dumps({**manifest, "result": result}, indent=1)),
                binary=False,
            )
    return bop_source(
        cache / "dataset", "train", int(obj_id), min_visib_fract=min_visib_fract, mask_source=str(mask_source)
    )
