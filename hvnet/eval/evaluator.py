"""`hvnet eval`'s library API in one import: HVNet (Hough voting) against the PVNet baseline (RANSAC voting).

The work lives in modules with one job each (docs/ARCHITECTURE.md §2); this module
re-exports their public names so ``from hvnet.eval.evaluator import evaluate_models, …``
keeps working:

* :mod:`hvnet.eval.records`: :data:`ORACLE`, :class:`PoseRecord`, :class:`EvalResult`;
* :mod:`hvnet.eval.loop`: :func:`evaluate_models` (the protocol, per instance and method);
* :mod:`hvnet.eval.crops`: what a zoom-in model's pass 2 sees (:data:`CROP_MODES`: the
  localiser's box, the ground truth's — the oracle-localisation ablation —, whole frames;
  :data:`CROP_LABELS`, how the reports name them);
* :mod:`hvnet.eval.summary`: :func:`summarize` (recalls, errors, runtime);
* :mod:`hvnet.eval.sequence`: the HVNet paper's (Information 2022) Tables 1–2:
  :data:`PAPER_TABLE1`, :data:`PAPER_TABLE2`, :func:`find_sequence`, :func:`sequence_tables`;
* :mod:`hvnet.eval.methods`: :func:`load_eval_models` (checkpoints, exported files, the oracle);
* :mod:`hvnet.eval.metric_objects`: :func:`metric_object` (the model points and diameters the
  metrics use: bop_toolkit's ``models_eval/`` when present; clean-pvnet's LINEMOD diameters on request);
* :mod:`hvnet.eval.report` / :mod:`hvnet.eval.plots`: the run directory's files;
* the PnP vocabulary is the one of :mod:`hvnet.pose` (:data:`PNP_VARIANTS`,
  :data:`COVARIANCE_FLOOR_PX2`), shared with the onboard runtime.

The Hydra entry ``hvnet eval`` is :func:`hvnet.apps.eval.run_eval`; the smoke dataset
:func:`hvnet.data.synth.smoke.make_smoke_dataset`.
"""

from __future__ import annotations

from hvnet.eval.crops import CROP_LABELS, CROP_MODES
from hvnet.eval.loop import DEFAULT_PNP, evaluate_models
from hvnet.eval.methods import EvalMethods, load_eval_models
from hvnet.eval.metric_objects import MetricModel, metric_object
from hvnet.eval.records import ORACLE, EvalResult, PoseRecord
from hvnet.eval.sequence import PAPER_TABLE1, PAPER_TABLE2, find_sequence, sequence_tables
from hvnet.eval.summary import summarize
from hvnet.pose import COVARIANCE_FLOOR_PX2, PNP_VARIANTS

__all__ = [
    "ORACLE",
    "PNP_VARIANTS",
    "DEFAULT_PNP",
    "COVARIANCE_FLOOR_PX2",
    "CROP_MODES",
    "CROP_LABELS",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PoseRecord",
    "EvalResult",
    "EvalMethods",
    "evaluate_models",
    "summarize",
    "find_sequence",
    "sequence_tables",
    "load_eval_models",
    "MetricModel",
    "metric_object",
]
