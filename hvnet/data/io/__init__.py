"""Reading (and writing) datasets: the BOP layout (``bop``: the facade of ``bop_reader``,
``bop_gt_info`` and ``bop_writer``), the LINEMOD / PVNet layout (``linemod``), meshes and
``models_info.json`` (``mesh``), the sample record every source yields (``records``),
``hvnet check-dataset`` (``check``) and dataset sources as typed functions (``sources``).

numpy + OpenCV (no torch).  Missing masks are rendered with :mod:`hvnet.data.render`.
"""
