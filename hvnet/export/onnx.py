"""Checkpoint → one self-contained ``.onnx`` file for the onboard computer.

:func:`export_onnx` is the library function (``hvnet export`` — :mod:`hvnet.apps.export` —,
``hvnet demo`` and the benchmarks call it); its settings are three typed option sets,
:class:`GraphOptions` (what is traced), :class:`ParityOptions` (the check against PyTorch)
and :class:`Int8Options` (quantisation).  One call:

1. reads the checkpoint with :mod:`hvnet.checkpoint` (or takes a model and its
   :class:`ModelDescription`); the object becomes an :class:`hvnet.pose.ObjectInfo`;
2. exports :class:`~hvnet.export.graph.InferenceGraph` with ``torch.onnx.export(dynamo=True)``,
   opset ≥ 18, weights embedded (no external data), **dynamic batch, height and width**
   (a zoom-in graph: dynamic batch at its fixed input sizes, below; traced with a batch of
   ``example_batch ≥ 2``; the file's input shape is checked to be symbolic — the exporter has
   been seen to fix the batch to 1 silently);
3. writes the metadata of :mod:`hvnet.runtime.metadata` (keypoints, object, input size,
   normalisation, camera and the image size it belongs to, ``variant`` — the model's output
   contract, :mod:`hvnet.pose.contract` —, voting — a vector-field graph's every RANSAC
   parameter —, config, version, …) so the runtime needs nothing else;
4. runs the **parity check** (:func:`hvnet.export.parity.parity_check`) on real images —
   a BOP dataset's images (``ParityOptions.dataset``, else the checkpoint's recorded training
   dataset while it exists), else a few freshly rendered synthetic images of the checkpoint's
   object, its mesh or the built-in one (:mod:`hvnet.export.images`);
   a failed check raises :class:`~hvnet.export.parity.ParityError`, nothing is left at ``output``;
5. ``precision="int8"``: the checked fp32 graph is kept as ``<stem>.fp32.onnx`` and
   quantised (:func:`hvnet.export.quantize.quantize_int8`, calibration on
   ``Int8Options.num_calibration`` further images, disjoint from the parity images); the int8
   graph's deviation from fp32 on the parity images is measured and stored.  ``"fp16"``: the
   networks run in half precision (for GPUs), checked against fp32 with ``atol_fields``
   (default 2e-2).

**Zoom-in checkpoints** (``ckpt["zoom"]`` set, ``model.localizer`` present) export to one file too
(:class:`~hvnet.export.graph.ZoomInferenceGraph`): the keypoint branch on S×S crops (input
``image``) and the localiser on the frame at its input size (input ``frame``, output
``loc_logits``), two independent branches of one graph; its batch must be dynamic (each runtime
pass feeds the other input a dummy, an empty batch), its sizes are fixed: S×S and the localiser's
input size are the only sizes the runtime feeds it, and symbolic sizes made the trace several
times slower (``scripts/bench_export.py``). The metadata adds ``zoom``, ``localizer`` and
``track_points_3d`` (:mod:`hvnet.runtime.metadata`, format version 2). Its parity images are whole
frames with the object's box (a dataset's visible ground-truth masks, or renders): the keypoint
branch is checked on the crops of those boxes, made as training and the runtime make them
(:func:`hvnet.runtime.zoom.crop_frame`), the localiser on the frames resized to its input; int8
calibrates on crops and frames of further images. A checkpoint without ``zoom`` exports as a
whole-frame model (a localiser it may hold is left out).

Export takes tens of seconds even for a tiny model (the dynamic-shape trace); the
parity check costs one torch and one onnxruntime pass over the parity images.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import hashlib
import json
import logging
import os
import shutil
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hvnet import __version__
from hvnet.checkpoint import build_model, keypoint_calibration, load_checkpoint, model_target, object_from_checkpoint
from hvnet.common.checks import check_int
from hvnet.common.io import NoSpaceError, atomic_write
from hvnet.data.io.mesh import load_mesh
from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD
from hvnet.data.synth.objects import BUILTIN_OBJECTS, builtin_object
from hvnet.export.graph import FRAME_INPUT, LOCALIZER_OUTPUT, InferenceGraph, ZoomInferenceGraph
from hvnet.export.images import ImagePlan, load_images, load_planned, load_planned_frames, plan_images
from hvnet.export.parity import FIELDS, LOC_FIELD, as_batch, parity_check, run_onnx, torch_reference
from hvnet.export.quantize import DEFAULT_EXCLUDE, quantize_int8
from hvnet.geometry.pnp import is_coplanar
from hvnet.geometry.zoom import check_box, check_zoom_entry
from hvnet.models import KeypointModel
from hvnet.pose import (
    DEFAULT_PNP_VARIANT,
    KEYPOINTS,
    LEGACY_NAMES,
    MASK_FIT_COPLANAR,
    OUTPUT_CONTRACTS,
    VECTOR_FIELD,
    ObjectInfo,
    RansacParams,
    output_contract,
    pnp_spec,
    recommended_pnp,
    require_calibration,
)
from hvnet.pose.localize import LOCALIZER_MIN_PIXELS, LOCALIZER_THRESHOLD
from hvnet.pose.object import track_points_3d
from hvnet.runtime.metadata import FORMAT, FORMAT_VERSION, WHOLE_FRAME_FORMAT_VERSION, encode_metadata
from hvnet.runtime.zoom import crop_frame, localizer_input

__all__ = [
    "ExportResult",
    "GraphOptions",
    "Int8Options",
    "ModelDescription",
    "ParityOptions",
    "export_onnx",
    "load_images",
    "voting_entry",
    "quiet_exporter_logs",
    "MIN_OPSET",
    "PRECISIONS",
    "VARIANTS",
    "INPUT_FORMATS",
    "EXPORTER_LOGGERS",
]

MIN_OPSET = 18
PRECISIONS = ("fp32", "int8", "fp16")
#: The graphs export makes: the output contracts (``GraphOptions.variant`` also takes their older
#: names, ``"hvnet"`` / ``"pvnet"``).
VARIANTS = OUTPUT_CONTRACTS
INPUT_FORMATS = ("uint8", "float32")
#: The ONNX exporter's loggers: hundreds of INFO lines per export (its optimisation passes);
#: kept at WARNING while an export runs (:func:`quiet_exporter_logs`).
EXPORTER_LOGGERS = ("onnx_ir", "onnxscript")
#: Field tolerance of the parity check when none is given: fp32 graphs, fp16 graphs.
DEFAULT_ATOL_FIELDS = {"fp32": 1e-4, "fp16": 2e-2}


# ----------------------------------------------------------------------------- options


@dataclass(frozen=True)
class GraphOptions:
    """What is traced (``configs/export.yaml`` top level).

    variant: the output contract of the graph (:mod:`hvnet.pose.contract`): ``"keypoints"`` (the
    model votes in the graph: HVNet's whole graph with Hough voting; older name ``"hvnet"``) or
    ``"vector_field"`` (mask + vectors, RANSAC in the runtime: PVNet, or a keypoints model's
    ``as_vector_field_model`` — HVNet's stage 1; older name ``"pvnet"``); None: the model's own.
    Stored as given; :attr:`contract` is the contract name.  precision: ``"fp32"`` | ``"int8"`` |
    ``"fp16"``.  input_format: ``"uint8"`` RGB 0–255 or ``"float32"`` RGB in [0, 1].  opset: ≥
    :data:`MIN_OPSET`.  include_voting: a keypoints graph ends with the voting (False: only the fields).
    dynamic: symbolic batch / height / width (a zoom-in graph: symbolic batch at its fixed crop
    and localiser sizes); False: fixed to the parity images' size and batch 1 (a fixed camera;
    the trace is several times faster; not for zoom-in graphs).  example_batch: the trace
    batch of a dynamic graph (≥ 2: a batch of 1 lets the exporter fix it).
    """

    variant: str | None = None
    precision: str = "fp32"
    input_format: str = "uint8"
    opset: int = MIN_OPSET
    include_voting: bool = True
    dynamic: bool = True
    example_batch: int = 2

    def __post_init__(self):
        if self.variant is not None:
            output_contract(self.variant)  # ValueError naming variant
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision: expected 'fp32', 'int8' or 'fp16', got {self.precision!r}")
        if self.input_format not in INPUT_FORMATS:
            raise ValueError(f"input_format: expected 'uint8' or 'float32', got {self.input_format!r}")
        opset = check_int(self.opset, "opset")
        if opset < MIN_OPSET:
            raise ValueError(f"opset: must be ≥ {MIN_OPSET}, got {self.opset}")
        batch = check_int(self.example_batch, "example_batch", 1)
        if self.dynamic and batch < 2:
            raise ValueError(f"example_batch: must be ≥ 2 (a batch of 1 lets the exporter fix it), got {batch}")
        object.__setattr__(self, "opset", opset)
        object.__setattr__(self, "example_batch", batch)
        object.__setattr__(self, "include_voting", bool(self.include_voting))
        object.__setattr__(self, "dynamic", bool(self.dynamic))

    @property
    def contract(self) -> str | None:
        """``variant`` as an output contract name (None: the model's own)."""
        return None if self.variant is None else output_contract(self.variant)

    @property
    def graph_precision(self) -> str:
        """The traced graph's precision: int8 files are quantised from an fp32 graph."""
        return "fp16" if self.precision == "fp16" else "fp32"


@dataclass(frozen=True)
class ParityOptions:
    """The parity check against PyTorch (``configs/export.yaml`` ``parity:``, and ``seed`` / ``threads``).

    enabled: a failure raises (False: report only — never for files you ship).  dataset: a BOP
    folder with images of the object (its ``split``, default the first of test, val, train,
    train_pbr); None: the checkpoint's training dataset (config ``data.root``) while it exists,
    else synthetic images of the checkpoint's object (its mesh, the built-in one) at
    ``image_size`` (H, W; default the checkpoint's input size) — :mod:`hvnet.export.images`.
    num_images: parity images.  atol_fields:
    max |Δ| of mask / vectors / heatmaps (None: 1e-4, fp16 2e-2); atol_px: keypoints;
    max_near_tie_fraction: keypoints moved by an arg-max near tie (:mod:`hvnet.export.parity`).
    seed: which dataset images / which synthetic renders.  threads: onnxruntime threads
    (None: all cores).
    """

    enabled: bool = True
    dataset: str | os.PathLike | None = None
    split: str | None = None
    num_images: int = 4
    image_size: tuple[int, int] | None = None
    atol_fields: float | None = None
    atol_px: float = 0.05
    max_near_tie_fraction: float = 0.05
    seed: int = 0
    threads: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "enabled", bool(self.enabled))
        object.__setattr__(self, "dataset", None if self.dataset in (None, "") else Path(str(self.dataset)))
        object.__setattr__(self, "split", None if self.split in (None, "") else str(self.split))
        object.__setattr__(self, "num_images", check_int(self.num_images, "num_images", 1))
        object.__setattr__(self, "seed", check_int(self.seed, "seed", 0))
        if self.image_size is not None:
            size = tuple(self.image_size)
            if len(size) != 2:
                raise ValueError(f"image_size: expected [H, W], got {self.image_size!r}")
            object.__setattr__(self, "image_size", tuple(check_int(v, "image_size", 16) for v in size))
        if self.threads is not None:
            object.__setattr__(self, "threads", check_int(self.threads, "threads", 1))
        for name in ("atol_px", "max_near_tie_fraction") + (("atol_fields",) if self.atol_fields is not None else ()):
            v = float(getattr(self, name))
            if not v >= 0:
                raise ValueError(f"{name}: expected a number ≥ 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    def tolerance(self, graph_precision: str) -> float:
        """``atol_fields``, or the default of ``graph_precision``."""
        return self.atol_fields if self.atol_fields is not None else DEFAULT_ATOL_FIELDS[graph_precision]


@dataclass(frozen=True)
class Int8Options:
    """``precision="int8"`` (``configs/export.yaml`` ``int8:``): calibration images (disjoint from
    the parity images) and the Conv weight-name patterns kept fp32 (None: the two output heads,
    :data:`hvnet.export.quantize.DEFAULT_EXCLUDE`)."""

    num_calibration: int = 16
    exclude: tuple[str, ...] | None = None

    def __post_init__(self):
        object.__setattr__(self, "num_calibration", check_int(self.num_calibration, "num_calibration", 1))
        if self.exclude is not None:
            if isinstance(self.exclude, str):
                raise ValueError(f"exclude: expected a list of patterns, got the string {self.exclude!r}")
            object.__setattr__(self, "exclude", tuple(str(p) for p in self.exclude))

    @property
    def patterns(self) -> tuple[str, ...]:
        return DEFAULT_EXCLUDE if self.exclude is None else self.exclude


@dataclass(frozen=True)
class ModelDescription:
    """What a checkpoint carries beside the weights, for exporting a bare model (a KeypointModel).

    obj: the object (its keypoints are replaced by the model's own).  input_size: (H, W)
    the model was trained at.  normalize: ``{"mean", "std"}`` (None: ImageNet's).
    camera_K: (3, 3) the training camera, or None; camera_size: (H, W) px of its images (None:
    unknown).  config: the training config (plain).  zoom: ``{"size": S, "padding": p}`` for a
    zoom-in model (``input_size`` must be (S, S), the model needs its ``localizer``), None: whole frames.
    """

    obj: ObjectInfo
    input_size: tuple[int, int] = (480, 640)
    normalize: Mapping | None = None
    camera_K: np.ndarray | None = None
    config: Mapping | None = None
    camera_size: tuple[int, int] | None = None
    zoom: Mapping | None = None

    def __post_init__(self):
        if not isinstance(self.obj, ObjectInfo):
            raise ValueError(f"obj: expected an hvnet.pose.ObjectInfo, got {type(self.obj).__name__}")
        size = tuple(self.input_size)
        if len(size) != 2:
            raise ValueError(f"input_size: expected (H, W), got {self.input_size!r}")
        object.__setattr__(self, "input_size", tuple(check_int(v, "input_size", 1) for v in size))
        if self.camera_K is not None:
            object.__setattr__(self, "camera_K", np.asarray(self.camera_K, dtype=np.float64).reshape(3, 3))
        if self.camera_size is not None:
            cs = tuple(self.camera_size)
            if len(cs) != 2:
                raise ValueError(f"camera_size: expected (H, W), got {self.camera_size!r}")
            object.__setattr__(self, "camera_size", tuple(check_int(v, "camera_size", 1) for v in cs))
        if self.zoom is not None:
            zoom = check_zoom_entry(self.zoom)
            if self.input_size != (zoom["size"], zoom["size"]):
                S = zoom["size"]
                raise ValueError(f"zoom: a zoom-in model's input_size must be ({S}, {S}), got {self.input_size}")
            object.__setattr__(self, "zoom", zoom)


@dataclass
class ExportResult:
    """What :func:`export_onnx` made.  ``parity``: the fp32/fp16 check's report;
    ``int8``: the int8 graph's deviation from fp32 (None unless ``precision="int8"``);
    ``metadata``: the entries written (decoded); ``fp32_path``: the fp32 graph an int8 file
    was made from."""

    path: Path
    parity: dict
    metadata: dict
    precision: str
    fp32_path: Path | None = None
    int8: dict | None = None
    quantization: dict | None = None
    seconds: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _Source:
    """The model to export and what the metadata says about it."""

    model: torch.nn.Module
    obj: ObjectInfo
    input_size: tuple[int, int]
    normalize: dict
    camera_K: np.ndarray | None
    camera_size: tuple[int, int] | None  # (H, W) px of camera_K's images, when recorded
    config: dict
    metrics: dict
    model_class: str
    provenance: dict  # source, source_sha256, checkpoint_hvnet_version
    zoom: dict | None = None  # {"size", "padding"}: a zoom-in model (the model has a localizer)
    pnp: str = DEFAULT_PNP_VARIANT  # the PnP variant the file recommends (metadata pnp)
    keypoint_sigma_px: tuple | None = None  # the per-keypoint calibration (metadata keypoint_sigma_px), or None
    converted: bool = False  # the graph is another contract than the checkpoint model's own (HVNet's stage 1 as PVNet)

    @property
    def localizer_size(self) -> tuple[int, int]:
        return tuple(int(v) for v in self.model.localizer.input_size)


# ----------------------------------------------------------------------------- the source


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _imagenet() -> dict:
    return {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)}


def _check_contract(model, contract: str | None, variant) -> str:
    """The contract to export: ``contract`` (None: the model's own); a keypoints graph needs a model
    that votes itself."""
    if contract is None or contract == model.output_contract:
        return model.output_contract
    if contract == KEYPOINTS:
        old = f" (variant={variant})" if variant in LEGACY_NAMES else ""
        raise ValueError(
            f"variant: a {KEYPOINTS!r} graph{old} needs a model that votes itself (HVNet: confidence net + "
            f"Hough voting); this one is a {type(model).__name__} ({model.output_contract!r}): use "
            f"variant={VECTOR_FIELD}"
        )
    return contract


def _from_checkpoint(ckpt: Mapping, graph: GraphOptions, provenance: dict) -> _Source:
    model = build_model(ckpt)
    contract = _check_contract(model, graph.contract, graph.variant)
    converted = contract != model.output_contract
    if converted:  # its vector-field form, with the config's pvnet_voting
        model = build_model(ckpt, contract)
    inp = ckpt["input"]
    camera, camera_size = ckpt.get("camera_K"), ckpt.get("camera_size")
    zoom = ckpt.get("zoom")
    return _Source(
        model=model,
        obj=object_from_checkpoint(ckpt),
        input_size=(int(inp["height"]), int(inp["width"])),
        normalize=dict(inp.get("normalize") or _imagenet()),
        camera_K=None if camera is None else np.asarray(camera, float).reshape(3, 3),
        camera_size=None if camera is None or camera_size is None else tuple(int(v) for v in camera_size),
        config=dict(ckpt.get("config") or {}),
        metrics=dict(ckpt.get("metrics") or {}),
        model_class=model_target(ckpt["model"])[0].rpartition(".")[2],
        provenance=dict(provenance, checkpoint_hvnet_version=ckpt.get("hvnet_version")),
        zoom=None if zoom is None else check_zoom_entry(zoom),
        keypoint_sigma_px=keypoint_calibration(ckpt),
        converted=converted,
    )


def _from_model(model, graph: GraphOptions, describe: ModelDescription | None) -> _Source:
    if describe is None:
        raise ValueError(
            "describe: exporting a model (not a checkpoint) needs describe=ModelDescription("
            "obj=ObjectInfo(obj_id, name, diameter_mm, symmetric, keypoints_3d), input_size=(H, W), …)"
        )
    if model.keypoints_3d is None:
        raise ValueError("source: the model has no keypoints_3d; build it with keypoints_3d=(K, 3) mm")
    if _check_contract(model, graph.contract, graph.variant) != model.output_contract:
        model = model.as_vector_field_model()
    cls = type(model).__name__  # a bare model's metadata names the exported network's class
    return _Source(
        model=model.eval(),
        obj=describe.obj.with_keypoints(model.keypoints_3d.detach().double().numpy()),
        input_size=describe.input_size,
        normalize=dict(describe.normalize or _imagenet()),
        camera_K=describe.camera_K,
        camera_size=describe.camera_size if describe.camera_K is not None else None,
        config=dict(describe.config or {}),
        metrics={},
        model_class=cls,
        provenance={"source": "<model>", "source_sha256": None, "checkpoint_hvnet_version": __version__},
        zoom=None if describe.zoom is None else dict(describe.zoom),
        keypoint_sigma_px=getattr(model, "keypoint_sigma_px", None),
    )


def _resolve_source(source, graph: GraphOptions, describe: ModelDescription | None) -> _Source:
    """The model (with the contract ``graph.variant`` asks for) and its description from a
    checkpoint path, a checkpoint dict or a model."""
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        ckpt = load_checkpoint(path)
        src = _from_checkpoint(ckpt, graph, {"source": str(path), "source_sha256": _sha256(path)})
    elif isinstance(source, Mapping):
        src = _from_checkpoint(source, graph, {"source": "<checkpoint dict>", "source_sha256": None})
    elif isinstance(source, KeypointModel):
        src = _from_model(source, graph, describe)
    else:
        raise ValueError(
            "source: expected a checkpoint path, a checkpoint dict or an hvnet.models.KeypointModel (HVNet, "
            f"PVNet, …), got {type(source).__name__}"
        )
    if src.zoom is not None and getattr(src.model, "localizer", None) is None:
        raise ValueError(
            "zoom: the checkpoint is a zoom-in model (zoom set) but its model has no localizer "
            "(model.localizer.enabled=false): nothing can find the object's box in a frame"
        )
    return src


# ----------------------------------------------------------------------------- images


@dataclass(frozen=True)
class _Images:
    parity: list  # zoom-in: the crops of the parity frames
    calibration: list | None  # zoom-in: the crops of the calibration frames
    camera_K: np.ndarray | None  # of the loaded images (None when all were given)
    camera_size: tuple[int, int] | None  # (H, W) px of the image camera_K belongs to
    source: str
    frames: list | None = None  # zoom-in: the parity frames at the localiser's size
    calibration_frames: list | None = None  # zoom-in: the calibration frames at the localiser's size


def _gather_images(
    src: _Source,
    plan: ImagePlan,
    graph: GraphOptions,
    parity: ParityOptions,
    int8: Int8Options,
    images,
    calibration_images,
) -> _Images:
    """Parity images (given or loaded as ``plan`` says) and, for int8, calibration images disjoint from them."""
    n_cal = int8.num_calibration if graph.precision == "int8" and calibration_images is None else 0
    if images is not None and not n_cal:
        return _Images(list(images), calibration_images, None, None, "given")
    loaded = load_planned(plan, parity.num_images + n_cal, size=parity.image_size or src.input_size, seed=parity.seed)
    parity_images = list(images) if images is not None else loaded.images[: parity.num_images]
    calibration = loaded.images[-n_cal:] if n_cal else calibration_images
    return _Images(parity_images, calibration, loaded.camera_K, loaded.camera_size, loaded.where)


def _given_boxes(boxes, frames, name: str) -> list[np.ndarray]:
    """One checked box (x0, y0, x1, y1) per given frame of a zoom-in export."""
    if boxes is None:
        raise ValueError(
            f"{name}: a zoom-in export's given frames need the object's box in each (x0, y0, x1, y1) frame px, "
            "to check the keypoint branch on its crop"
        )
    boxes = [check_box(b, name) for b in boxes]
    if len(boxes) != len(frames):
        raise ValueError(f"{name}: expected one box per frame ({len(frames)}), got {len(boxes)}")
    return boxes


def _zoom_inputs(src: _Source, frames, boxes) -> tuple[list, list]:
    """(crops, localiser inputs) of whole frames and their boxes, as training and the runtime make them."""
    S, pad = src.zoom["size"], src.zoom["padding"]
    crops = [crop_frame(f, b, S, pad)[0] for f, b in zip(frames, boxes, strict=True)]
    return crops, [localizer_input(np.asarray(f), src.localizer_size) for f in frames]


def _gather_zoom_images(
    src: _Source,
    plan: ImagePlan,
    graph: GraphOptions,
    parity: ParityOptions,
    int8: Int8Options,
    given: tuple,
) -> _Images:
    """:func:`_gather_images` of a zoom-in export: whole frames with the object's box (given, or
    loaded as ``plan`` says at ``parity.image_size``, else the training frames' size, else the
    localiser's) → crops and localiser inputs."""
    images, boxes, calibration_images, calibration_boxes = given
    n_cal = int8.num_calibration if graph.precision == "int8" and calibration_images is None else 0
    frames_p = None if images is None else list(images)
    boxes_p = None if images is None else _given_boxes(boxes, frames_p, "boxes")
    frames_c = None if calibration_images is None else list(calibration_images)
    boxes_c = None if frames_c is None else _given_boxes(calibration_boxes, frames_c, "calibration_boxes")
    loaded = None
    need = (0 if frames_p is not None else parity.num_images) + n_cal
    if need:
        size = parity.image_size or src.camera_size or src.localizer_size
        loaded = load_planned_frames(plan, need, size=size, seed=parity.seed)
        if frames_p is None:
            frames_p, boxes_p = loaded.images[: parity.num_images], loaded.boxes[: parity.num_images]
        if n_cal:
            frames_c, boxes_c = loaded.images[-n_cal:], loaded.boxes[-n_cal:]
    crops, loc = _zoom_inputs(src, frames_p, boxes_p)
    cal_crops, cal_loc = (None, None) if frames_c is None else _zoom_inputs(src, frames_c, boxes_c)
    if loaded is None:
        return _Images(crops, cal_crops, None, None, "given", loc, cal_loc)
    return _Images(crops, cal_crops, loaded.camera_K, loaded.camera_size, loaded.where, loc, cal_loc)


def _camera(src: _Source, imgs: _Images) -> tuple[np.ndarray | None, list[int] | None]:
    """The metadata's ``camera_K`` and ``camera_size``: the checkpoint's camera and its recorded
    image size (else the loaded images' size when they come from that same camera), or, for a
    checkpoint without a camera, the loaded images' camera and size."""
    if src.camera_K is not None:
        size = src.camera_size
        same = imgs.camera_K is not None and np.allclose(imgs.camera_K, src.camera_K, rtol=1e-9, atol=1e-6)
        if size is None and same:
            size = imgs.camera_size
        return src.camera_K, None if size is None else [int(v) for v in size]
    if imgs.camera_K is None:
        return None, None
    return imgs.camera_K, [int(v) for v in imgs.camera_size]


def _bbox_3d(obj: ObjectInfo, models_root, mesh) -> tuple[np.ndarray, str]:
    """Model-frame 3D box for overlays: a mesh (given, the dataset's — ``models_root/models`` —,
    the built-in object's), else the keypoints'."""
    v, src = _model_vertices(obj, models_root, mesh)
    return np.stack([v.min(0), v.max(0)]), src


def _track_points(obj: ObjectInfo, models_root, mesh) -> tuple[np.ndarray, str]:
    """A zoom-in file's ``track_points_3d``: :func:`hvnet.pose.object.track_points_3d` of the
    mesh's vertices (:func:`_bbox_3d`'s mesh), else the corners of the keypoints' box."""
    v, src = _model_vertices(obj, models_root, mesh)
    if src == "mesh":
        return track_points_3d(v), "mesh"
    lo, hi = v.min(0), v.max(0)
    return np.array([[hi[a] if (i >> a) & 1 else lo[a] for a in range(3)] for i in range(8)]), "bbox_3d"


def _model_vertices(obj: ObjectInfo, models_root, mesh) -> tuple[np.ndarray, str]:
    """The object's mesh vertices (mm; given, the dataset's, the built-in object's) and ``"mesh"``,
    else its keypoints and ``"keypoints"``."""
    verts = None
    if mesh not in (None, ""):
        verts = load_mesh(str(mesh)).vertices
    elif models_root not in (None, ""):
        p = Path(str(models_root)) / "models" / f"obj_{obj.obj_id:06d}.ply"
        if p.is_file():
            verts = load_mesh(p).vertices
    if verts is None and obj.name in BUILTIN_OBJECTS:
        verts = builtin_object(obj.name).mesh.vertices
    src = "mesh"
    if verts is None:
        verts, src = obj.keypoints_3d, "keypoints"
    return np.asarray(verts, dtype=np.float64), src


# ----------------------------------------------------------------------------- graph and file


def trace_onnx(graph, example: torch.Tensor, opset: int, dynamic: bool = True, example_frame=None, symbolic_sizes=None):
    """torch.onnx.export (dynamo) → onnx.ModelProto.  dynamic: a whole-frame graph gets a symbolic
    batch, height and width; a zoom-in graph (``example_frame``: its second input, ``frame``) a
    symbolic batch on both inputs and the fixed sizes the runtime always feeds it (the S×S crop,
    the localiser's input size), which traces several times faster than symbolic sizes (the
    exporter's symbolic-shape reasoning is most of an export's time; ``scripts/bench_export.py``).
    False: the example's static shape.  symbolic_sizes: None (the rule above), or True / False
    for every input (the benchmark's comparison)."""

    def dims(prefix: str, spatial: bool) -> dict:
        D = torch.export.Dim
        batch = {0: D(f"{prefix}batch", min=1)}
        return batch | ({2: D(f"{prefix}height", min=2), 3: D(f"{prefix}width", min=2)} if spatial else {})

    zoom = example_frame is not None
    spatial = not zoom if symbolic_sizes is None else bool(symbolic_sizes)
    names = ["image"] if not zoom else ["image", FRAME_INPUT]
    args = (example,) if not zoom else (example, example_frame)
    shapes = {"image": dims("", spatial)} | ({FRAME_INPUT: dims(f"{FRAME_INPUT}_", spatial)} if zoom else {})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            graph,
            args,
            dynamo=True,
            dynamic_shapes=shapes if dynamic else None,
            opset_version=int(opset),
            input_names=names,
            output_names=list(graph.output_names),
            external_data=False,
            optimize=True,
            verbose=False,
        )
    return prog.model_proto


def _check_dynamic(proto, sizes: Sequence | None = None) -> list:
    """The first input's shape.  Every input's batch must be symbolic; sizes None: its height and
    width too (a whole-frame graph), else the (h, w) of each input in order (a zoom-in graph)."""
    shapes = [[d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in proto.graph.input]
    names = [i.name for i in proto.graph.input]
    if sizes is not None and len(sizes) != len(shapes):
        raise RuntimeError(f"export: the ONNX graph has the inputs {names}, expected {len(sizes)}")
    for k, (name, shape) in enumerate(zip(names, shapes, strict=True)):
        symbolic = (0, 2, 3) if sizes is None else (0,)
        ok = len(shape) == 4 and shape[1] == 3 and all(isinstance(shape[i], str) and shape[i] for i in symbolic)
        if ok and sizes is not None:
            ok = [shape[2], shape[3]] == [int(v) for v in sizes[k]]
        if not ok:
            want = (
                "batch, height and width must be symbolic"
                if sizes is None
                else f"the batch must be symbolic and the size {tuple(int(v) for v in sizes[k])}"
            )
            raise RuntimeError(
                f"export: the ONNX input {name!r} shape came out as {shape}; {want} "
                "(the exporter specialised a dimension)"
            )
    return shapes[0]


def _example_input(images_bchw: np.ndarray, graph: GraphOptions) -> torch.Tensor:
    """The trace input: ``example_batch`` images (repeated as needed) for a dynamic graph, one for a static one."""
    n = graph.example_batch if graph.dynamic else 1  # a static graph runs one image at a time
    reps = -(-n // len(images_bchw))
    example = torch.from_numpy(np.concatenate([images_bchw] * reps)[:n])
    return example.float() / 255.0 if graph.input_format == "float32" else example


def _write(proto, path: Path, entries: Mapping) -> None:
    del proto.metadata_props[:]
    for key, value in encode_metadata(dict(entries)).items():
        proto.metadata_props.add(key=key, value=value)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(proto.SerializeToString()))


def object_entries(obj: ObjectInfo) -> dict:
    """The metadata entries of an object (``obj_id``, ``object_name``, ``diameter_mm``,
    ``symmetric``, ``num_keypoints``, ``keypoints_3d``, ``bbox_3d``)."""
    return {
        "num_keypoints": obj.num_keypoints,
        "keypoints_3d": obj.keypoints_3d,
        "obj_id": obj.obj_id,
        "object_name": obj.name,
        "diameter_mm": obj.diameter_mm,
        "symmetric": obj.symmetric,
        "bbox_3d": None if obj.bbox_3d is None else obj.bbox_3d.tolist(),
    }


def voting_entry(model, variant: str) -> dict:
    """The metadata's ``voting``: the arguments of the voting the runtime or graph runs.

    ``"keypoints"`` (``"hvnet"``): the model's own voting arguments (the graph votes; HVNet's
    Hough voting).  ``"vector_field"`` (``"pvnet"``): every :class:`~hvnet.pose.RansacParams`
    field of the RANSAC voting the runtime runs — a vector-field model's own ``voting`` (PVNet made
    from an HVNet checkpoint: the config's ``pvnet_voting``, else the defaults); never a keypoints
    model's arguments (HVNet's Hough ones), which the runtime's RANSAC refuses."""
    if output_contract(variant) == VECTOR_FIELD:
        own = model.output_contract == VECTOR_FIELD
        return RansacParams.from_mapping(dict(model.voting or {}) if own else {}).to_dict()
    return dict(getattr(model, "voting", {}) or {})


def _recommended_pnp(pnp: str | None, config: Mapping | None) -> str:
    """The file's ``pnp`` entry: ``pnp`` when given, else the training config's ``pnp``, else
    :data:`~hvnet.pose.DEFAULT_PNP_VARIANT` (:func:`~hvnet.pose.recommended_pnp`: an unknown one names its source)."""
    if pnp is not None:
        return recommended_pnp(pnp, "pnp")
    return recommended_pnp((config or {}).get("pnp"), "the checkpoint's config pnp")


def _metadata(
    src: _Source,
    graph_module: InferenceGraph,
    variant: str,
    graph: GraphOptions,
    shape,
    bbox_src: str,
    camera: tuple,
    images_from: str,
    track: tuple | None = None,
) -> dict:
    stride = int(src.model.output_stride)
    norm = src.normalize
    entries = {
        "hvnet_format": FORMAT,
        "hvnet_format_version": WHOLE_FRAME_FORMAT_VERSION if src.zoom is None else FORMAT_VERSION,
        "hvnet_version": __version__,
        "model_name": src.model_class,
        "variant": variant,
        "precision": graph.graph_precision,
        **object_entries(src.obj),
        "bbox_3d_source": bbox_src,
        "input_size": list(src.input_size),
        "input_format": graph.input_format,
        "normalize": {"mean": [float(v) for v in norm["mean"]], "std": [float(v) for v in norm["std"]]},
        "output_stride": stride,
        "min_size": 2 * stride,
        "camera_K": None if camera[0] is None else np.asarray(camera[0], float).reshape(3, 3),
        "camera_size": camera[1],
        "voting": voting_entry(src.model, variant),
        "pnp": src.pnp,
        **({} if src.keypoint_sigma_px is None else {"keypoint_sigma_px": list(src.keypoint_sigma_px)}),
        "outputs": list(graph_module.output_names),
        "config": src.config,
        "metrics": src.metrics,
        "export": {
            "opset": graph.opset,
            "input_shape": shape,
            "source": src.provenance["source"],
            "source_sha256": src.provenance["source_sha256"],
            "checkpoint_hvnet_version": src.provenance["checkpoint_hvnet_version"],
            "torch": torch.__version__,
            "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "include_voting": graph.include_voting,
            "dynamic": graph.dynamic,
            "images": images_from,
        },
    }
    if src.zoom is not None:
        entries.update(_zoom_metadata(src, track))
    return entries


def _zoom_metadata(src: _Source, track: tuple[np.ndarray, str]) -> dict:
    """A zoom-in file's ``zoom``, ``localizer`` and ``track_points_3d`` entries."""
    return {
        "zoom": dict(src.zoom),
        "localizer": {
            "input_size": list(src.localizer_size),
            "channels": list(src.model.localizer.channels),
            "threshold": LOCALIZER_THRESHOLD,
            "min_pixels": LOCALIZER_MIN_PIXELS,
            "input": FRAME_INPUT,
            "output": LOCALIZER_OUTPUT,
        },
        "track_points_3d": track[0],
        "track_points_source": track[1],
    }


def _checked_write(
    proto,
    path: Path,
    entries: dict,
    src: _Source,
    variant: str,
    graph: GraphOptions,
    parity: ParityOptions,
    images: list,
    images_bchw: np.ndarray,
    frames: list | None = None,
) -> dict:
    """Write ``proto`` beside ``path``, check it against the model and move it to ``path`` with the
    parity report in its metadata (``entries["parity"]``); a failed check leaves nothing at ``path``.
    frames: a zoom-in graph's localiser inputs, one per image."""
    tmp_path = path.with_name(f".{path.name}.unchecked")
    _write(proto, tmp_path, entries)
    frames_bchw = None if frames is None else as_batch(frames)
    try:  # whatever happens (a failed check, a full disk at the final write), the unchecked file goes
        ref = torch_reference(src.model, images_bchw, entries["normalize"], variant, frames_bchw)
        report = parity_check(
            tmp_path,
            src.model,
            images,
            normalize=entries["normalize"],
            variant=variant,
            input_format=graph.input_format,
            atol_fields=parity.tolerance(graph.graph_precision),
            atol_px=parity.atol_px,
            check_keypoints=graph.graph_precision == "fp32",
            max_near_tie_fraction=parity.max_near_tie_fraction,
            threads=parity.threads,
            raise_on_fail=parity.enabled,
            reference=ref,
            frames=frames,
        )
        if frames is not None:
            report["frame_size"] = list(frames_bchw.shape[2:])
        report["images_from"] = entries["export"]["images"]
        entries["parity"] = report
        _write(proto, path, entries)
    finally:
        tmp_path.unlink(missing_ok=True)
    return report


def int8_deviation(int8_path, fp32_path, images, variant: str, input_format: str = "uint8", frames=None) -> dict:
    """int8 vs fp32 onnxruntime outputs on the same images (mean / max |Δ| of the fields,
    mask agreement at 0.5, keypoint shifts); frames: a zoom-in graph's localiser inputs, one per
    image (adds the localiser's probability: |Δ| and agreement at its threshold)."""
    x = as_batch(images)
    fx = None if frames is None else as_batch(frames)
    a, b = (run_onnx(p, x, input_format, None, fx) for p in (fp32_path, int8_path))
    rep = {"images": len(images)}
    for f in (*FIELDS, LOC_FIELD):
        if f in a:
            d = np.abs(a[f].astype(np.float64) - b[f])
            rep[f"{f}_mean_abs"], rep[f"{f}_max_abs"] = float(d.mean()), float(d.max())
    rep["mask_agreement"] = float(np.mean((a["mask"] > 0.5) == (b["mask"] > 0.5)))
    if LOC_FIELD in a:
        t = LOCALIZER_THRESHOLD
        rep["loc_agreement"] = float(np.mean((a[LOC_FIELD] >= t) == (b[LOC_FIELD] >= t)))
    if output_contract(variant) == KEYPOINTS and "keypoints" in a:
        both = a["valid"].astype(bool) & b["valid"].astype(bool)
        e = np.linalg.norm(a["keypoints"] - b["keypoints"], axis=-1)[both]
        rep.update(
            keypoints_shift_median_px=float(np.median(e)) if e.size else None,
            keypoints_shift_max_px=float(e.max()) if e.size else None,
            keypoints_within_1px=float(np.mean(e <= 1.0)) if e.size else None,
        )
    return rep


def _quantize(
    fp32_path: Path,
    output: Path,
    entries: dict,
    calibration: list,
    images: list,
    variant: str,
    graph: GraphOptions,
    int8: Int8Options,
    progress: bool,
    frames: tuple = (None, None),
) -> tuple[dict, dict, dict]:
    """int8 ``output`` from the checked fp32 graph; its deviation from fp32 is added to its
    parity report.  frames: a zoom-in graph's (calibration, parity) localiser inputs.
    Returns (metadata entries, deviation, quantisation summary)."""
    import onnx

    q = quantize_int8(
        fp32_path,
        output,
        calibration,
        input_format=graph.input_format,
        exclude=int8.patterns,
        progress=progress,
        calibration_frames=frames[0],
    )
    dev = int8_deviation(output, fp32_path, images, variant, graph.input_format, frames[1])
    qp = onnx.load(str(output))
    meta = {p.key: p.value for p in qp.metadata_props}
    par = json.loads(meta["parity"])
    par["int8_vs_fp32"] = dev
    entries_int8 = dict(entries, precision="int8", parity=par, export=json.loads(meta["export"]))
    _write(qp, output, entries_int8)
    return entries_int8, dev, q


# ----------------------------------------------------------------------------- export


class _BelowFrom(logging.Filter):
    """Drops records below ``level`` logged from a module under one of ``packages``."""

    def __init__(self, level: int, packages: Sequence[str]):
        super().__init__()
        self.level = level
        self.parts = tuple(f"{os.sep}{p}{os.sep}" for p in packages)

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= self.level or not any(part in record.pathname for part in self.parts)


@contextlib.contextmanager
def quiet_exporter_logs(level: int = logging.WARNING):
    """Inside the block the ONNX exporter's loggers (:data:`EXPORTER_LOGGERS`) pass only records
    at ``level`` or above — unless a logger's level was set explicitly (a user asking for its
    DEBUG lines keeps them) — and so do the root-logger calls (``logging.info``) of onnxruntime's
    quantisation; the levels are restored and the filter removed after."""
    loggers = [logging.getLogger(name) for name in EXPORTER_LOGGERS]
    before = [lg.level for lg in loggers]
    for lg in loggers:
        if lg.level == logging.NOTSET:
            lg.setLevel(level)
    root_filter = _BelowFrom(level, ("onnxruntime", *EXPORTER_LOGGERS))
    logging.getLogger().addFilter(root_filter)
    try:
        yield
    finally:
        logging.getLogger().removeFilter(root_filter)
        for lg, lvl in zip(loggers, before, strict=True):
            lg.setLevel(lvl)


#: Errors of a write the disk refuses (full, over quota, read-only, file too large): one line, not a traceback.
_DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG})


def _output_folder(output: Path) -> Path:
    """The nearest existing folder of ``output``'s parents (where the export's folders and files go)."""
    return next(p for p in (*output.parents, Path(".")) if p.exists())


def _free_mb(folder: Path) -> float:
    return shutil.disk_usage(folder).free / 2**20


def _check_output(output) -> Path:
    """``output`` as a ``.onnx`` path that can be written: not a directory, no parent that is a file, a
    folder this process may write in (not read-only); ValueError naming it otherwise — before any work."""
    output = Path(output)
    if output.suffix != ".onnx":
        raise ValueError(f"output: expected a .onnx file name, got {output}")
    if output.is_dir():
        raise ValueError(f"output: {output} is a directory; give a .onnx file name")
    folder = _output_folder(output)
    if not folder.is_dir():
        raise ValueError(f"output: {output}: {folder} is a file, not a directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(
            f"output: cannot write in {folder} (a read-only disk or folder); choose another output= (or fix its "
            "permissions)"
        )
    return output


def _check_space(output: Path, model: torch.nn.Module, graph: GraphOptions) -> None:
    """Enough free space at ``output`` for the export's files at their peak, before the trace: the unchecked
    graph and the checked one while it is moved in place (about the fp32 weights each), and for int8 the kept
    fp32 graph beside the int8 one; ValueError naming the folder and both sizes otherwise."""
    weights = sum(t.numel() * 4 for t in (*model.parameters(), *model.buffers()))
    need_mb = ((3 if graph.precision == "int8" else 2) * weights + 2**20) / 2**20
    folder = _output_folder(output)
    free = _free_mb(folder)
    if free < need_mb:
        raise ValueError(
            f"output: {folder} has {free:.1f} MB free, the export of {output.name} needs about {need_mb:.1f} MB "
            f"there (the graph is {weights / 2**20:.1f} MB, written twice while it is checked); free space or "
            "choose another output="
        )


def _disk_error(exc: OSError) -> ValueError:
    """A write the disk refused as one line: the file, the reason, the free space."""
    path = Path(exc.filename)
    if isinstance(exc, NoSpaceError):  # atomic_write's: it already says the free space
        return ValueError(
            f"output: cannot write {path}: {exc.strerror}; no partial file was left — or choose another output="
        )
    try:
        free = f"{_free_mb(_output_folder(path)):.1f} MB free"
    except OSError:
        free = "free space unknown"
    return ValueError(
        f"output: cannot write {path}: {exc.strerror} ({free} there); no partial file was left — free space "
        "or choose another output="
    )


def export_onnx(
    source,
    output,
    *,
    graph: GraphOptions | None = None,
    parity: ParityOptions | None = None,
    int8: Int8Options | None = None,
    images: Sequence[np.ndarray] | None = None,
    calibration_images: Sequence[np.ndarray] | None = None,
    describe: ModelDescription | None = None,
    mesh=None,
    progress: bool = True,
    boxes=None,
    calibration_boxes=None,
    pnp: str | None = None,
) -> ExportResult:
    """Export a checkpoint (path or dict) or a :class:`~hvnet.models.KeypointModel` to ``output`` (module docstring).

    graph / parity / int8: the option sets (None: their defaults).
    images / calibration_images: (H, W, 3) uint8 RGB for the parity check / int8 calibration;
    None: images as :func:`hvnet.export.images.plan_images` says (``parity.dataset``/``split``,
    else the checkpoint's training dataset, else renders of its object at ``parity.image_size``).
    A zoom-in export takes whole frames here, and ``boxes`` / ``calibration_boxes``: the object's
    (x0, y0, x1, y1) box in each (their crops are what the keypoint branch is checked on).
    describe: what a bare model's checkpoint would carry (required for a model, ignored for a checkpoint).
    mesh: a mesh file (mm) for the overlay box (default: the dataset's or built-in object's), also
    rendered for the parity images when no dataset has images of the object.
    pnp: the PnP variant the file recommends (its metadata ``pnp``, the runtime's default for it): a name of
    :data:`hvnet.pose.PNP_VARIANTS`; None: the checkpoint's training config's ``pnp`` (the recipe's choice, made
    for the model's own keypoints), else ``"weighted"`` — also for a graph of another contract than the model's
    (HVNet's stage 1 as a PVNet file: PVNet's uncertainty-driven PnP).
    The exporter's own INFO logging is held back meanwhile (:func:`quiet_exporter_logs`); a
    progress bar (``progress``) shows the steps.
    ``output`` is checked before any work: a ``.onnx`` name, not a directory, in a folder that can be
    written (not read-only) with free space for the export's files at their peak; a write the disk
    refuses later (full) is a ``ValueError`` naming the file, and the unchecked graph and temp files go.
    Returns :class:`ExportResult`; raises ``ParityError`` when the check fails.
    """
    graph, parity, int8 = graph or GraphOptions(), parity or ParityOptions(), int8 or Int8Options()
    output = _check_output(output)
    t0 = time.perf_counter()
    src = _resolve_source(source, graph, describe)
    config = None if src.converted else src.config  # the recipe chose its PnP for the model's own keypoints
    src = replace(src, model=src.model.float().cpu().eval(), pnp=_recommended_pnp(pnp, config))
    require_calibration(
        src.pnp,
        src.keypoint_sigma_px,
        "pnp",
        "this source (the checkpoint's metrics.val.kp_sigma_px, written by training's validation)",
        "export with another pnp, e.g. pnp=ransac",
    )
    _check_space(output, src.model, graph)
    variant = src.model.output_contract
    if src.zoom is not None and not graph.dynamic:
        raise ValueError(
            "dynamic: a zoom-in export must have a dynamic batch (each runtime pass feeds the graph "
            "input it does not use an empty-batch dummy; a static graph would run both networks every pass)"
        )
    plan = plan_images(src.obj, src.config, dataset=parity.dataset, split=parity.split, mesh=mesh)
    if pnp_spec(src.pnp).needs_coplanar and not is_coplanar(src.obj.keypoints_3d):
        raise ValueError(f"pnp: {src.pnp!r}: {MASK_FIT_COPLANAR}; export with another pnp, e.g. pnp=weighted")
    if pnp_spec(src.pnp).uses_mask and (
        src.zoom is None or _track_points(src.obj, plan.models_root, mesh)[1] != "mesh"
    ):
        raise ValueError(
            f"pnp: {src.pnp!r} fits the pose to the network's mask, which needs a zoom-in model and the object's "
            "mesh (mesh=PATH, the dataset's models/ or a built-in object) for its surface points; export with "
            "another pnp, e.g. pnp=weighted"
        )
    steps = ["images", "export", "parity"] + (["int8"] if graph.precision == "int8" else [])
    bar = tqdm(total=len(steps), desc="hvnet export", unit="step", disable=not progress)
    try:
        with quiet_exporter_logs():
            given = (images, boxes, calibration_images, calibration_boxes)
            return _export(src, variant, plan, output, graph, parity, int8, given, mesh, bar, progress, t0)
    except OSError as exc:
        if exc.errno in _DISK_ERRNOS and exc.filename is not None:
            raise _disk_error(exc) from None
        raise
    finally:
        bar.close()


def _export(
    src: _Source,
    variant: str,
    plan: ImagePlan,
    output: Path,
    graph: GraphOptions,
    parity: ParityOptions,
    int8: Int8Options,
    given: tuple,
    mesh,
    bar,
    progress: bool,
    t0: float,
) -> ExportResult:
    """The steps of :func:`export_onnx`: images, trace + metadata, checked write, int8.
    given: (images, boxes, calibration_images, calibration_boxes) as the caller gave them."""
    times = {}
    bar.set_postfix_str("images")
    if src.zoom is None:
        imgs = _gather_images(src, plan, graph, parity, int8, given[0], given[2])
    else:
        imgs = _gather_zoom_images(src, plan, graph, parity, int8, given)
    times["images_s"] = time.perf_counter() - t0
    bar.update()

    bar.set_postfix_str("torch.onnx.export")
    t = time.perf_counter()
    cls = InferenceGraph if src.zoom is None else ZoomInferenceGraph
    module = cls(src.model, variant, graph.input_format, src.normalize, graph.graph_precision, graph.include_voting)
    module = module.eval()
    x_all = as_batch(imgs.parity)
    example = _example_input(x_all, graph)
    example_frame = None if imgs.frames is None else _example_input(as_batch(imgs.frames), graph)
    proto = trace_onnx(module, example, graph.opset, graph.dynamic, example_frame)
    sizes = None if example_frame is None else [example.shape[2:], example_frame.shape[2:]]
    shape = _check_dynamic(proto, sizes) if graph.dynamic else [int(v) for v in example.shape]
    bbox, bbox_src = _bbox_3d(src.obj, plan.models_root, mesh)
    track = None if src.zoom is None else _track_points(src.obj, plan.models_root, mesh)
    src = replace(src, obj=replace(src.obj, bbox_3d=bbox))
    entries = _metadata(src, module, variant, graph, shape, bbox_src, _camera(src, imgs), imgs.source, track)
    graph_path = output.with_name(output.stem + ".fp32.onnx") if graph.precision == "int8" else output
    times["export_s"] = time.perf_counter() - t
    bar.update()

    bar.set_postfix_str("parity")
    t = time.perf_counter()
    report = _checked_write(proto, graph_path, entries, src, variant, graph, parity, imgs.parity, x_all, imgs.frames)
    times["parity_s"] = time.perf_counter() - t
    bar.update()
    result = ExportResult(
        path=graph_path, parity=report, metadata=entries, precision=graph.graph_precision, seconds=times
    )

    if graph.precision == "int8":
        bar.set_postfix_str("int8")
        t = time.perf_counter()
        entries_int8, dev, q = _quantize(
            graph_path,
            output,
            entries,
            imgs.calibration,
            imgs.parity,
            variant,
            graph,
            int8,
            progress,
            (imgs.calibration_frames, imgs.frames),
        )
        times["int8_s"] = time.perf_counter() - t
        bar.update()
        result = ExportResult(
            path=output,
            parity=report,
            metadata=entries_int8,
            precision="int8",
            fp32_path=graph_path,
            int8=dev,
            quantization=q,
            seconds=times,
        )
    times["total_s"] = time.perf_counter() - t0
    return result
