"""An exponential moving average of a model's weights (``trainer.ema_decay``).

After every optimiser step the average moves towards the trained weights,
``θ̄ ← d_t θ̄ + (1 − d_t) θ``, with ``d_t = min(decay, (1 + t) / (10 + t))`` at the ``t``-th update:
the ramp lets the average follow a network trained from random initialisation instead of
remembering its first steps (the schedule of Tan and Le's EfficientNet training and of the YOLO
family).  Floating-point buffers (BatchNorm's running statistics) are averaged the same way; integer
buffers (``num_batches_tracked``) are copied.  The average is what validation scores, what
``best.pt`` / ``last.pt`` carry as their ``state_dict`` (so export, eval and the runtime use it
unchanged); the trained weights travel beside it for a resume.
"""

from __future__ import annotations

import copy
import math

import torch

__all__ = ["WeightEma", "check_ema_decay", "ema_decay_at"]


def check_ema_decay(decay, name: str = "trainer.ema_decay") -> float | None:
    """``decay`` as a float in (0, 1), or None (no average); a ValueError naming ``name`` otherwise."""
    if decay is None:
        return None
    if isinstance(decay, bool) or not isinstance(decay, (int, float)) or not math.isfinite(decay):
        raise ValueError(f"{name}: expected a number in (0, 1) or null, got {decay!r}")
    if not 0.0 < float(decay) < 1.0:
        raise ValueError(f"{name}: expected a number in (0, 1) (e.g. 0.999) or null, got {decay!r}")
    return float(decay)


def ema_decay_at(decay: float, updates: int) -> float:
    """The decay of the ``updates``-th update (0-based): ``min(decay, (1 + t) / (10 + t))``."""
    return min(float(decay), (1.0 + updates) / (10.0 + updates))


class WeightEma:
    """The averaged copy of ``model`` (:attr:`module`, in eval mode, no gradients)."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = check_ema_decay(decay)
        if self.decay is None:
            raise ValueError("decay: a WeightEma needs a decay in (0, 1)")
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """One step of the average towards ``model``'s current weights and buffers."""
        d = ema_decay_at(self.decay, self.updates)
        src = model.state_dict()
        for k, v in self.module.state_dict().items():
            s = src[k].detach()
            if v.dtype.is_floating_point:
                v.lerp_(s.to(v.dtype), 1.0 - d)
            else:
                v.copy_(s)
        self.updates += 1

    def state(self) -> dict:
        """What a checkpoint keeps to continue the average (besides the averaged weights)."""
        return {"decay": self.decay, "updates": int(self.updates)}

    def load(self, state_dict: dict, state: dict | None) -> None:
        """The averaged weights and the update count of a checkpoint (a resume)."""
        self.module.load_state_dict(state_dict)
        self.updates = int((state or {}).get("updates", 0))
