"""``hvnet train``: a plain training loop for HVNet and PVNet (DESIGN.md §4.7).

Read top to bottom: :func:`train` builds data, model, optimiser and scheduler
from the config, then alternates :func:`train_one_epoch` and :func:`evaluate`
(both plain functions that tests call directly), writing ``checkpoints/last.pt``
every epoch and ``checkpoints/best.pt`` when the monitored validation metric
improves.  :func:`run_train` is the thin Hydra entry (and the DDP launcher).

Stages (``stage=``): ``joint`` — every loss term the model has (seed 001's
``L_vf + L_sg + L_hm``); ``stage1`` — vector field + segmentation only (the
HVNet confidence net is not run; PVNet is always this); ``confidence`` — the
heatmap term on a frozen stage 1 (``trainer.freeze_stage1=true``), or every
term with stage 1 fine-tuned (``false``); start it from a stage-1 run with
``init_ckpt=…/best.pt``.

Validation (every ``trainer.val_every`` epochs, rank 0): the loss terms on
centred validation crops, then voting (Hough for an HVNet past stage 1, else
RANSAC), EPnP, and ADD(-S) < 0.1 d, 2D projection < 5 px, keypoint pixel error.

Failure: a non-finite loss raises :class:`NonFiniteLossError` naming the step
and every loss term; checkpoints already written (the last good epoch) are
kept.  Bad samples are skipped by name (``data.on_error=skip``) and counted.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, RandomSampler

from hvnet.data.dataset import batch_heatmaps, batch_vector_field, to_rgb_uint8
from hvnet.engine import checkpoint as ckpt_io
from hvnet.engine.data import ObjectInfo, build_training_data, set_epoch, skipped, write_split
from hvnet.engine.distributed import DistInfo
from hvnet.losses import heatmap_loss, keypoint_loss, segmentation_loss, total_loss, vector_field_loss

__all__ = [
    "NonFiniteLossError",
    "TrainState",
    "resolve_device",
    "build_model",
    "compute_losses",
    "train_one_epoch",
    "evaluate",
    "train",
    "run_train",
]

log = logging.getLogger(__name__)
STAGES = ("joint", "stage1", "confidence")


class NonFiniteLossError(RuntimeError):
    """The loss became NaN / inf; the message names the step and the loss terms."""


@dataclass
class TrainState:
    epoch: int = 0  # epochs completed
    global_step: int = 0  # optimiser steps taken
    best: dict = field(default_factory=dict)  # {"metric", "value", "epoch"}
    history: list = field(default_factory=list)  # one dict per epoch


# ----------------------------------------------------------------------------- setup


def resolve_device(name: str) -> torch.device:
    name = str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"trainer.device: {name!r} requested but CUDA is not available")
    return dev


def _amp_dtype(device: torch.device, name: str) -> torch.dtype:
    if name not in ("auto", "bf16", "fp16"):
        raise ValueError(f"trainer.amp_dtype: expected auto, bf16 or fp16, got {name!r}")
    if name == "fp16" or (name == "auto" and device.type == "cuda"):
        return torch.float16
    return torch.bfloat16


def autocast(device: torch.device, enabled: bool, dtype: torch.dtype):
    return torch.autocast(device.type, dtype=dtype) if enabled else nullcontext()


def build_model(model_cfg, keypoints_3d) -> torch.nn.Module:
    """Instantiate ``configs/model/*.yaml`` (Hydra ``_target_``) with the data's keypoints."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    cfg = OmegaConf.create(OmegaConf.to_container(model_cfg, resolve=True)) if not isinstance(model_cfg, dict) \
        else OmegaConf.create(model_cfg)
    kp = np.asarray(keypoints_3d, dtype=np.float64)
    if cfg.get("num_keypoints") not in (None, kp.shape[0]):
        log.info("model.num_keypoints=%s replaced by the data's K=%d", cfg.num_keypoints, kp.shape[0])
    cfg.num_keypoints = int(kp.shape[0])
    cfg.keypoints_3d = kp.tolist()
    return instantiate(cfg, _convert_="all")


def _net(model):
    return model.module if hasattr(model, "module") else model


def _is_hvnet(model) -> bool:
    from hvnet.models import HVNet

    return isinstance(_net(model), HVNet)


def configure_stage(model, stage: str, freeze_stage1: bool = True) -> None:
    """Set which parameters train for ``stage`` (requires_grad; frozen BatchNorm in eval mode)."""
    if stage not in STAGES:
        raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
    net = _net(model)
    hv = _is_hvnet(net)
    if stage == "confidence" and not hv:
        raise ValueError("stage: 'confidence' needs model=hvnet (PVNet has no confidence net)")
    net.freeze_stage1(stage == "confidence" and freeze_stage1)
    if hv:
        for p in net.confidence.parameters():
            p.requires_grad_(stage != "stage1")


def _runs_heatmaps(model, stage: str) -> bool:
    return _is_hvnet(model) and stage != "stage1"


def compute_losses(out: dict, batch: dict, loss_cfg, stage: str, sigma_px: float, frozen_stage1: bool = False,
                   voting: dict | None = None) -> dict:
    """The loss terms (name → scalar tensor) for this stage from the model output and the batch.

    Dense targets (vector field, heatmaps) are built here on the batch's device from
    ``mask`` and ``keypoints_2d`` (:func:`hvnet.data.dataset.batch_vector_field`)."""
    mask, kp2d, vis = batch["mask"], batch["keypoints_2d"], batch["visibility"]
    B, H, W = mask.shape
    w = loss_cfg.weights
    terms = {}
    if not frozen_stage1:
        vec_t = batch["vectors"] if "vectors" in batch else batch_vector_field(mask, kp2d)
        terms["vector_field"] = vector_field_loss(out["vectors"], vec_t.to(out["vectors"].dtype), mask,
                                                  beta=float(loss_cfg.get("vector_field_beta", 1.0)))
        terms["segmentation"] = segmentation_loss(out["seg_logits"], mask)
    if "heatmaps" in out and stage != "stage1":
        hm_t = batch["heatmaps"] if "heatmaps" in batch else batch_heatmaps(kp2d, H, W, sigma_px)
        terms["heatmap"] = heatmap_loss(out["heatmaps"].float(), hm_t, vis,
                                        reduction=str(loss_cfg.get("heatmap_reduction", "per_keypoint")))
        if float(w.get("keypoint", 0.0)) > 0:
            from hvnet.voting import hough_voting

            v = hough_voting(out["mask"].float(), out["vectors"].float(), out["heatmaps"].float(),
                             **(voting or {}) | {"mode": "soft"})
            terms["keypoint"] = keypoint_loss(v["keypoints"], kp2d, vis & v["valid"])
    return terms


def _make_loader(ds, batch_size: int, shuffle: bool, num_workers: int, seed: int, epoch: int, dist_info: DistInfo,
                 drop_last: bool):
    """A loader whose order depends only on (seed, epoch): exact resume, same order on every rerun."""
    if dist_info.enabled:
        from torch.utils.data.distributed import DistributedSampler

        sampler = DistributedSampler(ds, num_replicas=dist_info.world_size, rank=dist_info.rank, shuffle=shuffle,
                                     seed=seed, drop_last=drop_last)
        sampler.set_epoch(epoch)
    elif shuffle:
        g = torch.Generator()
        g.manual_seed(int(seed) * 100_003 + int(epoch))
        sampler = RandomSampler(ds, generator=g)
    else:
        sampler = None
    return DataLoader(ds, batch_size=batch_size, sampler=sampler, num_workers=num_workers,
                      drop_last=drop_last and sampler is not None and len(ds) >= batch_size,
                      persistent_workers=False, pin_memory=False)


def _to(batch: dict, device: torch.device, channels_last: bool = False) -> dict:
    out = {}
    for k, v in batch.items():
        if isinstance(v, torch.Tensor):
            v = v.to(device, non_blocking=True)
            if k == "image" and channels_last:
                v = v.contiguous(memory_format=torch.channels_last)
        out[k] = v
    return out


def _progress(iterable, enabled: bool, **kw):
    if not enabled:
        return iterable
    from tqdm.auto import tqdm

    return tqdm(iterable, dynamic_ncols=True, **kw)


# ----------------------------------------------------------------------------- one epoch


def _vote(model, out: dict, stage: str) -> dict:
    """Voting on (detached) network outputs: Hough for HVNet past stage 1, else RANSAC."""
    from hvnet.voting import hough_voting, ransac_voting

    net = _net(model)
    if _runs_heatmaps(net, stage):
        return hough_voting(out["mask"].float(), out["vectors"].float(), out["heatmaps"].float(), **net.voting)
    rv = dict(getattr(net, "voting", {})) if not _is_hvnet(net) else {}
    return ransac_voting(out["mask"].float(), out["vectors"].float(), **rv)


def _log_images(writer, tag: str, model, batch: dict, out: dict, stage: str, obj: ObjectInfo, step: int, n: int):
    from hvnet.engine.visuals import panel

    n = min(int(n), batch["image"].shape[0])
    if n <= 0:
        return
    with torch.no_grad():
        sub = {k: v[:n].detach().float() for k, v in out.items() if isinstance(v, torch.Tensor) and v.ndim >= 3}
        sub.update(_vote(model, sub, stage))
    rows = []
    for i in range(n):
        item = {k: batch[k][i].detach().cpu().double().numpy() for k in ("K", "R_m2c", "t_m2c")}
        o = {k: sub[k][i].cpu().numpy() for k in ("mask", "vectors", "keypoints") if k in sub}
        if "heatmaps" in sub:
            o["heatmaps"] = sub["heatmaps"][i].cpu().numpy()
        rows.append(panel(to_rgb_uint8(batch["image"][i]), item, o, obj.keypoints_3d, obj.model_points))
    img = np.concatenate(rows, axis=0)
    writer.add_image(tag, img, step, dataformats="HWC")


def train_one_epoch(model, loader, optimizer, *, loss_cfg, stage: str = "joint", device=torch.device("cpu"),
                    state: TrainState | None = None, sigma_px: float = 1.0, scaler=None, amp: bool = False,
                    amp_dtype: torch.dtype = torch.bfloat16, grad_clip: float | None = None, channels_last: bool = False,
                    limit: int | None = None, writer=None, log_every: int = 10, image_every: int = 0,
                    num_images: int = 2, obj: ObjectInfo | None = None, progress: bool = False,
                    frozen_stage1: bool = False, deadline: float | None = None) -> dict:
    """One pass over ``loader``: forward, loss dict, backward, (clip), step. Returns mean loss terms.

    ``state.global_step`` advances by one per optimiser step; ``deadline`` (a
    ``time.perf_counter()`` value) ends the epoch early once passed (after at least one step).  Raises
    :class:`NonFiniteLossError` (step, epoch, batch and every term) on a NaN / inf loss."""
    state = state if state is not None else TrainState()
    model.train()
    net = _net(model)
    heat = _runs_heatmaps(net, stage)
    sums: dict[str, float] = {}
    n_steps, n_images, t0 = 0, 0, time.perf_counter()
    total_batches = len(loader) if limit is None else min(len(loader), int(limit))
    bar = _progress(loader, progress, total=total_batches, leave=False, desc=f"epoch {state.epoch + 1}")
    params = [p for p in model.parameters() if p.requires_grad]
    for i, batch in enumerate(bar):
        if (limit is not None and i >= int(limit)) or (i > 0 and deadline is not None and time.perf_counter() > deadline):
            break
        t_step = time.perf_counter()
        batch = _to(batch, device, channels_last)
        with autocast(device, amp, amp_dtype):
            out = model(batch["image"], vote=False, heatmaps=heat) if _is_hvnet(net) else model(batch["image"], vote=False)
        terms = compute_losses({k: v.float() if isinstance(v, torch.Tensor) else v for k, v in out.items()}, batch,
                               loss_cfg, stage, sigma_px, frozen_stage1, getattr(net, "voting", None))
        loss, logged = total_loss(terms, loss_cfg.weights)
        if not math.isfinite(logged["total"]):
            detail = ", ".join(f"{k}={v:.6g}" for k, v in logged.items())
            raise NonFiniteLossError(
                f"non-finite loss at step {state.global_step + 1} (epoch {state.epoch + 1}, batch {i}, samples "
                f"{batch['index'].tolist()}): {detail}; stopping, the checkpoints written so far are kept")
        optimizer.zero_grad(set_to_none=True)
        if scaler is not None:
            scaler.scale(loss).backward()
            if grad_clip:
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(params, float(grad_clip))
            scaler.step(optimizer)
            scaler.update()
        else:
            loss.backward()
            if grad_clip:
                torch.nn.utils.clip_grad_norm_(params, float(grad_clip))
            optimizer.step()
        state.global_step += 1
        n_steps += 1
        bsz = int(batch["image"].shape[0])
        n_images += bsz
        for k, v in logged.items():
            sums[k] = sums.get(k, 0.0) + v
        dt = time.perf_counter() - t_step
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{logged['total']:.4f}", img_s=f"{bsz / max(dt, 1e-9):.1f}")
        if writer is not None and log_every and state.global_step % int(log_every) == 0:
            for k, v in logged.items():
                writer.add_scalar(f"train/{k}", v, state.global_step)
            writer.add_scalar("train/lr", optimizer.param_groups[0]["lr"], state.global_step)
            writer.add_scalar("train/images_per_s", bsz / max(dt, 1e-9), state.global_step)
        if writer is not None and image_every and obj is not None and state.global_step % int(image_every) == 0:
            _log_images(writer, "train/panel", model, batch, out, stage, obj, state.global_step, num_images)
    elapsed = time.perf_counter() - t0
    result = {k: v / max(n_steps, 1) for k, v in sums.items()}
    result.update(steps=n_steps, images=n_images, seconds=elapsed, images_per_s=n_images / max(elapsed, 1e-9))
    return result


# ----------------------------------------------------------------------------- validation


@torch.no_grad()
def evaluate(model, loader, *, loss_cfg, obj: ObjectInfo, stage: str = "joint", device=torch.device("cpu"),
             sigma_px: float = 1.0, limit: int | None = None, amp: bool = False,
             amp_dtype: torch.dtype = torch.bfloat16, channels_last: bool = False, progress: bool = False,
             writer=None, step: int = 0, num_images: int = 2) -> dict:
    """Validation: mean loss terms + voting → EPnP → ADD(-S)/2D-projection recalls and keypoint error.

    Returns ``{"loss/<term>", "kp_err_px", "add_s_recall", "proj2d_recall", "rot_err_deg_median",
    "trans_err_mm_median", "pnp_failures", "num_samples", "voting"}`` (no "val/" prefix)."""
    from hvnet.eval.metrics import add, adds, proj2d, rotation_error_deg, translation_error
    from hvnet.geometry import solve_pnp

    net = _net(model)
    was_training = net.training
    net.eval()
    heat = _runs_heatmaps(net, stage)
    sums: dict[str, float] = {}
    kp_err, add_err, proj_err, rot_err, tr_err = [], [], [], [], []
    failures, n_batches, n = 0, 0, 0
    metric = adds if obj.symmetric else add
    total = len(loader) if limit is None else min(len(loader), int(limit))
    for i, batch in enumerate(_progress(loader, progress, total=total, leave=False, desc="validate")):
        if limit is not None and i >= int(limit):
            break
        batch = _to(batch, device, channels_last)
        with autocast(device, amp, amp_dtype):
            out = net(batch["image"], vote=False, heatmaps=heat) if _is_hvnet(net) else net(batch["image"], vote=False)
        out = {k: v.float() for k, v in out.items()}
        terms = compute_losses(out, batch, loss_cfg, stage, sigma_px)
        _, logged = total_loss(terms, loss_cfg.weights)
        for k, v in logged.items():
            sums[k] = sums.get(k, 0.0) + v
        n_batches += 1
        v = _vote(net, out, stage)
        if writer is not None and i == 0 and num_images:
            _log_images(writer, "val/panel", net, batch, out, stage, obj, step, num_images)
        kp = v["keypoints"].cpu().double().numpy()
        valid = v["valid"].cpu().numpy()
        gt = batch["keypoints_2d"].cpu().double().numpy()
        vis = batch["visibility"].cpu().numpy()
        for b in range(kp.shape[0]):
            n += 1
            Kb = batch["K"][b].cpu().double().numpy()
            R_gt = batch["R_m2c"][b].cpu().double().numpy()
            t_gt = batch["t_m2c"][b].cpu().double().numpy()
            ok = valid[b] & vis[b]
            if ok.any():
                kp_err.append(float(np.linalg.norm(kp[b][ok] - gt[b][ok], axis=1).mean()))
            use = valid[b]
            res = solve_pnp(obj.keypoints_3d[use], kp[b][use], Kb, method="epnp") if use.sum() >= 4 else None
            if res is None or not res.success:
                failures += 1
                add_err.append(np.inf)
                proj_err.append(np.inf)
                rot_err.append(180.0)
                tr_err.append(np.inf)
                continue
            add_err.append(metric(res.R, res.t, R_gt, t_gt, obj.model_points))
            proj_err.append(proj2d(res.R, res.t, R_gt, t_gt, obj.model_points, Kb))
            rot_err.append(float(rotation_error_deg(res.R, R_gt)))
            tr_err.append(float(translation_error(res.t, t_gt)))
    if was_training:
        net.train()
    add_err, proj_err = np.asarray(add_err), np.asarray(proj_err)
    result = {f"loss/{k}": s / max(n_batches, 1) for k, s in sums.items()}
    result.update(
        kp_err_px=float(np.mean(kp_err)) if kp_err else float("nan"),
        add_s_recall=float(np.mean(add_err < 0.1 * obj.diameter_mm)) if n else 0.0,
        proj2d_recall=float(np.mean(proj_err < 5.0)) if n else 0.0,
        rot_err_deg_median=float(np.median(rot_err)) if n else float("nan"),
        trans_err_mm_median=float(np.median(tr_err)) if n else float("nan"),
        pnp_failures=failures, num_samples=n, voting="hough" if heat else "ransac",
    )
    return result


# ----------------------------------------------------------------------------- the run


def _plain_cfg(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True) if not isinstance(cfg, dict) else cfg


def _smoke_dataset(cfg, out_dir: Path) -> str:
    """debug=smoke: render a tiny BOP dataset into the run dir (once) and return its root."""
    from hvnet.common.config import packaged_config
    from hvnet.data.synth import synthesize

    root = out_dir / "smoke_data"
    if not (root / "train" / "000000" / "scene_gt.json").is_file():
        s = cfg.smoke
        synth = packaged_config("synth", [f"object={s.object}", f"num_images={int(s.num_images)}",
                                          f"out_dir={root}", f"width={int(s.width)}", f"height={int(s.height)}",
                                          "workers=1", "progress=false", "distractors.count=[0,0]",
                                          "distractors.occluder_prob=0.0", f"seed={int(cfg.seed)}"])
        synth.camera = {"fx": 0.25 * s.width * 2.2, "fy": 0.25 * s.width * 2.2, "cx": s.width / 2 - 0.5,
                        "cy": s.height / 2 - 0.5}
        synthesize(synth)
    return str(root)


def is_better(candidate: dict, best: dict, mode: str = "max", tiebreak_mode: str = "min") -> bool:
    """Whether ``candidate`` ({"value", "tiebreak"}) beats ``best`` (empty: anything does).

    An equal monitored value is decided by the tie-break metric (``trainer.monitor_tiebreak``,
    e.g. the validation keypoint error): early in a CPU run every epoch's ADD recall is 0,
    and keeping the first epoch on that tie would make ``best.pt`` the least-trained model.
    """
    if best.get("value") is None:
        return True
    value, old = float(candidate["value"]), float(best["value"])
    if value != old:
        return value > old if mode == "max" else value < old
    a, b = candidate.get("tiebreak"), best.get("tiebreak")
    if a is None or not math.isfinite(a):
        return False
    if b is None or not math.isfinite(b):
        return True
    return a < b if tiebreak_mode == "min" else a > b


def _initialise_from(model, path) -> None:
    """Load weights from ``init_ckpt`` (a full checkpoint; stage 1 only when the classes differ)."""
    c = ckpt_io.load_checkpoint(path)
    src = ckpt_io.build_model(c)
    net = _net(model)
    if type(src).__name__ == type(net).__name__ and src.hparams == net.hparams:
        net.load_state_dict(src.state_dict())
    else:
        net.stage1.load_state_dict(src.stage1.state_dict())
    log.info("initialised from %s (%s)", path, c["model"]["class"])


def train(cfg, dist_info: DistInfo = DistInfo()) -> dict:
    """Train as configured (``configs/train.yaml``); returns the summary written to ``metrics.json``.

    ``cfg.out_dir`` must be a concrete folder (``run_train`` fills it from Hydra)."""
    from omegaconf import OmegaConf

    out_dir = Path(str(cfg.out_dir))
    main = dist_info.is_main
    stage = str(cfg.stage)
    if stage not in STAGES:
        raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
    t = cfg.trainer
    device = resolve_device(t.device)
    if device.type == "cuda" and dist_info.enabled:
        device = torch.device("cuda", dist_info.local_rank)
        torch.cuda.set_device(device)
    if t.get("threads"):
        torch.set_num_threads(int(t.threads))
    if t.get("deterministic"):
        torch.use_deterministic_algorithms(True)
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out_dir / "checkpoints"

    if cfg.get("smoke") is not None and cfg.data.get("root") in (None, ""):
        if main:
            cfg.data.root = _smoke_dataset(cfg, out_dir)
        if dist_info.enabled:
            import torch.distributed as dist

            box = [cfg.data.get("root")]
            dist.broadcast_object_list(box, src=0)
            cfg.data.root = box[0]
    train_ds, val_ds, obj, split_info = build_training_data(cfg.data, seed=seed, dense_targets=False)
    if main:
        write_split(out_dir / "split.json", split_info)

    model = build_model(cfg.model, obj.keypoints_3d)
    if cfg.get("smoke") is not None and _is_hvnet(model) and cfg.smoke.get("confidence_channels"):
        model = build_model(OmegaConf.merge(cfg.model, {"confidence": {"channels": list(cfg.smoke.confidence_channels)}}),
                            obj.keypoints_3d)
    if cfg.get("init_ckpt"):
        _initialise_from(model, cfg.init_ckpt)
    frozen = stage == "confidence" and bool(t.freeze_stage1)
    configure_stage(model, stage, bool(t.freeze_stage1))
    model.to(device)
    if t.get("channels_last"):
        model.to(memory_format=torch.channels_last)
    params = [p for p in model.parameters() if p.requires_grad]
    from hydra.utils import instantiate

    optimizer = instantiate(cfg.optim)(params)
    scheduler = instantiate(cfg.sched)(optimizer) if cfg.get("sched") else None
    amp = bool(t.amp)
    amp_dtype = _amp_dtype(device, str(t.amp_dtype))
    scaler = torch.amp.GradScaler("cuda") if amp and device.type == "cuda" and amp_dtype == torch.float16 else None

    state = TrainState()
    last = ckpt_dir / "last.pt"
    if t.resume:
        if not last.is_file():
            raise FileNotFoundError(2, "trainer.resume=true: no checkpoint to resume from", str(last))
        c = ckpt_io.load_checkpoint(last)
        model.load_state_dict(c["state_dict"])
        if c.get("optimizer") is not None:
            optimizer.load_state_dict(c["optimizer"])
        if scheduler is not None and c.get("scheduler") is not None:
            scheduler.load_state_dict(c["scheduler"])
        if scaler is not None and c.get("scaler"):
            scaler.load_state_dict(c["scaler"])
        if c.get("rng"):
            ckpt_io.set_rng_state(c["rng"])
        state = TrainState(int(c["epoch"]), int(c["global_step"]), dict(c.get("best") or {}),
                           list((c.get("metrics") or {}).get("history", [])))
        log.info("resumed from %s at epoch %d, step %d", last, state.epoch, state.global_step)

    train_model = model
    if dist_info.enabled:
        from torch.nn.parallel import DistributedDataParallel as DDP

        sync_bn = t.get("sync_batchnorm", "auto")
        if device.type == "cuda" and sync_bn in ("auto", True):
            train_model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
        train_model = DDP(train_model, device_ids=[device.index] if device.type == "cuda" else None)

    writer = None
    if main and cfg.logger.enabled:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out_dir / "tb"), purge_step=state.global_step or None)
    config_plain = _plain_cfg(cfg)
    monitor, mode = str(t.monitor), str(t.monitor_mode)
    if mode not in ("max", "min"):
        raise ValueError(f"trainer.monitor_mode: expected max or min, got {mode!r}")
    d = cfg.data
    num_workers = int(d.num_workers)
    epochs = int(t.epochs)
    val_loader = _make_loader(val_ds, int(d.batch_size), False, num_workers, seed, 0, DistInfo(), False)
    progress = bool(t.progress) and main
    epoch_bar = _progress(range(state.epoch, epochs), progress, total=epochs, initial=state.epoch, desc="train")
    budget = t.get("time_budget_min")
    val_metrics: dict = {}
    stopped_early = False
    t_run = time.perf_counter()
    try:
        for epoch in epoch_bar:
            set_epoch(train_ds, epoch)
            loader = _make_loader(train_ds, int(d.batch_size), bool(t.get("shuffle", True)), num_workers, seed, epoch, dist_info, True)
            tr = train_one_epoch(
                train_model, loader, optimizer, loss_cfg=cfg.loss, stage=stage, device=device, state=state,
                sigma_px=float(d.sigma_px), scaler=scaler, amp=amp, amp_dtype=amp_dtype, grad_clip=t.get("grad_clip"),
                channels_last=bool(t.get("channels_last")), limit=t.get("limit_train_batches"), writer=writer,
                log_every=int(cfg.logger.log_every), image_every=int(cfg.logger.image_every),
                num_images=int(cfg.logger.num_images), obj=obj, progress=progress, frozen_stage1=frozen,
                deadline=None if budget is None or dist_info.enabled else t_run + 60.0 * float(budget))
            state.epoch = epoch + 1
            if scheduler is not None:
                scheduler.step()
            record = {"epoch": state.epoch, "step": state.global_step, "lr": optimizer.param_groups[0]["lr"],
                      "train": tr, "skipped_samples": skipped(train_ds)}
            out_of_time = budget is not None and (time.perf_counter() - t_run) / 60.0 >= float(budget)
            if dist_info.enabled:  # every rank must stop after the same epoch: rank 0 decides
                import torch.distributed as dist

                flag = torch.tensor([int(out_of_time)], device=device if device.type == "cuda" else "cpu")
                dist.broadcast(flag, src=0)
                out_of_time = bool(flag.item())
            final = state.epoch == epochs or out_of_time
            do_val = main and (state.epoch % max(int(t.val_every), 1) == 0 or final)
            if do_val:
                val_metrics = evaluate(model, val_loader, loss_cfg=cfg.loss, obj=obj, stage=stage, device=device,
                                       sigma_px=float(d.sigma_px), limit=t.get("limit_val_batches"), amp=amp,
                                       amp_dtype=amp_dtype, channels_last=bool(t.get("channels_last")),
                                       progress=progress, writer=writer, step=state.global_step,
                                       num_images=int(cfg.logger.num_images))
                record["val"] = val_metrics
                if writer is not None:
                    for k, v in val_metrics.items():
                        if isinstance(v, (int, float)) and math.isfinite(v):
                            writer.add_scalar(f"val/{k}", v, state.global_step)
            state.history.append(record)
            if writer is not None:
                writer.add_scalar("train/epoch_images_per_s", tr["images_per_s"], state.global_step)
                writer.flush()
            if main:
                key = monitor.removeprefix("val/")
                improved = False
                if do_val and key in val_metrics:
                    tb_key = str(t.get("monitor_tiebreak") or "").removeprefix("val/")
                    tb_value = val_metrics.get(tb_key) if tb_key else None
                    candidate = {"metric": monitor, "value": float(val_metrics[key]), "epoch": state.epoch,
                                 "tiebreak": None if tb_value is None else float(tb_value)}
                    improved = is_better(candidate, state.best, mode, str(t.get("monitor_tiebreak_mode", "min")))
                    if improved:
                        state.best = candidate
                payload = dict(obj=obj.as_dict(), input_size=tuple(d.input_size), camera_K=obj.camera_K,
                               epoch=state.epoch, global_step=state.global_step, optimizer=optimizer,
                               scheduler=scheduler, scaler=scaler, best=state.best, config=config_plain,
                               metrics={"val": val_metrics, "history": state.history})
                if state.epoch % max(int(t.get("ckpt_every", 1)), 1) == 0 or final:
                    ckpt_io.save_checkpoint(last, model, **payload)
                if improved or (final and not (ckpt_dir / "best.pt").is_file()):
                    ckpt_io.save_checkpoint(ckpt_dir / "best.pt", model, **payload)
                if progress and hasattr(epoch_bar, "set_postfix"):
                    epoch_bar.set_postfix(loss=f"{tr.get('total', float('nan')):.4f}",
                                          **({"add": f"{val_metrics['add_s_recall']:.2f}"} if val_metrics else {}))
                log.info("epoch %d/%d step %d: loss %.5f (%.1f img/s)%s", state.epoch, epochs, state.global_step,
                         tr.get("total", float("nan")), tr["images_per_s"],
                         "" if not do_val else f"; val ADD(-S) {val_metrics['add_s_recall']:.3f}, 2D "
                         f"{val_metrics['proj2d_recall']:.3f}, kp {val_metrics['kp_err_px']:.2f} px")
            if out_of_time and state.epoch < epochs:
                log.info("trainer.time_budget_min=%s reached after epoch %d: stopping", budget, state.epoch)
                stopped_early = True
                break
    finally:
        if writer is not None:
            writer.close()
    summary = {
        "stage": stage, "model": type(_net(model)).__name__, "epochs": state.epoch, "steps": state.global_step,
        "seconds": time.perf_counter() - t_run, "val": val_metrics, "best": state.best, "history": state.history,
        "object": obj.as_dict(), "device": str(device), "world_size": dist_info.world_size,
        "checkpoints": {"last": str(last), "best": str(ckpt_dir / "best.pt")},
        "amp": {"enabled": amp, "dtype": str(amp_dtype).removeprefix("torch.")} ,
        "channels_last": bool(t.get("channels_last")), "stopped_by_time_budget": stopped_early,
    }
    if main:
        from hvnet.common.io import atomic_write

        atomic_write(out_dir / "metrics.json", lambda f: f.write(json.dumps(summary, indent=1, default=str)),
                     binary=False)
    return summary


def _ddp_worker(rank: int, cfg_plain: dict, world_size: int, port: int) -> None:
    from omegaconf import OmegaConf

    from hvnet.engine.distributed import backend_for, cleanup, init_process_group

    cfg = OmegaConf.create(cfg_plain)
    logging.basicConfig(level=logging.INFO if rank == 0 else logging.WARNING)
    if not cfg.trainer.get("threads"):
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // world_size))
    backend = backend_for(resolve_device(cfg.trainer.device), str(cfg.trainer.dist_backend))
    info = init_process_group(backend, rank, world_size, port)
    try:
        train(cfg, info)
    finally:
        cleanup()


def run_train(cfg) -> dict:
    """The ``hvnet train`` entry (Hydra): fills ``out_dir``, launches DDP when asked, trains."""
    from omegaconf import OmegaConf

    from hvnet.engine.distributed import backend_for, cleanup, free_port, init_process_group, launched_by_torchrun, spawn

    try:
        out_dir = str(cfg.out_dir)  # ${hydra:runtime.output_dir} by default
    except Exception as exc:  # noqa: BLE001 - an unresolvable interpolation outside a Hydra run
        raise ValueError(f"out_dir: required outside a Hydra run ({exc})") from None
    cfg.out_dir = out_dir
    devices = int(cfg.trainer.devices)
    if launched_by_torchrun():
        import torch.distributed as dist

        info = init_process_group(backend_for(resolve_device(cfg.trainer.device), str(cfg.trainer.dist_backend)))
        box = [str(cfg.out_dir)]
        dist.broadcast_object_list(box, src=0)  # one output folder for every rank: rank 0's
        cfg.out_dir = box[0]
        try:
            return train(cfg, info)
        finally:
            cleanup()
    if devices > 1:
        plain = OmegaConf.to_container(cfg, resolve=True)
        port = int(cfg.trainer.get("dist_port") or free_port())
        spawn(_ddp_worker, devices, (plain, devices, port))
        return json.loads((Path(str(cfg.out_dir)) / "metrics.json").read_text())
    if devices < 1:
        raise ValueError(f"trainer.devices: must be ≥ 1, got {devices}")
    summary = train(cfg)
    print(json.dumps({k: summary[k] for k in ("model", "stage", "epochs", "steps", "val", "best", "checkpoints")},
                     indent=1, default=str))
    return summary
