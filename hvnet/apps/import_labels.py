"""``hvnet import-labels``: the Hydra adapter of :func:`hvnet.data.labels.import_labels`.

The composed ``configs/import_labels.yaml`` becomes an
:class:`~hvnet.data.labels.ImportLabelsConfig` (unknown or missing keys are errors naming them);
``camera`` is read by ``hvnet infer``'s reader (:func:`hvnet.runtime.cli.read_camera`) into ``K``
and the library gets ``K`` and the distortion coefficients (none for this reader).
"""

from __future__ import annotations

from omegaconf import OmegaConf

from hvnet.data.labels import ImportLabelsConfig, import_labels
from hvnet.runtime.cli import read_camera

__all__ = ["run_import_labels"]


def run_import_labels(cfg) -> dict:
    """`hvnet import-labels` entry point (Hydra): import the labels ``cfg`` names; returns the summary."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    camera = plain.pop("camera")
    config = ImportLabelsConfig.from_mapping(plain)
    if not camera:
        raise ValueError("camera: required: camera=FILE.json (fx, fy, cx, cy | K | cam_K) of the photos")
    return import_labels(config, read_camera(camera), dist=None)
