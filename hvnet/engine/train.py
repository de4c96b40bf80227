"""The plain training loop for HVNet and PVNet (docs/ARCHITECTURE.md §4.7).

Read top to bottom: :func:`fit` trains a built model on built datasets — stage setup,
optimiser and scheduler from factories, resume, DDP wrapping, then alternates
:func:`train_one_epoch` and :func:`evaluate` (both plain functions that tests call
directly), writing ``checkpoints/last.pt`` every epoch and ``checkpoints/best.pt`` when
the monitored validation metric improves, and ``metrics.json`` at the end.  Every
setting is typed (:mod:`hvnet.engine.settings`); ``hvnet train`` (the config → model,
data and settings step, the DDP launcher) is :func:`hvnet.apps.train.run_train`.

Models: the loop knows a model only by the model contract (:class:`hvnet.models.KeypointModel`,
docs/ARCHITECTURE.md §2.4), never by its name: it checks ``stage`` against the model's
``stages``, lets :meth:`~hvnet.models.KeypointModel.configure_stage` set which parameters train,
calls ``model(image, vote=False, stage=stage[, localize=frames])``, computes the loss terms
:meth:`~hvnet.models.KeypointModel.loss_terms` names (:func:`compute_losses`) and validates on
:meth:`~hvnet.models.KeypointModel.vote`'s keypoints.

Stages (``stage=``) of the packaged models (:data:`STAGES`): ``joint`` — every loss term the
model has (HVNet: the HVNet paper's ``L_vf + L_sg + L_hm``); ``stage1`` — vector field +
segmentation only (HVNet's confidence net is not run; PVNet is always this); ``confidence`` —
HVNet's heatmap term on a frozen stage 1 (``freeze_stage1=True``), or every term with stage 1
fine-tuned (``False``); start it from a stage-1 run with :func:`initialise_from`.

Validation (every ``val_every`` epochs, rank 0): the loss terms on centred validation
crops, then the model's voting (HVNet: Hough past stage 1, else RANSAC), EPnP through
the one keypoints → pose policy (:func:`hvnet.pose.keypoints_to_pose`), and
ADD(-S) < 0.1 d, 2D projection < 5 px, keypoint pixel error (scored in :mod:`hvnet.engine.scoring`;
the best checkpoint's comparison is :mod:`hvnet.engine.best`).  The device, thread, seed and AMP
setup is :mod:`hvnet.engine.device` (``resolve_device``, ``prepare_process``, ``amp_dtype_for`` and
``autocast`` are re-exported here).

Failure: a non-finite loss raises :class:`NonFiniteLossError` naming the step and every
loss term; checkpoints already written (the last good epoch) are kept.  Bad samples are
skipped by name (``on_error=skip`` of the dataset) and counted in the batches
(:mod:`hvnet.engine.data`): a training epoch's ``skipped`` (a bad sample is replaced by
the next good one), a validation's ``skipped`` (a bad sample is left out, never
replaced), both in the log line of the epoch and in ``metrics.json`` (``train_skipped``,
``val_skipped``).

Run directory: a start (resume or not) first removes the temporary files an interrupted
checkpoint or metrics write left (:func:`~hvnet.engine.rundir.remove_orphaned_temp_files`).  A resume
(``trainer.resume``) refuses a checkpoint whose architecture differs from the configured
one, naming each setting that differs (:func:`~hvnet.engine.rundir.resume_conflicts`), and a run that already
reached ``trainer.epochs`` is reported as finished and left as it is (its ``metrics.json``
keeps the last validation).  ``metrics.json`` is strict JSON: a number that is undefined
(no valid keypoint, at least half the PnP solves failed) is ``null`` with its reason in the
``"nulls"`` map beside it.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, RandomSampler

from hvnet import checkpoint as ckpt_io
from hvnet.common.checks import check_int
from hvnet.common.io import NoSpaceError, atomic_write
from hvnet.common.plain import to_plain
from hvnet.common.tables import fmt_number
from hvnet.data.samples.dataset import batch_heatmaps, batch_vector_field, to_rgb_uint8
from hvnet.engine.best import candidate, is_better
from hvnet.engine.data import CountingSkips, ValidationSamples, batch_skipped, collate_validation, set_epoch
from hvnet.engine.device import amp_dtype_for, autocast, grad_scaler, prepare_process, resolve_device
from hvnet.engine.distributed import DistInfo
from hvnet.engine.ema import WeightEma
from hvnet.engine.rundir import (
    refuse_resume_conflicts,
    remove_orphaned_temp_files,
    resume_checkpoint,
    resume_conflicts,
    strict_metrics,
)
from hvnet.engine.schedule import RunClock
from hvnet.engine.scoring import PoseErrors, box_hits, score_batch
from hvnet.engine.settings import LogSettings, LossSettings, TrainerSettings
from hvnet.losses import (
    heatmap_loss,
    keypoint_loss,
    localizer_loss,
    proxy_voting_loss,
    segmentation_loss,
    total_loss,
    vector_field_loss,
)
from hvnet.pose import ObjectInfo

__all__ = [
    "STAGES",
    "NonFiniteLossError",
    "TrainState",
    "amp_dtype_for",
    "autocast",
    "check_stage",
    "compute_losses",
    "configure_stage",
    "evaluate",
    "fit",
    "initialise_from",
    "is_better",
    "make_loader",
    "make_val_loader",
    "prepare_process",
    "resolve_device",
    "train_one_epoch",
    "vote",
]

log = logging.getLogger(__name__)
#: The stages of the packaged models (a model's own are its ``stages``).
STAGES = ("joint", "stage1", "confidence")
_ONE_PROCESS = DistInfo()  # the defaults of the typed arguments below (frozen values)
_CPU = torch.device("cpu")


class NonFiniteLossError(RuntimeError):
    """The loss became NaN / inf; the message names the step and the loss terms."""


@dataclass
class TrainState:
    epoch: int = 0  # epochs completed
    global_step: int = 0  # optimiser steps taken
    best: dict = field(default_factory=dict)  # {"metric", "value", "epoch"}
    history: list = field(default_factory=list)  # one dict per epoch


def check_stage(stage: str, model=None) -> str:
    """``stage`` if it is one of ``model``'s ``stages`` (None: of :data:`STAGES`, the packaged
    models'); ``ValueError`` naming it otherwise."""
    if model is not None:
        return _net(model).check_stage(stage)
    if stage not in STAGES:
        raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
    return stage


def _net(model):
    return model.module if hasattr(model, "module") else model


def _forward(model, image: torch.Tensor, stage: str, localize: torch.Tensor | None = None) -> dict:
    """The network outputs the losses of ``stage`` need, no voting (through ``model``'s own call,
    so a DDP wrapper synchronises); ``localize``: the batch's whole frames for the model's
    localiser (zoom-in pass 1), or None."""
    if localize is not None and getattr(_net(model), "localizer", None) is None:
        localize = None
    extra = {} if localize is None else {"localize": localize}
    return model(image, vote=False, stage=stage, **extra)


def configure_stage(model, stage: str, freeze_stage1: bool = True) -> None:
    """Set which parameters train for ``stage`` (the model's
    :meth:`~hvnet.models.KeypointModel.configure_stage`: requires_grad, frozen BatchNorm in eval mode)."""
    _net(model).configure_stage(stage, freeze_stage1)


def initialise_from(model, path) -> None:
    """Load weights from a full checkpoint at ``path`` (only stage 1 when the checkpoint's recorded
    model — import path and arguments — differs from ``model``'s, e.g. a PVNet stage 1 into an
    HVNet; both must then have a ``stage1``).  Not a resume."""
    c = ckpt_io.load_checkpoint(path)
    src = ckpt_io.build_model(c)
    net = _net(model)
    target, args = ckpt_io.model_target(c["model"])
    if (target, args) == ckpt_io.model_target(ckpt_io.model_description(net)):
        net.load_state_dict(src.state_dict())
    elif isinstance(getattr(net, "stage1", None), torch.nn.Module) and hasattr(src, "stage1"):
        net.stage1.load_state_dict(src.stage1.state_dict())
    else:
        raise ValueError(f"init_ckpt: {path} holds another network ({target}) and the two share no stage1 to load")
    log.info("initialised from %s (%s)", path, target)


def _vector_field_term(out, batch, loss, **_):
    mask, kp2d = batch["mask"], batch["keypoints_2d"]
    vec_t = batch["vectors"] if "vectors" in batch else batch_vector_field(mask, kp2d)
    return vector_field_loss(out["vectors"], vec_t.to(out["vectors"].dtype), mask, beta=loss.vector_field_beta)


def _proxy_voting_term(out, batch, **_):
    return proxy_voting_loss(out["vectors"], batch["keypoints_2d"], batch["mask"])


def _segmentation_term(out, batch, **_):
    return segmentation_loss(out["seg_logits"], batch["mask"])


def _heatmap_term(out, batch, loss, sigma_px, **_):
    H, W = batch["mask"].shape[-2:]
    hm_t = batch["heatmaps"] if "heatmaps" in batch else batch_heatmaps(batch["keypoints_2d"], H, W, sigma_px)
    return heatmap_loss(out["heatmaps"].float(), hm_t, batch["visibility"], reduction=loss.heatmap_reduction)


def _keypoint_term(out, batch, model, stage, **_):
    v = _net(model).vote(out, stage, differentiable=True)
    return keypoint_loss(v["keypoints"], batch["keypoints_2d"], batch["visibility"] & v["valid"])


def _localizer_term(out, batch, **_):
    return localizer_loss(out["loc_logits"], batch["loc_mask"])


#: Terms computed only with a weight > 0 (the others are logged even at weight 0).
_OPTIONAL_TERMS = ("keypoint", "proxy_voting")

#: How each loss term a model names (:meth:`~hvnet.models.KeypointModel.loss_terms`) is computed.
_TERMS = {
    "vector_field": _vector_field_term,
    "proxy_voting": _proxy_voting_term,
    "segmentation": _segmentation_term,
    "heatmap": _heatmap_term,
    "keypoint": _keypoint_term,
    "localizer": _localizer_term,
}


def compute_losses(
    out: dict,
    batch: dict,
    loss: LossSettings,
    stage: str,
    sigma_px: float,
    *,
    model,
    frozen_stage1: bool = False,
) -> dict:
    """The loss terms (name → scalar tensor) ``model`` trains in ``stage``
    (:meth:`~hvnet.models.KeypointModel.loss_terms`, with ``frozen_stage1`` as the run's
    ``trainer.freeze_stage1``) from its output ``out`` and the batch.

    Dense targets (vector field, heatmaps) are built here on the batch's device from
    ``mask`` and ``keypoints_2d`` (:func:`hvnet.data.samples.dataset.batch_vector_field`).  The
    ``keypoint`` term (L1 on the model's differentiable votes) and the ``proxy_voting`` term
    (:func:`hvnet.losses.proxy_voting_loss`) are computed only with a weight > 0,
    the ``localizer`` term only when ``out`` has ``loc_logits`` and the batch ``loc_mask``."""
    names = _net(model).loss_terms(stage, frozen_stage1)
    unknown = [n for n in names if n not in _TERMS]
    if unknown:
        raise ValueError(f"model: names the loss terms {unknown}; the loop computes {list(_TERMS)}")
    terms = {}
    for name in names:
        if name in _OPTIONAL_TERMS and not loss.weights[name] > 0:  # weight 0: the term is off
            continue
        if name == "localizer" and not ("loc_logits" in out and "loc_mask" in batch):
            continue
        terms[name] = _TERMS[name](out, batch, loss=loss, sigma_px=sigma_px, model=model, stage=stage)
    return terms


def make_loader(
    ds, batch_size: int, shuffle: bool, num_workers: int, seed: int, epoch: int, dist_info: DistInfo, drop_last: bool
) -> DataLoader:
    """A training loader whose order depends only on (seed, epoch): exact resume, same order on every rerun.

    Its batches carry ``skipped`` per item (:class:`~hvnet.engine.data.CountingSkips`)."""
    ds = CountingSkips(ds)
    if dist_info.enabled:
        from torch.utils.data.distributed import DistributedSampler

        sampler = DistributedSampler(
            ds, num_replicas=dist_info.world_size, rank=dist_info.rank, shuffle=shuffle, seed=seed, drop_last=drop_last
        )
        sampler.set_epoch(epoch)
    elif shuffle:
        g = torch.Generator()
        g.manual_seed(int(seed) * 100_003 + int(epoch))
        sampler = RandomSampler(ds, generator=g)
    else:
        sampler = None
    return DataLoader(
        ds,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        drop_last=drop_last and sampler is not None and len(ds) >= batch_size,
        persistent_workers=False,
        pin_memory=False,
    )


def make_val_loader(ds, batch_size: int, num_workers: int) -> DataLoader:
    """The validation loader: every sample once, in order; a bad one is left out of its batch and
    counted in the batch's ``skipped``, never replaced (:class:`~hvnet.engine.data.ValidationSamples`)."""
    return DataLoader(
        ValidationSamples(ds),
        batch_size=batch_size,
        shuffle=False,
        num_workers=num_workers,
        collate_fn=collate_validation,
        persistent_workers=False,
        pin_memory=False,
    )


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


def vote(model, out: dict, stage: str) -> dict:
    """The model's voting on (detached) network outputs (:meth:`~hvnet.models.KeypointModel.vote`:
    HVNet Hough past stage 1, else RANSAC; PVNet RANSAC with its own voting arguments)."""
    return _net(model).vote({k: v.detach() if isinstance(v, torch.Tensor) else v for k, v in out.items()}, stage)


def _log_images(writer, tag: str, model, batch: dict, out: dict, stage: str, obj: ObjectInfo, step: int, n: int):
    from hvnet.engine.visuals import panel

    n = min(int(n), batch["image"].shape[0])
    if n <= 0:
        return
    with torch.no_grad():
        sub = {k: v[:n].detach().float() for k, v in out.items() if isinstance(v, torch.Tensor) and v.ndim >= 3}
        sub.update(vote(model, sub, stage))
    rows = []
    for i in range(n):
        item = {k: batch[k][i].detach().cpu().double().numpy() for k in ("K", "R_m2c", "t_m2c")}
        o = {k: sub[k][i].cpu().numpy() for k in ("mask", "vectors", "keypoints") if k in sub}
        if "heatmaps" in sub:
            o["heatmaps"] = sub["heatmaps"][i].cpu().numpy()
        rows.append(panel(to_rgb_uint8(batch["image"][i]), item, o, obj.keypoints_3d, obj.model_points))
    img = np.concatenate(rows, axis=0)
    writer.add_image(tag, img, step, dataformats="HWC")


def _backward_step(loss, optimizer, params, scaler, grad_clip: float | None) -> None:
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


def _check_finite(logged: dict, state: TrainState, i: int, batch: dict) -> None:
    if not math.isfinite(logged["total"]):
        detail = ", ".join(f"{k}={v:.6g}" for k, v in logged.items())
        raise NonFiniteLossError(
            f"non-finite loss at step {state.global_step + 1} (epoch {state.epoch + 1}, batch {i}, samples "
            f"{batch['index'].tolist()}): {detail}; stopping, the checkpoints written so far are kept"
        )


def _log_step(writer, logged: dict, optimizer, state: TrainState, images_per_s: float) -> None:
    for k, v in logged.items():
        writer.add_scalar(f"train/{k}", v, state.global_step)
    writer.add_scalar("train/lr", optimizer.param_groups[0]["lr"], state.global_step)
    writer.add_scalar("train/images_per_s", images_per_s, state.global_step)


def train_one_epoch(
    model,
    loader,
    optimizer,
    *,
    loss: LossSettings,
    stage: str,
    device: torch.device = _CPU,
    state: TrainState | None = None,
    sigma_px: float,
    scaler=None,
    amp: bool = False,
    amp_dtype: torch.dtype = torch.bfloat16,
    grad_clip: float | None = None,
    channels_last: bool = False,
    limit: int | None = None,
    writer=None,
    log_every: int,
    image_every: int = 0,
    num_images: int,
    obj: ObjectInfo | None = None,
    progress: bool = False,
    frozen_stage1: bool = False,
    deadline: float | None = None,
    on_step: Callable[[int], None] | None = None,
) -> dict:
    """One pass over ``loader``: forward, loss dict, backward, (clip), step. Returns mean loss terms
    plus ``steps``, ``images``, ``seconds``, ``images_per_s`` and ``skipped`` (the bad samples the
    dataset replaced, from the batches' ``skipped``: :func:`make_loader`).

    ``state.global_step`` advances by one per optimiser step; ``deadline`` (a
    ``time.perf_counter()`` value) ends the epoch early once passed (after at least one step);
    ``on_step(global_step)`` runs after every optimiser step (the per-step schedule).  Raises
    :class:`NonFiniteLossError` (step, epoch, batch and every term) on a NaN / inf loss."""
    state = state if state is not None else TrainState()
    model.train()
    net = _net(model)
    sums: dict[str, float] = {}
    n_steps, n_images, n_skipped, t0 = 0, 0, 0, time.perf_counter()
    total_batches = len(loader) if limit is None else min(len(loader), int(limit))
    bar = _progress(loader, progress, total=total_batches, leave=False, desc=f"epoch {state.epoch + 1}")
    params = [p for p in model.parameters() if p.requires_grad]
    for i, batch in enumerate(bar):
        past_deadline = i > 0 and deadline is not None and time.perf_counter() > deadline
        if (limit is not None and i >= int(limit)) or past_deadline:
            break
        t_step = time.perf_counter()
        n_skipped += batch_skipped(batch)
        batch = _to(batch, device, channels_last)
        with autocast(device, amp, amp_dtype):
            out = _forward(model, batch["image"], stage, batch.get("loc_image"))
        terms = compute_losses(
            {k: v.float() if isinstance(v, torch.Tensor) else v for k, v in out.items()},
            batch,
            loss,
            stage,
            sigma_px,
            model=net,
            frozen_stage1=frozen_stage1,
        )
        total, logged = total_loss(terms, loss.weights)
        _check_finite(logged, state, i, batch)
        _backward_step(total, optimizer, params, scaler, grad_clip)
        state.global_step += 1
        if on_step is not None:
            on_step(state.global_step)
        n_steps += 1
        bsz = int(batch["image"].shape[0])
        n_images += bsz
        for k, v in logged.items():
            sums[k] = sums.get(k, 0.0) + v
        rate = bsz / max(time.perf_counter() - t_step, 1e-9)
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{logged['total']:.4f}", img_s=f"{rate:.1f}")
        if writer is not None and log_every and state.global_step % int(log_every) == 0:
            _log_step(writer, logged, optimizer, state, rate)
        if writer is not None and image_every and obj is not None and state.global_step % int(image_every) == 0:
            _log_images(writer, "train/panel", model, batch, out, stage, obj, state.global_step, num_images)
    elapsed = time.perf_counter() - t0
    result = {k: v / max(n_steps, 1) for k, v in sums.items()}
    result.update(
        steps=n_steps, images=n_images, seconds=elapsed, images_per_s=n_images / max(elapsed, 1e-9), skipped=n_skipped
    )
    return result


@torch.no_grad()
def evaluate(
    model,
    loader,
    *,
    loss: LossSettings,
    obj: ObjectInfo,
    stage: str,
    device: torch.device = _CPU,
    sigma_px: float,
    limit: int | None = None,
    amp: bool = False,
    amp_dtype: torch.dtype = torch.bfloat16,
    channels_last: bool = False,
    progress: bool = False,
    writer=None,
    step: int = 0,
    num_images: int,
) -> dict:
    """Validation: mean loss terms + voting → EPnP → ADD(-S)/2D-projection recalls and keypoint error.

    obj needs ``model_points``.  Returns ``{"loss/<term>", "kp_err_px", "add_s_recall", "proj2d_recall",
    "rot_err_deg_median", "trans_err_mm_median", "pnp_failures", "num_samples", "skipped", "voting"}`` (no
    "val/" prefix; ``"nulls"``: why a number is None, present only when one is).  ``num_samples``: the
    samples scored, each once; ``skipped``: the bad ones left out (the batches' ``skipped``, from
    :func:`make_val_loader`), never replaced by another sample."""
    if obj.model_points is None:
        raise ValueError("obj: model_points required for ADD(-S) (ObjectInfo.with_model_points)")
    net = _net(model)
    was_training = net.training
    net.eval()
    sums: dict[str, float] = {}
    errors, n_batches, n_skipped, panel_done = PoseErrors(), 0, 0, False
    loc_hits: list[bool] = []
    total = len(loader) if limit is None else min(len(loader), int(limit))
    for i, batch in enumerate(_progress(loader, progress, total=total, leave=False, desc="validate")):
        if limit is not None and i >= int(limit):
            break
        n_skipped += batch_skipped(batch)
        if "image" not in batch:  # every sample of this batch failed to load
            continue
        batch = _to(batch, device, channels_last)
        with autocast(device, amp, amp_dtype):
            out = _forward(net, batch["image"], stage, batch.get("loc_image"))
        out = {k: v.float() for k, v in out.items()}
        if "loc_logits" in out:
            loc_hits += box_hits(out["loc_logits"], batch["loc_mask"])
        _, logged = total_loss(compute_losses(out, batch, loss, stage, sigma_px, model=net), loss.weights)
        for k, v in logged.items():
            sums[k] = sums.get(k, 0.0) + v
        n_batches += 1
        voted = vote(net, out, stage)
        if writer is not None and not panel_done and num_images:
            _log_images(writer, "val/panel", net, batch, out, stage, obj, step, num_images)
            panel_done = True
        score_batch(errors, voted, batch, obj)
    if was_training:
        net.train()
    result = {f"loss/{k}": s / max(n_batches, 1) for k, s in sums.items()}
    result.update(errors.summary(obj.diameter_mm), skipped=n_skipped, voting=net.voting_name(stage))
    if loc_hits:
        result["loc_box_recall"] = float(np.mean(loc_hits))
    return result


# ----------------------------------------------------------------------------- the run


@dataclass
class _Run:
    """The fixed parts of one :func:`fit`: what every epoch's steps need."""

    model: torch.nn.Module  # the plain model (validation, checkpoints)
    train_model: torch.nn.Module  # the model the optimiser steps (DDP-wrapped under DDP)
    optimizer: torch.optim.Optimizer
    scheduler: object
    scaler: object
    device: torch.device
    amp: bool
    amp_dtype: torch.dtype
    stage: str
    frozen: bool
    loss: LossSettings
    trainer: TrainerSettings
    logger: LogSettings
    obj: ObjectInfo
    dist_info: DistInfo
    writer: object
    progress: bool
    out_dir: Path
    checkpoint_facts: dict  # what every checkpoint records besides the training state
    ema: WeightEma | None = None  # trainer.ema_decay: the averaged weights validated, kept and exported

    @property
    def scored_model(self) -> torch.nn.Module:
        """The model validation scores and the checkpoints carry: the weight average when there is one."""
        return self.model if self.ema is None else self.ema.module

    @property
    def ckpt_dir(self) -> Path:
        return self.out_dir / "checkpoints"


def _resume(run: _Run, last: Path) -> tuple[TrainState, dict]:
    """Model, optimiser, scheduler, scaler and RNG state from ``last`` (``trainer.resume``); returns the
    state and the checkpoint's validation metrics.  ``ValueError`` naming every setting that differs
    from the checkpoint's (:func:`~hvnet.engine.rundir.resume_conflicts`) before anything is loaded."""
    c = ckpt_io.load_checkpoint(last)
    net = _net(run.model)
    kp = getattr(net, "keypoints_3d", None)
    conflicts = resume_conflicts(
        c,
        ckpt_io.model_description(net),
        None if kp is None else kp.detach().cpu().numpy(),
        run.checkpoint_facts.get("config"),
        facts=run.checkpoint_facts,
    )
    refuse_resume_conflicts(last, conflicts)
    trained = c.get("train_state_dict")  # a run with a weight average: its state_dict is the average
    run.model.load_state_dict(c["state_dict"] if trained is None else trained)
    if run.ema is not None:
        if trained is None:  # the checkpoint had no average: it starts again from the trained weights
            run.ema = WeightEma(run.model, run.ema.decay)
        else:
            run.ema.load(c["state_dict"], c.get("ema"))
    if c.get("optimizer") is not None:
        run.optimizer.load_state_dict(c["optimizer"])
    if run.scheduler is not None and c.get("scheduler") is not None:
        run.scheduler.load_state_dict(c["scheduler"])
    if run.scaler is not None and c.get("scaler"):
        run.scaler.load_state_dict(c["scaler"])
    if c.get("rng"):
        ckpt_io.set_rng_state(c["rng"])
    metrics = c.get("metrics") or {}
    state = TrainState(
        int(c["epoch"]), int(c["global_step"]), dict(c.get("best") or {}), list(metrics.get("history", []))
    )
    log.info("resumed from %s at epoch %d, step %d", last, state.epoch, state.global_step)
    return state, dict(metrics.get("val") or {})


def _distributed(model, trainer: TrainerSettings, device: torch.device, dist_info: DistInfo):
    """``model`` wrapped in DDP (SyncBatchNorm on GPUs unless ``sync_batchnorm=False``); as is on one process."""
    if not dist_info.enabled:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    if device.type == "cuda" and trainer.sync_batchnorm in ("auto", True):
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return DDP(model, device_ids=[device.index] if device.type == "cuda" else None)


def _out_of_time(run: _Run, t_run: float) -> bool:
    """``time_budget_min`` spent; under DDP rank 0 decides for every rank (all stop after the same epoch)."""
    budget = run.trainer.time_budget_min
    out = budget is not None and (time.perf_counter() - t_run) / 60.0 >= float(budget)
    if run.dist_info.enabled:
        import torch.distributed as dist

        flag = torch.tensor([int(out)], device=run.device if run.device.type == "cuda" else "cpu")
        dist.broadcast(flag, src=0)
        out = bool(flag.item())
    return out


def _sum_over_ranks(run: _Run, n: int) -> int:
    """``n`` summed over the DDP ranks (each rank loads its own share of the training samples)."""
    if not run.dist_info.enabled:
        return int(n)
    import torch.distributed as dist

    t = torch.tensor([int(n)], device=run.device if run.device.type == "cuda" else "cpu")
    dist.all_reduce(t)
    return int(t.item())


def _validate(run: _Run, val_loader, state: TrainState, sigma_px: float) -> dict:
    metrics = evaluate(
        run.scored_model,
        val_loader,
        loss=run.loss,
        obj=run.obj,
        stage=run.stage,
        device=run.device,
        sigma_px=sigma_px,
        limit=run.trainer.limit_val_batches,
        amp=run.amp,
        amp_dtype=run.amp_dtype,
        channels_last=run.trainer.channels_last,
        progress=run.progress,
        writer=run.writer,
        step=state.global_step,
        num_images=run.logger.num_images,
    )
    if run.writer is not None:
        for k, v in metrics.items():
            if isinstance(v, (int, float)) and math.isfinite(v):
                run.writer.add_scalar(f"val/{k}", v, state.global_step)
    return metrics


def _save_checkpoints(run: _Run, state: TrainState, val_metrics: dict, improved: bool, final: bool) -> None:
    payload = dict(
        run.checkpoint_facts,
        epoch=state.epoch,
        global_step=state.global_step,
        optimizer=run.optimizer,
        scheduler=run.scheduler,
        scaler=run.scaler,
        best=state.best,
        metrics={"val": val_metrics, "history": state.history},
    )
    if run.ema is not None:
        payload["train_state_dict"] = run.model
        payload["extra"] = {"ema": run.ema.state()}
    if state.epoch % max(run.trainer.ckpt_every, 1) == 0 or final:
        _save_checkpoint(run.ckpt_dir / "last.pt", run.scored_model, payload)
    if improved or (final and not (run.ckpt_dir / "best.pt").is_file()):
        _save_checkpoint(run.ckpt_dir / "best.pt", run.scored_model, payload)


def _save_checkpoint(path: Path, model, payload: dict) -> None:
    """One checkpoint of the run; a full disk ends the run with one line (:class:`NoSpaceError`: the file,
    the free space, the earlier checkpoint kept) that says how to go on."""
    try:
        ckpt_io.save_checkpoint(path, model, **payload)
    except NoSpaceError as exc:
        raise NoSpaceError(
            exc.errno,
            f"{exc.strerror}; epoch {payload['epoch']} is not saved: trainer.resume=true continues from the "
            "checkpoint kept",
            exc.filename,
        ) from None


def _report_epoch(run: _Run, state: TrainState, epoch_bar, record: dict, val_metrics: dict, validated: bool) -> None:
    tr = record["train"]
    if run.progress and hasattr(epoch_bar, "set_postfix"):
        epoch_bar.set_postfix(
            loss=f"{tr.get('total', float('nan')):.4f}",
            **({"add": fmt_number(val_metrics.get("add_s_recall"), ".2f")} if val_metrics else {}),
        )
    v = val_metrics
    val = (
        ""
        if not validated
        else (
            f"; val ADD(-S) {fmt_number(v.get('add_s_recall'), '.3f')}, "
            f"2D {fmt_number(v.get('proj2d_recall'), '.3f')}, "
            f"kp {fmt_number(v.get('kp_err_px'), '.2f')} px on {v.get('num_samples', 0)} samples"
        )
    )
    n_train, n_val = record["skipped_samples"], val_metrics.get("skipped", 0) if validated else 0
    skips = f"; skipped bad samples: {n_train} training, {n_val} validation" if n_train or n_val else ""
    log.info(
        "epoch %d/%d step %d: loss %.5f (%.1f img/s)%s%s",
        state.epoch,
        run.trainer.epochs,
        state.global_step,
        tr.get("total", float("nan")),
        tr["images_per_s"],
        val,
        skips,
    )


def _open_writer(out_dir: Path, logger: LogSettings, main: bool, step: int):
    if not (main and logger.enabled):
        return None
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(out_dir / "tb"), purge_step=step or None)


def _train_epoch(
    run: _Run,
    state: TrainState,
    train_ds,
    epoch: int,
    deadline: float | None,
    *,
    batch_size: int,
    num_workers: int,
    seed: int,
    sigma_px: float,
    clock: RunClock | None = None,
) -> dict:
    """One epoch's training steps; returns :func:`train_one_epoch`'s numbers (``skipped`` over all ranks).
    ``clock``: the run's progress, fed to a per-step schedule (:class:`~hvnet.engine.schedule.BudgetCosine`)."""
    t = run.trainer
    set_epoch(train_ds, epoch)
    loader = make_loader(train_ds, batch_size, t.shuffle, num_workers, seed, epoch, run.dist_info, True)
    if clock is not None:
        per_epoch = len(loader) if t.limit_train_batches is None else min(len(loader), int(t.limit_train_batches))
        clock.total_steps = max(int(t.epochs) * per_epoch, 1)

    def on_step(step: int) -> None:
        if clock is not None:
            run.scheduler.set_progress(clock(step))
        if run.ema is not None:
            run.ema.update(run.model)

    tr = train_one_epoch(
        run.train_model,
        loader,
        run.optimizer,
        loss=run.loss,
        stage=run.stage,
        device=run.device,
        state=state,
        sigma_px=sigma_px,
        scaler=run.scaler,
        amp=run.amp,
        amp_dtype=run.amp_dtype,
        grad_clip=t.grad_clip,
        channels_last=t.channels_last,
        limit=t.limit_train_batches,
        writer=run.writer,
        log_every=run.logger.log_every,
        image_every=run.logger.image_every,
        num_images=run.logger.num_images,
        obj=run.obj,
        progress=run.progress,
        frozen_stage1=run.frozen,
        deadline=deadline,
        on_step=on_step,
    )
    tr["skipped"] = _sum_over_ranks(run, tr["skipped"])
    return tr


def _keep_best(run: _Run, state: TrainState, val_metrics: dict, validated: bool) -> bool:
    """Whether this validation beats ``state.best`` (which it then becomes)."""
    t = run.trainer
    new = candidate(t, val_metrics, state.epoch) if validated else None
    improved = new is not None and is_better(new, state.best, t.monitor_mode, t.monitor_tiebreak_mode)
    if improved:
        state.best = new
    return improved


def _epochs(
    run: _Run,
    state: TrainState,
    train_ds,
    val_ds,
    *,
    batch_size: int,
    num_workers: int,
    seed: int,
    sigma_px: float,
    t_run: float,
    val_metrics: dict,
) -> tuple[dict, bool]:
    """The epoch loop from ``state.epoch`` to ``trainer.epochs``; returns the last validation (``val_metrics``,
    the resumed checkpoint's, when none ran) and whether the time budget stopped it early."""
    t, main = run.trainer, run.dist_info.is_main
    val_loader = make_val_loader(val_ds, batch_size, num_workers)
    epoch_bar = _progress(range(state.epoch, t.epochs), run.progress, total=t.epochs, initial=state.epoch, desc="train")
    deadline = None if t.time_budget_min is None or run.dist_info.enabled else t_run + 60.0 * t.time_budget_min
    clock = None
    if hasattr(run.scheduler, "set_progress"):  # a per-step schedule over the run's progress (epochs or time)
        clock = RunClock(
            total_steps=1,
            start=t_run,
            budget_s=None if deadline is None else 60.0 * float(t.time_budget_min),
            start_progress=float(getattr(run.scheduler, "progress", 0.0)),
        )
    for epoch in epoch_bar:
        tr = _train_epoch(
            run,
            state,
            train_ds,
            epoch,
            deadline,
            batch_size=batch_size,
            num_workers=num_workers,
            seed=seed,
            sigma_px=sigma_px,
            clock=clock,
        )
        state.epoch = epoch + 1
        if run.scheduler is not None:
            run.scheduler.step()
        record = {
            "epoch": state.epoch,
            "step": state.global_step,
            "lr": run.optimizer.param_groups[0]["lr"],
            "train": tr,
            "skipped_samples": tr["skipped"],
        }
        out_of_time = _out_of_time(run, t_run)
        final = state.epoch == t.epochs or out_of_time
        validated = main and (state.epoch % max(t.val_every, 1) == 0 or final)
        if validated:
            val_metrics = record["val"] = _validate(run, val_loader, state, sigma_px)
        state.history.append(record)
        if run.writer is not None:
            run.writer.add_scalar("train/epoch_images_per_s", tr["images_per_s"], state.global_step)
            run.writer.flush()
        if main:
            _save_checkpoints(run, state, val_metrics, _keep_best(run, state, val_metrics, validated), final)
            _report_epoch(run, state, epoch_bar, record, val_metrics, validated)
        if out_of_time and state.epoch < t.epochs:
            log.info("trainer.time_budget_min=%s reached after epoch %d: stopping", t.time_budget_min, state.epoch)
            return val_metrics, True
    return val_metrics, False


def _check_loader_args(batch_size, num_workers, sigma_px, input_size, seed) -> tuple:
    """fit's plain arguments, checked: ``(batch_size, num_workers, sigma_px, (H, W), seed)``."""
    batch_size, num_workers = check_int(batch_size, "batch_size", 1), check_int(num_workers, "num_workers", 0)
    if (
        isinstance(sigma_px, bool)
        or not isinstance(sigma_px, (int, float))
        or not (math.isfinite(sigma_px) and sigma_px > 0)
    ):
        raise ValueError(f"sigma_px: expected a finite number > 0, got {sigma_px!r}")
    size = tuple(input_size) if isinstance(input_size, (list, tuple)) else ()
    if len(size) != 2:
        raise ValueError(f"input_size: expected (H, W) px, got {input_size!r}")
    size = tuple(check_int(v, "input_size", 1) for v in size)
    return batch_size, num_workers, float(sigma_px), size, check_int(seed, "seed", 0)


def _finished(run: _Run, state: TrainState, val_metrics: dict) -> dict:
    """A resumed run that already reached ``trainer.epochs``: said so; its ``metrics.json`` is kept as it is
    (written again from the checkpoint's last validation when it is missing or unreadable); returns that summary."""
    log.warning(
        "trainer.resume: the run in %s already finished (%d epochs done, trainer.epochs=%d): nothing to "
        "train; metrics.json keeps the last validation (raise trainer.epochs to train on)",
        run.out_dir,
        state.epoch,
        run.trainer.epochs,
    )
    path = run.out_dir / "metrics.json"
    try:
        summary = json.loads(path.read_text())
        if isinstance(summary, dict) and summary.get("epochs") == state.epoch:
            return summary | {"already_finished": True}
    except (OSError, ValueError):
        pass
    summary = _summary(run, state, val_metrics, seconds=0.0, stopped=False)
    _write_metrics(run, summary)
    return summary | {"already_finished": True}


def _summary(run: _Run, state: TrainState, val_metrics: dict, seconds: float, stopped: bool) -> dict:
    """What ``metrics.json`` holds (:func:`fit`'s docstring)."""
    ckpts = {k: str(run.ckpt_dir / f"{k}.pt") for k in ("last", "best") if (run.ckpt_dir / f"{k}.pt").is_file()}
    return {
        "stage": run.stage,
        "model": type(_net(run.model)).__name__,
        "epochs": state.epoch,
        "steps": state.global_step,
        "seconds": seconds,
        "val": val_metrics,
        "best": state.best,
        "history": state.history,
        "train_skipped": sum(int(r.get("skipped_samples", 0)) for r in state.history),
        "val_skipped": int(val_metrics.get("skipped", 0)),
        "object": _object_summary(run.obj),
        "device": str(run.device),
        "world_size": run.dist_info.world_size,
        "checkpoints": ckpts,
        "amp": {"enabled": run.trainer.amp, "dtype": str(run.amp_dtype).removeprefix("torch.")},
        "channels_last": run.trainer.channels_last,
        "stopped_by_time_budget": stopped,
    }


def _start(
    model,
    obj: ObjectInfo,
    out_dir: Path,
    optimizer: Callable,
    scheduler: Callable | None,
    *,
    loss: LossSettings,
    trainer: TrainerSettings,
    logger: LogSettings,
    stage: str,
    input_size: tuple,
    camera_K,
    camera_size,
    zoom,
    config,
    device: torch.device,
    dist_info: DistInfo,
) -> _Run:
    """The model on its device in ``stage``, optimiser, scheduler, AMP scaler: the :class:`_Run`."""
    frozen = bool(trainer.freeze_stage1)  # the model's loss_terms say which stage it freezes
    configure_stage(model, stage, trainer.freeze_stage1)
    model.to(device)
    if trainer.channels_last:
        model.to(memory_format=torch.channels_last)
    opt = optimizer([p for p in model.parameters() if p.requires_grad])
    sched = scheduler(opt) if scheduler is not None else None
    amp_dtype = amp_dtype_for(device, trainer.amp_dtype)
    scaler = grad_scaler(trainer, device, amp_dtype)
    facts = dict(
        obj=obj,
        input_size=tuple(input_size),
        camera_K=camera_K,
        camera_size=camera_size,
        zoom=None if zoom is None else dict(zoom),
        config=None if config is None else to_plain(config),
    )
    ema = None if trainer.ema_decay is None else WeightEma(model, trainer.ema_decay)
    return _Run(
        model,
        model,
        opt,
        sched,
        scaler,
        device,
        trainer.amp,
        amp_dtype,
        stage,
        frozen,
        loss,
        trainer,
        logger,
        obj,
        dist_info,
        None,
        trainer.progress and dist_info.is_main,
        out_dir,
        facts,
        ema,
    )


def fit(
    model: torch.nn.Module,
    train_ds,
    val_ds,
    obj: ObjectInfo,
    *,
    out_dir,
    optimizer: Callable,
    scheduler: Callable | None = None,
    loss: LossSettings,
    trainer: TrainerSettings,
    logger: LogSettings,
    stage: str,
    batch_size: int,
    num_workers: int,
    sigma_px: float,
    input_size: tuple[int, int],
    seed: int,
    camera_K=None,
    camera_size=None,
    zoom: Mapping | None = None,
    config: Mapping | None = None,
    device: torch.device | None = None,
    dist_info: DistInfo = _ONE_PROCESS,
) -> dict:
    """Train ``model`` on ``train_ds``, validating on ``val_ds`` (module docstring); returns the summary
    written to ``out_dir/metrics.json``.

    obj: the trained object (``model_points`` needed for validation).  optimizer: a factory
    ``params → torch.optim.Optimizer`` (a Hydra ``_partial_`` optimiser), given the parameters
    that train in ``stage``; scheduler: ``optimizer → scheduler`` (stepped once per epoch) or None.
    batch_size (≥ 1) / num_workers (≥ 0): of the loaders; sigma_px: the heatmap σ of the targets;
    input_size: (H, W) crops (recorded in the checkpoints with ``camera_K``, ``camera_size`` — the
    (H, W) of the frames ``camera_K`` belongs to —, ``zoom`` — ``{"size", "padding"}`` of a zoom-in
    model, whose input_size is (S, S), or None — and ``config``, the run's plain config, which a
    resume compares).  device: from :func:`prepare_process` (None:
    ``trainer.device``).  Summary keys: ``stage, model, epochs, steps, seconds, val, best,
    history, train_skipped, val_skipped, object, device, world_size, checkpoints`` (the files that
    exist), ``amp, channels_last, stopped_by_time_budget`` (+ ``already_finished`` for a resume of a
    finished run, + ``nulls`` when a non-finite number had to become null)."""
    check_stage(stage, model)
    batch_size, num_workers, sigma_px, input_size, seed = _check_loader_args(
        batch_size, num_workers, sigma_px, input_size, seed
    )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if dist_info.is_main:
        remove_orphaned_temp_files(out_dir)
    device = resolve_device(trainer.device) if device is None else device
    run = _start(
        model,
        obj,
        out_dir,
        optimizer,
        scheduler,
        loss=loss,
        trainer=trainer,
        logger=logger,
        stage=stage,
        input_size=input_size,
        camera_K=camera_K,
        camera_size=camera_size,
        zoom=zoom,
        config=config,
        device=device,
        dist_info=dist_info,
    )
    state, val_metrics = _resume(run, resume_checkpoint(out_dir)) if trainer.resume else (TrainState(), {})
    if state.epoch >= trainer.epochs:
        return _finished(run, state, val_metrics)
    loader_args = dict(batch_size=batch_size, num_workers=num_workers, seed=seed, sigma_px=sigma_px)
    summary = _train(run, state, train_ds, val_ds, val_metrics, **loader_args)
    _write_metrics(run, summary)
    return summary


def _train(run: _Run, state: TrainState, train_ds, val_ds, val_metrics: dict, **loader_args) -> dict:
    """The epochs of :func:`fit` on the (DDP-wrapped) model with its TensorBoard writer; returns the summary."""
    run.train_model = _distributed(run.model, run.trainer, run.device, run.dist_info)
    run.writer = _open_writer(run.out_dir, run.logger, run.dist_info.is_main, state.global_step)
    t_run = time.perf_counter()
    try:
        val_metrics, stopped = _epochs(
            run, state, train_ds, val_ds, t_run=t_run, val_metrics=val_metrics, **loader_args
        )
    finally:
        if run.writer is not None:
            run.writer.close()
    return _summary(run, state, val_metrics, time.perf_counter() - t_run, stopped)


def _write_metrics(run: _Run, summary: dict) -> None:
    """``metrics.json`` (strict JSON, :func:`~hvnet.engine.rundir.strict_metrics`), written by rank 0 only."""
    if run.dist_info.is_main:
        text = strict_metrics(summary)
        atomic_write(run.out_dir / "metrics.json", lambda f: f.write(text + "\n"), binary=False)


def _object_summary(obj: ObjectInfo) -> dict:
    """The object in ``metrics.json``: ``obj_id``, ``name``, ``diameter_mm``, ``symmetric``."""
    return {"obj_id": obj.obj_id, "name": obj.name, "diameter_mm": obj.diameter_mm, "symmetric": obj.symmetric}
