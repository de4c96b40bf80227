"""Training samples: what a network learns from, made from any sample source.

``augment`` (geometry-consistent augmentation: K, R, t follow the pixels; the zoom-in crops,
:class:`~hvnet.data.samples.augment.ZoomConfig`), ``targets`` (vector fields, heatmaps) and
``dataset`` (the torch :class:`~hvnet.data.samples.dataset.KeypointDataset`).  Only ``dataset``
imports torch.
"""
