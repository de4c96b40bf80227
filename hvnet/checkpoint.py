"""Self-describing, atomically written checkpoints, loaded with ``weights_only=True``.

A checkpoint is *data*, never code (docs/ARCHITECTURE.md §4): a dict of plain Python
values (str, int, float, bool, None, lists, dicts) and tensors, so
``torch.load(path, weights_only=True)`` reads it and a file carrying a pickled
object is refused.  Everything eval, export and the runtime need travels in it:

====================  =====================================================================
key                   meaning
====================  =====================================================================
``format``            ``"hvnet-checkpoint"``; ``format_version`` = :data:`FORMAT_VERSION` (2: the model's
                      ``_target_``; 1 is read too)
``hvnet_version``     the package version that wrote it
``model``             ``{"_target_": "hvnet.models.HVNet", "args": {...}}``: the network's import path
                      (a :class:`~hvnet.models.KeypointModel`, the model contract; any installed module)
                      and its ``hparams``; ``target(**args, keypoints_3d=…)`` rebuilds the architecture
                      (:func:`build_model`).  Format version 1 wrote ``{"class": "HVNet" | "PVNet",
                      "hparams": {...}}`` (a class of :mod:`hvnet.models`), still read (:func:`model_target`)
``state_dict``        the model's parameters and buffers (``keypoints_3d`` included)
``keypoints_3d``      (K, 3) mm, model frame, as nested lists
``object``            ``{"obj_id", "name", "diameter_mm", "symmetric"}`` (ADD vs ADD-S) and, where the object
                      declares them, BOP's ``symmetries_discrete`` / ``symmetries_continuous`` (older
                      checkpoints lack them: none declared); with
                      ``keypoints_3d`` the :class:`hvnet.pose.ObjectInfo` (:func:`object_from_checkpoint`)
``input``             ``{"height", "width", "normalize": {"mean", "std"}, "layout": "RGB"}``:
                      training crop size; images are /255 then (x - mean) / std
``zoom``              ``{"size": S, "padding": p}``: a zoom-in model (pass 2 sees S×S crops of the object's
                      box, side = max(w, h) · (1 + p), :mod:`hvnet.geometry.zoom`; pass 1 is
                      ``model.localizer``; ``"roll_axis": [x, y, z]`` when trained with roll normalisation),
                      or None: a whole-frame model (older checkpoints lack it)
``camera_K``          (3, 3) the training camera (or None)
``camera_size``       ``[H, W]`` px of the images ``camera_K`` belongs to (the training source's
                      full frames, not the crops), or None: unknown (older checkpoints lack it)
``epoch``             epochs completed; ``global_step``: optimiser steps taken
``optimizer``         ``optimizer.state_dict()`` (None in an inference-only file)
``scheduler``         ``scheduler.state_dict()`` (or None); ``scaler``: the AMP GradScaler's
``rng``               ``{"torch", "numpy", "python", "cuda"}`` generator states (exact resume)
``metrics``           the validation metrics at save time (``metrics.val.kp_sigma_px``: each keypoint's error
                      spread on the validation samples, the calibration of a ``calibrated`` PnP,
                      :func:`keypoint_calibration`); ``best``: the best value so far
``config``            the resolved training config (plain dict)
====================  =====================================================================

The model's import path names code that is already installed (imported by name, as Hydra's
``_target_``); nothing in the file is executed.  This module is the checkpoint layer of
docs/ARCHITECTURE.md §2: above the models it rebuilds, below eval, engine and export, which read
and write it.
"""

from __future__ import annotations

import importlib
import io
import pickle
import random
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from hvnet import __version__
from hvnet.common.checks import check_int
from hvnet.common.io import atomic_write
from hvnet.common.plain import to_plain
from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD
from hvnet.geometry.zoom import check_zoom_entry
from hvnet.models import KeypointModel
from hvnet.pose import VECTOR_FIELD, ObjectInfo, check_keypoint_sigma, output_contract

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "build_model",
    "load_model",
    "model_description",
    "model_target",
    "object_from_checkpoint",
    "keypoint_calibration",
    "rng_state",
    "set_rng_state",
]

FORMAT = "hvnet-checkpoint"
FORMAT_VERSION = 2
_REQUIRED = ("format", "format_version", "model", "state_dict", "keypoints_3d", "object", "input")


class CheckpointError(ValueError):
    """A file that is not a usable hvnet checkpoint; the message names the file."""


def _plain(obj, where: str):
    """Checkpoint data: plain Python values and tensors (:func:`hvnet.common.plain.to_plain`, strict);
    ``TypeError`` naming ``where`` for anything else."""
    try:
        return to_plain(obj, where, keep=(torch.Tensor,), strict=True)
    except TypeError as exc:
        raise TypeError(f"{exc}: not checkpoint data (a checkpoint holds plain values and tensors only)") from None


# ----------------------------------------------------------------------------- RNG


def rng_state() -> dict:
    """Every global generator's state as weights_only-loadable data."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": py_version, "state": list(py_state), "gauss": py_gauss},
        "cuda": [s for s in torch.cuda.get_rng_state_all()] if torch.cuda.is_available() else [],
    }
    return state


def set_rng_state(state: Mapping) -> None:
    """Restore :func:`rng_state` (missing parts are left alone)."""
    if "torch" in state:
        torch.set_rng_state(state["torch"])
    if "numpy" in state:
        n = state["numpy"]
        np.random.set_state(
            (n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
        )
    if "python" in state:
        p = state["python"]
        random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    cuda = state.get("cuda") or []
    if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)


# ----------------------------------------------------------------------------- describe


def _unwrap(model):
    return model.module if hasattr(model, "module") and isinstance(model.module, torch.nn.Module) else model


def _import_path(cls: type) -> str:
    """``module.Name`` of a class, through the shortest already imported package that exports it
    (``hvnet.models.HVNet``, not ``hvnet.models.assemblies.HVNet``)."""
    parts = cls.__module__.split(".")
    for i in range(1, len(parts)):
        mod = sys.modules.get(".".join(parts[:i]))
        if mod is not None and getattr(mod, cls.__qualname__, None) is cls:
            return f"{'.'.join(parts[:i])}.{cls.__qualname__}"
    return f"{cls.__module__}.{cls.__qualname__}"


def model_description(model) -> dict:
    """``{"_target_", "args"}`` of a :class:`~hvnet.models.KeypointModel` (DDP-wrapped is fine):
    its import path and ``hparams``."""
    model = _unwrap(model)
    if not isinstance(model, KeypointModel):
        raise ValueError(f"model: expected an hvnet.models.KeypointModel (HVNet, PVNet, …), got {type(model).__name__}")
    return {"_target_": _import_path(type(model)), "args": _plain(model.hparams, "model.hparams")}


def model_target(description: Mapping) -> tuple[str, dict]:
    """``(import path, constructor arguments)`` of a checkpoint's ``model`` entry: ``_target_`` /
    ``args``, or format 1's ``class`` / ``hparams`` (a class of :mod:`hvnet.models`)."""
    if not isinstance(description, Mapping):
        raise CheckpointError(f"ckpt: its model entry is not a mapping ({type(description).__name__})")
    if "_target_" in description:
        return str(description["_target_"]), dict(description.get("args") or {})
    if "class" in description:
        return f"hvnet.models.{description['class']}", dict(description.get("hparams") or {})
    raise CheckpointError(f"ckpt: its model entry has no _target_ (keys: {sorted(description)})")


def _model_class(target: str) -> type:
    """The class ``target`` names (``package.module.Name``), imported; it must be a KeypointModel."""
    module, _, name = target.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name) if module else None
    except (ImportError, AttributeError) as exc:
        raise CheckpointError(f"ckpt: its model {target!r} cannot be imported ({type(exc).__name__}: {exc})") from None
    if not (isinstance(cls, type) and issubclass(cls, KeypointModel)):
        raise CheckpointError(
            f"ckpt: its model {target!r} is not an hvnet.models.KeypointModel subclass (the model contract), "
            f"got {cls!r}"
        )
    return cls


def _check_object(obj, keypoints_3d: torch.Tensor) -> ObjectInfo:
    """``obj`` must be an :class:`~hvnet.pose.ObjectInfo` whose keypoints are the model's."""
    if not isinstance(obj, ObjectInfo):
        raise ValueError(f"obj: expected an hvnet.pose.ObjectInfo, got {type(obj).__name__}")
    kp = keypoints_3d.detach().cpu().double().numpy()
    if obj.keypoints_3d.shape != kp.shape or not np.allclose(obj.keypoints_3d, kp, rtol=1e-5, atol=1e-3):
        raise ValueError(
            f"obj.keypoints_3d: {obj.keypoints_3d.shape} mm differ from the model's keypoints_3d buffer "
            f"{kp.shape}; the checkpoint must describe the keypoints the network predicts"
        )
    return obj


def _camera_size(camera_size, camera_K) -> list[int] | None:
    """``[H, W]`` px of ``camera_K``'s images, checked; None when either is None."""
    if camera_size is None or camera_K is None:
        return None
    size = list(camera_size) if isinstance(camera_size, (list, tuple, np.ndarray)) else None
    if size is None or len(size) != 2:
        raise ValueError(f"camera_size: expected (H, W) px, got {camera_size!r}")
    return [check_int(v, "camera_size", 1) for v in size]


def _zoom(zoom, input_size) -> dict | None:
    if zoom is None:
        return None
    zoom = check_zoom_entry(zoom, "zoom")
    size = zoom["size"]
    if tuple(input_size) != (size, size):
        raise ValueError(f"zoom: a zoom-in model's input_size must be ({size}, {size}), got {tuple(input_size)}")
    return zoom


def save_checkpoint(
    path,
    model,
    *,
    obj: ObjectInfo,
    input_size,
    normalize: Mapping | None = None,
    camera_K=None,
    camera_size=None,
    zoom: Mapping | None = None,
    epoch: int = 0,
    global_step: int = 0,
    optimizer=None,
    scheduler=None,
    scaler=None,
    metrics: Mapping | None = None,
    best: Mapping | None = None,
    config=None,
    with_rng: bool = True,
    extra: Mapping | None = None,
    train_state_dict=None,
) -> Path:
    """Write a checkpoint of ``model`` to ``path`` atomically (temp file + ``os.replace``).

    obj: the object (:class:`hvnet.pose.ObjectInfo`); its ``keypoints_3d`` must be the
    model's ``keypoints_3d`` buffer (K, 3) mm; stored as ``object`` (id, name, diameter,
    symmetry) and ``keypoints_3d`` (:func:`object_from_checkpoint` reads it back).
    input_size: (H, W) the model was trained at.  normalize: ``{"mean", "std"}``
    (None: ImageNet's).  camera_K: (3, 3) the training camera; camera_size: (H, W) px of the
    images it belongs to — the training source's whole frames (a crop-trained model's
    ``input_size`` is not it); stored as ``[H, W]``, None when unknown or without ``camera_K``
    (the exported file's ``camera_size``: the runtime refuses, without an explicit K, a frame
    of another size).  zoom: ``{"size", "padding"}`` for a zoom-in model (``input_size`` must then be
    (S, S)), None for a whole-frame one.  train_state_dict: a module whose weights are the trained
    ones when ``model`` is their average (``trainer.ema_decay``: ``state_dict`` is then the average,
    what export and eval use; a resume continues from these).  Returns the path.  Parent folders are
    created.
    """
    net = _unwrap(model)
    kp = getattr(net, "keypoints_3d", None)
    if kp is None:
        raise ValueError(
            "model: has no keypoints_3d; build it with keypoints_3d=(K, 3) mm so the checkpoint describes itself"
        )
    obj = _check_object(obj, kp)
    h, w = (int(v) for v in input_size)
    norm = (
        {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)}
        if normalize is None
        else _plain(normalize, "normalize")
    )
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "hvnet_version": __version__,
        "model": model_description(net),
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "keypoints_3d": kp.detach().cpu().double().tolist(),
        "object": {
            "obj_id": obj.obj_id,
            "name": obj.name,
            "diameter_mm": obj.diameter_mm,
            "symmetric": obj.symmetric,
            **obj.symmetries.to_models_info(),
        },
        "input": {"height": h, "width": w, "normalize": norm, "layout": "RGB"},
        "camera_K": None if camera_K is None else np.asarray(camera_K, dtype=np.float64).reshape(3, 3).tolist(),
        "camera_size": _camera_size(camera_size, camera_K),
        "zoom": _zoom(zoom, (h, w)),
        "epoch": int(epoch),
        "global_step": int(global_step),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "scaler": None if scaler is None else scaler.state_dict(),
        "rng": rng_state() if with_rng else None,
        "metrics": _plain(metrics or {}, "metrics"),
        "best": _plain(best or {}, "best"),
        "config": _plain(config or {}, "config"),
    }
    if extra:
        payload.update(_plain(extra, "extra"))
    if train_state_dict is not None:
        payload["train_state_dict"] = {k: v.detach().cpu() for k, v in _unwrap(train_state_dict).state_dict().items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = buf.getvalue()
    atomic_write(path, lambda f: f.write(data), size=len(data))  # a full disk: NoSpaceError, the old file kept
    return path


def object_from_checkpoint(ckpt: Mapping) -> ObjectInfo:
    """The :class:`hvnet.pose.ObjectInfo` a checkpoint describes (``object`` + ``keypoints_3d``;
    no model points: :meth:`~hvnet.pose.ObjectInfo.with_model_points` adds a dataset's)."""
    try:
        return ObjectInfo.from_dict(ckpt["object"], keypoints_3d=ckpt["keypoints_3d"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"ckpt: no usable object description ({type(exc).__name__}: {exc})") from None


def load_checkpoint(path, map_location="cpu") -> dict:
    """Read a checkpoint with ``torch.load(..., weights_only=True)`` and check its format.

    Raises ``FileNotFoundError`` (no file), :class:`CheckpointError` (a file that
    carries pickled objects — refused, never executed —, a truncated file, or not
    an hvnet checkpoint; the message names the file and the reason)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "checkpoint not found", str(path))
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"ckpt: {path} is refused: it is not plain checkpoint data (weights_only=True load failed: "
            f"{str(exc).splitlines()[0]})"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError) as exc:
        raise CheckpointError(f"ckpt: {path} cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"ckpt: {path} is not an hvnet checkpoint (no format={FORMAT!r} entry)")
    missing = [k for k in _REQUIRED if k not in ckpt]
    if missing:
        raise CheckpointError(f"ckpt: {path} lacks {missing}")
    if int(ckpt["format_version"]) > FORMAT_VERSION:
        raise CheckpointError(
            f"ckpt: {path} has format_version {ckpt['format_version']}, this hvnet reads ≤ {FORMAT_VERSION}"
        )
    return ckpt


def build_model(ckpt: Mapping, contract: str | None = None, load_weights: bool = True):
    """The model a checkpoint describes (eval mode), its weights loaded: its ``_target_`` class
    (imported; a :class:`~hvnet.models.KeypointModel`, else :class:`CheckpointError`) built with
    its arguments and keypoints.

    contract: None (the model as trained) or an output contract (:func:`hvnet.pose.output_contract`:
    ``"keypoints"`` | ``"vector_field"``, or the older ``"HVNet"`` / ``"PVNet"``): the vector field
    of a keypoints model is its :meth:`~hvnet.models.KeypointModel.as_vector_field_model` — for
    HVNet the fair PVNet baseline on the same stage 1, with the checkpoint config's
    ``pvnet_voting`` (else the RANSAC defaults); a vector-field model cannot make a keypoints one.

    The model's ``keypoint_sigma_px`` is the checkpoint's :func:`keypoint_calibration` (None: none), also for the
    vector field of a keypoints model: its keypoints vote on the same stage 1, so the same keypoints are hard."""
    target, args = model_target(ckpt["model"])
    model = _model_class(target)(**args, keypoints_3d=ckpt["keypoints_3d"])
    if load_weights:
        model.load_state_dict(ckpt["state_dict"])
    want = model.output_contract if contract is None else output_contract(contract, "contract")
    if want != model.output_contract:
        if want != VECTOR_FIELD:
            raise ValueError(
                f"contract: {target} outputs a vector field and has no keypoint head of its own (no "
                f"confidence net, no voting in its graph): it cannot make a {want!r} model"
            )
        model = model.as_vector_field_model(voting=(ckpt.get("config") or {}).get("pvnet_voting"))
    model.keypoint_sigma_px = keypoint_calibration(ckpt)
    return model.eval()


def keypoint_calibration(ckpt: Mapping) -> tuple[float, ...] | None:
    """The checkpoint's per-keypoint calibration: ``metrics.val.kp_sigma_px`` (K error spreads σ_k, px of the
    network's input, from the validation that saved it: :func:`hvnet.engine.scoring.keypoint_sigma`), or None
    when it has none (older checkpoints, or a keypoint never scored); :class:`CheckpointError` when malformed."""
    val = ((ckpt.get("metrics") or {}).get("val") or {}) if isinstance(ckpt.get("metrics"), Mapping) else {}
    sigma = val.get("kp_sigma_px") if isinstance(val, Mapping) else None
    if sigma is None or (isinstance(sigma, (list, tuple)) and any(v is None for v in sigma)):
        return None
    try:
        return check_keypoint_sigma(sigma, len(ckpt["keypoints_3d"]), "metrics.val.kp_sigma_px")
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None


def load_model(path, contract: str | None = None, map_location="cpu"):
    """``(model, ckpt)`` from a checkpoint file (:func:`load_checkpoint` + :func:`build_model`)."""
    ckpt = load_checkpoint(path, map_location)
    return build_model(ckpt, contract), ckpt
