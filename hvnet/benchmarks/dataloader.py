"""Data-pipeline benchmarks: DataLoader throughput and the heatmap-σ study.

``bench_dataloader`` times a :class:`hvnet.data.samples.dataset.KeypointDataset`
behind a torch DataLoader on any SampleSource; :class:`SyntheticBoxSource` is
an in-memory source (a colour box drawn with the painter's algorithm on a
procedural background) for when no dataset is at hand.
``heatmap_sigma_study`` produced the table in :mod:`hvnet.data.samples.targets`.
Timings are wall-clock on the machine that runs them.
"""

from __future__ import annotations

import math
import os
import time

import cv2
import numpy as np

from hvnet.data.io.records import Sample
from hvnet.data.samples.augment import AugmentConfig, procedural_texture
from hvnet.data.samples.targets import heatmaps, soft_argmax
from hvnet.geometry import LINEMOD_K, axis_angle_to_matrix, project

__all__ = ["SyntheticBoxSource", "bench_dataloader", "heatmap_sigma_study"]

_BOX_FACES = np.array(
    [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ]
)


class SyntheticBoxSource:
    """A SampleSource of ``num_samples`` images (H, W) of one box (obj_id 1,
    ``size_mm`` edge lengths, model origin at its centre) at random poses
    (z 500–900 mm), LINEMOD intrinsics scaled to the image size.  Keypoints:
    the 8 corners + the centre (centre last).  Deterministic given ``seed``."""

    def __init__(
        self, num_samples: int = 16, height: int = 480, width: int = 640, size_mm=(90.0, 70.0, 50.0), seed: int = 0
    ):
        self.num_samples, self.height, self.width, self.seed = int(num_samples), int(height), int(width), int(seed)
        sx, sy, sz = (0.5 * float(v) for v in size_mm)
        self.vertices = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
        s = min(width / 640.0, height / 480.0)
        self.K = np.array(
            [[LINEMOD_K[0, 0] * s, 0, (width - 1) / 2.0], [0, LINEMOD_K[1, 1] * s, (height - 1) / 2.0], [0, 0, 1.0]]
        )

    def __len__(self) -> int:
        return self.num_samples

    def keypoints_3d(self, obj_id: int) -> np.ndarray:
        return np.vstack([self.vertices, np.zeros((1, 3))])

    def get_sample(self, index: int):
        rng = np.random.default_rng([self.seed, int(index)])
        R = axis_angle_to_matrix(rng.normal(size=3))
        z = rng.uniform(500.0, 900.0)
        t = np.array([rng.uniform(-0.1, 0.1) * z, rng.uniform(-0.08, 0.08) * z, z])
        rgb = procedural_texture(self.height, self.width, rng)
        mask = np.zeros((self.height, self.width), np.uint8)
        uv = project(self.vertices, self.K, R, t)
        depth = (self.vertices @ R.T + t)[:, 2]
        colours = rng.integers(30, 256, size=(6, 3))
        for f in sorted(range(6), key=lambda i: -depth[_BOX_FACES[i]].mean()):
            poly = np.rint(uv[_BOX_FACES[f]] * 16).astype(np.int32)
            cv2.fillPoly(rgb, [poly], colours[f].tolist(), lineType=cv2.LINE_8, shift=4)
            cv2.fillPoly(mask, [poly], 1, lineType=cv2.LINE_8, shift=4)
        return Sample(
            rgb=rgb, mask=mask.astype(bool), K=self.K, R_m2c=R, t_m2c=t, obj_id=1, source=f"synthetic-box:{index}"
        )


def bench_dataloader(
    source,
    input_size,
    batch_size: int = 8,
    num_workers: int = 2,
    batches: int = 20,
    augment: bool = True,
    seed: int = 0,
    dense_targets: bool = True,
) -> dict:
    """Throughput of KeypointDataset(source, input_size, augmentation on/off)
    through a DataLoader (shuffled, ``num_workers`` workers); ``dense_targets``
    False leaves the vector fields and heatmaps to the training device.

    Returns ``{samples_per_s, batches_per_s, ms_per_batch, first_batch_s,
    batches, batch_size, num_workers, input_size, augment, mb_per_batch}``;
    the first batch (worker start-up) is timed separately and excluded from
    the rates.
    """
    from torch.utils.data import DataLoader  # torch only when a loader is timed

    from hvnet.data.samples.dataset import KeypointDataset

    ds = KeypointDataset(
        source,
        input_size=input_size,
        augment=AugmentConfig(enabled=bool(augment)),
        train=True,
        seed=seed,
        dense_targets=dense_targets,
    )
    loader = DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=num_workers, drop_last=True)
    if len(loader) == 0:
        raise ValueError(f"source: {len(ds)} samples give no full batch of {batch_size}")

    def stream():
        epoch = 0
        while True:
            ds.set_epoch(epoch)
            yield from loader
            epoch += 1

    it = stream()
    t0 = time.perf_counter()
    batch = next(it)
    first_s = time.perf_counter() - t0
    mb = sum(v.element_size() * v.nelement() for v in batch.values()) / 2**20
    t_start = time.perf_counter()
    got = 0
    for _ in range(batches):
        next(it)
        got += 1
    dt = time.perf_counter() - t_start
    it.close()  # shuts the workers down
    return {
        "samples_per_s": got * batch_size / dt,
        "batches_per_s": got / dt,
        "ms_per_batch": 1000.0 * dt / got,
        "first_batch_s": first_s,
        "batches": got,
        "batch_size": batch_size,
        "num_workers": num_workers,
        "input_size": None if input_size is None else tuple(input_size),
        "augment": bool(augment),
        "dense_targets": bool(dense_targets),
        "mb_per_batch": mb,
        "cpus": os.cpu_count(),
    }


def heatmap_sigma_study(
    sigmas=(0.3, 0.5, 1.0, 1.5, 2.0, 3.0), noise_stds=(0.0, 0.02, 0.1), num: int = 400, size: int = 256, seed: int = 0
) -> list[dict]:
    """How well a heatmap target of width σ encodes a sub-pixel keypoint.

    For ``num`` uniform random keypoints per σ: the target map (size²) is
    decoded with the arg-max and with :func:`hvnet.data.samples.targets.soft_argmax`
    (window radius ⌈3σ⌉), clean and with i.i.d. N(0, std) noise added
    (clipped at 0) as a stand-in for an imperfect prediction.  Rows: sigma,
    noise_std, argmax_err_px, soft_err_px (means), gross_pct (soft error >
    3 px), support_px (pixels > 0.01 per keypoint), grid_peak_min (the lowest
    on-grid peak, keypoint on a pixel corner).
    """
    rows = []
    for sigma in sigmas:
        rad = int(math.ceil(3 * sigma))
        for noise in noise_stds:
            rng = np.random.default_rng([seed, int(sigma * 1000), int(noise * 1000)])
            kp = rng.uniform(0.25 * size, 0.75 * size, size=(num, 2))
            e_arg, e_soft, support = [], [], []
            for i in range(num):
                hm = heatmaps(kp[i : i + 1], size, size, sigma)[0]
                support.append(int((hm > 0.01).sum()))
                if noise > 0:
                    hm = np.clip(hm + rng.normal(0.0, noise, hm.shape), 0.0, None)
                r, c = np.unravel_index(int(np.argmax(hm)), hm.shape)
                e_arg.append(math.hypot(c - kp[i, 0], r - kp[i, 1]))
                xy, _ = soft_argmax(hm, rad)
                e_soft.append(float(np.hypot(*(xy - kp[i]))))
            e_soft = np.array(e_soft)
            rows.append(
                {
                    "sigma": sigma,
                    "noise_std": noise,
                    "argmax_err_px": float(np.mean(e_arg)),
                    "soft_err_px": float(e_soft.mean()),
                    "gross_pct": float(100 * np.mean(e_soft > 3)),
                    "support_px": float(np.mean(support)),
                    "grid_peak_min": math.exp(-0.5 / (2 * sigma * sigma)),
                }
            )
    return rows
