"""The torch Dataset for keypoint training: Sample → augmentation → targets → tensors.

Conventions: README "Conventions" (docs/ARCHITECTURE.md §1).  Reads any
:class:`hvnet.data.io.records.SampleSource`; geometry and targets are the numpy
functions of :mod:`hvnet.data.samples.augment` and :mod:`hvnet.data.samples.targets`.

Randomness: item ``i`` of epoch ``e`` draws from
``numpy.random.default_rng([seed, e, i])`` — nothing global — so the same
(seed, epoch, index) gives the same sample in any process or worker, and
``set_epoch(e)`` changes the draws.  (With ``persistent_workers=True`` the
workers keep the epoch they were started with; call ``set_epoch`` before
creating the iterator, or leave persistent workers off.)
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, default_collate

from hvnet.data.io.records import Sample
from hvnet.data.samples.augment import AugmentConfig, ZoomConfig, augment, warp_mask
from hvnet.data.samples.targets import DEFAULT_SIGMA_PX, heatmaps, keypoints_2d, vector_field, visibility
from hvnet.geometry.zoom import crop_camera, resize_affine
from hvnet.pose import Symmetries
from hvnet.pose.localize import localizer_input

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "SampleError",
    "KeypointDataset",
    "normalize_image",
    "denormalize",
    "to_rgb_uint8",
    "RandomSizeCollate",
    "make_collate",
    "crop_item",
    "batch_vector_field",
    "batch_heatmaps",
]

log = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class SampleError(ValueError):
    """A sample that cannot be turned into a training item; the message names it."""


# ----------------------------------------------------------------------------- images


def normalize_image(rgb, normalize: bool = True) -> torch.Tensor:
    """(H, W, 3) uint8 RGB → (3, H, W) float32: /255, then ImageNet mean/std if ``normalize``."""
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).to(torch.float32).div_(255.0)
    if normalize:
        mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
        std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
        x = x.sub_(mean).div_(std)
    return x


def denormalize(image: torch.Tensor, normalized: bool = True) -> torch.Tensor:
    """Inverse of :func:`normalize_image` up to the /255: (..., 3, H, W) → [0, 1] float."""
    if image.ndim < 3 or image.shape[-3] != 3:
        raise ValueError(f"image: expected shape (..., 3, H, W), got {tuple(image.shape)}")
    if not normalized:
        return image
    mean = torch.tensor(IMAGENET_MEAN, dtype=image.dtype, device=image.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=image.dtype, device=image.device).view(3, 1, 1)
    return image * std + mean


def to_rgb_uint8(image: torch.Tensor, normalized: bool = True) -> np.ndarray:
    """One dataset image (3, H, W) → (H, W, 3) uint8 RGB (for plots and logs)."""
    if image.ndim != 3:
        raise ValueError(f"image: expected shape (3, H, W), got {tuple(image.shape)}")
    x = denormalize(image.detach().cpu().to(torch.float32), normalized)
    return (x.clamp(0, 1) * 255.0).round().to(torch.uint8).permute(1, 2, 0).numpy()


# ----------------------------------------------------------------------------- dataset


class KeypointDataset(Dataset):
    """Training items for vector-field / heatmap keypoint networks.

    source: a SampleSource.  keypoints_3d: None (ask ``source.keypoints_3d(obj_id)``),
    a (K, 3) mm array for every object, or a mapping obj_id → (K, 3).
    input_size: (H, W) output size (crop around the object, K updated) or None
    (keep each image's size).  augment: an :class:`AugmentConfig` (None = no
    augmentation; the crop is then centred).  sigma_px: heatmap σ.
    train: random augmentation on; False = deterministic centred crops.
    on_error: "raise" (a bad sample raises :class:`SampleError` naming it) or
    "skip" (log a warning naming it, add one to ``self.skipped`` — a per-process
    counter, not shared across DataLoader workers — and return the next index
    that works, deterministically).  normalize: ImageNet mean/std.
    heatmap_support_px: None = heatmaps over the whole image; r ≥ 0 = only on
    the visible mask dilated by r px.  visibility_margin: see
    :func:`hvnet.data.samples.targets.visibility`.  dense_targets: False leaves out
    ``vectors`` and ``heatmaps`` (compute them on the training device with
    :func:`batch_vector_field` / :func:`batch_heatmaps` from ``mask`` and
    ``keypoints_2d``): at 480×640 with K = 9 they are 27 of the 31 float
    channels an item carries to the main process.  zoom: an enabled
    :class:`~hvnet.data.samples.augment.ZoomConfig` makes every item the S×S zoom-in crop of the
    object's visible-mask box (jittered in training; ``input_size`` is then ignored).
    localizer_size: (h, w) — also give each item the whole frame resized to (h, w) for the
    localiser (``loc_image``, ``loc_mask``; the same photometric augmentation, its own
    roll / scale / shift draw), None: no localiser targets.
    symmetries: a :class:`~hvnet.pose.Symmetries` (every object) or a mapping obj_id → one, None: the
    ground-truth pose as it is.  A symmetric object's item is labelled with the canonical
    equivalent pose of the (augmented) view (:meth:`~hvnet.pose.Symmetries.canonical`): its
    keypoints, vectors, heatmaps, ``R_m2c`` and ``t_m2c`` all follow that one pose, so two images
    that look the same get the same targets (docs/ARCHITECTURE.md §1, symmetric objects).

    ``ds[i]`` is a dict: image (3, H, W) float32; mask (H, W) float32 0/1
    (visible); keypoints_2d (K, 2) float32 px; visibility (K,) bool (in the
    image); vectors (2K, H, W) float32; heatmaps (K, H, W) float32;
    K (3, 3), R_m2c (3, 3), t_m2c (3,) mm float32; obj_id, index int64.
    """

    def __init__(
        self,
        source,
        keypoints_3d=None,
        input_size=None,
        augment: AugmentConfig | None = None,
        sigma_px: float = DEFAULT_SIGMA_PX,
        train: bool = True,
        seed: int = 0,
        on_error: str = "raise",
        normalize: bool = True,
        heatmap_support_px: int | None = None,
        visibility_margin: float = 0.0,
        dense_targets: bool = True,
        zoom: ZoomConfig | None = None,
        localizer_size=None,
        symmetries: Symmetries | Mapping[int, Symmetries] | None = None,
    ):
        if on_error not in ("raise", "skip"):
            raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
        if input_size is not None:
            input_size = (int(input_size[0]), int(input_size[1]))
            if input_size[0] <= 0 or input_size[1] <= 0:
                raise ValueError(f"input_size: expected positive (H, W), got {input_size}")
        if not float(sigma_px) > 0:
            raise ValueError(f"sigma_px: must be positive, got {sigma_px}")
        if int(seed) < 0:
            raise ValueError(f"seed: must be >= 0, got {seed}")
        self.source = source
        self.input_size = input_size
        self.augment = AugmentConfig.identity() if augment is None else augment
        self.sigma_px = float(sigma_px)
        self.train = bool(train)
        self.seed = int(seed)
        self.on_error = on_error
        self.normalize = bool(normalize)
        self.heatmap_support_px = heatmap_support_px
        self.visibility_margin = float(visibility_margin)
        self.dense_targets = bool(dense_targets)
        if zoom is not None and not isinstance(zoom, ZoomConfig):
            raise ValueError(f"zoom: expected a ZoomConfig or None, got {type(zoom).__name__}")
        self.zoom = zoom if zoom is not None and zoom.enabled else None
        if localizer_size is not None:
            localizer_size = (int(localizer_size[0]), int(localizer_size[1]))
            if min(localizer_size) < 8:
                raise ValueError(f"localizer_size: expected (h, w) of at least 8 px, got {localizer_size}")
        self.localizer_size = localizer_size
        if symmetries is not None and not isinstance(symmetries, (Symmetries, Mapping)):
            raise ValueError(f"symmetries: expected a Symmetries, a mapping obj_id → one, or None, got {symmetries!r}")
        self.symmetries = symmetries
        self.epoch = 0
        self.skipped = 0
        self._kp_given = keypoints_3d
        self._kp_cache: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.source)

    def set_epoch(self, epoch: int) -> None:
        """Select the random draws of epoch ``epoch`` (≥ 0)."""
        if int(epoch) < 0:
            raise ValueError(f"epoch: must be >= 0, got {epoch}")
        self.epoch = int(epoch)

    def rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index`` in the current epoch."""
        return np.random.default_rng([self.seed, self.epoch, int(index)])

    def keypoints_3d(self, obj_id: int) -> np.ndarray:
        """(K, 3) mm model keypoints of ``obj_id`` (cached)."""
        if obj_id not in self._kp_cache:
            given = self._kp_given
            if given is None:
                kp = self.source.keypoints_3d(obj_id)
            elif isinstance(given, Mapping):
                if obj_id not in given:
                    raise KeyError(f"keypoints_3d: no keypoints for obj_id {obj_id} (have {sorted(given)})")
                kp = given[obj_id]
            else:
                kp = given
            kp = np.asarray(kp, dtype=np.float64)
            if kp.ndim != 2 or kp.shape[1] != 3 or kp.shape[0] < 1 or not np.all(np.isfinite(kp)):
                raise ValueError(f"keypoints_3d: expected finite (K, 3) mm for obj_id {obj_id}, got shape {kp.shape}")
            self._kp_cache[obj_id] = kp
        return self._kp_cache[obj_id]

    def object_symmetries(self, obj_id: int) -> Symmetries | None:
        """The symmetries the targets of ``obj_id`` are made canonical with (None: none)."""
        sym = self.symmetries
        if isinstance(sym, Mapping):
            sym = sym.get(obj_id)
        return None if sym is None or sym.empty else sym

    def load(self, index: int) -> dict:
        """Build item ``index`` (no skipping): the dict of ``__getitem__``.
        Raises :class:`SampleError` naming the sample for anything wrong."""
        n = len(self)
        if not 0 <= index < n:
            raise IndexError(f"index {index} out of range for a dataset of {n} samples")
        try:
            sample = self.source.get_sample(index)
        except Exception as exc:  # the reader's own message names the file
            raise SampleError(f"sample {index}: get_sample failed: {type(exc).__name__}: {exc}") from exc
        name = f"sample {index} ({sample.source})" if getattr(sample, "source", "") else f"sample {index}"
        if not isinstance(sample, Sample):
            raise SampleError(
                f"{name}: get_sample returned {type(sample).__name__}, expected hvnet.data.io.records.Sample"
            )
        try:
            return self._build(index, sample)
        except SampleError as exc:
            raise SampleError(f"{name}: {exc}") from None
        except (ValueError, KeyError, IndexError, ArithmeticError) as exc:
            raise SampleError(f"{name}: {type(exc).__name__}: {exc}") from exc

    def _build(self, index: int, sample: Sample) -> dict:
        if not sample.mask.any():
            raise SampleError("the visible mask is empty")
        kp3d = self.keypoints_3d(sample.obj_id)
        keypoints_2d(kp3d, sample.K, sample.R_m2c, sample.t_m2c)  # raises for keypoints behind the camera
        a = augment(
            sample.rgb,
            sample.mask,
            sample.K,
            sample.R_m2c,
            sample.t_m2c,
            self.rng(index),
            self.augment,
            self.input_size,
            self.train,
            sample.depth,
            sample.mask_full,
            self.zoom,
        )
        if not a.mask.any():
            raise SampleError("the visible mask is empty after augmentation / cropping")
        h, w = a.mask.shape
        R_m2c, t_m2c = a.R_m2c, a.t_m2c
        sym = self.object_symmetries(sample.obj_id)
        if sym is not None:
            R_m2c, t_m2c, _ = sym.canonical(R_m2c, t_m2c)
        kp = keypoints_2d(kp3d, a.K, R_m2c, t_m2c)
        vis = visibility(kp, w, h, margin=self.visibility_margin)
        item = {
            "image": normalize_image(a.rgb, self.normalize),
            "mask": torch.from_numpy(a.mask.astype(np.float32)),
            "keypoints_2d": torch.from_numpy(kp.astype(np.float32)),
            "visibility": torch.from_numpy(vis),
        }
        if self.dense_targets:
            support = None
            if self.heatmap_support_px is not None:
                import cv2

                r = int(self.heatmap_support_px)
                support = (
                    a.mask
                    if r <= 0
                    else cv2.dilate(a.mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
                )
            item["vectors"] = torch.from_numpy(vector_field(a.mask, kp))
            item["heatmaps"] = torch.from_numpy(heatmaps(kp, h, w, self.sigma_px, support))
        if self.localizer_size is not None:
            item.update(self._localizer_item(index, sample))
        return item | {
            "K": torch.from_numpy(a.K.astype(np.float32)),
            "R_m2c": torch.from_numpy(R_m2c.astype(np.float32)),
            "t_m2c": torch.from_numpy(t_m2c.astype(np.float32)),
            "obj_id": torch.tensor(sample.obj_id, dtype=torch.int64),
            "index": torch.tensor(index, dtype=torch.int64),
        }

    def _localizer_item(self, index: int, sample: Sample) -> dict:
        """The whole frame at the localiser's size (:func:`hvnet.pose.localize.localizer_input`, the runtime's) and
        its visible mask (warped with the same pixel map), augmented with their own draw."""
        h, w = self.localizer_size
        A = resize_affine(sample.mask.shape, (h, w))
        rgb = np.ascontiguousarray(localizer_input(sample.rgb, (h, w)))
        mask = warp_mask(sample.mask, A, (h, w))
        if not mask.any():  # an object smaller than a localiser pixel: its centre pixel
            c = np.clip(np.rint(A[:, :2] @ np.argwhere(sample.mask).mean(axis=0)[::-1] + A[:, 2]), 0, [w - 1, h - 1])
            mask[int(c[1]), int(c[0])] = True
        full = None if sample.mask_full is None else warp_mask(sample.mask_full, A, (h, w))
        rng = np.random.default_rng([self.seed, self.epoch, int(index), 1])
        K = crop_camera(sample.K, A)
        a = augment(rgb, mask, K, sample.R_m2c, sample.t_m2c, rng, self.augment, None, self.train, None, full)
        return {
            "loc_image": normalize_image(a.rgb, self.normalize),
            "loc_mask": torch.from_numpy(a.mask.astype(np.float32)),
        }

    def __getitem__(self, index: int) -> dict:
        index = int(index)
        if self.on_error == "raise":
            return self.load(index)
        n = len(self)
        for k in range(n):
            j = (index + k) % n
            try:
                return self.load(j)
            except SampleError as exc:
                self.skipped += 1
                log.warning("skipping %s", exc)
        raise SampleError(f"no valid sample in the dataset: all {n} samples failed (starting at index {index})")


# ----------------------------------------------------------------------------- collate


def crop_item(item: dict, size, x0: int | None = None, y0: int | None = None, margin: float = 0.0) -> dict:
    """Crop one dataset item to ``size`` (h, w) ≤ its size with an integer
    offset, K updated (cx −= x0, cy −= y0).  Vectors and heatmaps are
    translation-equivariant, so they are cropped, not recomputed; visibility is
    recomputed for the window.  Default offset: the window centred on the
    mask's bounding box, clamped into the image."""
    h, w = (int(v) for v in size)
    H, W = item["mask"].shape
    if h > H or w > W or h <= 0 or w <= 0:
        raise ValueError(f"size: crop {(h, w)} must fit in the item's {(H, W)}")
    if x0 is None or y0 is None:
        m = item["mask"] > 0.5
        rows = torch.nonzero(m.any(dim=1)).flatten()
        cols = torch.nonzero(m.any(dim=0)).flatten()
        cx = (cols[0] + cols[-1]).item() / 2.0 if cols.numel() else (W - 1) / 2.0
        cy = (rows[0] + rows[-1]).item() / 2.0 if rows.numel() else (H - 1) / 2.0
        x0 = int(round(cx - (w - 1) / 2.0)) if x0 is None else x0
        y0 = int(round(cy - (h - 1) / 2.0)) if y0 is None else y0
    x0 = int(min(max(x0, 0), W - w))
    y0 = int(min(max(y0, 0), H - h))
    out = dict(item)
    for key in ("image", "vectors", "heatmaps"):
        if key in item:
            out[key] = item[key][:, y0 : y0 + h, x0 : x0 + w].contiguous()
    out["mask"] = item["mask"][y0 : y0 + h, x0 : x0 + w].contiguous()
    shift = torch.tensor([x0, y0], dtype=item["keypoints_2d"].dtype)
    out["keypoints_2d"] = item["keypoints_2d"] - shift
    K = item["K"].clone()
    K[0, 2] -= x0
    K[1, 2] -= y0
    out["K"] = K
    out["visibility"] = torch.from_numpy(visibility(out["keypoints_2d"].numpy(), w, h, margin=margin))
    return out


class RandomSizeCollate:
    """Collate with one random input size per batch, chosen from ``sizes``
    ((h, w) pairs no larger than the items, e.g. from
    :func:`hvnet.data.samples.augment.random_size_choices`): each item is re-cropped
    (:func:`crop_item`, K updated), then stacked.  The size is drawn from
    ``default_rng([seed, *indices of the batch])``, so it is deterministic and
    worker-safe."""

    def __init__(self, sizes: Sequence[tuple[int, int]], seed: int = 0, margin: float = 0.0):
        sizes = [(int(h), int(w)) for h, w in sizes]
        if not sizes:
            raise ValueError("sizes: expected at least one (h, w)")
        self.sizes = sizes
        self.seed = int(seed)
        self.margin = float(margin)

    def __call__(self, batch: list[dict]) -> dict:
        idx = [int(b["index"]) for b in batch]
        rng = np.random.default_rng([self.seed, *idx])
        size = self.sizes[int(rng.integers(len(self.sizes)))]
        return default_collate([crop_item(b, size, margin=self.margin) for b in batch])


def make_collate(sizes: Sequence[tuple[int, int]] | None = None, seed: int = 0):
    """``default_collate`` when ``sizes`` is None/empty, else :class:`RandomSizeCollate`."""
    return default_collate if not sizes else RandomSizeCollate(sizes, seed)


# ----------------------------------------------------------------------------- batched targets (torch)


def batch_vector_field(mask: torch.Tensor, kp_2d: torch.Tensor) -> torch.Tensor:
    """Torch twin of :func:`hvnet.data.samples.targets.vector_field` for a batch:
    mask (B, H, W) (bool or 0/1), kp_2d (B, K, 2) px → (B, 2K, H, W)."""
    if mask.ndim != 3 or kp_2d.ndim != 3 or kp_2d.shape[-1] != 2 or kp_2d.shape[0] != mask.shape[0]:
        raise ValueError(f"mask (B, H, W), kp_2d (B, K, 2): got {tuple(mask.shape)}, {tuple(kp_2d.shape)}")
    B, H, W = mask.shape
    dt = kp_2d.dtype if kp_2d.is_floating_point() else torch.float32
    ys = torch.arange(H, dtype=dt, device=kp_2d.device).view(1, 1, H, 1)
    xs = torch.arange(W, dtype=dt, device=kp_2d.device).view(1, 1, 1, W)
    dx = kp_2d[..., 0].to(dt).view(B, -1, 1, 1) - xs
    dy = kp_2d[..., 1].to(dt).view(B, -1, 1, 1) - ys
    n = torch.sqrt(dx * dx + dy * dy)
    scale = torch.where(n < 1e-6, torch.zeros_like(n), 1.0 / n.clamp_min(1e-6)) * (mask > 0).to(dt).unsqueeze(1)
    return torch.stack([dx * scale, dy * scale], dim=2).reshape(B, -1, H, W)


def batch_heatmaps(kp_2d: torch.Tensor, height: int, width: int, sigma_px: float) -> torch.Tensor:
    """Torch twin of :func:`hvnet.data.samples.targets.heatmaps`: kp_2d (B, K, 2) → (B, K, H, W)."""
    if kp_2d.ndim != 3 or kp_2d.shape[-1] != 2:
        raise ValueError(f"kp_2d: expected shape (B, K, 2), got {tuple(kp_2d.shape)}")
    if not sigma_px > 0:
        raise ValueError(f"sigma_px: must be positive, got {sigma_px}")
    dt = kp_2d.dtype if kp_2d.is_floating_point() else torch.float32
    inv = -0.5 / (sigma_px * sigma_px)
    gx = torch.exp(inv * (torch.arange(width, dtype=dt, device=kp_2d.device) - kp_2d[..., 0:1].to(dt)) ** 2)
    gy = torch.exp(inv * (torch.arange(height, dtype=dt, device=kp_2d.device) - kp_2d[..., 1:2].to(dt)) ** 2)
    return gy.unsqueeze(-1) * gx.unsqueeze(-2)
