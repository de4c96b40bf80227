"""Typed settings of the training loop: what ``configs/loss``, ``configs/trainer`` and ``configs/logger`` hold.

:class:`LossSettings`, :class:`TrainerSettings` and :class:`LogSettings` are frozen,
validated dataclasses; ``from_mapping`` reads a config group (unknown or missing keys are a
``ValueError`` naming them).  The fields have no Python defaults: the packaged YAML
(``configs/loss/default.yaml``, ``configs/trainer/default.yaml``,
``configs/logger/tensorboard.yaml``) is the one place a default is set, and
tests/engine/test_settings.py keeps every YAML key a field and every field a YAML key.
Types and ranges are checked on construction, so a bad ``trainer.epochs=2.5`` fails
before any data is built.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from hvnet.common.checks import check_int, dataclass_from_mapping
from hvnet.common.plain import to_plain

__all__ = ["HEATMAP_REDUCTIONS", "LOSS_TERMS", "VAL_METRICS", "LogSettings", "LossSettings", "TrainerSettings"]

#: The loss terms of the loop (``loss.weights`` names).
LOSS_TERMS = ("vector_field", "proxy_voting", "segmentation", "heatmap", "keypoint", "localizer")
HEATMAP_REDUCTIONS = ("mean", "per_keypoint", "sum")
#: The numbers a validation reports (:func:`hvnet.engine.train.evaluate`; also ``loss/<term>`` and
#: ``loss/total``): what ``trainer.monitor`` / ``trainer.monitor_tiebreak`` may name, as ``val/<name>``.
VAL_METRICS = (
    "kp_err_px",
    "loc_box_recall",
    "add_s_recall",
    "proj2d_recall",
    "rot_err_deg_median",
    "trans_err_mm_median",
    "pnp_failures",
    "num_samples",
    "skipped",
)


def _from_mapping(cls, m: Mapping | None, where: str, **overrides):
    """``cls`` from config group ``where`` (+ ``overrides``): :func:`hvnet.common.checks.dataclass_from_mapping`."""
    given = dict(to_plain(m) if m is not None else {}) | overrides
    return dataclass_from_mapping(cls, given, where, source=f"configs/{where}/*.yaml")


def _number(obj, name: str, where: str, *, minimum: float = 0.0, optional: bool = False, strict: bool = False) -> None:
    """A finite real number ≥ ``minimum`` (> with ``strict``), or None when ``optional``."""
    v = getattr(obj, name)
    if v is None and optional:
        return
    bound = f"> {minimum:g}" if strict else f"≥ {minimum:g}"
    ok = (
        isinstance(v, (int, float))
        and not isinstance(v, bool)
        and math.isfinite(v)
        and (v > minimum if strict else v >= minimum)
    )
    if not ok:
        raise ValueError(f"{where}.{name}: expected a finite number {bound}{' or null' if optional else ''}, got {v!r}")


def _val_metric(obj, name: str, where: str, optional: bool) -> None:
    """``val/<one of VAL_METRICS>`` or ``val/loss/<term | total>`` (None when ``optional``)."""
    v = getattr(obj, name)
    if v is None and optional:
        return
    key = v.removeprefix("val/") if isinstance(v, str) and v.startswith("val/") else None
    terms = (*LOSS_TERMS, "total")
    if key is None or not (key in VAL_METRICS or key.removeprefix("loss/") in terms and key.startswith("loss/")):
        raise ValueError(
            f"{where}.{name}: expected val/<metric> with metric one of {list(VAL_METRICS)} or "
            f"loss/<{' | '.join(terms)}>{', or null' if optional else ''}, got {v!r}"
        )


def _optional_int(obj, name: str, where: str, minimum: int) -> None:
    value = getattr(obj, name)
    if value is not None:
        check_int(value, f"{where}.{name}", minimum)


def _choice(obj, name: str, where: str, choices: tuple) -> None:
    if getattr(obj, name) not in choices:
        raise ValueError(f"{where}.{name}: expected one of {list(choices)}, got {getattr(obj, name)!r}")


@dataclass(frozen=True)
class LossSettings:
    """``configs/loss``: term weights (every one of :data:`LOSS_TERMS` → float ≥ 0; a term a model
    or a stage does not produce is left out of the sum, weight 0 turns one off), the vector-field
    smooth-L1 ``vector_field_beta`` and the ``heatmap_reduction`` (``mean`` per pixel |
    ``per_keypoint``, the HVNet paper's per-map sum averaged | ``sum``)."""

    weights: Mapping[str, float]
    vector_field_beta: float
    heatmap_reduction: str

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
        missing = [t for t in LOSS_TERMS if t not in w]
        if missing:
            raise ValueError(
                f"loss.weights: missing terms {missing} (configs/loss/default.yaml sets every one; 0 turns a term off)"
            )
        object.__setattr__(self, "weights", {k: float(v) for k, v in w.items()})
        _number(self, "vector_field_beta", "loss", strict=True)
        object.__setattr__(self, "vector_field_beta", float(self.vector_field_beta))
        _choice(self, "heatmap_reduction", "loss", HEATMAP_REDUCTIONS)

    @classmethod
    def from_mapping(cls, m: Mapping | None, **overrides) -> LossSettings:
        return _from_mapping(cls, m, "loss", **overrides)


@dataclass(frozen=True)
class TrainerSettings:
    """``configs/trainer``: the loop's knobs (each documented in configs/trainer/default.yaml)."""

    epochs: int
    time_budget_min: float | None
    limit_train_batches: int | None
    limit_val_batches: int | None
    shuffle: bool
    val_every: int
    device: str
    devices: int
    dist_backend: str
    dist_port: int | None
    amp: bool
    amp_dtype: str
    channels_last: bool
    threads: int | None
    grad_clip: float | None
    freeze_stage1: bool
    ckpt_every: int
    resume: bool
    monitor: str
    monitor_mode: str
    monitor_tiebreak: str | None
    monitor_tiebreak_mode: str
    deterministic: bool
    progress: bool
    sync_batchnorm: bool | str
    ema_decay: float | None

    def __post_init__(self):
        w = "trainer"
        for name in ("epochs", "devices", "val_every", "ckpt_every"):  # 0 epochs would write nothing
            check_int(getattr(self, name), f"{w}.{name}", 1)
        for name in ("limit_train_batches", "limit_val_batches", "threads", "dist_port"):
            _optional_int(self, name, w, 1)
        if self.dist_port is not None and self.dist_port > 65535:
            raise ValueError(f"{w}.dist_port: expected a TCP port 1…65535 or null, got {self.dist_port}")
        _number(self, "time_budget_min", w, optional=True)
        _number(self, "grad_clip", w, optional=True)  # 0 or null: no clipping
        if not isinstance(self.device, str) or not self.device:
            raise ValueError(f"{w}.device: expected auto, cpu, cuda or cuda:N, got {self.device!r}")
        _choice(self, "amp_dtype", w, ("auto", "bf16", "fp16"))
        _choice(self, "dist_backend", w, ("auto", "gloo", "nccl"))
        _choice(self, "monitor_mode", w, ("max", "min"))
        _choice(self, "monitor_tiebreak_mode", w, ("max", "min"))
        _choice(self, "sync_batchnorm", w, ("auto", True, False))
        _number(self, "ema_decay", w, optional=True)
        if self.ema_decay is not None and not 0.0 < float(self.ema_decay) < 1.0:
            raise ValueError(f"{w}.ema_decay: expected a number in (0, 1) (e.g. 0.999) or null, got {self.ema_decay!r}")
        _val_metric(self, "monitor", w, optional=False)
        _val_metric(self, "monitor_tiebreak", w, optional=True)
        for name in ("shuffle", "amp", "channels_last", "freeze_stage1", "resume", "deterministic", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{w}.{name}: expected true or false, got {getattr(self, name)!r}")

    @classmethod
    def from_mapping(cls, m: Mapping | None, **overrides) -> TrainerSettings:
        return _from_mapping(cls, m, "trainer", **overrides)


@dataclass(frozen=True)
class LogSettings:
    """``configs/logger``: TensorBoard on/off, steps between scalar logs and image panels, images per panel."""

    enabled: bool
    log_every: int
    image_every: int
    num_images: int

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ValueError(f"logger.enabled: expected true or false, got {self.enabled!r}")
        for name in ("log_every", "image_every", "num_images"):
            check_int(getattr(self, name), f"logger.{name}", 0)

    @classmethod
    def from_mapping(cls, m: Mapping | None, **overrides) -> LogSettings:
        return _from_mapping(cls, m, "logger", **overrides)
