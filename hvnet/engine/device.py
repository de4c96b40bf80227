"""This process's device, threads, seeds and the AMP (autocast) setup of the training loop.

``trainer.device`` → a :class:`torch.device` (:func:`resolve_device`), ``trainer.amp_dtype`` → the
autocast dtype (:func:`amp_dtype_for`), and :func:`prepare_process`, which a training process calls
before building the model and the data.  Re-exported by :mod:`hvnet.engine.train`.
"""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np
import torch

from hvnet.engine.distributed import DistInfo
from hvnet.engine.settings import TrainerSettings

__all__ = ["amp_dtype_for", "autocast", "grad_scaler", "prepare_process", "resolve_device"]

_ONE_PROCESS = DistInfo()


def resolve_device(name: str) -> torch.device:
    """``auto`` (cuda if available, else cpu) | ``cpu`` | ``cuda`` | ``cuda:N``."""
    name = str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError as exc:
        raise ValueError(f"trainer.device: expected auto, cpu, cuda or cuda:N, got {name!r} ({exc})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"trainer.device: {name!r} requested but CUDA is not available")
    return dev


def amp_dtype_for(device: torch.device, name: str) -> torch.dtype:
    """The autocast dtype of ``trainer.amp_dtype``: ``auto`` → fp16 on CUDA, bf16 on CPU."""
    if name not in ("auto", "bf16", "fp16"):
        raise ValueError(f"trainer.amp_dtype: expected auto, bf16 or fp16, got {name!r}")
    if name == "fp16" or (name == "auto" and device.type == "cuda"):
        return torch.float16
    return torch.bfloat16


def autocast(device: torch.device, enabled: bool, dtype: torch.dtype):
    return torch.autocast(device.type, dtype=dtype) if enabled else nullcontext()


def prepare_process(trainer: TrainerSettings, seed: int, dist_info: DistInfo = _ONE_PROCESS) -> torch.device:
    """This process's device (its own GPU under DDP), threads, determinism and seeds.

    Call it before building the model and the data: it seeds torch and numpy with ``seed``."""
    device = resolve_device(trainer.device)
    if device.type == "cuda" and dist_info.enabled:
        device = torch.device("cuda", dist_info.local_rank)
        torch.cuda.set_device(device)
    if trainer.threads:
        torch.set_num_threads(int(trainer.threads))
    if trainer.deterministic:
        torch.use_deterministic_algorithms(True)
    torch.manual_seed(int(seed))
    np.random.seed(int(seed) % 2**32)
    return device


def grad_scaler(trainer: TrainerSettings, device: torch.device, amp_dtype: torch.dtype):
    """A ``GradScaler`` for fp16 autocast on CUDA (``trainer.amp``), else None (bf16 and fp32 need none)."""
    fp16_on_cuda = trainer.amp and device.type == "cuda" and amp_dtype == torch.float16
    return torch.amp.GradScaler("cuda") if fp16_on_cuda else None
