"""Data: meshes and models_info (``mesh``), the seed objects (``objects``), BOP and
LINEMOD readers + BOP writer (``bop``, ``linemod``), ``check`` (check-dataset),
the renderer (``render``), scene synthesis (``synth``, ``backgrounds``), training
targets (``targets``), augmentation (``augment``) and the torch dataset (``dataset``).

Only ``dataset`` imports torch.
"""
