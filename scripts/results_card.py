#!/usr/bin/env python
"""Reference-card rows (docs/RESULTS.md) from run folders: every recall as k of n with its 95 % Wilson
interval, beside the images seen, the training time, the machine and the evaluated split
(:mod:`hvnet.eval.card` says which file gives what).

A RUN_DIR is an ``hvnet eval`` output folder (its checkpoint's training run folder, two levels above
``ckpt`` in eval_info.json, gives images seen and time) or an ``hvnet demo`` out_dir (its
``train_hvnet/``, ``eval_crop_gt/``, ``onboard/`` and ``timings.json`` too).  The command is the
folder's ``.hydra/overrides.yaml`` when Hydra wrote one there, else ``--command``; the machine is
``--machine`` (a run folder does not record it: write lscpu's model name and family).

    python scripts/results_card.py runs/lmo_eval --machine "AMD EPYC (family 26 model 2, Zen 5), 2 cores"
    python scripts/results_card.py DEMO_DIR --command "hvnet demo out_dir=DEMO_DIR" --methods hvnet pvnet
    python scripts/results_card.py runs/drl_a runs/drl_b --names "real + fusions" "+ renders"
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from hvnet.eval.card import card_table, read_run


def _hydra_command(run_dir: Path, demo: bool) -> str | None:
    """``hvnet eval|demo`` + the overrides Hydra recorded in the folder, or None."""
    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return None
    overrides = yaml.safe_load(path.read_text()) or []
    return " ".join(["hvnet", "demo" if demo else "eval", *(str(o) for o in overrides)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    ap.add_argument("--methods", nargs="+", default=["hvnet", "pvnet"], help="metrics.json methods to show")
    ap.add_argument("--machine", default=None, help="lscpu's model name and family (not in the run folders)")
    ap.add_argument("--command", nargs="+", default=None, help="one per RUN_DIR where .hydra/ does not say it")
    ap.add_argument("--names", nargs="+", default=None, help="the rows' first cells (default: the folders' names)")
    ap.add_argument("--train-dir", type=Path, default=None, help="the training run folder (a single RUN_DIR only)")
    args = ap.parse_args(argv)
    if args.train_dir is not None and len(args.run_dirs) != 1:
        ap.error("--train-dir goes with a single RUN_DIR")
    for what in ("command", "names"):
        given = getattr(args, what)
        if given is not None and len(given) != len(args.run_dirs):
            ap.error(f"--{what}: one per RUN_DIR ({len(args.run_dirs)}), got {len(given)}")
    runs = [read_run(d, args.train_dir) for d in args.run_dirs]
    commands = [
        (args.command[i] if args.command else None) or _hydra_command(r.path, r.is_demo) for i, r in enumerate(runs)
    ]
    print(card_table(runs, args.methods, names=args.names, commands=commands, machine=args.machine))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
