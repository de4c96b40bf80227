"""The ``data:`` block of a config as one typed object, and a data spec → its sample source.

A data spec names its source function by ``_target_`` (``hvnet.data.io.sources.bop_source`` |
``linemod_source`` for a dataset on disk, ``hvnet.data.synth.sources.render_source`` |
``fusion_source`` for training samples a recipe makes from one), like every other configured
object; a spec without ``_target_`` (a ``data.extra`` entry, ``configs/eval.yaml``'s ``data``
block) may name it by the short ``type`` (``bop`` | ``linemod``,
:data:`hvnet.data.io.sources.SOURCE_TYPES`).  The spec's keys that are parameters of the source
function are passed to it; the others (:data:`DATA_LOADER_KEYS`: ``input_size``, ``batch_size``,
``val``, …) belong to the datasets.  A ``_target_`` that older checkpoints' configs recorded, from
before these functions moved, still names them (:data:`LEGACY_TARGETS`).

* :class:`SourceSpec`: one source, its function resolved and its keys checked before any file is
  read; :meth:`SourceSpec.build` reads it.  :func:`source_from_spec` is both steps at once,
  :func:`source_kind` says whether a spec reads a BOP or a LINEMOD-layout folder.
* :class:`DataSettings`: the training data block (``configs/data/*.yaml``), every key's type and
  range checked by :meth:`DataSettings.from_mapping`; no field has a Python default (the YAML is the
  one place a default is set, docs/ARCHITECTURE.md §2.2).
* :func:`training_sources`: the sources a training run reads.  Validation is disjoint from training
  **by image id**: either a separate source (``data.val.root`` / ``data.val.split`` /
  ``data.val.image_ids``) or every ``val_every``-th image of the training split (sorted by
  ``(scene, im_id)``), which are then removed from training.  All sources share one keypoint set
  (the primary source's, or ``data.keypoints_file``), so renders of a mesh and real images of the
  same object train the same K outputs even when their BOP object ids differ.  A ``data.extra``
  entry takes the primary spec's source keys it does not give (:data:`INHERITED_SOURCE_KEYS`, and
  ``_target_`` / ``type``); its ``root`` is its own.

No torch here: the torch datasets are made from these sources by :mod:`hvnet.engine.data`.
"""

from __future__ import annotations

import importlib
import inspect
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, get_origin, get_type_hints

import numpy as np

from hvnet.common.checks import check_int, dataclass_from_mapping, is_real_number
from hvnet.common.plain import to_plain
from hvnet.data.io.sources import (
    SOURCE_TYPES,
    bop_source,
    check_dataset_root,
    hold_out_test,
    image_keys,
    keypoints_from_file,
    linemod_source,
    object_info,
    parse_image_ids,
    source_camera,
    source_camera_size,
    split_image_ids,
)
from hvnet.data.samples.augment import AugmentConfig, ZoomConfig
from hvnet.data.synth.mesh_renders import mesh_source
from hvnet.pose import ObjectInfo

__all__ = [
    "DATA_LOADER_KEYS",
    "INHERITED_SOURCE_KEYS",
    "LEGACY_TARGETS",
    "DataSettings",
    "SourceSpec",
    "TrainingSources",
    "ValSettings",
    "augment_config",
    "source_from_spec",
    "source_function",
    "source_kind",
    "training_sources",
    "unused_source_keys",
    "zoom_config",
]

log = logging.getLogger(__name__)

#: Keys a ``data.extra`` entry takes from the primary data spec when it does not give them.
INHERITED_SOURCE_KEYS = ("split", "obj_id", "obj_name", "min_visib_fract", "mask_source")
#: The ``data.val`` keys that name a separate validation source.
VAL_SOURCE_KEYS = ("root", "split", "image_ids")
#: The keys of a training data node that are not source parameters: :class:`DataSettings` reads them.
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
    "symmetry_targets",
)
#: ``_target_`` paths older configs (and the configs inside older checkpoints) name → today's.
LEGACY_TARGETS = {
    "hvnet.data.sources.bop_source": "hvnet.data.io.sources.bop_source",
    "hvnet.data.sources.linemod_source": "hvnet.data.io.sources.linemod_source",
    "hvnet.apps.renders.render_source": "hvnet.data.synth.sources.render_source",
    "hvnet.apps.renders.fusion_source": "hvnet.data.synth.sources.fusion_source",
}
ON_ERROR = ("skip", "raise")
#: ``data.symmetry_targets``: ``canonical`` labels a symmetric object with the canonical equivalent pose of
#: each view (:meth:`hvnet.pose.Symmetries.canonical`; a no-op for an object without symmetries); ``none``: the
#: ground-truth pose as it is.
SYMMETRY_TARGETS = ("canonical", "none")
_TUPLE_AUGMENT_KEYS = ("scale_range", "blur_sigma", "noise_std", "occlusion_size", "background_images")


# --------------------------------------------------------------------------- one source


def _import_target(target: str, where: str) -> Callable:
    """The function a dotted ``_target_`` path names (:data:`LEGACY_TARGETS` first)."""
    path = LEGACY_TARGETS.get(target, target)
    module, _, name = path.rpartition(".")
    try:
        fn = getattr(importlib.import_module(module), name) if module else None
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"{where}._target_: cannot import {target!r} ({exc})") from None
    if not callable(fn):
        raise ValueError(f"{where}._target_: {target!r} is not a function (module.function)")
    return fn


def source_function(spec: Mapping, where: str = "data") -> Callable:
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
    fn = _import_target(str(target), where)
    if kind is not None and fn is not SOURCE_TYPES[kind]:
        raise ValueError(f"{where}.type: {kind!r} contradicts {where}._target_: {target!r} (give one of them)")
    return fn


def source_kind(spec: Mapping, where: str = "data") -> str:
    """``"linemod"`` when the spec's source reads a LINEMOD / PVNet-layout folder
    (:func:`~hvnet.data.io.sources.linemod_source`), ``"bop"`` when it reads a BOP folder
    (:func:`~hvnet.data.io.sources.bop_source`; :func:`~hvnet.data.synth.mesh_renders.mesh_source` reads a BOP
    folder's ``models/`` and ``camera.json`` only), else ``ValueError`` naming the key."""
    fn = source_function(spec, where)
    if fn is linemod_source:
        return "linemod"
    if fn is bop_source or fn is mesh_source:
        return "bop"
    raise ValueError(f"{where}._target_: {fn.__module__}.{fn.__name__} reads no BOP or LINEMOD folder")


def unused_source_keys(spec: Mapping, fn: Callable) -> list[str]:
    """The keys of a training data spec that are set (not null) but that neither the source function
    ``fn`` takes nor :class:`DataSettings` reads (:data:`DATA_LOADER_KEYS`), sorted."""
    params = inspect.signature(fn).parameters
    return sorted(k for k, v in spec.items() if v is not None and k not in params and k not in DATA_LOADER_KEYS)


@dataclass(frozen=True)
class SourceSpec:
    """One sample source: ``function(**kwargs)``; ``where`` names it in errors (``data.extra[1]``).

    Built by :meth:`from_mapping` from a data spec (its keys the function takes become ``kwargs``);
    :meth:`build` checks the dataset root and reads the source."""

    function: Callable
    kwargs: Mapping[str, Any]
    where: str

    @classmethod
    def from_mapping(cls, spec, where: str = "data", *, strict: bool = False) -> SourceSpec:
        """The source a data spec names (``_target_`` or ``type``, ``root``, ``split``, ``obj_id``, …).

        strict: a training data node — a set key that is neither a parameter of the source function
        nor a loader key (:func:`unused_source_keys`) is a ``ValueError`` naming it instead of being
        ignored."""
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
        params = inspect.signature(fn).parameters
        return cls(fn, {k: spec[k] for k in params if k in spec}, where)

    @property
    def name(self) -> str:
        """``module.function`` of the source function."""
        return f"{self.function.__module__}.{self.function.__name__}"

    def takes(self, key: str) -> bool:
        """Whether the source function has a parameter ``key``."""
        return key in inspect.signature(self.function).parameters

    def with_kwargs(self, where: str | None = None, **kwargs) -> SourceSpec:
        """This spec with ``kwargs`` replacing its own (those the function takes; ``where`` renamed)."""
        given = {k: v for k, v in kwargs.items() if self.takes(k)}
        return replace(self, kwargs={**self.kwargs, **given}, where=self.where if where is None else where)

    def build(self, image_ids=None):
        """The source (``image_ids``, ints or ``[scene, im]`` pairs, replace the spec's); errors name the
        config key (``data.root: required``, ``data: obj_id: required for a BOP dataset``)."""
        if self.takes("root"):
            check_dataset_root(self.kwargs.get("root"), f"{self.where}.root")
        kwargs = dict(self.kwargs) | ({} if image_ids is None else {"image_ids": image_ids})
        params = inspect.signature(self.function).parameters
        missing = [k for k, p in params.items() if p.default is inspect.Parameter.empty and k not in kwargs]
        if missing:
            raise ValueError(f"{self.where}: missing {missing} for {self.name}")
        try:
            return self.function(**kwargs)
        except ValueError as exc:
            raise ValueError(f"{self.where}: {exc}") from exc


def source_from_spec(spec, image_ids=None, where: str = "data", strict: bool = False):
    """One sample source from a data spec: :meth:`SourceSpec.from_mapping` then :meth:`SourceSpec.build`."""
    return SourceSpec.from_mapping(spec, where, strict=strict).build(image_ids)


# --------------------------------------------------------------------------- the data block's checks


def _check_augment_value(name: str, v, kind: type, where: str) -> None:
    """One ``data.augment`` value against the type of its AugmentConfig field (``kind``: bool, int, float
    or tuple)."""
    where = f"{where}.{name}"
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


def augment_config(cfg_aug, where: str = "data.augment") -> AugmentConfig:
    """``data.augment`` → :class:`~hvnet.data.samples.augment.AugmentConfig`; every field is given
    (configs/data/bop.yaml sets every one, no Python default is used); unknown or missing keys and values
    of the wrong type or range are a ``ValueError`` naming the key (``data.augment.rotation_deg``)."""
    hints = get_type_hints(AugmentConfig)
    kinds = {f.name: get_origin(hints[f.name]) or hints[f.name] for f in fields(AugmentConfig)}
    given = to_plain(cfg_aug) if cfg_aug is not None else {}
    if not isinstance(given, Mapping):
        raise ValueError(f"{where}: expected a mapping of AugmentConfig fields, got {given!r}")
    unknown = set(given) - set(kinds)
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)} (AugmentConfig has {sorted(kinds)})")
    missing = [k for k in kinds if k not in given]
    if missing:
        raise ValueError(f"{where}: missing keys {missing} (configs/data/bop.yaml sets every one)")
    for k, v in given.items():
        _check_augment_value(k, v, kinds[k], where)
    try:
        return AugmentConfig(**{k: tuple(v) if k in _TUPLE_AUGMENT_KEYS else v for k, v in given.items()})
    except ValueError as exc:
        raise ValueError(f"{where}.{exc}") from None


def zoom_config(cfg_zoom, where: str = "data.zoom") -> ZoomConfig:
    """``data.zoom`` → :class:`~hvnet.data.samples.augment.ZoomConfig` (every field given in
    configs/data/bop.yaml; unknown / missing keys or bad values: a ``ValueError`` naming ``data.zoom.<key>``)."""
    given = to_plain(cfg_zoom) if cfg_zoom is not None else None
    if not isinstance(given, Mapping):
        raise ValueError(f"{where}: expected a mapping of ZoomConfig fields, got {given!r}")
    try:
        return dataclass_from_mapping(ZoomConfig, given, where, source="configs/data/bop.yaml")
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(where) else f"{where.rpartition('.')[0]}.{msg}") from None


def _check_number(
    d: Mapping, key: str, where: str, *, low: float, high: float | None = None, strict: bool = False
) -> float:
    v = d.get(key)
    ok = is_real_number(v) and (v > low if strict else v >= low) and (high is None or v <= high)
    if not ok:
        bound = f"in [{low:g}, {high:g}]" if high is not None else f"{'>' if strict else '≥'} {low:g}"
        raise ValueError(f"{where}.{key}: expected a finite number {bound}, got {v!r}")
    return float(v)


def _check_input_size(v, where: str) -> tuple[int, int]:
    if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"{where}.input_size: expected [H, W] px, got {v!r}")
    h, w = (check_int(x, f"{where}.input_size", 1) for x in v)
    return h, w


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


@dataclass(frozen=True)
class ValSettings:
    """``data.val``: a separate validation source (``root`` / ``split`` / ``image_ids``, any of them
    set) or, all three null, every ``val_every``-th image id of the training split held out;
    ``max_images``: at most this many validation samples (None: all).  ``test_every`` (None: none):
    first, every ``test_every``-th image id of the training split is a test frame, held out of
    training *and* validation (the frames a run reports; ``split.json``'s ``test_images``), so
    ``best.pt`` is never chosen on them; ``val_every`` then counts over the rest."""

    root: str | None
    split: str | None
    image_ids: tuple | None
    val_every: int
    max_images: int | None
    test_every: int | None

    def __post_init__(self) -> None:
        every = check_int(self.val_every, "val_every")
        if every < 2:
            raise ValueError(f"val_every: must be ≥ 2 (every n-th image is held out), got {every}")
        if self.max_images is not None:
            check_int(self.max_images, "max_images", 1)
        if self.test_every is not None:
            hold_out_test([], self.test_every)  # the range check, before anything is read
        ids = parse_image_ids(self.image_ids, "image_ids")
        object.__setattr__(self, "image_ids", None if ids is None else tuple(ids))

    @property
    def separate(self) -> bool:
        """Whether validation is a source of its own (not a hold-out of the training split)."""
        return any(getattr(self, k) is not None for k in VAL_SOURCE_KEYS)


def _val_settings(val, where: str) -> ValSettings:
    if not isinstance(val, Mapping):
        raise ValueError(
            f"{where}.val: expected a mapping (root, split, image_ids, val_every, max_images, test_every), got {val!r}"
        )
    try:
        return dataclass_from_mapping(ValSettings, val, f"{where}.val", source="configs/data/bop.yaml")
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(f"{where}.val") else f"{where}.val.{msg}") from None


def _extra_specs(d: Mapping, where: str) -> tuple[tuple[SourceSpec, ...], tuple[str, ...]]:
    """The enabled ``data.extra`` entries as specs (the primary spec's keys they do not give filled in),
    and a line for each entry left out (null, or ``enabled: false``)."""
    extra = d.get("extra") or []
    if not isinstance(extra, list) or not all(e is None or isinstance(e, Mapping) for e in extra):
        raise ValueError(f"{where}.extra: expected a list of data specs (mappings or null), got {d.get('extra')!r}")
    specs, left_out = [], []
    for i, entry in enumerate(extra):
        at = f"{where}.extra[{i}]"
        if entry is None:  # an ablation's switch: data.extra.1=null leaves that source out
            left_out.append(f"{at}: null, left out of training")
            continue
        spec = dict(entry)
        enabled = spec.pop("enabled", True)
        if not isinstance(enabled, bool):
            raise ValueError(f"{at}.enabled: expected true or false, got {enabled!r}")
        if not enabled:  # a recipe's source shipped switched off (data.extra.0.enabled=true)
            left_out.append(f"{at}: enabled=false, left out of training")
            continue
        if spec.get("_target_") is None and spec.get("type") is None:
            spec["_target_"] = d.get("_target_")
            spec["type"] = d.get("type")
        takes = inspect.signature(source_function(spec, at)).parameters
        for k in INHERITED_SOURCE_KEYS:
            if k in d and k in takes:  # only what this source takes (a LINEMOD extra has no min_visib_fract)
                spec.setdefault(k, d[k])
        specs.append(SourceSpec.from_mapping(spec, at, strict=True))
    return tuple(specs), tuple(left_out)


@dataclass(frozen=True)
class DataSettings:
    """The training data block (``configs/data/*.yaml``), checked (:meth:`from_mapping`).

    source: the primary source.  keypoints_file: a JSON ``{obj_id: (K, 3) mm}`` file or None (the
    source's keypoints).  extra: the enabled ``data.extra`` sources; extra_left_out: a line for each
    entry left out.  val: the validation images.  input_size: (H, W) px of the crops when zoom is
    off.  zoom / augment: the zoom-in crops and the augmentation.  sigma_px: the heatmaps' σ.
    batch_size, num_workers: the DataLoader's.  on_error: ``skip`` | ``raise`` for a bad sample.
    symmetry_targets: ``canonical`` | ``none`` (:data:`SYMMETRY_TARGETS`)."""

    source: SourceSpec
    keypoints_file: str | None
    extra: tuple[SourceSpec, ...]
    extra_left_out: tuple[str, ...]
    val: ValSettings
    input_size: tuple[int, int]
    zoom: ZoomConfig
    sigma_px: float
    batch_size: int
    num_workers: int
    on_error: str
    augment: AugmentConfig
    symmetry_targets: str

    @classmethod
    def from_mapping(cls, cfg_data, where: str = "data") -> DataSettings:
        """The settings of a training data spec, checked before anything is read or rendered.

        Each failure is a ``ValueError`` naming the key: ``input_size`` ([H, W] ints ≥ 1), ``sigma_px``
        (> 0), ``batch_size`` (≥ 1), ``num_workers`` (≥ 0), ``on_error`` (skip | raise), ``val``
        (``val_every`` ≥ 2, ``max_images`` ≥ 1 or null, ``image_ids``), ``augment``
        (:func:`augment_config`), ``zoom`` (:func:`zoom_config`), ``extra`` (a list of mappings; a
        null entry, or one with ``enabled: false``, is left out, so ``data.extra.1=null`` drops one
        source of a recipe and ``data.extra.0.enabled=true`` turns on one it ships switched off;
        ``enabled`` is a bool), ``keypoints_file`` (an existing file: ``FileNotFoundError``), the
        numeric source keys (``obj_id``, ``scenes``, ``min_visib_fract``, ``image_ids``) and a set key
        the source function does not take.  The dataset root is checked when the source is built (a
        debug=smoke run renders it first)."""
        d = to_plain(cfg_data)
        if not isinstance(d, Mapping):
            raise ValueError(f"{where}: expected a mapping (a data spec), got {type(d).__name__}")
        input_size = _check_input_size(d.get("input_size"), where)
        sigma_px = _check_number(d, "sigma_px", where, low=0.0, strict=True)
        batch_size = check_int(d.get("batch_size"), f"{where}.batch_size", 1)
        num_workers = check_int(d.get("num_workers"), f"{where}.num_workers", 0)
        if d.get("on_error") not in ON_ERROR:
            raise ValueError(f"{where}.on_error: expected skip or raise, got {d.get('on_error')!r}")
        symmetry_targets = d.get("symmetry_targets")
        if symmetry_targets not in SYMMETRY_TARGETS:
            raise ValueError(
                f"{where}.symmetry_targets: expected canonical or none, got {symmetry_targets!r} "
                "(configs/data/bop.yaml sets canonical)"
            )
        val = _val_settings(d.get("val"), where)
        augment = augment_config(d.get("augment"), f"{where}.augment")
        zoom = zoom_config(d.get("zoom"), f"{where}.zoom")
        extra, left_out = _extra_specs(d, where)
        if "keypoints_file" not in d:
            raise ValueError(f"{where}.keypoints_file: missing (configs/data/bop.yaml sets it; null: the source's)")
        kp_file = d["keypoints_file"]
        if kp_file and not Path(str(kp_file)).expanduser().is_file():
            raise FileNotFoundError(2, f"{where}.keypoints_file: file not found", str(kp_file))
        _check_source_keys(d, where)
        return cls(
            source=SourceSpec.from_mapping(d, where, strict=True),
            keypoints_file=str(kp_file) if kp_file else None,
            extra=extra,
            extra_left_out=left_out,
            val=val,
            input_size=input_size,
            zoom=zoom,
            sigma_px=sigma_px,
            batch_size=batch_size,
            num_workers=num_workers,
            on_error=str(d["on_error"]),
            augment=augment,
            symmetry_targets=str(symmetry_targets),
        )


# --------------------------------------------------------------------------- a run's sources


@dataclass(frozen=True)
class TrainingSources:
    """What :func:`training_sources` returns.

    train: the primary source without the validation images; val: the validation source; extra:
    the ``data.extra`` sources.  obj: the trained object (keypoints, diameter, symmetry, model points).
    camera_K: (3, 3) the primary source's camera (None if it has none); camera_size: (H, W) px of the
    frames it belongs to.  train_keys / val_keys: the ``(scene, im)`` image ids of each side;
    extra_entries: ``{root, split, images}`` of each extra source (``split.json``); test_keys: the test
    frames (``data.val.test_every``) held out of both sides, empty when none."""

    train: Any
    val: Any
    extra: tuple
    obj: ObjectInfo
    camera_K: np.ndarray | None
    camera_size: tuple[int, int] | None
    train_keys: tuple
    val_keys: tuple
    extra_entries: tuple
    test_keys: tuple = ()


def _pairs(keys) -> list[list[int]]:
    return [list(k) for k in keys]


def _separate_validation(s: DataSettings, full):
    """``data.val`` names its own source: ``(train_src, val_src, train_keys, val_keys)``; images of the
    same root and split that are also validation images leave training."""
    given = {k: getattr(s.val, k) for k in VAL_SOURCE_KEYS if getattr(s.val, k) is not None}
    if "image_ids" in given:
        given["image_ids"] = list(given["image_ids"])
    spec = s.source.with_kwargs(f"{s.source.where}.val", **given)
    val_src = spec.build()
    train_src, val_keys = full, image_keys(val_src)
    train_keys, test_keys = hold_out_test(image_keys(full), s.val.test_every)
    same = all(spec.kwargs.get(k) == s.source.kwargs.get(k) for k in ("root", "split"))
    if same:
        leak = set(val_keys) & set(test_keys)
        if leak:
            raise ValueError(
                f"{s.source.where}.val.image_ids: {len(leak)} validation images are test frames "
                f"(every {s.val.test_every}-th, data.val.test_every), e.g. {sorted(leak)[0]}: best.pt would be "
                "chosen on the reported frames"
            )
        train_keys = [k for k in train_keys if k not in set(val_keys)]
    if len(train_keys) != len(image_keys(full)):
        train_src = s.source.build(image_ids=_pairs(train_keys))
    return train_src, val_src, train_keys, val_keys, test_keys


def _held_out_validation(s: DataSettings, full):
    """Every ``data.val.val_every``-th image of the training split validates: ``(train_src, val_src,
    train_keys, val_keys)``."""
    keys = image_keys(full)
    rest, test_keys = hold_out_test(keys, s.val.test_every)
    train_keys, val_keys = split_image_ids(rest, s.val.val_every)
    if not train_keys or not val_keys:
        tests = f" after {len(test_keys)} test frames (every {s.val.test_every}-th)" if test_keys else ""
        raise ValueError(
            f"{s.source.where}: {len(keys)} images are too few to hold out every {s.val.val_every}-th for "
            f"validation{tests}"
        )
    return (
        s.source.build(image_ids=_pairs(train_keys)),
        s.source.build(image_ids=_pairs(val_keys)),
        train_keys,
        val_keys,
        test_keys,
    )


def training_sources(settings: DataSettings) -> TrainingSources:
    """The training, validation and extra sources of a run and its object (module docstring)."""
    s = settings
    full = s.source.build()
    obj_id = s.source.kwargs.get("obj_id")
    obj_id = int(full.obj_id) if obj_id is None else int(obj_id)
    kp = keypoints_from_file(s.keypoints_file, obj_id) if s.keypoints_file else None
    obj = object_info(full, obj_id, kp)
    train_src, val_src, train_keys, val_keys, test_keys = (
        _separate_validation if s.val.separate else _held_out_validation
    )(s, full)
    for line in s.extra_left_out:
        log.info("%s", line)
    extra = tuple(e.build() for e in s.extra)
    entries = tuple(
        {"root": str(e.kwargs.get("root")), "split": e.kwargs.get("split"), "images": len(image_keys(src))}
        for e, src in zip(s.extra, extra, strict=True)
    )
    return TrainingSources(
        train=train_src,
        val=val_src,
        extra=extra,
        obj=obj,
        camera_K=source_camera(full),
        camera_size=source_camera_size(full),
        train_keys=tuple(train_keys),
        val_keys=tuple(val_keys),
        extra_entries=entries,
        test_keys=tuple(test_keys),
    )
