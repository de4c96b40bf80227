"""``hvnet import-labels``: the Hydra adapter of :func:`hvnet.data.labels.import_labels`.

The composed ``configs/import_labels.yaml`` becomes an
:class:`~hvnet.data.labels.ImportLabelsConfig` (unknown or missing keys are errors naming them);
``camera`` is read by ``hvnet infer``'s reader (:func:`hvnet.runtime.cli.read_camera`: JSON, OpenCV
FileStorage YAML/XML or ROS ``camera_info`` YAML) into a camera with lens distortion, and the library gets
its ``K`` and distortion coefficients (the photos and clicks are undistorted before PnP; the dataset
written is pinhole).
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
        raise ValueError("camera: required: camera=FILE (JSON, OpenCV YAML/XML or ROS camera_info YAML) of the photos")
    cam = read_camera(camera)
    return import_labels(config, cam.K, dist=cam.dist if cam.has_distortion else None)
