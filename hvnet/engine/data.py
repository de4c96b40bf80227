"""Training datasets from sample sources: keypoint crops, the validation subset, epoch and skip bookkeeping.

:func:`training_datasets` turns sample sources (:mod:`hvnet.data.io.sources`) into the
training :class:`~hvnet.data.samples.dataset.KeypointDataset` (several sources concatenated,
all with one keypoint set) and the validation one (unaugmented, at most
``max_val_images`` evenly spaced samples).  The config → sources step, including the
hold-out that keeps validation disjoint from training by image id, is
:func:`hvnet.data.spec.training_sources`.

Bad samples (``on_error=skip``) are treated differently on the two sides, and counted on
both in the batches themselves (so the count is exact with any ``num_workers``; the
dataset's own ``skipped`` counter lives in whichever worker process loaded the item):

* training (:class:`CountingSkips`): the dataset replaces a bad sample by the next one
  that loads (the batch keeps its size); each item carries ``skipped``, how many bad
  samples were passed over to find it;
* validation (:class:`ValidationSamples` + :func:`collate_validation`): every sample is
  scored at most once — a bad one is left out of its batch and counted in the batch's
  ``skipped``, never replaced by another (a substitute would be scored twice and bias
  the metrics, and so ``best.pt``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence

import torch
from torch.utils.data import ConcatDataset, Dataset, Subset, default_collate

from hvnet.common.checks import check_int
from hvnet.common.io import atomic_write
from hvnet.data.samples.augment import AugmentConfig
from hvnet.data.samples.dataset import KeypointDataset, SampleError

__all__ = [
    "SKIP_REASON",
    "CountingSkips",
    "ValidationSamples",
    "batch_skipped",
    "collate_validation",
    "evenly_spaced",
    "set_epoch",
    "skipped",
    "training_datasets",
    "write_split",
]

log = logging.getLogger(__name__)
#: The key of a validation item that failed to load (its value: the reason, naming the sample).
SKIP_REASON = "skip_reason"


def evenly_spaced(ds: Dataset, n: int) -> Dataset:
    """``ds`` itself when it has at most ``n`` samples, else a :class:`Subset` of ``n`` evenly spaced ones."""
    n = check_int(n, "max_val_images", 1)
    if len(ds) <= n:
        return ds
    step = len(ds) / n
    return Subset(ds, [int(i * step) for i in range(n)])


class CountingSkips(Dataset):
    """A training dataset whose items say how many bad samples were skipped to find them.

    ``cs[i]`` is ``dataset[i]`` plus ``"skipped"`` (int64 scalar): the growth of
    :func:`skipped` over that one ``__getitem__`` in the process that ran it, i.e. the bad
    samples ``on_error=skip`` passed over before the one returned.  Summed over a batch
    (:func:`batch_skipped`) the count is exact with any number of DataLoader workers."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict:
        before = skipped(self.dataset)
        item = self.dataset[index]
        return item | {"skipped": torch.tensor(skipped(self.dataset) - before, dtype=torch.int64)}


def _loadable(ds: Dataset) -> tuple[Dataset, list[int] | None]:
    """``(dataset with load(), its indices)`` of a KeypointDataset or a Subset of one; else ``(ds, None)``."""
    if isinstance(ds, Subset) and hasattr(ds.dataset, "load"):
        return ds.dataset, [int(i) for i in ds.indices]
    if hasattr(ds, "load"):
        return ds, list(range(len(ds)))
    return ds, None


class ValidationSamples(Dataset):
    """Validation items, each sample at most once: a bad sample is skipped, never replaced.

    ds: a :class:`~hvnet.data.samples.dataset.KeypointDataset` or a :class:`Subset` of one (what
    :func:`training_datasets` returns); ``vs[i]`` is its :meth:`~hvnet.data.samples.dataset.KeypointDataset.load`
    of sample ``i``, no substitution.  A sample that fails raises when the dataset's
    ``on_error`` is ``raise``; with ``skip`` a warning names it and the item is
    ``{SKIP_REASON: message}``, which :func:`collate_validation` leaves out of its batch and
    counts.  Any other dataset is indexed as it is."""

    def __init__(self, ds: Dataset):
        self.source_dataset = ds
        self.dataset, self.indices = _loadable(ds)

    def __len__(self) -> int:
        return len(self.source_dataset)

    def __getitem__(self, index: int) -> dict:
        if self.indices is None:
            return self.source_dataset[index]
        j = self.indices[int(index)]
        try:
            return self.dataset.load(j)
        except SampleError as exc:
            if getattr(self.dataset, "on_error", "raise") != "skip":
                raise
            log.warning("validation: skipping %s (left out of the metrics, not replaced)", exc)
            return {SKIP_REASON: str(exc)}


def collate_validation(items: list[dict]) -> dict:
    """``default_collate`` of the items that loaded, plus ``"skipped"``: how many did not.

    A batch whose every item failed is ``{"skipped": n}`` only (no ``image``)."""
    good = [it for it in items if SKIP_REASON not in it]
    batch = default_collate(good) if good else {}
    batch["skipped"] = torch.tensor(len(items) - len(good), dtype=torch.int64)
    return batch


def batch_skipped(batch: dict) -> int:
    """The bad samples a batch of :class:`CountingSkips` / :func:`collate_validation` skipped (0 without the key)."""
    n = batch.get("skipped")
    return 0 if n is None else int(torch.as_tensor(n).sum())


def training_datasets(
    train_sources: Sequence,
    val_source,
    keypoints_3d,
    *,
    input_size: tuple[int, int],
    sigma_px: float,
    seed: int,
    on_error: str,
    augment: AugmentConfig | None,
    max_val_images: int | None,
    dense_targets: bool = False,
    zoom=None,
    localizer_size=None,
    symmetries=None,
) -> tuple[Dataset, Dataset]:
    """``(train_ds, val_ds)``: augmented crops of every training source, unaugmented validation crops.

    keypoints_3d: (K, 3) mm, the one keypoint set of every source.  input_size: (H, W) crop px.
    sigma_px: heatmap σ.  on_error: ``skip`` | ``raise`` for a bad sample.  max_val_images:
    at most this many evenly spaced validation samples (None: all).  dense_targets: build the
    vector field and heatmaps per sample (False: the loop builds them per batch on its device).
    zoom: a :class:`~hvnet.data.samples.augment.ZoomConfig` (zoom-in crops of the ground-truth box, jittered
    in training, unjittered in validation) or None; localizer_size: (h, w) whole-frame items for the
    model's localiser, or None.  symmetries: the object's :class:`~hvnet.pose.Symmetries` when its
    targets are made canonical (``data.symmetry_targets: canonical``), else None."""
    if not train_sources:
        raise ValueError("train_sources: at least one training source is required")
    common = dict(
        keypoints_3d=keypoints_3d,
        input_size=tuple(int(s) for s in input_size),
        sigma_px=float(sigma_px),
        seed=check_int(seed, "seed"),
        on_error=str(on_error),
        dense_targets=bool(dense_targets),
        zoom=zoom,
        localizer_size=localizer_size,
        symmetries=symmetries,
    )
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
