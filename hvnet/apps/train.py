"""``hvnet train``: the Hydra adapter of the training loop (``configs/train.yaml``).

:func:`run_train` is the command's entry: it fixes ``out_dir`` (Hydra's run dir), launches
DDP when asked (``trainer.devices=N`` spawns N ranks; under ``torchrun`` every rank joins
the launcher's group) and prints the summary.  :func:`train_from_config` is one rank's
run: the config → typed settings, datasets (:func:`hvnet.apps.data.build_training_data`),
model (:func:`model_from_config`), optimiser and scheduler factories, then
:func:`hvnet.engine.train.fit`.  ``debug=smoke`` (a ``smoke:`` block) renders its tiny
dataset into the run dir first (:func:`hvnet.data.smoke.make_smoke_dataset`).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import torch
from hydra.utils import get_class, instantiate
from omegaconf import OmegaConf

from hvnet.apps.data import build_training_data
from hvnet.common.plain import to_plain
from hvnet.data.smoke import make_smoke_dataset
from hvnet.engine.data import write_split
from hvnet.engine.distributed import (
    DistInfo,
    backend_for,
    cleanup,
    free_port,
    init_process_group,
    launched_by_torchrun,
    spawn,
)
from hvnet.engine.settings import LogSettings, LossSettings, TrainerSettings
from hvnet.engine.train import check_stage, fit, initialise_from, prepare_process, resolve_device

__all__ = ["model_from_config", "optimizer_factory", "run_train", "scheduler_factory", "smoke_data_root",
           "train_from_config"]

log = logging.getLogger(__name__)

#: What ``hvnet train`` prints (a subset of the summary in metrics.json).
PRINTED_KEYS = ("model", "stage", "epochs", "steps", "val", "best", "checkpoints")


def model_from_config(model_cfg, keypoints_3d) -> torch.nn.Module:
    """Instantiate ``configs/model/*.yaml`` (Hydra ``_target_``) with the data's keypoints (K, 3) mm
    (``num_keypoints`` becomes K)."""
    cfg = OmegaConf.create(to_plain(model_cfg))
    kp = np.asarray(keypoints_3d, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 3:
        raise ValueError(f"keypoints_3d: expected (K, 3) mm, got shape {kp.shape}")
    if cfg.get("num_keypoints") not in (None, kp.shape[0]):
        log.info("model.num_keypoints=%s replaced by the data's K=%d", cfg.num_keypoints, kp.shape[0])
    cfg.num_keypoints = int(kp.shape[0])
    cfg.keypoints_3d = kp.tolist()
    return instantiate(cfg, _convert_="all")


def _smoke_model_config(model_cfg, smoke):
    """debug=smoke: a narrow confidence net (``smoke.confidence_channels``) for a heatmap model."""
    channels = None if smoke is None else smoke.confidence_channels
    if not channels or not get_class(str(model_cfg._target_)).predicts_heatmaps:
        return model_cfg
    return OmegaConf.merge(model_cfg, {"confidence": {"channels": list(channels)}})


def optimizer_factory(optim_cfg):
    """``configs/optim/*.yaml`` (``_partial_``) → ``params → torch.optim.Optimizer``."""
    return instantiate(optim_cfg)


def scheduler_factory(sched_cfg):
    """``configs/sched/*.yaml`` (``_partial_``) → ``optimizer → scheduler``; None for no scheduler."""
    return instantiate(sched_cfg) if sched_cfg else None


def smoke_data_root(smoke, out_dir: Path, seed: int) -> str:
    """debug=smoke: render ``smoke.num_images`` views of ``smoke.object`` into ``out_dir/smoke_data``
    (once; a rerun in the same folder reuses them) and return that root."""
    root = Path(out_dir) / "smoke_data"
    if not (root / "train" / "000000" / "scene_gt.json").is_file():
        make_smoke_dataset(root, object=str(smoke.object), num_images=int(smoke.num_images), width=int(smoke.width),
                           height=int(smoke.height), seed=int(seed), split="train")
    return str(root)


def _fill_smoke_root(cfg, out_dir: Path, dist_info: DistInfo) -> None:
    """``data.root`` of a smoke run without one: rank 0 renders, every rank gets its path."""
    if cfg.smoke is None or cfg.data.root not in (None, ""):
        return
    if dist_info.is_main:
        cfg.data.root = smoke_data_root(cfg.smoke, out_dir, int(cfg.seed))
    if dist_info.enabled:
        import torch.distributed as dist

        box = [cfg.data.root]
        dist.broadcast_object_list(box, src=0)
        cfg.data.root = box[0]


def train_from_config(cfg, dist_info: DistInfo | None = None) -> dict:
    """Train as configured (``configs/train.yaml``) on this rank; returns the summary written to
    ``metrics.json`` (:func:`hvnet.engine.train.fit`).

    ``cfg.out_dir`` must be a concrete folder (:func:`run_train` fills it from Hydra).
    dist_info: this rank of a DDP group (None: one process)."""
    dist_info = DistInfo() if dist_info is None else dist_info
    out_dir = Path(str(cfg.out_dir))
    stage = check_stage(str(cfg.stage))
    trainer = TrainerSettings.from_mapping(cfg.trainer)
    seed = int(cfg.seed)
    device = prepare_process(trainer, seed, dist_info)
    out_dir.mkdir(parents=True, exist_ok=True)
    _fill_smoke_root(cfg, out_dir, dist_info)
    data = build_training_data(cfg.data, seed=seed)
    if dist_info.is_main:
        write_split(out_dir / "split.json", data.split)
    model = model_from_config(_smoke_model_config(cfg.model, cfg.smoke), data.obj.keypoints_3d)
    if cfg.init_ckpt:
        initialise_from(model, cfg.init_ckpt)
    d = cfg.data
    return fit(model, data.train, data.val, data.obj, out_dir=out_dir, optimizer=optimizer_factory(cfg.optim),
               scheduler=scheduler_factory(cfg.get("sched")), loss=LossSettings.from_mapping(cfg.loss),
               trainer=trainer, logger=LogSettings.from_mapping(cfg.logger), stage=stage,
               batch_size=int(d.batch_size), num_workers=int(d.num_workers), sigma_px=float(d.sigma_px),
               input_size=tuple(d.input_size), seed=seed, camera_K=data.camera_K, config=to_plain(cfg),
               device=device, dist_info=dist_info)


def _ddp_worker(rank: int, cfg_plain: dict, world_size: int, port: int) -> None:
    cfg = OmegaConf.create(cfg_plain)
    logging.basicConfig(level=logging.INFO if rank == 0 else logging.WARNING)
    if not cfg.trainer.threads:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // world_size))
    backend = backend_for(resolve_device(cfg.trainer.device), str(cfg.trainer.dist_backend))
    info = init_process_group(backend, rank, world_size, port)
    try:
        train_from_config(cfg, info)
    finally:
        cleanup()


def _under_torchrun(cfg) -> dict:
    """One rank of ``torchrun … -m hvnet train``: the launcher's group, rank 0's output folder."""
    import torch.distributed as dist

    info = init_process_group(backend_for(resolve_device(cfg.trainer.device), str(cfg.trainer.dist_backend)))
    box = [str(cfg.out_dir)]
    dist.broadcast_object_list(box, src=0)  # one output folder for every rank: rank 0's
    cfg.out_dir = box[0]
    try:
        return train_from_config(cfg, info)
    finally:
        cleanup()


def run_train(cfg) -> dict:
    """The ``hvnet train`` entry (Hydra): fills ``out_dir``, launches DDP when asked, trains.

    Returns the summary (``metrics.json``: ``stage, model, epochs, steps, seconds, val, best,
    history, object, device, world_size, checkpoints, amp, channels_last,
    stopped_by_time_budget``); a single-process run also prints its :data:`PRINTED_KEYS`."""
    try:
        out_dir = str(cfg.out_dir)  # ${hydra:runtime.output_dir} by default
    except Exception as exc:  # noqa: BLE001 - an unresolvable interpolation outside a Hydra run
        raise ValueError(f"out_dir: required outside a Hydra run ({exc})") from None
    cfg.out_dir = out_dir
    if launched_by_torchrun():
        return _under_torchrun(cfg)
    devices = int(cfg.trainer.devices)
    if devices < 1:
        raise ValueError(f"trainer.devices: must be ≥ 1, got {devices}")
    if devices > 1:
        plain = OmegaConf.to_container(cfg, resolve=True)
        port = int(cfg.trainer.dist_port or free_port())
        spawn(_ddp_worker, devices, (plain, devices, port))
        return json.loads((Path(str(cfg.out_dir)) / "metrics.json").read_text())
    summary = train_from_config(cfg)
    print(json.dumps({k: summary[k] for k in PRINTED_KEYS}, indent=1, default=str))
    return summary

