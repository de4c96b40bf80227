"""Onboard cost of the precision levers (numbers: docs/BENCHMARKS.md, "Precision levers: onboard cost").

Exported zoom-in files (e.g. a BatchNorm and a GroupNorm model, or one model exported with other Hough voting
settings) × test-time recentre passes (``recentre_passes``) × PnP variants (``pnp``: None, the file's own) ×
onnxruntime's thread spinning (``spinning``), through :meth:`hvnet.runtime.PoseEstimator.estimate` on whole frames
(localiser → crop → keypoints → PnP), onnxruntime on CPU threads.  Every configuration runs on the same frames in
rounds (each configuration all the frames in turn; the first round is warm-up), so a busy machine slows them
alike: compare the ratios of one run.  Not frame by frame: a spinning session's threads busy-wait after each call
and would slow whichever configuration runs next.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from pathlib import Path

from hvnet.common.checks import check_int
from hvnet.common.tables import markdown_table
from hvnet.runtime import PoseEstimator

__all__ = ["bench_levers", "format_levers_report"]


def bench_levers(
    files: Sequence,
    frames: Sequence,
    recentre: Sequence[int] = (0, 1),
    rounds: int = 3,
    threads: int | None = 2,
    progress=None,
    pnp: Sequence[str | None] = (None,),
    spinning: Sequence[bool] = (False,),
) -> dict:
    """``{"rows": [{file, recentre_passes, pnp, spinning, ms_median, fps, relative}], "frames", "rounds"}``.

    files: exported ``.onnx`` paths; frames: ``(image_rgb, K)`` pairs; recentre: the ``recentre_passes``
    values; rounds ≥ 2 (the first is not timed); progress: a wrapper for the rounds' iterable (e.g. tqdm);
    pnp: PnP variant names of :data:`hvnet.pose.PNP_VARIANTS` (None: the file's own, its metadata ``pnp``);
    a row's ``pnp`` is the variant that ran; spinning: :class:`~hvnet.runtime.PoseEstimator`'s ``spinning`` values."""
    rounds = check_int(rounds, "rounds", 2)
    if not files or not frames or not pnp or not spinning:
        raise ValueError(
            "files, frames, pnp, spinning: need at least one exported file, one frame, one PnP variant and one "
            "spinning value"
        )
    configs = [(Path(f), int(rc), v, bool(sp)) for f in files for rc in recentre for v in pnp for sp in spinning]
    ests = {
        c: PoseEstimator(str(c[0]), threads=threads, recentre_passes=c[1], pnp=c[2], spinning=c[3]) for c in configs
    }
    times: dict = {c: [] for c in configs}
    it = range(rounds) if progress is None else progress(range(rounds))
    for r in it:
        for c in configs:
            for img, K in frames:
                t0 = time.perf_counter()
                ests[c].estimate(img, K)
                if r > 0:
                    times[c].append(1e3 * (time.perf_counter() - t0))
    base = statistics.median(times[configs[0]])
    rows = []
    for c in configs:
        ms = statistics.median(times[c])
        used = c[2] if c[2] is not None else ests[c].info.pnp
        rows.append(
            {
                "file": c[0].name,
                "recentre_passes": c[1],
                "pnp": used,
                "spinning": c[3],
                "ms_median": ms,
                "fps": 1e3 / ms,
                "relative": base / ms,
            }
        )
    return {"rows": rows, "frames": len(frames), "rounds": rounds}


def format_levers_report(res: dict) -> str:
    """The Markdown table of :func:`bench_levers`'s result."""
    head = ["file", "recentre passes", "PnP", "spinning", "ms / frame (median)", "frames/s"]
    head.append("frames/s vs the first row")
    body = [
        [
            r["file"],
            str(r["recentre_passes"]),
            r["pnp"],
            "on" if r["spinning"] else "off",
            f"{r['ms_median']:.1f}",
            f"{r['fps']:.1f}",
            f"{r['relative']:.2f}×",
        ]
        for r in res["rows"]
    ]
    return markdown_table(head, body)
