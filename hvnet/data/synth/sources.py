"""Training sources a recipe makes for itself from a real BOP split: renders and fusions.

Both are ``data.extra`` entries (``configs/experiment/lmo_cpu.yaml``), built by
:class:`hvnet.data.spec.SourceSpec` like any source; both use only the **training**
images of the primary source: the images :func:`training_images` keeps after the hold-out
that :func:`hvnet.data.spec.training_sources` applies (every ``hold_out_every``-th image of
the sorted ``(scene, im)`` ids, ``data.val.val_every``; and any ``exclude_image_ids``,
``data.val.image_ids``), so no validation image's pose, pixels or background reaches them.

* :func:`render_source`: ``num_images`` renders of the object's mesh (``hvnet synth``'s
  library, :func:`hvnet.data.synth.scenes.synthesize`) at poses jittered around the training images'
  ground-truth poses (:func:`hvnet.data.synth.scenes.jitter_poses`, as PVNet samples its renders from
  its training set's poses), composited over **real backgrounds**: the training frames with
  the object removed (:func:`hvnet.data.synth.fusion.remove_object`), which ``background.mode=folder``
  crops.  So a render shows the same table, clutter, camera and scale as the real frames, and
  no unannotated copy of the object.  Written once into ``cache_dir`` (in the run directory);
  a later call with the same arguments reuses it (``manifest.json`` holds them, written last),
  other arguments re-render it.
* :func:`fusion_source`: PVNet's cut-and-paste fusions of the training frames
  (:class:`hvnet.data.synth.fusion.FusionSource`), made on the fly (nothing is written).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import time
from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from hvnet.common.checks import check_int
from hvnet.common.config import load_config, override_value
from hvnet.common.io import atomic_write, file_lock
from hvnet.data.io.bop import BopReader
from hvnet.data.io.sources import bop_source, hold_out_test, image_keys, parse_image_ids, split_image_ids
from hvnet.data.synth.config import LIGHTING_PRESETS, SynthConfig
from hvnet.data.synth.fusion import FILL_MODES, BopFrames, FusionSource, remove_object
from hvnet.data.synth.scenes import jitter_poses, synthesize

__all__ = ["CACHE_VERSION", "fusion_source", "render_source", "training_images"]

log = logging.getLogger(__name__)

#: Bumped when what :func:`render_source` writes changes (an old cache is then re-rendered).
CACHE_VERSION = 1
#: Decoded training images :func:`fusion_source` keeps in memory (shared by the DataLoader workers forked
#: after it: 100 LM-O frames are 92 MB).
FUSION_IMAGE_CACHE_BYTES = 1 << 30
#: What :func:`render_source` writes into ``cache_dir`` (nothing else may be there).
_CACHE_ENTRIES = ("manifest.json", "poses.json", "backgrounds", "dataset", ".lock")
_CACHE_PREFIXES = ("poses_", ".manifest.json.")  # a lighting group's poses, atomic_write's temp file


def training_images(
    root,
    split: str,
    obj_id: int,
    *,
    hold_out_every: int | None,
    scenes: Iterable[int] | None,
    image_ids: Iterable | None,
    split_file,
    min_visib_fract: float,
    mask_source: str,
    exclude_image_ids: Iterable | None = None,
    test_every: int | None = None,
) -> tuple[BopReader, list[tuple[int, int]]]:
    """``(reader, train_keys)``: the primary source's training images, as
    :func:`hvnet.data.spec.training_sources` leaves them.

    The source is :func:`hvnet.data.io.sources.bop_source` of the same keys; its sorted
    ``(scene, im)`` ids lose first every ``test_every``-th (the test frames,
    :func:`hvnet.data.io.sources.hold_out_test`; None: none), then every ``hold_out_every``-th of the rest
    (index % n == 0, :func:`hvnet.data.io.sources.split_image_ids`; None: none) and ``exclude_image_ids``
    (ints: any scene, or pairs), as ``data.val`` splits the primary source.  ValueError when no training
    image is left."""
    full = bop_source(
        root,
        split,
        obj_id,
        scenes=scenes,
        min_visib_fract=min_visib_fract,
        image_ids=image_ids,
        split_file=split_file,
        mask_source=mask_source,
    )
    keys = image_keys(full)
    rest = hold_out_test(keys, test_every)[0]
    train = rest if hold_out_every is None else split_image_ids(rest, hold_out_every)[0]
    excluded = parse_image_ids(exclude_image_ids, "exclude_image_ids") or []
    drop_pairs = {tuple(e) for e in excluded if isinstance(e, tuple)}
    drop_ids = {e for e in excluded if not isinstance(e, tuple)}
    train = [k for k in train if k not in drop_pairs and k[1] not in drop_ids]
    if not train:
        raise ValueError(
            f"hold_out_every: {len(keys)} images of object {obj_id} in {root}/{split} leave no training image "
            f"after holding out every {hold_out_every}-th and {len(excluded)} excluded ids"
        )
    reader = bop_source(
        root,
        split,
        obj_id,
        scenes=scenes,
        min_visib_fract=min_visib_fract,
        image_ids=[list(k) for k in train],
        split_file=split_file,
        mask_source=mask_source,
    )
    return reader, train


def fusion_source(
    root,
    split: str,
    obj_id: int,
    *,
    num_samples: int,
    hold_out_every: int | None,
    seed: int,
    scenes: Iterable[int] | None,
    image_ids: Iterable | None,
    split_file,
    min_visib_fract: float,
    mask_source: str,
    real_prob: float,
    occluder_prob: float,
    max_occluders: int,
    max_occluded_fraction: float,
    fill: str,
    progress: bool,
    exclude_image_ids: Iterable | None = None,
    test_every: int | None = None,
) -> FusionSource:
    """``num_samples`` cut-and-paste fusions of object ``obj_id`` from the training images
    (:func:`training_images`; the other keywords: :class:`hvnet.data.synth.fusion.FusionSource`).
    Every image of a training frame takes part (as the target's frame, a background, a patch
    or an occluder); the held-out ones never do.  The frames' masks are computed and their images
    decoded here, once (``progress``: a bar; images up to :data:`FUSION_IMAGE_CACHE_BYTES`), so the
    DataLoader workers forked later share them."""
    reader, _ = training_images(
        root,
        split,
        obj_id,
        hold_out_every=hold_out_every,
        scenes=scenes,
        image_ids=image_ids,
        split_file=split_file,
        min_visib_fract=min_visib_fract,
        mask_source=mask_source,
        exclude_image_ids=exclude_image_ids,
        test_every=test_every,
    )
    frames = BopFrames(reader, cache_images=_images_that_fit(reader))
    frames.precompute(progress)
    return FusionSource(
        frames,
        obj_id,
        num_samples,
        seed=seed,
        real_prob=real_prob,
        occluder_prob=occluder_prob,
        max_occluders=max_occluders,
        max_occluded_fraction=max_occluded_fraction,
        fill=fill,
    )


def _images_that_fit(reader: BopReader) -> int:
    """How many of the reader's decoded images fit in :data:`FUSION_IMAGE_CACHE_BYTES` (at least 4)."""
    per_image = max(im.width * im.height * 3 for im in reader.images)
    return max(4, min(len(reader.images), FUSION_IMAGE_CACHE_BYTES // per_image))


# --------------------------------------------------------------------------- renders


@contextmanager
def _locked(cache: Path):
    """An exclusive lock on ``cache/.lock`` (DDP ranks building the same cache wait for the first)."""
    cache.mkdir(parents=True, exist_ok=True)
    with file_lock(cache / ".lock"):
        yield


def _file_stamp(path: Path) -> dict:
    """A cache manifest's record of an input file: its resolved path, size and modification time (a changed
    file no longer matches, so the cache is made anew)."""
    st = path.stat()
    return {"path": str(path.resolve()), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}


def _read_manifest(cache: Path) -> dict | None:
    try:
        return json.loads((cache / "manifest.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _clear_cache(cache: Path) -> None:
    """Remove what an earlier (other or unfinished) render left; refuse a folder holding anything else."""
    ours = [p for p in cache.iterdir() if p.name in _CACHE_ENTRIES or p.name.startswith(_CACHE_PREFIXES)]
    foreign = sorted(p.name for p in cache.iterdir() if p not in ours)
    if foreign:
        raise ValueError(
            f"cache_dir: {cache} holds {foreign[:5]}, which render_source did not write; give an empty or new "
            "folder (or one of its earlier caches)"
        )
    for p in ours:
        if p.is_dir():
            shutil.rmtree(p)
        elif p.name != ".lock":
            p.unlink()


def _write_backgrounds(reader: BopReader, obj_id: int, folder: Path, seed: int, fill: str, progress: bool) -> int:
    """Every training frame with object ``obj_id`` removed, as a PNG in ``folder``; returns the count."""
    folder.mkdir(parents=True)
    frames = BopFrames(reader)
    fills = {"none": 0, "patch": 0, "inpaint": 0}
    for f in tqdm(range(len(frames)), desc="render backgrounds", unit="img", disable=not progress):
        rgb, info = remove_object(frames, f, obj_id, np.random.default_rng([seed, f]), fill=fill)
        fills[info["fill"]] += 1
        im = reader.images[f]
        cv2.imwrite(str(folder / f"{im.scene_id:06d}_{im.im_id:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    log.info("render_source: %d real backgrounds (object removed: %s)", len(frames), fills)
    return len(frames)


def _render_poses(reader: BopReader, num_images: int, rot_deg: float, dist_frac: float, seed: int) -> list[dict]:
    """``num_images`` poses jittered around the training instances' poses, each with the image it came from."""
    base, origin = [], []
    for i, a in reader.samples:
        im, ann = reader.images[i], reader.images[i].annotations[a]
        base.append((ann.R_m2c, ann.t_m2c))
        origin.append([int(im.scene_id), int(im.im_id)])
    variants = math.ceil(num_images / len(base))
    poses = jitter_poses(base, variants, rot_deg, dist_frac, seed)
    pick = np.sort(np.random.default_rng([seed, 1]).permutation(len(poses))[:num_images])
    return [
        {"R_m2c": poses[k][0].ravel().tolist(), "t_m2c": poses[k][1].tolist(), "from_image": origin[k // variants]}
        for k in pick
    ]


def _synth_overrides(args: dict, mesh: Path, cache: Path, K: np.ndarray, size: tuple[int, int]) -> list[str]:
    """The ``hvnet synth`` overrides shared by every lighting group of :func:`render_source`."""
    h, w = size
    camera = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}
    return [
        f"object={override_value(str(mesh))}",
        f"out_dir={override_value(str(cache / 'dataset'))}",
        "split=train",
        "scene_id=0",
        f"width={w}",
        f"height={h}",
        f"camera={override_value(camera)}",
        "background.mode=folder",
        f"background.folder={override_value(str(cache / 'backgrounds'))}",
        f"workers={args['workers']}",
        f"progress={override_value(bool(args['progress']))}",
        *args["synth_overrides"],
    ]


def _render_groups(args: dict, poses: list[dict], common: list[str], cache: Path) -> dict:
    """One ``hvnet synth`` run per lighting preset (an equal share of the poses each, appended
    into one dataset); returns ``{obj_id, images, seconds}``."""
    groups = np.array_split(np.arange(len(poses)), len(args["lighting"]))
    t0, obj_id, n = time.perf_counter(), None, 0
    for g, (lighting, idx) in enumerate(zip(args["lighting"], groups, strict=True)):
        if len(idx) == 0:
            continue
        pose_file = cache / f"poses_{g}.json"
        pose_file.write_text(json.dumps([poses[k] for k in idx]))
        over = [*common, f"poses.file={override_value(str(pose_file))}", f"lighting={lighting}"]
        over += [f"seed={args['seed'] + g}", f"append={override_value(n > 0)}"]
        summary = synthesize(SynthConfig.from_mapping(load_config("synth", over)))
        pose_file.unlink()
        obj_id = next(iter(summary["objects"]))
        n += summary["num_images"]
    return {"obj_id": int(obj_id), "images": n, "seconds": time.perf_counter() - t0}


def _check_render_args(num_images, hold_out_every, seed, lighting, rot_deg, dist_frac, fill, synth_overrides, workers):
    check_int(num_images, "num_images", 1)
    if hold_out_every is not None:
        check_int(hold_out_every, "hold_out_every", 2)
    check_int(seed, "seed", 0)
    check_int(workers, "workers", 0)
    names = [lighting] if isinstance(lighting, str) else list(lighting or [])
    bad = [n for n in names if n not in (*LIGHTING_PRESETS, "random")]
    if not names or bad:
        raise ValueError(f"lighting: expected a list of {sorted(LIGHTING_PRESETS)} or random, got {lighting!r}")
    for name, v, hi in (("rot_deg", rot_deg, 180.0), ("dist_frac", dist_frac, 0.99)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= hi:
            raise ValueError(f"{name}: expected a number in [0, {hi:g}], got {v!r}")
    if fill not in FILL_MODES:
        raise ValueError(f"fill: expected one of {FILL_MODES}, got {fill!r}")
    if isinstance(synth_overrides, str) or not all(isinstance(o, str) and "=" in o for o in synth_overrides or []):
        raise ValueError(
            f"synth_overrides: expected a list of hvnet synth key=value overrides, got {synth_overrides!r}"
        )
    return names


def render_source(
    root,
    split: str,
    obj_id: int,
    *,
    cache_dir,
    num_images: int,
    hold_out_every: int | None,
    seed: int,
    scenes: Iterable[int] | None,
    image_ids: Iterable | None,
    split_file,
    min_visib_fract: float,
    mask_source: str,
    lighting: Sequence[str],
    rot_deg: float,
    dist_frac: float,
    fill: str,
    synth_overrides: Sequence[str],
    workers: int,
    progress: bool,
    exclude_image_ids: Iterable | None = None,
    test_every: int | None = None,
) -> BopReader:
    """``num_images`` renders of object ``obj_id`` on the training frames (module docstring), cached.

    root, split, obj_id, scenes, image_ids, split_file, min_visib_fract, mask_source,
    hold_out_every, exclude_image_ids, test_every: the primary source and its hold-outs
    (:func:`training_images`).  cache_dir: where they go (``manifest.json``, ``backgrounds/``,
    ``poses.json``, ``dataset/``: a BOP dataset of ``hvnet synth``); it must be new, empty or an
    earlier cache.  lighting: ``hvnet synth`` presets, an equal share of the images each.
    rot_deg, dist_frac, seed: :func:`hvnet.data.synth.scenes.jitter_poses` (each training instance's
    pose gives ⌈num_images / instances⌉ variants, ``num_images`` of them drawn).  fill:
    how the object is removed from the backgrounds (:func:`hvnet.data.synth.fusion.remove_object`).
    synth_overrides: more ``configs/synth.yaml`` overrides (distractors, noise; applied last).
    workers, progress: the renderer's processes and bar (the output does not depend on them).

    Returns the BOP source of the renders (``min_visib_fract`` applied; the renders' object id is
    ``hvnet synth``'s, the keypoints are the primary source's: :mod:`hvnet.data.spec`)."""
    names = _check_render_args(
        num_images, hold_out_every, seed, lighting, rot_deg, dist_frac, fill, synth_overrides, workers
    )
    reader, train = training_images(
        root,
        split,
        obj_id,
        hold_out_every=hold_out_every,
        scenes=scenes,
        image_ids=image_ids,
        split_file=split_file,
        min_visib_fract=min_visib_fract,
        mask_source=mask_source,
        exclude_image_ids=exclude_image_ids,
        test_every=test_every,
    )
    if cache_dir is None or str(cache_dir) == "":
        raise ValueError("cache_dir: required (the folder the renders are cached in, e.g. ${out_dir}/renders)")
    cache = Path(str(cache_dir)).expanduser()
    mesh = reader.models_dir / f"obj_{int(obj_id):06d}.ply"
    if not mesh.is_file():
        raise FileNotFoundError(2, "obj_id: the object's mesh file not found", str(mesh))
    im0 = reader.images[0]
    manifest = {
        "version": CACHE_VERSION,
        "root": str(Path(str(root)).expanduser().resolve()),
        "split": str(split),
        "obj_id": int(obj_id),
        "mesh": _file_stamp(mesh),
        "train_images": [list(k) for k in train],
        "num_images": int(num_images),
        "seed": int(seed),
        "lighting": names,
        "rot_deg": float(rot_deg),
        "dist_frac": float(dist_frac),
        "fill": fill,
        "synth_overrides": list(synth_overrides or []),
        "min_visib_fract": float(min_visib_fract),
        "camera": {"K": np.asarray(im0.K, float).ravel().tolist(), "size": [im0.height, im0.width]},
    }
    with _locked(cache):
        old = _read_manifest(cache)
        if old is not None and {k: v for k, v in old.items() if k != "result"} == manifest:
            log.info("render_source: reusing %d renders in %s", old["result"]["images"], cache)
            result = old["result"]
        else:
            if old is not None:
                log.info("render_source: %s holds renders of other arguments: re-rendering", cache)
            _clear_cache(cache)
            result = _render(reader, int(obj_id), manifest, cache, workers, progress)
    return bop_source(
        cache / "dataset", "train", result["obj_id"], min_visib_fract=min_visib_fract, mask_source="files"
    )


def _render(reader: BopReader, obj_id: int, manifest: dict, cache: Path, workers: int, progress: bool) -> dict:
    """Backgrounds, poses, the renders, then ``manifest.json`` (last: a complete cache); returns its ``result``."""
    m = manifest
    _write_backgrounds(reader, obj_id, cache / "backgrounds", m["seed"], m["fill"], progress)
    poses = _render_poses(reader, m["num_images"], m["rot_deg"], m["dist_frac"], m["seed"])
    (cache / "poses.json").write_text(json.dumps(poses))
    K = np.asarray(m["camera"]["K"]).reshape(3, 3)
    args = {**m, "workers": int(workers), "progress": bool(progress)}
    common = _synth_overrides(args, Path(m["mesh"]["path"]), cache, K, tuple(m["camera"]["size"]))
    result = _render_groups(args, poses, common, cache)
    log.info(
        "render_source: %d renders in %.0f s (%.2f images/s) → %s",
        result["images"],
        result["seconds"],
        result["images"] / max(result["seconds"], 1e-9),
        cache / "dataset",
    )
    atomic_write(
        cache / "manifest.json", lambda f: f.write(json.dumps({**m, "result": result}, indent=1)), binary=False
    )
    return result
