"""The ``data`` config (``configs/data/*.yaml``) → the typed data settings → training datasets.

The adapter only: :func:`data_settings` is :meth:`hvnet.data.spec.DataSettings.from_mapping`
of the config node (every key checked before any file is read or rendered), and
:func:`build_training_data` turns the settings into the run's sources
(:func:`hvnet.data.spec.training_sources`: validation disjoint from training by image id, the
``data.extra`` sources) and those into the torch datasets
(:func:`hvnet.engine.data.training_datasets`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from torch.utils.data import Dataset

from hvnet.data.samples.augment import ZoomConfig
from hvnet.data.spec import DataSettings, training_sources
from hvnet.engine.data import training_datasets
from hvnet.pose import ObjectInfo

__all__ = ["TrainingData", "build_training_data", "data_settings"]

log = logging.getLogger(__name__)


def data_settings(cfg_data) -> DataSettings:
    """``cfg.data`` → :class:`~hvnet.data.spec.DataSettings` (``ValueError`` naming the key, e.g.
    ``data.batch_size``)."""
    return DataSettings.from_mapping(cfg_data, "data")


@dataclass(frozen=True)
class TrainingData:
    """What :func:`build_training_data` returns.

    train / val: the datasets.  obj: the trained object (keypoints, diameter, symmetry,
    model points).  camera_K: (3, 3) the training source's camera (None if it has none);
    camera_size: (H, W) px of the frames that camera belongs to (None likewise).
    split: the image ids used for training and validation (``split.json`` of the run).
    zoom: the zoom-in crops (``data.zoom``) when enabled, else None; ``input_size`` is then
    ``zoom.output_size``."""

    train: Dataset
    val: Dataset
    obj: ObjectInfo
    camera_K: np.ndarray | None
    camera_size: tuple[int, int] | None
    split: dict
    zoom: ZoomConfig | None = None


def build_training_data(cfg_data, seed: int, dense_targets: bool = False, localizer_size=None) -> TrainingData:
    """The training and validation datasets and the object from the ``data`` config (module docstring).

    localizer_size: (h, w) of the model's localiser (its whole-frame targets are added), or None.
    The training set concatenates the primary source (minus held-out images) and ``data.extra``.
    seed: the augmentation seed (the run's ``seed``)."""
    s = data_settings(cfg_data)
    src = training_sources(s)
    zoom = s.zoom if s.zoom.enabled else None
    train_ds, val_ds = training_datasets(
        [src.train, *src.extra],
        src.val,
        src.obj.keypoints_3d,
        input_size=zoom.output_size if zoom is not None else s.input_size,
        zoom=zoom,
        localizer_size=localizer_size,
        sigma_px=s.sigma_px,
        seed=seed,
        on_error=s.on_error,
        augment=s.augment,
        max_val_images=s.val.max_images,
        dense_targets=dense_targets,
        symmetries=src.obj.symmetries if s.symmetry_targets == "canonical" else None,
    )
    split = {
        "train_images": [list(k) for k in src.train_keys],
        "val_images": [list(k) for k in src.val_keys],
        "test_images": [list(k) for k in src.test_keys],
        "extra_train_sources": list(src.extra_entries),
        "train_samples": len(train_ds),
        "val_samples": len(val_ds),
    }
    log.info(
        "data: %d training samples (%d images + %d extra sources), %d validation samples (%d images)",
        len(train_ds),
        len(src.train_keys),
        len(src.extra_entries),
        len(val_ds),
        len(src.val_keys),
    )
    return TrainingData(train_ds, val_ds, src.obj, src.camera_K, src.camera_size, split, zoom)
