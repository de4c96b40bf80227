"""Typed settings of the training loop: what ``configs/loss``, ``configs/trainer`` and ``configs/logger`` hold.

:class:`LossSettings`, :class:`TrainerSettings` and :class:`LogSettings` are frozen,
validated dataclasses; ``from_mapping`` reads a config group (unknown keys are a
``ValueError`` naming them).  Their field defaults are the packaged YAML defaults
(``configs/loss/default.yaml``, ``configs/trainer/default.yaml``,
``configs/logger/tensorboard.yaml``; tests/engine/test_settings.py keeps them equal),
so the YAML stays the one place a default is set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields

from hvnet.common.checks import check_int
from hvnet.common.plain import to_plain

__all__ = ["HEATMAP_REDUCTIONS", "LOSS_TERMS", "LogSettings", "LossSettings", "TrainerSettings"]

#: The loss terms of the loop (``loss.weights`` names).
LOSS_TERMS = ("vector_field", "segmentation", "heatmap", "keypoint")
HEATMAP_REDUCTIONS = ("mean", "per_keypoint", "sum")


def _from_mapping(cls, m: Mapping | None, where: str, **overrides):
    given = dict(to_plain(m) if m is not None else {}) | overrides
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(given) - known)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (known: {sorted(known)})")
    return cls(**given)


def _optional_int(obj, name: str, where: str, minimum: int) -> None:
    value = getattr(obj, name)
    if value is not None:
        check_int(value, f"{where}.{name}", minimum)


def _choice(obj, name: str, where: str, choices: tuple) -> None:
    if getattr(obj, name) not in choices:
        raise ValueError(f"{where}.{name}: expected one of {list(choices)}, got {getattr(obj, name)!r}")


def _default_weights() -> dict:
    return {"vector_field": 1.0, "segmentation": 1.0, "heatmap": 1.0, "keypoint": 0.0}


@dataclass(frozen=True)
class LossSettings:
    """``configs/loss``: term weights (name → float ≥ 0; terms absent from a model or a stage are
    left out), the vector-field smooth-L1 ``vector_field_beta`` and the ``heatmap_reduction``
    (``mean`` per pixel | ``per_keypoint``, the HVNet paper's per-map sum averaged | ``sum``)."""

    weights: Mapping[str, float] = field(default_factory=_default_weights)
    vector_field_beta: float = 1.0
    heatmap_reduction: str = "mean"

    def __post_init__(self):
        w = to_plain(self.weights)
        if not isinstance(w, Mapping):
            raise ValueError(f"loss.weights: expected a mapping term → weight, got {w!r}")
        unknown = sorted(set(w) - set(LOSS_TERMS))
        if unknown:
            raise ValueError(f"loss.weights: unknown terms {unknown} (known: {list(LOSS_TERMS)})")
        for k, v in w.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"loss.weights.{k}: expected a finite number ≥ 0, got {v!r}")
        object.__setattr__(self, "weights", {k: float(v) for k, v in w.items()})
        beta = float(self.vector_field_beta)
        if not (math.isfinite(beta) and beta > 0):
            raise ValueError(f"loss.vector_field_beta: expected a positive number, got {self.vector_field_beta!r}")
        object.__setattr__(self, "vector_field_beta", beta)
        _choice(self, "heatmap_reduction", "loss", HEATMAP_REDUCTIONS)

    @classmethod
    def from_mapping(cls, m: Mapping | None, **overrides) -> LossSettings:
        return _from_mapping(cls, m, "loss", **overrides)


@dataclass(frozen=True)
class TrainerSettings:
    """``configs/trainer``: the loop's knobs (each documented in configs/trainer/default.yaml)."""

    epochs: int = 20
    time_budget_min: float | None = None
    limit_train_batches: int | None = None
    limit_val_batches: int | None = None
    shuffle: bool = True
    val_every: int = 1
    device: str = "auto"
    devices: int = 1
    dist_backend: str = "auto"
    dist_port: int | None = None
    amp: bool = False
    amp_dtype: str = "auto"
    channels_last: bool = False
    threads: int | None = None
    grad_clip: float | None = None
    freeze_stage1: bool = True
    ckpt_every: int = 1
    resume: bool = False
    monitor: str = "val/add_s_recall"
    monitor_mode: str = "max"
    monitor_tiebreak: str | None = "val/kp_err_px"
    monitor_tiebreak_mode: str = "min"
    deterministic: bool = False
    progress: bool = True
    sync_batchnorm: bool | str = "auto"

    def __post_init__(self):
        w = "trainer"
        check_int(self.epochs, f"{w}.epochs", 0)
        check_int(self.devices, f"{w}.devices", 1)
        for name in ("val_every", "ckpt_every"):
            check_int(getattr(self, name), f"{w}.{name}")
        for name in ("limit_train_batches", "limit_val_batches", "threads", "dist_port"):
            _optional_int(self, name, w, 0 if name.startswith("limit") else 1)
        for name in ("time_budget_min", "grad_clip"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"{w}.{name}: expected a number ≥ 0 or null, got {v!r}")
        _choice(self, "amp_dtype", w, ("auto", "bf16", "fp16"))
        _choice(self, "dist_backend", w, ("auto", "gloo", "nccl"))
        _choice(self, "monitor_mode", w, ("max", "min"))
        _choice(self, "monitor_tiebreak_mode", w, ("max", "min"))
        _choice(self, "sync_batchnorm", w, ("auto", True, False))
        for name in ("shuffle", "amp", "channels_last", "freeze_stage1", "resume", "deterministic", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{w}.{name}: expected true or false, got {getattr(self, name)!r}")

    @classmethod
    def from_mapping(cls, m: Mapping | None, **overrides) -> TrainerSettings:
        return _from_mapping(cls, m, "trainer", **overrides)


@dataclass(frozen=True)
class LogSettings:
    """``configs/logger``: TensorBoard on/off, steps between scalar logs and image panels, images per panel."""

    enabled: bool = True
    log_every: int = 10
    image_every: int = 200
    num_images: int = 2

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ValueError(f"logger.enabled: expected true or false, got {self.enabled!r}")
        for name in ("log_every", "image_every", "num_images"):
            check_int(getattr(self, name), f"logger.{name}", 0)

    @classmethod
    def from_mapping(cls, m: Mapping | None, **overrides) -> LogSettings:
        return _from_mapping(cls, m, "logger", **overrides)
