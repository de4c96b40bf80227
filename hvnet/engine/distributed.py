"""Distributed data parallel setup: spawned from a Hydra job, or launched by torchrun.

* ``trainer.devices=N`` (N > 1) inside ``hvnet train``: :func:`spawn` starts N
  processes on this machine (``torch.multiprocessing.spawn``), each joins a
  process group over TCP on 127.0.0.1 and trains with rank = its index; the
  resolved config (with the Hydra run dir as an explicit ``out_dir``) is passed
  to every rank, so all ranks share one output folder.
* ``torchrun --nproc_per_node=N [--nnodes …] -m hvnet train …``: the launcher's
  ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` / ``MASTER_ADDR`` environment is
  used (``env://``); rank 0's output dir is broadcast to the others.

Backend: gloo on CPU, NCCL on CUDA (``trainer.dist_backend=auto``).  Rank 0
alone logs, writes TensorBoard events and checkpoints.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["DistInfo", "launched_by_torchrun", "free_port", "init_process_group", "cleanup", "spawn", "backend_for"]


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def launched_by_torchrun() -> bool:
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def backend_for(device: torch.device, requested: str = "auto") -> str:
    if requested not in ("auto", "gloo", "nccl"):
        raise ValueError(f"trainer.dist_backend: expected auto, gloo or nccl, got {requested!r}")
    if requested != "auto":
        return requested
    return "nccl" if device.type == "cuda" else "gloo"


def init_process_group(
    backend: str, rank: int | None = None, world_size: int | None = None, port: int | None = None
) -> DistInfo:
    """Join the group: explicit (rank, world_size, port) for spawned ranks, else torchrun's env."""
    if rank is None:
        rank, world_size = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
        local_rank = int(os.environ.get("LOCAL_RANK", rank))
        dist.init_process_group(backend, init_method="env://")
    else:
        local_rank = rank
        dist.init_process_group(
            backend, init_method=f"tcp://127.0.0.1:{int(port)}", rank=rank, world_size=int(world_size)
        )
    return DistInfo(rank, int(world_size), local_rank)


def cleanup() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def spawn(fn, nprocs: int, args: tuple) -> None:
    """Run ``fn(rank, *args)`` in ``nprocs`` fresh processes; re-raises a rank's failure."""
    import torch.multiprocessing as mp

    mp.spawn(fn, args=args, nprocs=int(nprocs), join=True)
