"""`hvnet beacon` (Hydra, ``configs/beacon.yaml``): the L–V paper's experiments (Sensors 2021), aggregated and written.

The composed config becomes a typed :class:`~hvnet.baselines.lv.config.BeaconConfig`
(missing keys, unknown tables and invalid values are errors naming them); the jobs run in
:func:`~hvnet.baselines.lv.experiments.beacon_experiments`; :mod:`hvnet.baselines.lv.report`
aggregates them, prints the tables beside the paper's numbers and writes ``results.json``,
``tables.md`` and the plots (``beacon_*.png``) into ``out_dir``.  ``detector=localizer
detector_ckpt=CKPT`` finds the plug with a trained localiser instead of the mask's box
(:mod:`hvnet.baselines.lv.detector`).
"""

from __future__ import annotations

import time
from pathlib import Path

from hvnet.baselines.lv import report
from hvnet.baselines.lv.config import BeaconConfig
from hvnet.baselines.lv.experiments import beacon_experiments

__all__ = ["run_beacon"]


def run_beacon(cfg) -> dict:
    """`hvnet beacon` entry point: run, aggregate, print the tables beside the paper's, write
    ``results.json``, ``tables.md`` and plots; returns the summary."""
    c = BeaconConfig.from_mapping(cfg)
    out_dir = Path(c.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    raw = beacon_experiments(c)
    wall = time.perf_counter() - t0
    summary = report.summarize(raw, c)
    summary["wall_s"] = wall
    summary["machine"] = report.machine()
    tables = report.markdown(summary)
    print(tables)
    print(f"hvnet beacon: {len(raw)} jobs in {wall:.1f} s ({c.workers} workers, detector {c.detector}) → {out_dir}")
    report.write(summary, tables, raw, out_dir, plots=c.plots)
    return summary
