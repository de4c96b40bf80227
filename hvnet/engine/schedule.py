"""A learning-rate schedule that ends with the run, whichever ends it: the epochs or the time budget.

``torch.optim.lr_scheduler.CosineAnnealingLR`` with ``T_max = trainer.epochs`` anneals over the
epochs; a run that ``trainer.time_budget_min`` stops early never reaches the low learning rates
where a keypoint network gains its last pixels (the demo stopped in epoch 17 of 30 at 40 % of
its initial rate).  :class:`BudgetCosine` anneals over the run's *progress* instead,

    p = max(steps done / (epochs × steps per epoch), time spent / time budget)   (clipped to [0, 1])

so the rate reaches ``eta_min`` at the end of whichever budget runs out first:

    lr(p) = eta_min + (base − eta_min) · (1 + cos(π p)) / 2,

after an optional linear warm-up over the first ``warmup`` of the progress (from ``base / 10``).
The loop (:mod:`hvnet.engine.train`) calls :meth:`BudgetCosine.set_progress` after every optimiser
step with the value of :class:`RunClock`; the per-epoch ``step()`` only recomputes the rate at
the current progress.  ``state_dict`` keeps the progress: a resumed run goes on from there and
spends the rest of the schedule over its own time budget (the budget is per invocation).  Under
DDP the ranks' clocks differ, so only the step count drives the progress there (every rank then
steps with the same rate).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

__all__ = ["BudgetCosine", "RunClock", "budget_cosine_factor"]


def _fraction(value, name: str, upper_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number in [0, 1), got {value!r}")
    if not (0.0 <= float(value) < 1.0 if upper_open else 0.0 <= float(value) <= 1.0):
        raise ValueError(f"{name}: expected a number in [0, {'1)' if upper_open else '1]'}, got {value!r}")
    return float(value)


def budget_cosine_factor(progress: float, warmup: float = 0.0) -> float:
    """The cosine's factor in [0, 1] at ``progress`` (1 at the start of the anneal, 0 at its end);
    during the warm-up (``progress < warmup``) a linear ramp from 0.1 to 1."""
    p = min(max(float(progress), 0.0), 1.0)
    if warmup > 0.0 and p < warmup:
        return 0.1 + 0.9 * p / warmup
    q = (p - warmup) / (1.0 - warmup) if warmup > 0.0 else p
    return 0.5 * (1.0 + math.cos(math.pi * q))


class BudgetCosine(torch.optim.lr_scheduler.LRScheduler):
    """Cosine annealing over the run's progress in [0, 1] (:func:`budget_cosine_factor`).

    ``eta_min``: the last rate (the same for every parameter group); ``warmup``: the fraction of the
    progress spent ramping up linearly (0: none)."""

    def __init__(self, optimizer: torch.optim.Optimizer, eta_min: float = 1.0e-6, warmup: float = 0.0):
        if isinstance(eta_min, bool) or not isinstance(eta_min, (int, float)) or not eta_min >= 0.0:
            raise ValueError(f"eta_min: expected a number >= 0, got {eta_min!r}")
        self.eta_min = float(eta_min)
        self.warmup = _fraction(warmup, "warmup", upper_open=True)
        self.progress = 0.0
        super().__init__(optimizer)

    def _rates(self) -> list[float]:
        f = budget_cosine_factor(self.progress, self.warmup)
        return [self.eta_min + (base - self.eta_min) * f for base in self.base_lrs]

    def get_lr(self) -> list[float]:
        return self._rates()

    def set_progress(self, progress: float) -> None:
        """Move to ``progress`` (clipped to [0, 1]; never backwards) and set every group's rate."""
        self.progress = max(self.progress, min(max(float(progress), 0.0), 1.0))
        for group, lr in zip(self.optimizer.param_groups, self._rates(), strict=True):
            group["lr"] = lr
        self._last_lr = [group["lr"] for group in self.optimizer.param_groups]


@dataclass
class RunClock:
    """The run's progress for :class:`BudgetCosine`: ``max(step / total_steps, time share)``.

    ``start``: the ``time.perf_counter()`` of this invocation's start; ``budget_s``: its time budget
    (None: steps only); ``start_progress``: the progress a resumed schedule had (the time share then
    covers the rest: ``p0 + (1 − p0) · elapsed / budget``); ``total_steps``: epochs × steps per epoch."""

    total_steps: int
    start: float
    budget_s: float | None = None
    start_progress: float = 0.0

    def __call__(self, global_step: int, now: float | None = None) -> float:
        p_steps = global_step / max(int(self.total_steps), 1)
        p_time = 0.0
        if self.budget_s is not None and self.budget_s > 0:
            elapsed = (time.perf_counter() if now is None else now) - self.start
            p_time = self.start_progress + (1.0 - self.start_progress) * elapsed / self.budget_s
        return min(max(p_steps, p_time, 0.0), 1.0)
