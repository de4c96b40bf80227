"""Data: meshes and models_info I/O (later: BOP/LINEMOD readers, renderer, synthesis)."""
