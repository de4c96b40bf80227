"""Training datasets from sample sources: keypoint crops, the validation subset, epoch and skip bookkeeping.

:func:`training_datasets` turns sample sources (:mod:`hvnet.data.sources`) into the
training :class:`~hvnet.data.dataset.KeypointDataset` (several sources concatenated,
all with one keypoint set) and the validation one (unaugmented, at most
``max_val_images`` evenly spaced samples).  The config → sources step, including the
hold-out that keeps validation disjoint from training by image id, is
:func:`hvnet.apps.data.build_training_data`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from torch.utils.data import ConcatDataset, Dataset, Subset

from hvnet.common.checks import check_int
from hvnet.common.io import atomic_write
from hvnet.data.augment import AugmentConfig
from hvnet.data.dataset import KeypointDataset

__all__ = ["evenly_spaced", "set_epoch", "skipped", "training_datasets", "write_split"]


def evenly_spaced(ds: Dataset, n: int) -> Dataset:
    """``ds`` itself when it has at most ``n`` samples, else a :class:`Subset` of ``n`` evenly spaced ones."""
    n = check_int(n, "max_val_images", 1)
    if len(ds) <= n:
        return ds
    step = len(ds) / n
    return Subset(ds, [int(i * step) for i in range(n)])


def training_datasets(train_sources: Sequence, val_source, keypoints_3d, *, input_size: tuple[int, int],
                      sigma_px: float, seed: int, on_error: str, augment: AugmentConfig | None,
                      max_val_images: int | None, dense_targets: bool = False) -> tuple[Dataset, Dataset]:
    """``(train_ds, val_ds)``: augmented crops of every training source, unaugmented validation crops.

    keypoints_3d: (K, 3) mm, the one keypoint set of every source.  input_size: (H, W) crop px.
    sigma_px: heatmap σ.  on_error: ``skip`` | ``raise`` for a bad sample.  max_val_images:
    at most this many evenly spaced validation samples (None: all).  dense_targets: build the
    vector field and heatmaps per sample (False: the loop builds them per batch on its device)."""
    if not train_sources:
        raise ValueError("train_sources: at least one training source is required")
    common = dict(keypoints_3d=keypoints_3d, input_size=tuple(int(s) for s in input_size), sigma_px=float(sigma_px),
                  seed=check_int(seed, "seed"), on_error=str(on_error), dense_targets=bool(dense_targets))
    parts = [KeypointDataset(src, augment=augment, train=True, **common) for src in train_sources]
    train_ds = parts[0] if len(parts) == 1 else ConcatDataset(parts)
    val_ds = KeypointDataset(val_source, augment=None, train=False, **common)
    if max_val_images is not None:
        val_ds = evenly_spaced(val_ds, max_val_images)
    return train_ds, val_ds


def set_epoch(ds, epoch: int) -> None:
    """``set_epoch`` on a KeypointDataset, a ConcatDataset of them, or a Subset."""
    if hasattr(ds, "set_epoch"):
        ds.set_epoch(epoch)
    for sub in getattr(ds, "datasets", []):
        set_epoch(sub, epoch)
    if hasattr(ds, "dataset"):
        set_epoch(ds.dataset, epoch)


def skipped(ds) -> int:
    """Samples skipped as bad so far (this process)."""
    n = getattr(ds, "skipped", 0)
    n += sum(skipped(s) for s in getattr(ds, "datasets", []))
    if hasattr(ds, "dataset"):
        n += skipped(ds.dataset)
    return n


def write_split(path, split_info) -> None:
    """The image ids of training and validation (``split.json`` of a run)."""
    atomic_write(path, lambda f: f.write(json.dumps(split_info, indent=1)), binary=False)
