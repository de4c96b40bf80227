"""KeypointDataset: fields, normalisation, errors (raise / skip), workers, determinism, collate."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from hvnet.benchmarks.dataloader import SyntheticBoxSource, bench_dataloader
from hvnet.data.io.records import Sample
from hvnet.data.samples.augment import AugmentConfig, random_size_choices
from hvnet.data.samples.dataset import (
    KeypointDataset,
    RandomSizeCollate,
    SampleError,
    batch_heatmaps,
    batch_vector_field,
    denormalize,
    make_collate,
    normalize_image,
    to_rgb_uint8,
)
from hvnet.data.samples.targets import heatmaps, vector_field
from hvnet.geometry import axis_angle_to_matrix, project

HALF = np.array([30.0, 22.0, 15.0])
VERTS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
FACES = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
KP3D = np.vstack([VERTS, [[0.0, 0.0, 0.0]]])


class BoxSource:
    """In-memory SampleSource: a colour box (painter's algorithm) on noise, 96×128."""

    def __init__(self, n=6, h=96, w=128, broken=None, how="empty"):
        self.n, self.h, self.w, self.broken, self.how = n, h, w, broken, how
        self.K = np.array([[150.0, 0, 63.5], [0, 151.0, 47.5], [0, 0, 1]])

    def __len__(self):
        return self.n

    def keypoints_3d(self, obj_id):
        return KP3D

    def get_sample(self, i):
        if i == self.broken and self.how == "raise":
            raise FileNotFoundError(f"rgb image not found: /data/box/rgb/{i:06d}.png")
        rng = np.random.default_rng(i)
        R = axis_angle_to_matrix(rng.normal(size=3))
        t = np.array([rng.uniform(-10, 10), rng.uniform(-8, 8), rng.uniform(380, 450)])
        rgb = rng.integers(0, 256, size=(self.h, self.w, 3), dtype=np.uint8)
        mask = np.zeros((self.h, self.w), np.uint8)
        uv = project(VERTS, self.K, R, t)
        z = (VERTS @ R.T + t)[:, 2]
        for f in sorted(range(6), key=lambda k: -z[FACES[k]].mean()):
            poly = np.rint(uv[FACES[f]] * 16).astype(np.int32)
            cv2.fillPoly(rgb, [poly], [40 * f + 30, 200 - 30 * f, 120], shift=4)
            cv2.fillPoly(mask, [poly], 1, shift=4)
        if i == self.broken and self.how == "empty":
            mask[:] = 0
        return Sample(rgb=rgb, mask=mask.astype(bool), K=self.K, R_m2c=R, t_m2c=t, obj_id=3, source=f"box:{i:06d}")


FIELDS = {
    "image": ((3, 64, 80), torch.float32),
    "mask": ((64, 80), torch.float32),
    "keypoints_2d": ((9, 2), torch.float32),
    "visibility": ((9,), torch.bool),
    "vectors": ((18, 64, 80), torch.float32),
    "heatmaps": ((9, 64, 80), torch.float32),
    "K": ((3, 3), torch.float32),
    "R_m2c": ((3, 3), torch.float32),
    "t_m2c": ((3,), torch.float32),
    "obj_id": ((), torch.int64),
    "index": ((), torch.int64),
}


def test_item_fields_shapes_dtypes_and_consistency():
    ds = KeypointDataset(BoxSource(), input_size=(64, 80), augment=AugmentConfig(), sigma_px=1.5, seed=1)
    item = ds[1]
    assert set(item) == set(FIELDS)
    for k, (shape, dtype) in FIELDS.items():
        assert tuple(item[k].shape) == shape and item[k].dtype == dtype, k
    assert int(item["index"]) == 1 and int(item["obj_id"]) == 3
    mask = item["mask"].numpy() > 0.5
    assert set(np.unique(item["mask"].numpy())) <= {0.0, 1.0} and mask.any()
    kp = project(KP3D, item["K"].double().numpy(), item["R_m2c"].double().numpy(), item["t_m2c"].double().numpy())
    np.testing.assert_allclose(item["keypoints_2d"].numpy(), kp, atol=1e-3)
    np.testing.assert_allclose(item["vectors"].numpy(), vector_field(mask, kp), atol=1e-4)
    np.testing.assert_allclose(item["heatmaps"].numpy(), heatmaps(kp, 64, 80, 1.5), atol=1e-4)
    inside = (kp[:, 0] >= -0.5) & (kp[:, 0] < 79.5) & (kp[:, 1] >= -0.5) & (kp[:, 1] < 63.5)
    np.testing.assert_array_equal(item["visibility"].numpy(), inside)


def test_normalisation_round_trip_and_unaugmented_items_are_the_source():
    src = BoxSource()
    ds = KeypointDataset(src, train=False)
    item, s = ds[0], src.get_sample(0)
    np.testing.assert_array_equal(to_rgb_uint8(item["image"]), s.rgb)
    np.testing.assert_array_equal(item["mask"].numpy() > 0.5, s.mask)
    np.testing.assert_allclose(item["K"].numpy(), s.K, atol=1e-5)
    mean = torch.tensor([0.485, 0.456, 0.406])
    assert torch.allclose(
        item["image"].mean(dim=(1, 2)) * torch.tensor([0.229, 0.224, 0.225]) + mean,
        torch.from_numpy(s.rgb).float().div(255).mean(dim=(0, 1)),
        atol=1e-5,
    )
    x = normalize_image(s.rgb)
    assert torch.allclose(denormalize(x) * 255, torch.from_numpy(s.rgb).permute(2, 0, 1).float(), atol=1e-3)
    batch = torch.stack([x, x])
    assert denormalize(batch).shape == (2, 3, 96, 128)
    raw = KeypointDataset(src, train=False, normalize=False)[0]["image"]
    assert raw.min() >= 0 and raw.max() <= 1
    np.testing.assert_array_equal(to_rgb_uint8(raw, normalized=False), s.rgb)
    with pytest.raises(ValueError, match="image"):
        denormalize(torch.zeros(4, 5))


@pytest.mark.parametrize(
    "how, what", [("empty", "box:000002.*visible mask is empty"), ("raise", "sample 2.*/data/box/rgb/000002.png")]
)
def test_on_error_raise_names_the_sample(how, what):
    ds = KeypointDataset(BoxSource(broken=2, how=how), input_size=(64, 80))
    ds[1]
    with pytest.raises(SampleError, match=what):
        ds[2]


def test_on_error_skip_returns_the_next_valid_sample_and_counts(caplog):
    ds = KeypointDataset(BoxSource(broken=2), input_size=(64, 80), on_error="skip")
    with caplog.at_level(logging.WARNING, logger="hvnet.data.samples.dataset"):
        item = ds[2]
    assert int(item["index"]) == 3 and ds.skipped == 1
    assert "box:000002" in caplog.text and "empty" in caplog.text
    ref = KeypointDataset(BoxSource(broken=2), input_size=(64, 80))[3]
    for k in item:
        assert torch.equal(item[k], ref[k]), k
    with pytest.raises(ValueError, match="on_error"):
        KeypointDataset(BoxSource(), on_error="ignore")


def test_all_broken_skip_raises():
    class Broken(BoxSource):
        def get_sample(self, i):
            raise OSError(f"cannot read {i}")

    ds = KeypointDataset(Broken(n=3), on_error="skip")
    with pytest.raises(SampleError, match="all 3 samples failed"):
        ds[0]
    assert ds.skipped == 3


def _run(ds, workers, seed=0):
    g = torch.Generator().manual_seed(seed)
    loader = DataLoader(ds, batch_size=2, shuffle=True, generator=g, num_workers=workers)
    return [b for b in loader]


def test_dataloader_with_workers_is_deterministic_and_epoch_dependent():
    ds = KeypointDataset(BoxSource(n=4), input_size=(48, 64), augment=AugmentConfig(), seed=7)
    a, b = _run(ds, 2), _run(ds, 2)
    c = _run(ds, 0)
    assert len(a) == 2 and a[0]["image"].shape == (2, 3, 48, 64)
    for x, y, z in zip(a, b, c, strict=True):
        for k in x:
            assert torch.equal(x[k], y[k]) and torch.equal(x[k], z[k]), k
    ds.set_epoch(1)
    d = _run(ds, 0)
    by_index = {int(i): im for bt in a for i, im in zip(bt["index"], bt["image"], strict=True)}
    assert all(
        not torch.equal(by_index[int(i)], im) for bt in d for i, im in zip(bt["index"], bt["image"], strict=True)
    )
    other = KeypointDataset(BoxSource(n=4), input_size=(48, 64), augment=AugmentConfig(), seed=8)
    assert not torch.equal(
        other[0]["image"],
        KeypointDataset(BoxSource(n=4), input_size=(48, 64), augment=AugmentConfig(), seed=7)[0]["image"],
    )


def test_random_size_collate_recrops_with_K_updated():
    ds = KeypointDataset(BoxSource(n=6), input_size=(64, 80), augment=AugmentConfig(), seed=3, sigma_px=1.0)
    sizes = random_size_choices((64, 80), (40, 40))
    collate = RandomSizeCollate(sizes, seed=0)
    loader = DataLoader(ds, batch_size=2, shuffle=False, collate_fn=collate)
    seen = set()
    for batch in loader:
        B, _, h, w = batch["image"].shape
        assert (h, w) in sizes
        seen.add((h, w))
        for j in range(B):
            K = batch["K"][j].double().numpy()
            kp = project(KP3D, K, batch["R_m2c"][j].double().numpy(), batch["t_m2c"][j].double().numpy())
            np.testing.assert_allclose(batch["keypoints_2d"][j].numpy(), kp, atol=1e-3)
            mask = batch["mask"][j].numpy() > 0.5
            np.testing.assert_allclose(batch["vectors"][j].numpy(), vector_field(mask, kp), atol=1e-4)
            np.testing.assert_allclose(batch["heatmaps"][j].numpy(), heatmaps(kp, h, w, 1.0), atol=1e-4)
            assert mask.any()
    assert len(seen) > 1
    again = [b["image"].shape for b in DataLoader(ds, batch_size=2, shuffle=False, collate_fn=collate)]
    assert again == [b["image"].shape for b in loader]
    assert make_collate(None) is torch.utils.data.default_collate


def test_batched_torch_targets_match_numpy():
    rng = np.random.default_rng(0)
    masks = rng.uniform(size=(2, 20, 24)) > 0.5
    kp = rng.uniform(-3, 25, size=(2, 3, 2))
    kp[0, 0] = [5.0, 7.0]  # on a pixel centre
    masks[0, 7, 5] = True
    vf = batch_vector_field(torch.from_numpy(masks), torch.from_numpy(kp))
    hm = batch_heatmaps(torch.from_numpy(kp), 20, 24, 1.3)
    for b in range(2):
        np.testing.assert_allclose(vf[b].numpy(), vector_field(masks[b], kp[b]), atol=1e-6)
        np.testing.assert_allclose(hm[b].numpy(), heatmaps(kp[b], 20, 24, 1.3), atol=1e-6)
    assert not torch.isnan(vf).any() and vf[0, 0:2, 7, 5].abs().sum() == 0


def test_keypoints_argument_forms():
    src = BoxSource(n=2)
    assert KeypointDataset(src, keypoints_3d=KP3D[:4])[0]["keypoints_2d"].shape == (4, 2)
    assert KeypointDataset(src, keypoints_3d={3: KP3D[:5]})[0]["keypoints_2d"].shape == (5, 2)
    with pytest.raises(SampleError, match="box:000000.*obj_id 3"):
        KeypointDataset(src, keypoints_3d={4: KP3D})[0]


def test_bench_dataloader_smoke():
    res = bench_dataloader(
        SyntheticBoxSource(num_samples=4, height=96, width=128), (64, 64), batch_size=2, num_workers=0, batches=2
    )
    assert res["batches"] == 2 and res["samples_per_s"] > 0 and res["input_size"] == (64, 64)
    assert res["mb_per_batch"] > 0


def test_sparse_items_leave_dense_targets_to_the_batched_twins():
    kw = dict(input_size=(64, 80), augment=AugmentConfig(), seed=2, sigma_px=1.0)
    dense = KeypointDataset(BoxSource(n=2), **kw)
    sparse = KeypointDataset(BoxSource(n=2), dense_targets=False, **kw)
    d, s = dense[1], sparse[1]
    assert "vectors" not in s and "heatmaps" not in s
    for k in s:
        assert torch.equal(s[k], d[k]), k
    vf = batch_vector_field(s["mask"][None], s["keypoints_2d"][None].double())[0]
    hm = batch_heatmaps(s["keypoints_2d"][None].double(), 64, 80, 1.0)[0]
    assert torch.allclose(vf.float(), d["vectors"], atol=1e-5) and torch.allclose(hm.float(), d["heatmaps"], atol=1e-5)
    batch = RandomSizeCollate([(48, 64)])([s, sparse[0]])
    assert batch["image"].shape == (2, 3, 48, 64) and "vectors" not in batch
