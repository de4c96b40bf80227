"""The networks' normalisation layers: BatchNorm (the default) or GroupNorm (``model.norm``).

Every module of :mod:`hvnet.models` is built with ``nn.BatchNorm2d``; :func:`apply_norm` swaps each
for an ``nn.GroupNorm`` of the same width with its affine weights, so one code path builds both.
GroupNorm (Wu and He, ECCV 2018) normalises each sample over channel groups: nothing depends on the
batch, so training at batch 8 from random initialisation and evaluation behave alike (BatchNorm's
running statistics are what the network sees at test time, gathered over small, augmented batches).
Groups: :func:`group_count` — 32 where the width allows, at least two channels a group.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["NORMS", "apply_norm", "check_norm", "group_count", "norm_of"]

#: ``model.norm`` values.
NORMS = ("batch", "group")
#: GroupNorm's group count where the width allows it (Wu and He's default).
GROUPS = 32


def check_norm(norm, name: str = "norm") -> str:
    """``norm`` if it is one of :data:`NORMS`; a ValueError naming ``name`` otherwise."""
    if norm not in NORMS:
        raise ValueError(f"{name}: expected one of {list(NORMS)}, got {norm!r}")
    return str(norm)


def group_count(channels: int, groups: int = GROUPS) -> int:
    """The most groups ≤ ``groups`` that divide ``channels`` with at least two channels each (1 for
    fewer than four channels)."""
    g = math.gcd(int(channels), int(groups))
    while g > 1 and channels // g < 2:
        g //= 2
    return max(g, 1)


def apply_norm(module: nn.Module, norm: str) -> nn.Module:
    """``module`` with every ``nn.BatchNorm2d`` replaced by ``nn.GroupNorm`` (``norm="group"``; its
    ``weight`` / ``bias`` carried over) or left as it is (``"batch"``).  In place; returns ``module``."""
    if check_norm(norm) == "batch":
        return module
    for name, child in list(module.named_children()):
        if isinstance(child, nn.BatchNorm2d):
            gn = nn.GroupNorm(group_count(child.num_features), child.num_features, eps=child.eps, affine=child.affine)
            if child.affine:
                with torch.no_grad():
                    gn.weight.copy_(child.weight)
                    gn.bias.copy_(child.bias)
            setattr(module, name, gn)
        else:
            apply_norm(child, norm)
    return module


def norm_of(module: nn.Module) -> str:
    """``"group"`` when ``module`` has GroupNorm layers and no BatchNorm, else ``"batch"``."""
    layers = list(module.modules())
    batch = any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in layers)
    return "group" if not batch and any(isinstance(m, nn.GroupNorm) for m in layers) else "batch"
