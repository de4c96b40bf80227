"""Data, split by job (docs/ARCHITECTURE.md §2.1):

* ``io``: reading (and writing) datasets: the BOP and LINEMOD layouts, meshes, the sample
  record, ``hvnet check-dataset`` and the typed dataset sources;
* ``render``: the renderer (one module per backend), used by reading (missing masks) and synthesis;
* ``synth``: rendering and synthesis: ``hvnet synth``'s scenes, backgrounds, the papers' objects,
  the smoke dataset, PVNet's fusions and the renders and fusions a recipe makes from a real split;
* ``samples``: training samples: augmentation and the zoom-in crops, targets, the torch dataset;
* ``spec``: the ``data:`` block as one typed object (``DataSettings``) and a data spec → its source.

Only ``samples.dataset`` imports torch.
"""
