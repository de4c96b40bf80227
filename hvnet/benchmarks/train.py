"""Training throughput: images/s of one optimiser step (forward + backward + Adam) for HVNet and PVNet,
and the speed-up of 2-process DDP (gloo) over one process on the same cores.

Inputs are fixed random tensors with realistic targets (a disc mask, keypoints inside it), so the
numbers are the model's, not the data loader's; every number is measured in the run that prints it.
The loss is the training loop's (:func:`hvnet.engine.train.compute_losses`) with the packaged
``configs/loss/default.yaml`` settings unless a :class:`~hvnet.engine.settings.LossSettings` is given.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from hvnet.common.config import load_config
from hvnet.engine.distributed import free_port
from hvnet.engine.settings import LossSettings
from hvnet.engine.train import compute_losses
from hvnet.losses import total_loss
from hvnet.models import HVNet, PVNet

__all__ = ["default_loss", "make_batch", "step_throughput", "ddp_throughput", "run"]


def make_batch(batch: int, height: int, width: int, num_keypoints: int = 9, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    ys, xs = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    r = 0.3 * min(height, width)
    mask = (((xs - width / 2) ** 2 + (ys - height / 2) ** 2) < r * r).float().expand(batch, height, width).clone()
    kp = torch.tensor([width / 2, height / 2]) + (torch.rand(batch, num_keypoints, 2, generator=g) - 0.5) * r
    return {
        "image": torch.randn(batch, 3, height, width, generator=g),
        "mask": mask,
        "keypoints_2d": kp,
        "visibility": torch.ones(batch, num_keypoints, dtype=torch.bool),
    }


def _model(kind: str, output_stride: int = 8):
    kp = np.random.default_rng(0).normal(size=(9, 3)) * 50
    cls = HVNet if kind == "hvnet" else PVNet
    return cls(num_keypoints=9, keypoints_3d=kp, backbone={"output_stride": output_stride})


def default_loss() -> LossSettings:
    """The loss settings ``hvnet train`` uses by default (``configs/loss/default.yaml``)."""
    return LossSettings.from_mapping(load_config("train").loss)


def _step_fn(model, batch, loss: LossSettings, amp_dtype=None, channels_last=False):
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    image = batch["image"].contiguous(memory_format=torch.channels_last) if channels_last else batch["image"]
    if channels_last:
        model.to(memory_format=torch.channels_last)

    def step():
        ctx = torch.autocast("cpu", dtype=amp_dtype) if amp_dtype is not None else torch.autocast("cpu", enabled=False)
        with ctx:
            out = model(image, vote=False)
        out = {k: v.float() for k, v in out.items()}
        total, _ = total_loss(compute_losses(out, batch, loss, "joint", 1.0, model=model), loss.weights)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()

    return step


def step_throughput(
    kind: str,
    batch: int,
    height: int,
    width: int,
    steps: int = 5,
    warmup: int = 2,
    amp_dtype=None,
    channels_last: bool = False,
    output_stride: int = 8,
    loss: LossSettings | None = None,
) -> dict:
    """Median seconds and images/s of one optimiser step of ``kind`` (hvnet | pvnet) on a (batch, 3, H, W)
    input; loss: None for :func:`default_loss`."""
    torch.manual_seed(0)
    model = _model(kind, output_stride).train()
    step = _step_fn(model, make_batch(batch, height, width), loss or default_loss(), amp_dtype, channels_last)
    for _ in range(warmup):
        step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    return {
        "model": kind,
        "input": f"{height}x{width}",
        "batch": batch,
        "output_stride": output_stride,
        "precision": "fp32" if amp_dtype is None else str(amp_dtype).removeprefix("torch."),
        "channels_last": channels_last,
        "threads": torch.get_num_threads(),
        "s_per_step": med,
        "images_per_s": batch / med,
    }


def _ddp_rank(rank, world, port, kind, batch, height, width, steps, warmup, result_path, loss: LossSettings):
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel as DDP

    torch.set_num_threads(max(1, (os.cpu_count() or 2) // world))
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    torch.manual_seed(0)
    model = DDP(_model(kind).train())
    b = make_batch(batch, height, width, seed=rank)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step():
        out = model(b["image"], vote=False)
        total, _ = total_loss(compute_losses(out, b, loss, "joint", 1.0, model=model), loss.weights)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()

    for _ in range(warmup):
        step()
    dist.barrier()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    dist.barrier()
    dt = time.perf_counter() - t0
    if rank == 0:
        with open(result_path, "w") as f:
            f.write(str(dt / steps))
    dist.destroy_process_group()


def ddp_throughput(
    kind: str,
    batch_per_rank: int,
    height: int,
    width: int,
    world: int = 2,
    steps: int = 5,
    warmup: int = 2,
    loss: LossSettings | None = None,
) -> dict:
    """Seconds per step and images/s of ``world`` gloo ranks (``batch_per_rank`` each) spawned here."""
    import tempfile

    import torch.multiprocessing as mp

    loss = loss or default_loss()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "t.txt")
        mp.spawn(
            _ddp_rank,
            args=(world, free_port(), kind, batch_per_rank, height, width, steps, warmup, path, loss),
            nprocs=world,
            join=True,
        )
        s = float(open(path).read())
    return {
        "model": kind,
        "input": f"{height}x{width}",
        "batch": batch_per_rank * world,
        "world_size": world,
        "threads_per_rank": max(1, (os.cpu_count() or 2) // world),
        "s_per_step": s,
        "images_per_s": batch_per_rank * world / s,
    }


def run(
    height: int = 128,
    width: int = 128,
    batch: int = 8,
    steps: int = 5,
    threads: int = 2,
    with_bf16: bool = True,
    with_ddp: bool = True,
    loss: LossSettings | None = None,
) -> dict:
    """Every row of docs/BENCHMARKS.md's training table: ``{"steps": [...], "ddp": [...]}``."""
    torch.set_num_threads(threads)
    loss = loss or default_loss()
    rows = []
    for kind in ("hvnet", "pvnet"):
        rows.append(step_throughput(kind, batch, height, width, steps, loss=loss))
        rows.append(step_throughput(kind, batch, height, width, steps, channels_last=True, loss=loss))
        if with_bf16:
            rows.append(
                step_throughput(
                    kind, batch, height, width, steps, amp_dtype=torch.bfloat16, channels_last=True, loss=loss
                )
            )
    rows.append(step_throughput("hvnet", batch, height, width, steps, output_stride=16, loss=loss))
    ddp = []
    if with_ddp:
        for kind in ("hvnet", "pvnet"):
            single = next(r for r in rows if r["model"] == kind and r["precision"] == "fp32" and not r["channels_last"])
            d = ddp_throughput(kind, batch // 2, height, width, 2, steps, loss=loss)
            d["speedup_vs_1_process"] = d["images_per_s"] / single["images_per_s"]
            ddp.append(d)
    return {"steps": rows, "ddp": ddp}
