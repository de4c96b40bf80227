"""Data: meshes and models_info (``mesh``), the papers' objects (``objects``), BOP and
LINEMOD readers + BOP writer (``bop``, the facade of ``bop_reader``, ``bop_gt_info`` and
``bop_writer``; ``linemod``), ``check`` (check-dataset), the renderer (the ``render``
package: one module per backend), scene synthesis (``synth`` with its typed
``synth_config``, ``synth_output`` (what ``out_dir`` may hold: new, replace, append),
``backgrounds``), the smoke dataset (``smoke``), dataset sources
(``sources``), training targets (``targets``), augmentation (``augment``) and the torch
dataset (``dataset``).

Only ``dataset`` imports torch.
"""
