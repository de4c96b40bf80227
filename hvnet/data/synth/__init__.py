"""Rendering and synthesis: scenes of a mesh rendered over backgrounds into a BOP dataset
(``scenes``: :func:`~hvnet.data.synth.scenes.synthesize`, typed by ``config``: ``configs/synth.yaml``
as :class:`~hvnet.data.synth.config.SynthConfig`; ``output``: what ``out_dir`` may hold), the
backgrounds and sensor effects (``backgrounds``), the papers' objects (``objects``), the one tiny
self-made dataset (``smoke``), PVNet's cut-and-paste fusions of real frames (``fusion``) and the
training sources a recipe makes from a real split (``sources``: renders cached in the run folder,
fusions on the fly).

The renderer itself is :mod:`hvnet.data.render` (reading renders missing masks with it too).
numpy + OpenCV (no torch).
"""
