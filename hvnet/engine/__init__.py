"""Training engine: the plain loop (:mod:`~hvnet.engine.train`), its typed settings
(:mod:`~hvnet.engine.settings`), training datasets from sample sources
(:mod:`~hvnet.engine.data`), distributed setup and TensorBoard panels.  No Hydra config is
read here: ``hvnet train`` is :mod:`hvnet.apps.train`; checkpoints are :mod:`hvnet.checkpoint`."""
