"""Datasets for training from the ``data`` config group: sources, the image-id split, object facts.

``build_training_data(cfg_data, seed)`` returns the training and validation
:class:`~hvnet.data.dataset.KeypointDataset` s and an :class:`ObjectInfo`
(keypoints, diameter, symmetry, model points) that the checkpoint records.

Validation is disjoint from training **by image id**: either a separate source
(``data.val.root`` / ``data.val.split`` / ``data.val.image_ids``) or every
``val_every``-th image of the training split (sorted by (scene, im_id)),
which are then removed from training.  All sources share one keypoint set
(the primary source's, or ``data.keypoints_file``), so renders of a mesh and
real images of the same object train the same K outputs even when their BOP
object ids differ.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from torch.utils.data import ConcatDataset

from hvnet.data.augment import AugmentConfig
from hvnet.data.dataset import KeypointDataset

__all__ = ["ObjectInfo", "build_source", "build_training_data", "object_info", "split_image_ids"]

log = logging.getLogger(__name__)


@dataclass
class ObjectInfo:
    """What the metrics and the checkpoint need to know about the trained object."""

    obj_id: int
    name: str
    diameter_mm: float
    symmetric: bool
    keypoints_3d: np.ndarray  # (K, 3) mm
    model_points: np.ndarray  # (N, 3) mm, ≤ 2000 vertices for fast ADD(-S) during validation
    camera_K: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"obj_id": self.obj_id, "name": self.name, "diameter_mm": self.diameter_mm, "symmetric": self.symmetric}


def _get(cfg, key, default=None):
    return cfg.get(key, default) if isinstance(cfg, Mapping) or hasattr(cfg, "get") else default


def _ids(value):
    if value is None:
        return None
    out = []
    for v in value:
        out.append(tuple(int(x) for x in v) if isinstance(v, (list, tuple)) or type(v).__name__ == "ListConfig" else int(v))
    return out


def build_source(spec, image_ids=None):
    """One SampleSource from a data spec (``type`` bop | linemod, ``root``, ``split``, ``obj_id``, …)."""
    kind = str(_get(spec, "type", "bop"))
    root = _get(spec, "root")
    if root in (None, ""):
        raise ValueError("data.root: required (a BOP or LINEMOD dataset folder); `hvnet synth` makes one, "
                         "`debug=smoke` generates a tiny one")
    root = Path(str(root)).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(2, "data.root: dataset folder not found", str(root))
    if kind == "bop":
        from hvnet.data.bop import BopReader

        obj_id = _get(spec, "obj_id")
        if obj_id is None:
            raise ValueError("data.obj_id: required for a BOP dataset (the object to train)")
        return BopReader(root, split=str(_get(spec, "split", "train")), scenes=_get(spec, "scenes"),
                         obj_ids=[int(obj_id)], min_visib_fract=float(_get(spec, "min_visib_fract", 0.0)),
                         image_ids=image_ids if image_ids is not None else _ids(_get(spec, "image_ids")),
                         split_file=_get(spec, "split_file"), mask_source=str(_get(spec, "mask_source", "auto")))
    if kind == "linemod":
        from hvnet.data.linemod import LinemodReader

        split = _get(spec, "split", "train")
        reader = LinemodReader(root, str(_get(spec, "obj_name")), split=None if split in (None, "null") else str(split),
                               obj_id=_get(spec, "obj_id"))
        wanted = image_ids if image_ids is not None else _ids(_get(spec, "image_ids"))
        if wanted is not None:
            keep = {int(w[-1]) if isinstance(w, tuple) else int(w) for w in wanted}
            reader.image_ids = [i for i in reader.image_ids if i in keep]
        return reader
    raise ValueError(f"data.type: expected 'bop' or 'linemod', got {kind!r}")


def image_keys(source) -> list[tuple[int, int]]:
    """Sorted (scene_id, im_id) of the images a source's samples come from."""
    if hasattr(source, "samples") and hasattr(source, "images"):
        return sorted({(source.images[i].scene_id, source.images[i].im_id) for i, _ in source.samples})
    return sorted((0, int(i)) for i in source.image_ids)


def split_image_ids(keys: list[tuple[int, int]], val_every: int) -> tuple[list, list]:
    """Every ``val_every``-th image (by sorted (scene, im_id)) → validation; the rest → training."""
    val_every = int(val_every)
    if val_every < 2:
        raise ValueError(f"data.val.val_every: must be ≥ 2 (every n-th image is held out), got {val_every}")
    val = [k for i, k in enumerate(keys) if i % val_every == 0]
    train = [k for i, k in enumerate(keys) if i % val_every != 0]
    return train, val


def _load_keypoints_file(path, obj_id: int) -> np.ndarray:
    from hvnet.data.bop import read_keypoints_json

    table = read_keypoints_json(path)
    if obj_id not in table:
        raise ValueError(f"data.keypoints_file: {path} has no keypoints for obj_id {obj_id} (has {sorted(table)})")
    return table[obj_id]


def object_info(source, obj_id: int, keypoints_3d=None, max_points: int = 2000) -> ObjectInfo:
    """Diameter, symmetry and model points of ``obj_id`` from a source (models_info.json or the mesh)."""
    from hvnet.data.mesh import mesh_diameter

    obj_id = int(obj_id)
    if hasattr(source, "models_info"):
        mesh = source.mesh(obj_id)
        try:
            info = source.models_info.get(obj_id, {})
        except FileNotFoundError:
            info = {}
        name = f"obj_{obj_id:06d}"
    else:  # LinemodReader
        mesh = source.mesh()
        info = {}
        name = source.obj_name
    diameter = float(info.get("diameter") or mesh_diameter(mesh.vertices))
    symmetric = bool(info.get("symmetries_discrete") or info.get("symmetries_continuous"))
    kp = np.asarray(source.keypoints_3d(obj_id) if keypoints_3d is None else keypoints_3d, dtype=np.float64)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    if len(V) > max_points:
        V = V[np.random.default_rng(0).choice(len(V), max_points, replace=False)]
    K = getattr(source, "K", None)
    if K is None and getattr(source, "images", None):
        K = source.images[0].K
    return ObjectInfo(obj_id, name, diameter, symmetric, kp, V, None if K is None else np.asarray(K, dtype=np.float64))


def _augment_config(cfg_aug) -> AugmentConfig:
    from dataclasses import fields

    known = {f.name for f in fields(AugmentConfig)}
    given = dict(cfg_aug or {})
    unknown = set(given) - known
    if unknown:
        raise ValueError(f"data.augment: unknown keys {sorted(unknown)} (AugmentConfig has {sorted(known)})")
    tuple_keys = {"scale_range", "blur_sigma", "noise_std", "occlusion_size", "background_images"}
    return AugmentConfig(**{k: tuple(v) if k in tuple_keys else v for k, v in given.items()})


def build_training_data(d, seed: int = 0, dense_targets: bool = False):
    """``(train_ds, val_ds, ObjectInfo, split_info)`` from the ``data`` config.

    train_ds concatenates the primary source (minus held-out images) and ``data.extra``.
    split_info lists the image ids used for training and validation (written to the run dir)."""
    obj_id = int(d.obj_id) if d.get("obj_id") is not None else None
    full = build_source(d)
    if obj_id is None:
        obj_id = int(full.obj_id)
    kp = _load_keypoints_file(d.keypoints_file, obj_id) if d.get("keypoints_file") else None
    info = object_info(full, obj_id, kp)
    val_cfg = d.get("val") or {}
    separate = any(val_cfg.get(k) is not None for k in ("root", "split", "image_ids"))
    if separate:
        spec = dict(d) | {k: v for k, v in dict(val_cfg).items() if v is not None and k in ("root", "split", "image_ids")}
        val_src = build_source(spec)
        train_src = full
        train_keys, val_keys = image_keys(train_src), image_keys(val_src)
        if spec.get("root", d.root) == d.root and spec.get("split", d.split) == d.split:
            overlap = set(train_keys) & set(val_keys)
            if overlap:  # same split: remove the validation images from training (disjoint by image id)
                train_keys = [k for k in train_keys if k not in overlap]
                train_src = build_source(d, image_ids=[list(k) for k in train_keys])
    else:
        train_keys, val_keys = split_image_ids(image_keys(full), int(val_cfg.get("val_every", 10)))
        if not train_keys or not val_keys:
            raise ValueError(f"data: {len(image_keys(full))} images are too few to hold out every "
                             f"{val_cfg.get('val_every', 10)}-th for validation")
        pairs = lambda ks: [list(k) for k in ks]  # noqa: E731
        train_src = build_source(d, image_ids=pairs(train_keys))
        val_src = build_source(d, image_ids=pairs(val_keys))
    max_val = val_cfg.get("max_images")
    common = dict(keypoints_3d=info.keypoints_3d, input_size=tuple(d.input_size), sigma_px=float(d.sigma_px),
                  seed=int(seed), on_error=str(d.get("on_error", "skip")), dense_targets=dense_targets)
    parts = [KeypointDataset(train_src, augment=_augment_config(d.get("augment")), train=True, **common)]
    extra_keys = []
    for i, spec in enumerate(d.get("extra") or []):
        spec = dict(spec)
        for k in ("type", "min_visib_fract", "mask_source"):
            spec.setdefault(k, d.get(k))
        src = build_source(spec)
        extra_keys.append({"root": str(spec.get("root")), "split": spec.get("split"), "images": len(image_keys(src))})
        parts.append(KeypointDataset(src, augment=_augment_config(d.get("augment")), train=True, **common))
    train_ds = parts[0] if len(parts) == 1 else ConcatDataset(parts)
    val_ds = KeypointDataset(val_src, augment=None, train=False, **common)
    if max_val is not None and len(val_ds) > int(max_val):
        from torch.utils.data import Subset

        step = len(val_ds) / int(max_val)
        val_ds = Subset(val_ds, [int(i * step) for i in range(int(max_val))])
    split_info = {"train_images": [list(k) for k in train_keys], "val_images": [list(k) for k in val_keys],
                  "extra_train_sources": extra_keys, "train_samples": len(train_ds), "val_samples": len(val_ds)}
    log.info("data: %d training samples (%d images + %d extra sources), %d validation samples (%d images)",
             len(train_ds), len(train_keys), len(extra_keys), len(val_ds), len(val_keys))
    return train_ds, val_ds, info, split_info


def set_epoch(ds, epoch: int) -> None:
    """``set_epoch`` on a KeypointDataset, a ConcatDataset of them, or a Subset."""
    if hasattr(ds, "set_epoch"):
        ds.set_epoch(epoch)
    for sub in getattr(ds, "datasets", []):
        set_epoch(sub, epoch)
    if hasattr(ds, "dataset"):
        set_epoch(ds.dataset, epoch)


def skipped(ds) -> int:
    """Samples skipped as bad so far (this process)."""
    n = getattr(ds, "skipped", 0)
    n += sum(skipped(s) for s in getattr(ds, "datasets", []))
    if hasattr(ds, "dataset"):
        n += skipped(ds.dataset)
    return n


def write_split(path, split_info) -> None:
    from hvnet.common.io import atomic_write

    atomic_write(path, lambda f: f.write(json.dumps(split_info, indent=1)), binary=False)
