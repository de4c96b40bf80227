"""``hvnet train``: the Hydra adapter of the training loop (``configs/train.yaml``).

:func:`run_train` is the command's entry: it fixes ``out_dir`` (Hydra's run dir), launches
DDP when asked (``trainer.devices=N`` spawns N ranks; under ``torchrun`` every rank joins
the launcher's group) and prints the summary.  :func:`train_from_config` is one rank's
run: the config → typed settings, datasets (:func:`hvnet.apps.data.build_training_data`),
model (:func:`model_from_config`), optimiser and scheduler factories, then
:func:`hvnet.engine.train.fit`.  ``debug=smoke`` (a ``smoke:`` block) renders its tiny
dataset into the run dir first (:func:`hvnet.data.synth.smoke.make_smoke_dataset`).

Every setting is checked before any work (:func:`settings_from_config`: nothing is rendered,
read or spawned first): types and ranges of ``stage``, ``seed``, ``trainer``, ``loss``,
``logger``, ``data`` (:func:`hvnet.apps.data.data_settings`), ``smoke``, ``model`` (every key
typed against its packaged YAML, :func:`hvnet.apps.model.check_model_config`, then built once on
the CPU), ``optim`` and ``sched`` (built once on a probe parameter), ``init_ckpt`` (an existing
file), a localiser only where a zoom-in uses it (:func:`check_localizer_use`) and, for
``trainer.resume=true``, the checkpoint to resume from and every setting it must keep
(:func:`check_resume`: the architecture, and what the network sees — ``data.zoom.*``,
``data.input_size``, ``data.obj_id``); then ``out_dir`` is made and tried with a file (a read-only disk is
a ``ValueError`` naming it).  Each failure names its key
(``trainer.epochs: expected an integer, got 2.5``).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from hvnet.apps.data import build_training_data, data_settings
from hvnet.apps.model import check_model_config
from hvnet.checkpoint import load_checkpoint, model_description
from hvnet.common.checks import check_int
from hvnet.common.io import make_writable_dir
from hvnet.common.plain import to_plain
from hvnet.data.spec import DataSettings
from hvnet.data.synth.smoke import make_smoke_dataset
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
from hvnet.engine.rundir import refuse_resume_conflicts, resume_checkpoint, resume_conflicts
from hvnet.engine.settings import LogSettings, LossSettings, TrainerSettings
from hvnet.engine.train import check_stage, fit, initialise_from, prepare_process, resolve_device
from hvnet.pose import recommended_pnp

__all__ = [
    "TrainSettings",
    "check_localizer_use",
    "check_resume",
    "check_smoke",
    "model_from_config",
    "optimizer_factory",
    "run_train",
    "scheduler_factory",
    "settings_from_config",
    "smoke_data_root",
    "train_from_config",
]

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


def localizer_size(model_cfg) -> tuple[int, int] | None:
    """``model.localizer.input_size`` when the model config has an enabled localiser, else None."""
    loc = to_plain(model_cfg.get("localizer")) if model_cfg is not None else None
    if not loc or not loc.get("enabled", True):
        return None
    size = loc.get("input_size")
    if not isinstance(size, list | tuple) or len(size) != 2:
        raise ValueError(f"model.localizer.input_size: expected [H, W], got {size!r}")
    return check_int(size[0], "model.localizer.input_size[0]", 8), check_int(
        size[1], "model.localizer.input_size[1]", 8
    )


def _smoke_model_config(model_cfg, smoke):
    """debug=smoke: a narrow confidence net (``smoke.confidence_channels``) for a model configured
    with one (a ``confidence`` block: HVNet)."""
    channels = None if smoke is None else smoke.confidence_channels
    if not channels or "confidence" not in model_cfg:
        return model_cfg
    return OmegaConf.merge(model_cfg, {"confidence": {"channels": list(channels)}})


def optimizer_factory(optim_cfg):
    """``configs/optim/*.yaml`` (``_partial_``) → ``params → torch.optim.Optimizer``."""
    return instantiate(optim_cfg)


def scheduler_factory(sched_cfg):
    """``configs/sched/*.yaml`` (``_partial_``) → ``optimizer → scheduler``; None for no scheduler."""
    return instantiate(sched_cfg) if sched_cfg else None


def check_smoke(smoke) -> dict | None:
    """The ``smoke:`` block of debug=smoke as a plain dict, checked (``ValueError`` naming the key);
    None stays None.  Keys: ``object`` (a name), ``num_images``, ``width``, ``height`` (ints ≥ 1),
    ``confidence_channels`` (a list of ints ≥ 1, or null)."""
    if smoke is None:
        return None
    m = to_plain(smoke)
    if not isinstance(m, Mapping):
        raise ValueError(
            f"smoke: expected a mapping (object, num_images, width, height, confidence_channels), got {m!r}"
        )
    if not isinstance(m.get("object"), str) or not m["object"]:
        raise ValueError(f"smoke.object: expected an object name (e.g. docking_ring), got {m.get('object')!r}")
    for key in ("num_images", "width", "height"):
        check_int(m.get(key), f"smoke.{key}", 1)
    channels = m.get("confidence_channels")
    if channels is not None:
        if isinstance(channels, (str, bytes)) or not isinstance(channels, (list, tuple)):
            raise ValueError(f"smoke.confidence_channels: expected a list of ints or null, got {channels!r}")
        for c in channels:
            check_int(c, "smoke.confidence_channels", 1)
    return dict(m)


def smoke_data_root(smoke, out_dir: Path, seed: int) -> str:
    """debug=smoke: render ``smoke.num_images`` views of ``smoke.object`` into ``out_dir/smoke_data``
    (once; a rerun in the same folder reuses them) and return that root."""
    m = check_smoke(smoke)
    if m is None:
        raise ValueError("smoke: required (debug=smoke sets it)")
    root = Path(out_dir) / "smoke_data"
    if not (root / "train" / "000000" / "scene_gt.json").is_file():
        make_smoke_dataset(
            root,
            object=m["object"],
            num_images=m["num_images"],
            width=m["width"],
            height=m["height"],
            seed=check_int(seed, "seed", 0),
            split="train",
        )
    return str(root)


def _check_factories(optim_cfg, sched_cfg) -> None:
    """``optim`` and ``sched`` built and stepped once on a probe parameter (no gradient: nothing moves): a
    bad value fails here, naming the group."""
    probe = [torch.nn.Parameter(torch.zeros(1))]
    try:
        opt = optimizer_factory(optim_cfg)(probe)
    except Exception as exc:  # noqa: BLE001 - hydra and torch raise several types for a bad value
        raise ValueError(
            f"optim: cannot build {optim_cfg.get('_target_')} from the config ({type(exc).__name__}: {exc})"
        ) from None
    try:
        factory = scheduler_factory(sched_cfg)
        if factory is not None:
            sched = factory(opt)
            opt.step()
            sched.step()
    except Exception as exc:  # noqa: BLE001
        raise ValueError(
            f"sched: cannot build {sched_cfg.get('_target_')} from the config ({type(exc).__name__}: {exc})"
        ) from None


def _check_model(model_cfg, smoke) -> None:
    """``model`` typed key by key (:func:`hvnet.apps.model.check_model_config`), then built once on the CPU
    with stand-in keypoints (the global random state is left as it was): a value the model refuses fails
    here, before any data is built, naming the model class."""
    m = check_model_config(model_cfg)
    k = m.get("num_keypoints")
    k = k if isinstance(k, int) and not isinstance(k, bool) and k >= 1 else 9
    target = m["_target_"]
    with torch.random.fork_rng(devices=[]):
        try:
            model_from_config(_smoke_model_config(OmegaConf.create(m), smoke), np.zeros((k, 3)))
        except Exception as exc:  # noqa: BLE001 - hydra wraps the constructor's error; torch raises several types
            cause = exc
            while cause.__cause__ is not None:
                cause = cause.__cause__
            raise ValueError(
                f"model: cannot build {target} from the config ({type(cause).__name__}: {cause})"
            ) from None


def check_localizer_use(data: DataSettings, model_cfg) -> None:
    """A localiser (``model.localizer.enabled=true``) only for a zoom-in model (``data.zoom.enabled=true``):
    it is the zoom-in's pass 1, finding the box whose crop the network sees; a whole-frame model has no
    crop, so nothing would use it (eval, export and the runtime leave it out).  ``ValueError`` naming
    both keys otherwise."""
    if not data.zoom.enabled and localizer_size(model_cfg) is not None:
        raise ValueError(
            "model.localizer.enabled=true with data.zoom.enabled=false: the localiser finds the box of a zoom-in "
            "crop, a whole-frame model has none, so nothing would use it (time spent training it for nothing); "
            "set model.localizer.enabled=false for a whole-frame model, or data.zoom.enabled=true for a zoom-in one"
        )


def _network_input(data: DataSettings) -> dict:
    """What the network of a run sees, in the checkpoint's terms (:func:`resume_conflicts`' ``facts``)."""
    zoom = data.zoom.checkpoint_entry()
    obj_id = data.source.kwargs.get("obj_id")
    return {
        "input_size": data.zoom.output_size if zoom is not None else data.input_size,
        "zoom": zoom,
        "obj_id": obj_id,
    }


def check_resume(cfg, settings: TrainSettings, out_dir) -> None:
    """``trainer.resume=true``: the run folder's ``checkpoints/last.pt`` exists and was trained with the
    settings of ``cfg`` that a resume must keep (:func:`hvnet.engine.rundir.resume_conflicts`: the model's
    architecture and what the network sees — zoom size, padding and roll axis, input size, localiser input
    size, object), checked before any data is built; ``FileNotFoundError`` / ``ValueError`` naming each key
    that differs.  The keypoints, which come from the data, are compared when the data is there
    (:func:`hvnet.engine.train.fit`)."""
    last = resume_checkpoint(out_dir)
    ckpt = load_checkpoint(last)
    m = check_model_config(cfg.model)
    k = len(ckpt["keypoints_3d"])
    with torch.random.fork_rng(devices=[]):
        model = model_from_config(_smoke_model_config(OmegaConf.create(m), cfg.get("smoke")), np.zeros((k, 3)))
    conflicts = resume_conflicts(
        ckpt, model_description(model), config=to_plain(cfg), facts=_network_input(settings.data)
    )
    refuse_resume_conflicts(last, conflicts)


@dataclass(frozen=True)
class TrainSettings:
    """Every setting of one training run, checked (:func:`settings_from_config`).

    data: the checked data settings (:class:`hvnet.data.spec.DataSettings`).
    smoke: the checked ``smoke:`` block or None.  init_ckpt: a checkpoint file or None."""

    stage: str
    seed: int
    trainer: TrainerSettings
    loss: LossSettings
    logger: LogSettings
    data: DataSettings
    smoke: dict | None
    init_ckpt: str | None


def settings_from_config(cfg) -> TrainSettings:
    """The run's settings from ``configs/train.yaml``, every key's type and range checked before any
    work; ``ValueError`` (``FileNotFoundError`` for a missing ``init_ckpt``) naming the key."""
    seed = cfg.get("seed")
    init = cfg.get("init_ckpt")
    if init not in (None, "") and not Path(str(init)).expanduser().is_file():
        raise FileNotFoundError(2, "init_ckpt: checkpoint not found", str(init))
    recommended_pnp(cfg.get("pnp"), "pnp")  # the exported file's PnP variant: a bad name fails before any work
    settings = TrainSettings(
        stage=check_stage(cfg.get("stage")),
        seed=check_int(seed, "seed", 0),
        trainer=TrainerSettings.from_mapping(cfg.trainer),
        loss=LossSettings.from_mapping(cfg.loss),
        logger=LogSettings.from_mapping(cfg.logger),
        data=data_settings(cfg.data),
        smoke=check_smoke(cfg.get("smoke")),
        init_ckpt=None if init in (None, "") else str(init),
    )
    _check_model(cfg.model, cfg.get("smoke"))
    check_localizer_use(settings.data, cfg.model)
    _check_factories(cfg.optim, cfg.get("sched"))
    return settings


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
    dist_info: this rank of a DDP group (None: one process).  Every setting is checked first
    (:func:`settings_from_config`), then the checkpoint of a resume must exist."""
    dist_info = DistInfo() if dist_info is None else dist_info
    out_dir = Path(str(cfg.out_dir))
    s = settings_from_config(cfg)
    if s.trainer.resume:
        check_resume(cfg, s, out_dir)
    make_writable_dir(out_dir, "out_dir")  # a read-only disk: one line naming the folder, before any work
    device = prepare_process(s.trainer, s.seed, dist_info)
    _fill_smoke_root(cfg, out_dir, dist_info)
    data = build_training_data(cfg.data, seed=s.seed, localizer_size=localizer_size(cfg.model))
    if dist_info.is_main:
        write_split(out_dir / "split.json", data.split)
    model = model_from_config(_smoke_model_config(cfg.model, cfg.smoke), data.obj.keypoints_3d)
    if s.init_ckpt:
        initialise_from(model, s.init_ckpt)
    d = s.data
    return fit(
        model,
        data.train,
        data.val,
        data.obj,
        out_dir=out_dir,
        optimizer=optimizer_factory(cfg.optim),
        scheduler=scheduler_factory(cfg.get("sched")),
        loss=s.loss,
        trainer=s.trainer,
        logger=s.logger,
        stage=s.stage,
        batch_size=d.batch_size,
        num_workers=d.num_workers,
        sigma_px=d.sigma_px,
        input_size=data.zoom.output_size if data.zoom is not None else d.input_size,
        seed=s.seed,
        camera_K=data.camera_K,
        camera_size=data.camera_size,
        zoom=None if data.zoom is None else data.zoom.checkpoint_entry(),
        config=to_plain(cfg),
        device=device,
        dist_info=dist_info,
    )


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
    history, train_skipped, val_skipped, object, device, world_size, checkpoints, amp, channels_last,
    stopped_by_time_budget``: :func:`hvnet.engine.train.fit`); a single-process run also prints its
    :data:`PRINTED_KEYS`.  Every setting is checked before a rank is started (:func:`settings_from_config`)."""
    try:
        out_dir = str(cfg.out_dir)  # ${hydra:runtime.output_dir} by default
    except Exception as exc:  # noqa: BLE001 - an unresolvable interpolation outside a Hydra run
        raise ValueError(f"out_dir: required outside a Hydra run ({exc})") from None
    cfg.out_dir = out_dir
    settings = settings_from_config(cfg)  # before any rank is started
    if launched_by_torchrun():
        return _under_torchrun(cfg)
    if settings.trainer.resume:
        resume_checkpoint(out_dir)
    make_writable_dir(out_dir, "out_dir")  # before a rank is started
    devices = settings.trainer.devices
    if devices > 1:
        plain = OmegaConf.to_container(cfg, resolve=True)
        port = int(cfg.trainer.dist_port or free_port())
        spawn(_ddp_worker, devices, (plain, devices, port))
        return json.loads((Path(str(cfg.out_dir)) / "metrics.json").read_text())
    summary = train_from_config(cfg)
    print(json.dumps({k: summary[k] for k in PRINTED_KEYS}, indent=1, default=str))
    return summary
