"""Training engine: the plain loop (:mod:`~hvnet.engine.train`), its typed settings
(:mod:`~hvnet.engine.settings`), training datasets from sample sources and the skip
bookkeeping (:mod:`~hvnet.engine.data`), the run folder — orphaned temp files, resume
checks, strict metrics.json — (:mod:`~hvnet.engine.rundir`), device / thread / seed / AMP
setup (:mod:`~hvnet.engine.device`), validation scoring (:mod:`~hvnet.engine.scoring`), the
best-checkpoint comparison (:mod:`~hvnet.engine.best`), distributed setup and TensorBoard panels.
No Hydra config is read here: ``hvnet train`` is
:mod:`hvnet.apps.train`; checkpoints are :mod:`hvnet.checkpoint`."""
