"""Evaluation: numpy pose metrics (bop_toolkit style, :mod:`hvnet.eval.metrics`) and ``hvnet eval``'s
library (one module a job: ``loop``, ``summary``, ``sequence`` for the HVNet paper's tables,
``report``, ``methods``; docs/ARCHITECTURE.md §2.1).  Importing this package loads nothing else
(the metrics stay torch-free)."""
