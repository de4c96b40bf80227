"""Dataset sources as typed library functions: a BOP or LINEMOD folder → a sample source, its object, its images.

* :func:`bop_source` / :func:`linemod_source`: one :class:`~hvnet.data.io.records.SampleSource`
  (a :class:`~hvnet.data.io.bop.BopReader` of one object, a :class:`~hvnet.data.io.linemod.LinemodReader`).
  ``configs/data/bop.yaml`` / ``linemod.yaml`` name them as their ``_target_``
  (:mod:`hvnet.data.spec` is the data spec → source step);
  :data:`SOURCE_TYPES` maps the short names ``bop`` / ``linemod`` (a data spec's ``type``)
  to them.
* :func:`object_info`: the source's object as the one object type :class:`hvnet.pose.ObjectInfo`
  (diameter, symmetry, keypoints, model points for ADD(-S)); :func:`source_camera` is the
  source's camera matrix, carried beside it (a checkpoint's ``camera_K``).
* :func:`image_keys` / :func:`split_image_ids`: the ``(scene_id, im_id)`` images a source's
  samples come from, and the every-n-th hold-out that keeps validation disjoint from training
  by image id.

Units and frames: docs/ARCHITECTURE.md §1 (mm, model frame).  No torch here.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from hvnet.common.checks import check_int
from hvnet.data.io.bop import BopReader, image_size, read_keypoints_json
from hvnet.data.io.linemod import LinemodReader
from hvnet.data.io.mesh import mesh_diameter
from hvnet.pose import ObjectInfo, Symmetries

__all__ = [
    "SOURCE_TYPES",
    "bop_source",
    "check_dataset_root",
    "image_keys",
    "keypoints_from_file",
    "linemod_source",
    "object_info",
    "parse_image_ids",
    "source_camera",
    "source_camera_size",
    "hold_out_test",
    "split_image_ids",
]

#: Model points kept for ADD(-S) by default (a random subset of the mesh vertices, seed 0).
DEFAULT_MAX_MODEL_POINTS = 2000


def check_dataset_root(root, name: str = "root") -> Path:
    """``root`` as an existing folder; ``ValueError`` (missing) / ``FileNotFoundError`` naming ``name``."""
    if root is None or str(root) == "":
        raise ValueError(
            f"{name}: required (a BOP or LINEMOD dataset folder); `hvnet synth` makes one, "
            "`debug=smoke` generates a tiny one"
        )
    path = Path(str(root)).expanduser()
    if not path.is_dir():
        raise FileNotFoundError(2, f"{name}: dataset folder not found", str(path))
    return path


def parse_image_ids(value, name: str = "image_ids") -> list | None:
    """Image ids as ints (any scene) or ``(scene_id, im_id)`` tuples; None stays None."""
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise ValueError(f"{name}: expected a list of ints or [scene, im] pairs, got {value!r}")
    out: list = []
    for v in value:
        if isinstance(v, (str, bytes)) or not isinstance(v, Iterable):
            out.append(check_int(v, name))
            continue
        pair = tuple(check_int(x, name) for x in v)
        if len(pair) != 2:
            raise ValueError(f"{name}: expected [scene, im] pairs, got {list(pair)}")
        out.append(pair)
    return out


def bop_source(
    root,
    split: str,
    obj_id: int,
    *,
    scenes: Iterable[int] | None = None,
    min_visib_fract: float = 0.0,
    image_ids: Iterable | None = None,
    split_file=None,
    mask_source: str = "auto",
) -> BopReader:
    """The samples of object ``obj_id`` in split ``split`` of the BOP dataset at ``root``.

    scenes: scene ids (None: all).  min_visib_fract: keep instances at least this visible, in [0, 1].
    image_ids: ints (any scene) or ``(scene_id, im_id)`` pairs (None: all).  split_file: a BOP
    targets / image-list file restricting the images.  mask_source: ``files`` | ``render`` | ``auto``.
    The keyword defaults are :class:`~hvnet.data.io.bop.BopReader`'s (configs pass every key).
    """
    path = check_dataset_root(root)
    if obj_id is None:
        raise ValueError("obj_id: required for a BOP dataset (the object to train)")
    scene_ids = None if scenes is None else [check_int(s, "scenes") for s in scenes]
    return BopReader(
        path,
        split=str(split),
        scenes=scene_ids,
        obj_ids=[check_int(obj_id, "obj_id")],
        min_visib_fract=float(min_visib_fract),
        image_ids=parse_image_ids(image_ids),
        split_file=split_file,
        mask_source=str(mask_source),
    )


def linemod_source(
    root, obj_name: str, split: str | None, obj_id: int | None = None, *, image_ids: Iterable | None = None
) -> LinemodReader:
    """The images of object folder ``obj_name`` (e.g. ``cat``) of a LINEMOD / PVNet-layout dataset.

    split: ``train`` | ``test`` (``train.txt`` / ``test.txt``) or None (every image).
    obj_id: None for LINEMOD's id of ``obj_name``.  image_ids: keep only these image ids
    (ints, or ``(scene, im)`` pairs whose ``im`` counts; LINEMOD has one scene).
    """
    path = check_dataset_root(root)
    if obj_name is None or str(obj_name) == "":
        raise ValueError("obj_name: required for a LINEMOD dataset (the object folder, e.g. cat)")
    split = None if split in (None, "null") else str(split)
    reader = LinemodReader(
        path, str(obj_name), split=split, obj_id=None if obj_id is None else check_int(obj_id, "obj_id")
    )
    wanted = parse_image_ids(image_ids)
    if wanted is not None:
        keep = {w[-1] if isinstance(w, tuple) else w for w in wanted}
        reader.image_ids = [i for i in reader.image_ids if i in keep]
    return reader


#: A data spec's short ``type`` → the source function (``_target_`` names them in full).
SOURCE_TYPES = {"bop": bop_source, "linemod": linemod_source}


def image_keys(source) -> list[tuple[int, int]]:
    """Sorted ``(scene_id, im_id)`` of the images a source's samples come from (LINEMOD: scene 0)."""
    if hasattr(source, "samples") and hasattr(source, "images"):
        return sorted({(source.images[i].scene_id, source.images[i].im_id) for i, _ in source.samples})
    return sorted((0, int(i)) for i in source.image_ids)


def _every_nth(keys, every, name: str, what: str) -> tuple[list, list]:
    """``(rest, taken)``: the keys at positions ``i % every == 0`` taken, ``every`` an int ≥ 2 (else a
    ValueError naming ``name``)."""
    every = check_int(every, name)
    if every < 2:
        raise ValueError(f"{name}: must be ≥ 2 (every n-th image {what}), got {every}")
    return [k for i, k in enumerate(keys) if i % every != 0], [k for i, k in enumerate(keys) if i % every == 0]


def split_image_ids(keys: list[tuple[int, int]], val_every: int) -> tuple[list, list]:
    """Every ``val_every``-th image (by position in ``keys``) → validation; the rest → training.

    Returns ``(train_keys, val_keys)``; ``val_every`` must be ≥ 2."""
    return _every_nth(keys, val_every, "val_every", "is held out")


def hold_out_test(keys: list[tuple[int, int]], test_every: int | None) -> tuple[list, list]:
    """Every ``test_every``-th image (by position in ``keys``) → the test frames; the rest stay.

    Returns ``(rest, test_keys)``; ``test_every`` None holds out nothing, else it must be ≥ 2.  The test
    frames are the ones a run reports: neither training nor validation (which picks ``best.pt``) sees
    them; validation is then every ``val_every``-th of the rest (:func:`split_image_ids`)."""
    if test_every is None:
        return list(keys), []
    return _every_nth(keys, test_every, "test_every", "is a test frame; or null")


def keypoints_from_file(path, obj_id: int) -> np.ndarray:
    """(K, 3) mm keypoints of ``obj_id`` from a JSON ``{obj_id: [[x, y, z], …]}`` file."""
    table = read_keypoints_json(path)
    obj_id = check_int(obj_id, "obj_id")
    if obj_id not in table:
        raise ValueError(f"keypoints_file: {path} has no keypoints for obj_id {obj_id} (has {sorted(table)})")
    return table[obj_id]


def _object_facts(source, obj_id: int) -> tuple:
    """``(mesh, models_info entry, name)`` of ``obj_id`` in a BOP or LINEMOD source."""
    if hasattr(source, "models_info"):
        mesh = source.mesh(obj_id)
        try:
            info = source.models_info.get(obj_id, {})
        except FileNotFoundError:
            info = {}
        return mesh, info, None  # None: ObjectInfo's BOP name obj_NNNNNN
    return source.mesh(), {}, source.obj_name


def object_info(source, obj_id: int, keypoints_3d=None, max_points: int = DEFAULT_MAX_MODEL_POINTS) -> ObjectInfo:
    """Object ``obj_id`` of ``source`` (a BOP or LINEMOD reader) as an :class:`~hvnet.pose.ObjectInfo`.

    Diameter and the full symmetry set from ``models_info.json`` (else the mesh's diameter, no
    symmetries; ``symmetric`` is true when any is listed);
    keypoints_3d: (K, 3) mm (None: the source's, i.e. ``keypoints_3d.json`` or PVNet's FPS 8 +
    centre); model_points: at most ``max_points`` mesh vertices (a fixed random subset)."""
    obj_id = check_int(obj_id, "obj_id")
    max_points = check_int(max_points, "max_points", 1)
    mesh, info, name = _object_facts(source, obj_id)
    diameter = float(info.get("diameter") or mesh_diameter(mesh.vertices))
    symmetries = Symmetries.from_models_info(info, f"models_info.json: object {obj_id}")
    kp = np.asarray(source.keypoints_3d(obj_id) if keypoints_3d is None else keypoints_3d, dtype=np.float64)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    if len(V) > max_points:
        V = V[np.random.default_rng(0).choice(len(V), max_points, replace=False)]
    return ObjectInfo(
        obj_id=obj_id,
        name=name,
        diameter_mm=diameter,
        symmetric=not symmetries.empty,
        keypoints_3d=kp,
        model_points=V,
        symmetries=symmetries,
    )


def source_camera(source) -> np.ndarray | None:
    """(3, 3) camera matrix of a source: LINEMOD's ``K``, a BOP split's first image's; None if it has none."""
    K = getattr(source, "K", None)
    if K is None and getattr(source, "images", None):
        K = source.images[0].K
    return None if K is None else np.asarray(K, dtype=np.float64)


def source_camera_size(source) -> tuple[int, int] | None:
    """(H, W) px of the full frames :func:`source_camera`'s K belongs to (a BOP split's first
    image, LINEMOD's first image), None when the source has no images."""
    images = getattr(source, "images", None)
    if images:
        return int(images[0].height), int(images[0].width)
    ids = getattr(source, "image_ids", None)
    if ids:
        w, h = image_size(source.rgb_path(ids[0]))
        return int(h), int(w)
    return None
