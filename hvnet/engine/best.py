"""Which validation is the best so far: the monitored metric (``trainer.monitor``) and its tie-break.

:func:`candidate` reads the monitored value of one validation; :func:`is_better` compares it with the
best so far.  Re-exported by :mod:`hvnet.engine.train` (``is_better``).
"""

from __future__ import annotations

import math

from hvnet.engine.settings import TrainerSettings

__all__ = ["candidate", "is_better"]


def is_better(candidate: dict, best: dict, mode: str = "max", tiebreak_mode: str = "min") -> bool:
    """Whether ``candidate`` ({"value", "tiebreak"}) beats ``best`` (empty: anything does).

    An equal monitored value is decided by the tie-break metric (``trainer.monitor_tiebreak``,
    e.g. the validation keypoint error): early in a CPU run every epoch's ADD recall is 0,
    and keeping the first epoch on that tie would make ``best.pt`` the least-trained model.
    """
    if best.get("value") is None:
        return True
    value, old = float(candidate["value"]), float(best["value"])
    if value != old:
        return value > old if mode == "max" else value < old
    a, b = candidate.get("tiebreak"), best.get("tiebreak")
    if a is None or not math.isfinite(a):
        return False
    if b is None or not math.isfinite(b):
        return True
    return a < b if tiebreak_mode == "min" else a > b


def candidate(trainer: TrainerSettings, val_metrics: dict, epoch: int) -> dict | None:
    """The monitored value of this validation ({"metric", "value", "epoch", "tiebreak"}), None if absent
    or undefined.  A tie-break that is undefined is None, its reason in ``"nulls"``."""
    key = trainer.monitor.removeprefix("val/")
    if val_metrics.get(key) is None or not math.isfinite(float(val_metrics[key])):
        return None
    tb_key = str(trainer.monitor_tiebreak or "").removeprefix("val/")
    tb_value = val_metrics.get(tb_key) if tb_key else None
    tb_value = None if tb_value is None or not math.isfinite(float(tb_value)) else float(tb_value)
    out = {"metric": trainer.monitor, "value": float(val_metrics[key]), "epoch": epoch, "tiebreak": tb_value}
    if tb_value is None and tb_key:
        why = (val_metrics.get("nulls") or {}).get(tb_key, "not reported")
        out["nulls"] = {"tiebreak": f"{trainer.monitor_tiebreak} of epoch {epoch} is undefined: {why}"}
    elif not tb_key:
        out["nulls"] = {"tiebreak": "trainer.monitor_tiebreak is null (an equal monitored value keeps the earlier)"}
    return out
