"""Evaluation: numpy pose metrics (bop_toolkit style, :mod:`hvnet.eval.metrics`) and ``hvnet eval``'s
library (:mod:`hvnet.eval.evaluator` re-exports it: the loop, summaries, the HVNet paper's
sequence tables, reports).  Importing this package loads nothing else (the metrics stay torch-free)."""
