"""The rows of the reference cards (docs/RESULTS.md): each recall as k of n with its 95 % Wilson
interval, read from the run folders ``hvnet eval`` and ``hvnet demo`` write.

A run folder is read as it is on disk (nothing is imported but json):

==============================  ===================================================================
file                            what a row takes from it
==============================  ===================================================================
``metrics.json``                ``hvnet eval``'s ``{method: {...}}`` (:func:`hvnet.eval.report.metrics_json`):
                                ``add_s_recall``, ``proj2d_recall``, ``deg5_cm5_recall`` over
                                ``num_instances``, ``kp_err_px_mean``, ``crop``
``eval_info.json``              the dataset (``dataset.name``, ``dataset.split``), the checkpoint
                                (``ckpt``: its training run folder is two levels up), ``crop``
``eval_crop_gt/metrics.json``   the demo's ``crop=gt`` evaluation (the oracle-localisation ablation)
``onboard/onboard.json``        the demo's onboard runtime: ``add_recall`` over ``images``
``timings.json``                the demo's seconds per stage
training ``metrics.json``       ``hvnet train``'s summary (``steps``, ``seconds``, ``history[].train.images``)
==============================  ===================================================================

The Wilson score interval (E. B. Wilson, "Probable inference, the law of succession, and statistical
inference", JASA 1927) keeps inside [0, 1] and stays meaningful at k = 0 or k = n, where the normal
approximation's ±z·√(p(1−p)/n) collapses to a point; with the 40–80 frames of these runs that is
the case that matters.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from hvnet.common.tables import MISSING, markdown_table

__all__ = [
    "CARD_HEADER",
    "Z_95",
    "CardRun",
    "card_row",
    "card_table",
    "format_recall",
    "method_header",
    "read_run",
    "recall_count",
    "wilson_interval",
]

#: The two-sided 95 % quantile of the standard normal distribution.
Z_95 = 1.959963984540054

#: The recalls a row shows per method: (metrics.json key, column title).
_RECALLS = (("add_s_recall", "ADD(-S)"), ("proj2d_recall", "2D proj"))

#: The columns of :func:`card_row` before the per-method ones.
CARD_HEADER = ("run", "command", "images seen", "train time", "machine", "split")


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` of a binomial proportion: k successes in n trials.

    k: 0 ≤ k ≤ n (ints); n ≥ 1; z > 0 the normal quantile (:data:`Z_95`: 95 %, two-sided).
    Centre ``(p + z²/2n) / (1 + z²/n)``, half-width ``z/(1 + z²/n) · √(p(1−p)/n + z²/4n²)``
    with p = k/n; the bounds are clipped to [0, 1] against rounding only."""
    if isinstance(k, bool) or not isinstance(k, int) or isinstance(n, bool) or not isinstance(n, int):
        raise ValueError(f"k and n: integers expected, got k={k!r}, n={n!r}")
    if n < 1:
        raise ValueError(f"n: at least 1 trial expected, got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"k: 0 ≤ k ≤ n = {n} expected, got {k}")
    if not (isinstance(z, (int, float)) and math.isfinite(z) and z > 0):
        raise ValueError(f"z: a positive finite quantile expected, got {z!r}")
    p, z2 = k / n, float(z) * float(z)
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def recall_count(recall: float, n: int) -> int:
    """k of a recall measured over n instances (a recall is k/n exactly: failures count as misses).

    Raises ``ValueError`` when ``recall · n`` is not within 1e-6 of an integer (the recall was not
    measured over these n)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: a positive integer expected, got {n!r}")
    if not (isinstance(recall, (int, float)) and 0.0 <= recall <= 1.0):
        raise ValueError(f"recall: a fraction in [0, 1] expected, got {recall!r}")
    k = round(recall * n)
    if abs(recall * n - k) > 1e-6:
        raise ValueError(f"recall {recall!r} is not k/{n} for any integer k")
    return int(k)


def format_recall(k: int, n: int, digits: int = 3) -> str:
    """``"k/n = p [low, high]"``: the recall with its 95 % Wilson interval (:func:`wilson_interval`)."""
    low, high = wilson_interval(k, n)
    return f"{k}/{n} = {k / n:.{digits}f} [{low:.2f}, {high:.2f}]"


@dataclass(frozen=True)
class CardRun:
    """What one run folder holds for a card row (module docstring); None where a file is absent.

    metrics: ``{method: entry}`` of the eval's metrics.json; crop_gt: the same of the ``crop=gt``
    evaluation; onboard: the demo's onboard.json; train: the training run's metrics.json;
    eval_info: eval_info.json; timings: the demo's timings.json."""

    path: Path
    metrics: Mapping
    eval_info: Mapping | None = None
    crop_gt: Mapping | None = None
    onboard: Mapping | None = None
    train: Mapping | None = None
    timings: Mapping | None = None

    @property
    def is_demo(self) -> bool:
        """A ``hvnet demo`` folder (it writes timings.json beside the eval's files)."""
        return self.timings is not None


def _read_json(path: Path) -> Mapping | None:
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: a JSON object expected")
    return data


def _is_train_summary(data: Mapping) -> bool:
    return "history" in data and "steps" in data


def _train_dir(run_dir: Path, eval_info: Mapping | None) -> Path | None:
    """The training run folder of the evaluated checkpoint (``RUN/checkpoints/best.pt`` → ``RUN``)."""
    ckpt = (eval_info or {}).get("ckpt")
    if not ckpt:
        return None
    ckpt = Path(str(ckpt))
    for folder in (ckpt.parent.parent, run_dir / ckpt.parent.parent):
        if (folder / "metrics.json").is_file():
            return folder
    return None


def read_run(run_dir, train_dir=None) -> CardRun:
    """The files of one eval or demo run folder (module docstring).

    train_dir: the training run folder (None: the one of eval_info.json's ``ckpt`` when it exists).
    Raises ``ValueError`` naming the folder when it holds no eval metrics.json (a training run
    folder alone has no recalls to show)."""
    run_dir = Path(run_dir)
    metrics = _read_json(run_dir / "metrics.json")
    if metrics is None:
        raise ValueError(f"run_dir: {run_dir} holds no metrics.json")
    if _is_train_summary(metrics):
        raise ValueError(f"run_dir: {run_dir}/metrics.json is a training summary; give the eval or demo folder")
    eval_info = _read_json(run_dir / "eval_info.json")
    train_dir = Path(train_dir) if train_dir is not None else _train_dir(run_dir, eval_info)
    train = None if train_dir is None else _read_json(train_dir / "metrics.json")
    if train is not None and not _is_train_summary(train):
        raise ValueError(f"train_dir: {train_dir}/metrics.json is not a training summary")
    return CardRun(
        path=run_dir,
        metrics=metrics,
        eval_info=eval_info,
        crop_gt=_read_json(run_dir / "eval_crop_gt" / "metrics.json"),
        onboard=_read_json(run_dir / "onboard" / "onboard.json"),
        train=train,
        timings=_read_json(run_dir / "timings.json"),
    )


def _images_seen(train: Mapping | None) -> str:
    if train is None:
        return MISSING
    images = sum(int((rec.get("train") or {}).get("images", 0)) for rec in train["history"])
    return f"{images:,}".replace(",", " ") + f" ({int(train['steps'])} steps)"


def _minutes(seconds) -> str:
    return MISSING if seconds is None else f"{float(seconds) / 60:.1f} min"


def _train_time(run: CardRun) -> str:
    """Training wall time (the demo adds its whole wall time)."""
    seconds = None if run.train is None else run.train.get("seconds")
    if run.timings is None:
        return _minutes(seconds)
    total = sum(float(v) for v in run.timings.values())
    train = seconds if seconds is not None else run.timings.get("train HVNet")
    return f"{_minutes(train)} (demo {_minutes(total)})"


def _split(run: CardRun) -> str:
    """The evaluated frames: dataset, split, instance count, where the boxes came from."""
    info = run.eval_info or {}
    ds = info.get("dataset") or {}
    first = next(iter(run.metrics.values()), {})
    n = first.get("num_instances", MISSING)
    crop = info.get("crop") or first.get("crop")
    where = {None: "whole frames", "none": "whole frames", "localizer": "whole frames, localiser boxes"}.get(
        crop, f"crop={crop}"
    )
    name = " ".join(str(x) for x in (ds.get("name"), ds.get("split")) if x)
    return f"{name or 'dataset ' + MISSING}, {n} instances, {where}"


def _recall_cell(entry: Mapping | None, key: str) -> str:
    if not entry or entry.get(key) is None or not entry.get("num_instances"):
        return MISSING
    n = int(entry["num_instances"])
    return format_recall(recall_count(float(entry[key]), n), n)


def _kp_cell(entry: Mapping | None) -> str:
    v = None if not entry else entry.get("kp_err_px_mean")
    return MISSING if v is None else f"{float(v):.2f}"


def method_header(methods: Sequence[str], crop_gt: bool = False, onboard: bool = False) -> list[str]:
    """The per-method column titles of :func:`card_row` (after :data:`CARD_HEADER`)."""
    cols = [f"{m} {title}" for m in methods for _, title in _RECALLS] + [f"{m} kp err (px)" for m in methods]
    if crop_gt:
        cols += [f"{m} ADD(-S) crop=gt" for m in methods]
    if onboard:
        cols.append("onboard runtime ADD(-S)")
    return cols


def card_row(
    run: CardRun,
    methods: Sequence[str] = ("hvnet", "pvnet"),
    *,
    name: str | None = None,
    command: str | None = None,
    machine: str | None = None,
    crop_gt: bool = False,
    onboard: bool = False,
) -> list[str]:
    """One card row (cells of :data:`CARD_HEADER` + :func:`method_header`) of a run folder.

    methods: metrics.json's method names to show (one missing → its cells are ``–``); name: the row's
    first cell (None: the folder's name); command / machine: as given (neither is recorded in a run
    folder; None → ``–``); crop_gt / onboard: add the demo's ``crop=gt`` and onboard-runtime columns."""
    cells = [
        name or run.path.name,
        f"`{command}`" if command else MISSING,
        _images_seen(run.train),
        _train_time(run),
        machine or MISSING,
        _split(run),
    ]
    for m in methods:
        cells += [_recall_cell(run.metrics.get(m), key) for key, _ in _RECALLS]
    cells += [_kp_cell(run.metrics.get(m)) for m in methods]
    if crop_gt:
        cells += [_recall_cell((run.crop_gt or {}).get(m), "add_s_recall") for m in methods]
    if onboard:
        ob = run.onboard
        if ob and ob.get("images"):
            n = int(ob["images"])
            cells.append(format_recall(recall_count(float(ob["add_recall"]), n), n))
        else:
            cells.append(MISSING)
    return cells


def card_table(
    runs: Sequence[CardRun],
    methods: Sequence[str] = ("hvnet", "pvnet"),
    *,
    names: Sequence[str | None] | None = None,
    commands: Sequence[str | None] | None = None,
    machine: str | None = None,
) -> str:
    """The Markdown table of :func:`card_row` for several runs (``crop=gt`` and onboard columns when
    any run has them); names / commands: one per run (None: see :func:`card_row`)."""
    if not runs:
        raise ValueError("runs: at least one run folder expected")
    for what, given in (("names", names), ("commands", commands)):
        if given is not None and len(given) != len(runs):
            raise ValueError(f"{what}: one per run expected ({len(runs)}), got {len(given)}")
    crop_gt = any(r.crop_gt is not None for r in runs)
    onboard = any(r.onboard is not None for r in runs)
    rows = [
        card_row(
            r,
            methods,
            name=None if names is None else names[i],
            command=None if commands is None else commands[i],
            machine=machine,
            crop_gt=crop_gt,
            onboard=onboard,
        )
        for i, r in enumerate(runs)
    ]
    return markdown_table([*CARD_HEADER, *method_header(methods, crop_gt, onboard)], rows)
