"""The ``data`` config (``configs/data/*.yaml``) → sample sources and training datasets.

A data spec names its source function by ``_target_`` (``hvnet.data.io.sources.bop_source`` |
``linemod_source``), like every other configured object; a spec without ``_target_`` (a
``data.extra`` entry, ``configs/eval.yaml``'s ``data`` block) may name it by the short
``type`` (``bop`` | ``linemod``, :data:`hvnet.data.io.sources.SOURCE_TYPES`).  The spec's keys
that are parameters of the source function are passed to it; the others (``input_size``,
``batch_size``, ``val``, …) belong to the datasets.

:func:`check_data_config` checks the types and ranges of a data spec's keys before any file is
read or rendered (``ValueError`` naming the key, e.g. ``data.batch_size``);
:func:`build_training_data` makes the training and validation datasets.  Validation is
disjoint from training **by image id**: either a separate source (``data.val.root`` /
``data.val.split`` / ``data.val.image_ids``) or every ``val_every``-th image of the training
split (sorted by (scene, im_id)), which are then removed from training.  All sources share
one keypoint set (the primary source's, or ``data.keypoints_file``), so renders of a mesh
and real images of the same object train the same K outputs even when their BOP object
ids differ.  A ``data.extra`` entry takes the primary spec's source keys it does not give
(``_target_``, ``split``, ``obj_id``, ``obj_name``, ``min_visib_fract``, ``mask_source``);
its ``root`` is its own.
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import get_origin, get_type_hints

import numpy as np
from torch.utils.data import Dataset

from hvnet.common.checks import check_int, dataclass_from_mapping, is_real_number
from hvnet.common.plain import to_plain
from hvnet.data.io.sources import (
    SOURCE_TYPES,
    check_dataset_root,
    image_keys,
    keypoints_from_file,
    object_info,
    parse_image_ids,
    source_camera,
    source_camera_size,
    split_image_ids,
)
from hvnet.data.samples.augment import AugmentConfig, ZoomConfig
from hvnet.engine.data import training_datasets
from hvnet.pose import ObjectInfo

__all__ = [
    "TrainingData",
    "augment_config",
    "build_training_data",
    "check_data_config",
    "source_from_config",
    "source_function",
    "unused_source_keys",
    "zoom_config",
]

log = logging.getLogger(__name__)

#: Keys a ``data.extra`` entry takes from the primary data spec when it does not give them.
INHERITED_SOURCE_KEYS = ("split", "obj_id", "obj_name", "min_visib_fract", "mask_source")
_VAL_SOURCE_KEYS = ("root", "split", "image_ids")
#: The keys of a training data node that are not source parameters: :func:`build_training_data` reads them.
DATA_LOADER_KEYS = (
    "_target_",
    "type",
    "keypoints_file",
    "extra",
    "val",
    "input_size",
    "sigma_px",
    "batch_size",
    "num_workers",
    "on_error",
    "augment",
    "zoom",
)
_TUPLE_AUGMENT_KEYS = ("scale_range", "blur_sigma", "noise_std", "occlusion_size", "background_images")


def source_function(spec: Mapping, where: str = "data"):
    """The source function a data spec names (``_target_``, else ``type``); ``ValueError`` naming the key."""
    target, kind = spec.get("_target_"), spec.get("type")
    if kind is not None and kind not in SOURCE_TYPES:
        raise ValueError(f"{where}.type: expected one of {sorted(SOURCE_TYPES)}, got {kind!r}")
    if target is None:
        if kind is None:
            raise ValueError(
                f"{where}._target_: required (hvnet.data.io.sources.bop_source | linemod_source), "
                f"or {where}.type: bop | linemod"
            )
        return SOURCE_TYPES[kind]
    from hydra.utils import get_method

    try:
        fn = get_method(str(target))
    except Exception as exc:  # noqa: BLE001 - hydra wraps import errors in its own type
        raise ValueError(f"{where}._target_: cannot import {target!r} ({exc})") from None
    if kind is not None and fn is not SOURCE_TYPES[kind]:
        raise ValueError(f"{where}.type: {kind!r} contradicts {where}._target_: {target!r} (give one of them)")
    return fn


def unused_source_keys(spec: Mapping, fn) -> list[str]:
    """The keys of a training data spec that are set (not null) but that neither the source function
    ``fn`` takes nor :func:`build_training_data` reads (:data:`DATA_LOADER_KEYS`), sorted."""
    params = inspect.signature(fn).parameters
    return sorted(k for k, v in spec.items() if v is not None and k not in params and k not in DATA_LOADER_KEYS)


def source_from_config(spec, image_ids=None, where: str = "data", strict: bool = False):
    """One sample source from a data spec (``_target_`` or ``type``, ``root``, ``split``, ``obj_id``, …).

    image_ids: replaces the spec's ``image_ids`` (ints or ``[scene, im]`` pairs).  strict: a training
    data node — a set key that is neither a parameter of the source function nor a loader key
    (:func:`unused_source_keys`) is a ``ValueError`` naming it instead of being ignored.  Errors name
    the config key (``data.root: required``, ``data: obj_id: required for a BOP dataset``)."""
    spec = to_plain(spec)
    if not isinstance(spec, Mapping):
        raise ValueError(f"{where}: expected a mapping (a data spec), got {type(spec).__name__}")
    fn = source_function(spec, where)
    unused = unused_source_keys(spec, fn) if strict else []
    if unused:
        raise ValueError(
            f"{where}: {unused} set but {fn.__module__}.{fn.__name__} does not take them (and they are no "
            f"data loader keys): set them to null or choose the data group / type that reads them"
        )
    check_dataset_root(spec.get("root"), f"{where}.root")
    params = inspect.signature(fn).parameters
    kwargs = {k: spec[k] for k in params if k in spec}
    if image_ids is not None:
        kwargs["image_ids"] = image_ids
    missing = [k for k, p in params.items() if p.default is inspect.Parameter.empty and k not in kwargs]
    if missing:
        raise ValueError(f"{where}: missing {missing} for {fn.__module__}.{fn.__name__}")
    try:
        return fn(**kwargs)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc


def _check_augment_value(name: str, v, kind: type) -> None:
    """One ``data.augment`` value against the type of its AugmentConfig field (``kind``: bool, int, float
    or tuple)."""
    where = f"data.augment.{name}"
    if kind is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{where}: expected true or false, got {v!r}")
    elif kind is int:
        check_int(v, where)
    elif kind is float:
        if not is_real_number(v):
            raise ValueError(f"{where}: expected a finite number, got {v!r}")
    elif kind is tuple:
        items_ok = (
            all(isinstance(x, str) for x in v) if name == "background_images" else all(is_real_number(x) for x in v)
        )
        if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)) or not items_ok:
            what = "a list of image paths" if name == "background_images" else "a list of finite numbers"
            raise ValueError(f"{where}: expected {what}, got {v!r}")


def augment_config(cfg_aug) -> AugmentConfig:
    """``data.augment`` → :class:`~hvnet.data.samples.augment.AugmentConfig`; every field is given
    (configs/data/bop.yaml sets every one, no Python default is used); unknown or missing keys and values
    of the wrong type or range are a ``ValueError`` naming the key (``data.augment.rotation_deg``)."""
    hints = get_type_hints(AugmentConfig)
    kinds = {f.name: get_origin(hints[f.name]) or hints[f.name] for f in fields(AugmentConfig)}
    given = to_plain(cfg_aug) if cfg_aug is not None else {}
    if not isinstance(given, Mapping):
        raise ValueError(f"data.augment: expected a mapping of AugmentConfig fields, got {given!r}")
    unknown = set(given) - set(kinds)
    if unknown:
        raise ValueError(f"data.augment: unknown keys {sorted(unknown)} (AugmentConfig has {sorted(kinds)})")
    missing = [k for k in kinds if k not in given]
    if missing:
        raise ValueError(f"data.augment: missing keys {missing} (configs/data/bop.yaml sets every one)")
    for k, v in given.items():
        _check_augment_value(k, v, kinds[k])
    try:
        return AugmentConfig(**{k: tuple(v) if k in _TUPLE_AUGMENT_KEYS else v for k, v in given.items()})
    except ValueError as exc:
        raise ValueError(f"data.augment.{exc}") from None


def zoom_config(cfg_zoom) -> ZoomConfig:
    """``data.zoom`` → :class:`~hvnet.data.samples.augment.ZoomConfig` (every field given in configs/data/bop.yaml;
    unknown / missing keys or bad values: a ``ValueError`` naming ``data.zoom.<key>``)."""
    given = to_plain(cfg_zoom) if cfg_zoom is not None else None
    if not isinstance(given, Mapping):
        raise ValueError(f"data.zoom: expected a mapping of ZoomConfig fields, got {given!r}")
    try:
        return dataclass_from_mapping(ZoomConfig, given, "data.zoom", source="configs/data/bop.yaml")
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith("data.zoom") else f"data.{msg}") from None


def _check_number(
    d: Mapping, key: str, where: str, *, low: float, high: float | None = None, strict: bool = False
) -> None:
    v = d.get(key)
    ok = is_real_number(v) and (v > low if strict else v >= low) and (high is None or v <= high)
    if not ok:
        bound = f"in [{low:g}, {high:g}]" if high is not None else f"{'>' if strict else '≥'} {low:g}"
        raise ValueError(f"{where}.{key}: expected a finite number {bound}, got {v!r}")


def _check_input_size(v, where: str) -> None:
    if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"{where}.input_size: expected [H, W] px, got {v!r}")
    for x in v:
        check_int(x, f"{where}.input_size", 1)


def _check_val(val, where: str) -> None:
    """``data.val``: ``val_every`` ≥ 2, ``max_images`` ≥ 1 or null, ``image_ids``."""
    if not isinstance(val, Mapping):
        raise ValueError(
            f"{where}.val: expected a mapping (root, split, image_ids, val_every, max_images), got {val!r}"
        )
    every = check_int(val.get("val_every"), f"{where}.val.val_every")
    if every < 2:
        raise ValueError(f"{where}.val.val_every: must be ≥ 2 (every n-th image is held out), got {every}")
    if val.get("max_images") is not None:
        check_int(val["max_images"], f"{where}.val.max_images", 1)
    parse_image_ids(val.get("image_ids"), f"{where}.val.image_ids")


def _check_source_keys(d: Mapping, where: str) -> None:
    """The numeric source keys a data spec gives (the source function checks the files later)."""
    if d.get("obj_id") is not None:
        check_int(d["obj_id"], f"{where}.obj_id", 0)
    if d.get("scenes") is not None:
        if isinstance(d["scenes"], (str, bytes)) or not isinstance(d["scenes"], (list, tuple)):
            raise ValueError(f"{where}.scenes: expected a list of scene ids or null, got {d['scenes']!r}")
        for sc in d["scenes"]:
            check_int(sc, f"{where}.scenes", 0)
    if d.get("min_visib_fract") is not None:
        _check_number(d, "min_visib_fract", where, low=0.0, high=1.0)
    parse_image_ids(d.get("image_ids"), f"{where}.image_ids")


def check_data_config(cfg_data, where: str = "data") -> dict:
    """A training data spec (``configs/data/*.yaml``) as a plain dict, its keys' types and ranges checked.

    Checked before anything is read or rendered, each failure a ``ValueError`` naming the key:
    ``input_size`` ([H, W] ints ≥ 1), ``sigma_px`` (> 0), ``batch_size`` (≥ 1), ``num_workers`` (≥ 0),
    ``on_error`` (skip | raise), ``val`` (``val_every`` ≥ 2, ``max_images`` ≥ 1 or null,
    ``image_ids``), ``augment`` (:func:`augment_config`), ``extra`` (a list of mappings; a null
    entry, or one with ``enabled: false``, is left out, so ``data.extra.1=null`` drops one source of a
    recipe and ``data.extra.0.enabled=true`` turns on one it ships switched off; ``enabled`` is a bool),
    ``keypoints_file`` (an existing file: ``FileNotFoundError``) and the numeric source keys
    (``obj_id``, ``scenes``, ``min_visib_fract``, ``image_ids``).  The dataset root is checked
    when the source is built (a debug=smoke run renders it first)."""
    d = to_plain(cfg_data)
    if not isinstance(d, Mapping):
        raise ValueError(f"{where}: expected a mapping (a data spec), got {type(d).__name__}")
    _check_input_size(d.get("input_size"), where)
    _check_number(d, "sigma_px", where, low=0.0, strict=True)
    check_int(d.get("batch_size"), f"{where}.batch_size", 1)
    check_int(d.get("num_workers"), f"{where}.num_workers", 0)
    if d.get("on_error") not in ("skip", "raise"):
        raise ValueError(f"{where}.on_error: expected skip or raise, got {d.get('on_error')!r}")
    _check_val(d.get("val"), where)
    augment_config(d.get("augment"))
    zoom_config(d.get("zoom"))
    extra = d.get("extra") or []
    if not isinstance(extra, list) or not all(e is None or isinstance(e, Mapping) for e in extra):
        raise ValueError(f"{where}.extra: expected a list of data specs (mappings or null), got {d.get('extra')!r}")
    for i, e in enumerate(extra):
        if e is not None and not isinstance(e.get("enabled", True), bool):
            raise ValueError(f"{where}.extra[{i}].enabled: expected true or false, got {e['enabled']!r}")
    if d.get("keypoints_file") and not Path(str(d["keypoints_file"])).expanduser().is_file():
        raise FileNotFoundError(2, f"{where}.keypoints_file: file not found", str(d["keypoints_file"]))
    _check_source_keys(d, where)
    return dict(d)


@dataclass(frozen=True)
class TrainingData:
    """What :func:`build_training_data` returns.

    train / val: the datasets.  obj: the trained object (keypoints, diameter, symmetry,
    model points).  camera_K: (3, 3) the training source's camera (None if it has none);
    camera_size: (H, W) px of the frames that camera belongs to (None likewise).
    split: the image ids used for training and validation (``split.json`` of the run).
    zoom: the zoom-in crops (``data.zoom``) when enabled, else None; ``input_size`` is then
    ``zoom.output_size``."""

    train: Dataset
    val: Dataset
    obj: ObjectInfo
    camera_K: np.ndarray | None
    camera_size: tuple[int, int] | None
    split: dict
    zoom: ZoomConfig | None = None


def _pairs(keys) -> list[list[int]]:
    return [list(k) for k in keys]


def _separate_validation(d: dict, full):
    """``data.val`` names its own source: ``(train_src, val_src, train_keys, val_keys)``; images of the
    same root and split that are also validation images leave training."""
    val_cfg = d["val"]
    spec = d | {k: val_cfg[k] for k in _VAL_SOURCE_KEYS if val_cfg.get(k) is not None}
    val_src = source_from_config(spec, where="data.val")
    train_src, train_keys, val_keys = full, image_keys(full), image_keys(val_src)
    if spec["root"] == d["root"] and spec["split"] == d["split"]:
        overlap = set(train_keys) & set(val_keys)
        if overlap:
            train_keys = [k for k in train_keys if k not in overlap]
            train_src = source_from_config(d, image_ids=_pairs(train_keys))
    return train_src, val_src, train_keys, val_keys


def _held_out_validation(d: dict, full):
    """Every ``data.val.val_every``-th image of the training split validates: ``(train_src, val_src,
    train_keys, val_keys)``."""
    val_every = d["val"]["val_every"]
    keys = image_keys(full)
    try:
        train_keys, val_keys = split_image_ids(keys, val_every)
    except ValueError as exc:
        raise ValueError(f"data.val.{exc}") from exc
    if not train_keys or not val_keys:
        raise ValueError(f"data: {len(keys)} images are too few to hold out every {val_every}-th for validation")
    return (
        source_from_config(d, image_ids=_pairs(train_keys)),
        source_from_config(d, image_ids=_pairs(val_keys)),
        train_keys,
        val_keys,
    )


def _extra_sources(d: dict) -> tuple[list, list[dict]]:
    """The ``data.extra`` sources and their split.json entries."""
    sources, entries = [], []
    for i, entry in enumerate(d["extra"] or []):
        if entry is None:  # an ablation's switch: data.extra.1=null leaves that source out
            log.info("data.extra[%d]: null, left out of training", i)
            continue
        spec = dict(entry)
        if not spec.pop("enabled", True):  # a recipe's source shipped switched off (data.extra.0.enabled=true)
            log.info("data.extra[%d]: enabled=false, left out of training", i)
            continue
        if spec.get("_target_") is None and spec.get("type") is None:
            spec["_target_"] = d.get("_target_")
            spec["type"] = d.get("type")
        takes = inspect.signature(source_function(spec, f"data.extra[{i}]")).parameters
        for k in INHERITED_SOURCE_KEYS:
            if k in d and k in takes:  # only what this source takes (a LINEMOD extra has no min_visib_fract)
                spec.setdefault(k, d[k])
        src = source_from_config(spec, where=f"data.extra[{i}]", strict=True)
        sources.append(src)
        entries.append({"root": str(spec.get("root")), "split": spec.get("split"), "images": len(image_keys(src))})
    return sources, entries


def build_training_data(cfg_data, seed: int, dense_targets: bool = False, localizer_size=None) -> TrainingData:
    """The training and validation datasets and the object from the ``data`` config (module docstring).

    localizer_size: (h, w) of the model's localiser (its whole-frame targets are added), or None.
    The training set concatenates the primary source (minus held-out images) and ``data.extra``.
    seed: the augmentation seed (the run's ``seed``).  The spec is checked first (:func:`check_data_config`)."""
    d = check_data_config(cfg_data)
    full = source_from_config(d, strict=True)
    obj_id = int(d["obj_id"]) if d.get("obj_id") is not None else int(full.obj_id)
    kp = keypoints_from_file(d["keypoints_file"], obj_id) if d["keypoints_file"] else None
    obj = object_info(full, obj_id, kp)
    separate = any(d["val"].get(k) is not None for k in _VAL_SOURCE_KEYS)
    train_src, val_src, train_keys, val_keys = (_separate_validation if separate else _held_out_validation)(d, full)
    extra, extra_entries = _extra_sources(d)
    zoom = zoom_config(d["zoom"])
    zoom = zoom if zoom.enabled else None
    train_ds, val_ds = training_datasets(
        [train_src, *extra],
        val_src,
        obj.keypoints_3d,
        input_size=zoom.output_size if zoom is not None else tuple(d["input_size"]),
        zoom=zoom,
        localizer_size=localizer_size,
        sigma_px=d["sigma_px"],
        seed=seed,
        on_error=d["on_error"],
        augment=augment_config(d["augment"]),
        max_val_images=d["val"]["max_images"],
        dense_targets=dense_targets,
    )
    split = {
        "train_images": _pairs(train_keys),
        "val_images": _pairs(val_keys),
        "extra_train_sources": extra_entries,
        "train_samples": len(train_ds),
        "val_samples": len(val_ds),
    }
    log.info(
        "data: %d training samples (%d images + %d extra sources), %d validation samples (%d images)",
        len(train_ds),
        len(train_keys),
        len(extra_entries),
        len(val_ds),
        len(val_keys),
    )
    return TrainingData(train_ds, val_ds, obj, source_camera(full), source_camera_size(full), split, zoom)
