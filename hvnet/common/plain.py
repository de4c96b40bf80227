"""Nested config / numpy values → plain Python (dicts, lists, str, int, float, bool, None).

One converter for checkpoints, ONNX metadata, model hyper-parameters and Hydra
configs: OmegaConf's ``DictConfig`` / ``ListConfig`` are duck-typed (no omegaconf
import), numpy scalars and arrays become Python numbers and lists, tuples become
lists, paths become strings.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import PurePath

import numpy as np

__all__ = ["to_plain"]


def _is_mapping(obj) -> bool:
    return isinstance(obj, Mapping) or type(obj).__name__ == "DictConfig"


def _is_sequence(obj) -> bool:
    return isinstance(obj, (list, tuple)) or type(obj).__name__ == "ListConfig"


def to_plain(obj, where: str = "value", keep: tuple[type, ...] = (), strict: bool = False):
    """``obj`` as plain Python values.

    keep: extra leaf types returned as they are (e.g. ``torch.Tensor`` for a checkpoint).
    strict: raise ``TypeError`` naming ``where`` (e.g. ``"checkpoint.config.lr"``) for a
    leaf that is not a plain value; otherwise such a leaf is returned unchanged.
    """
    if obj is None or isinstance(obj, (bool, int, float, str)) or (keep and isinstance(obj, keep)):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if _is_mapping(obj):
        return {str(k): to_plain(v, f"{where}.{k}", keep, strict) for k, v in obj.items()}
    if _is_sequence(obj):
        return [to_plain(v, f"{where}[{i}]", keep, strict) for i, v in enumerate(obj)]
    if isinstance(obj, PurePath):
        return str(obj)
    if strict:
        raise TypeError(f"{where}: {type(obj).__name__} is not plain data (plain values only)")
    return obj
