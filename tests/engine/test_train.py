"""hvnet train: configs compose, the loop learns, resume is exact, DDP runs, failures are loud."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_train

from hvnet.apps.train import model_from_config, train_from_config
from hvnet.checkpoint import load_checkpoint
from hvnet.engine.settings import LossSettings
from hvnet.engine.train import NonFiniteLossError, TrainState, train_one_epoch

GROUPS = {
    "model": ["hvnet", "pvnet"],
    "optim": ["adam", "adamw"],
    "sched": ["step", "multistep", "cosine", "budget_cosine"],
    "experiment": ["seed001", "hvnet_paper", "pvnet", "cpu_small", "lmo_cpu", "synthetic_cpu"],
    "debug": ["smoke", "overfit"],
    "data": ["bop", "linemod"],
}


def _options(group):
    folder = Path(__file__).resolve().parents[2] / "configs" / group
    return sorted(p.stem for p in folder.glob("*.yaml"))


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_every_config_file_is_listed(group):
    assert _options(group) == sorted(GROUPS[group])  # a new config file must join the composition test below


@pytest.mark.slow
def test_every_train_config_composes_and_instantiates():
    from hydra.utils import instantiate

    kp = np.random.default_rng(0).normal(size=(9, 3)) * 40
    combos = [[f"{g}={o}"] for g in ("model", "optim", "sched", "experiment", "debug", "data") for o in GROUPS[g]]
    for overrides in combos:
        cfg = compose_train(overrides + ["data.root=/nonexistent"])
        model = model_from_config(cfg.model, kp)
        assert type(model).__name__.lower() == cfg.model._target_.rsplit(".", 1)[1].lower()
        opt = instantiate(cfg.optim)(model.parameters())
        sched = instantiate(cfg.sched)(opt)
        assert opt.param_groups[0]["lr"] == pytest.approx(cfg.optim.lr) and sched is not None
        if overrides in (["experiment=seed001"], ["experiment=hvnet_paper"]):
            assert (cfg.trainer.epochs, cfg.sched.step_size, cfg.sched.gamma) == (300, 20, 0.5)
            assert dict(cfg.loss.weights) == {
                "vector_field": 1.0,
                "proxy_voting": 0.0,
                "segmentation": 1.0,
                "heatmap": 1.0,
                "keypoint": 0.0,
                "localizer": 1.0,
            }
        if overrides == ["experiment=pvnet"]:
            assert cfg.trainer.epochs == 240 and cfg.trainer.grad_clip == 40.0
            assert list(cfg.sched.milestones) == list(range(20, 221, 20)) and type(model).__name__ == "PVNet"


def _cfg(root, out, *extra):
    return compose_train(["debug=smoke", f"data.root={root}", f"out_dir={out}", "trainer.progress=false", *extra])


def _state(path):
    return load_checkpoint(path)["state_dict"]


@pytest.mark.slow
def test_resume_continues_exactly(tiny_bop, tmp_path):
    """4 steps in one run == 2 steps + resume + 2 steps: identical weights and optimiser state."""
    full = train_from_config(_cfg(tiny_bop, tmp_path / "a", "logger.enabled=false", "trainer.epochs=2"))
    assert full["steps"] == 4
    train_from_config(_cfg(tiny_bop, tmp_path / "b", "logger.enabled=false", "trainer.epochs=1"))
    resumed = train_from_config(
        _cfg(tiny_bop, tmp_path / "b", "logger.enabled=false", "trainer.epochs=2", "trainer.resume=true")
    )
    assert resumed["steps"] == 4 and resumed["epochs"] == 2
    a, b = _state(tmp_path / "a/checkpoints/last.pt"), _state(tmp_path / "b/checkpoints/last.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    oa = load_checkpoint(tmp_path / "a/checkpoints/last.pt")["optimizer"]["state"]
    ob = load_checkpoint(tmp_path / "b/checkpoints/last.pt")["optimizer"]["state"]
    assert all(torch.equal(oa[i]["exp_avg"], ob[i]["exp_avg"]) for i in oa)
    # and training did change the weights
    c = load_checkpoint(tmp_path / "a/checkpoints/last.pt")
    assert c["epoch"] == 2 and c["global_step"] == 4 and c["object"]["obj_id"] == 1
    # the training camera and the size of the frames it belongs to (the runtime checks frames against it)
    from hvnet.data.io.bop import BopReader

    first = BopReader(tiny_bop, split="train").images[0]
    assert c["camera_size"] == [first.height, first.width] == [96, 128]
    np.testing.assert_allclose(c["camera_K"], first.K)
    with pytest.raises(FileNotFoundError, match="resume"):
        train_from_config(_cfg(tiny_bop, tmp_path / "c", "trainer.resume=true"))


@pytest.mark.slow
def test_overfit_one_batch_loss_drops_tenfold(tiny_bop, tmp_path):
    cfg = compose_train(
        [
            "debug=overfit",
            "model=pvnet",
            f"data.root={tiny_bop}",
            f"out_dir={tmp_path}",
            "trainer.progress=false",
            "loss.weights.proxy_voting=0.002",
        ]
    )
    s = train_from_config(cfg)
    first, last = s["history"][0]["train"], s["history"][-1]["train"]
    assert len(s["history"]) == cfg.trainer.epochs
    stage1 = [first["vector_field"] + first["segmentation"], last["vector_field"] + last["segmentation"]]
    assert stage1[1] < stage1[0] / 10, stage1
    # the proxy voting term (px from each keypoint to the object pixels' lines) is computed, logged and learnt
    assert last["proxy_voting"] < first["proxy_voting"] / 3, (first["proxy_voting"], last["proxy_voting"])
    # the localiser's BCE + Dice on 48×64 frames: it learns too (measured 1.13 → 0.29 in 100 steps)
    assert last["localizer"] < first["localizer"] / 3, (first["localizer"], last["localizer"])


def test_non_finite_loss_stops_naming_step_and_terms(tiny_bop, tmp_path):
    from torch.utils.data import DataLoader

    from hvnet.apps.data import build_training_data

    cfg = _cfg(tiny_bop, tmp_path)
    data = build_training_data(cfg.data, seed=int(cfg.seed))
    train_ds = data.train
    model = model_from_config(cfg.model, data.obj.keypoints_3d)
    with torch.no_grad():
        model.stage1.head.weight.fill_(float("nan"))  # the output head: every loss term turns NaN
    opt = torch.optim.Adam(model.parameters())
    loader = DataLoader(train_ds, batch_size=2)
    with pytest.raises(NonFiniteLossError, match=r"step 6 \(epoch 2, batch 0.*vector_field=nan.*total=nan"):
        train_one_epoch(
            model,
            loader,
            opt,
            loss=LossSettings.from_mapping(cfg.loss),
            stage=cfg.stage,
            state=TrainState(epoch=1, global_step=5),
            sigma_px=cfg.data.sigma_px,
            limit=1,
            log_every=cfg.logger.log_every,
            num_images=cfg.logger.num_images,
        )


@pytest.mark.slow
def test_stage_wise_confidence_on_frozen_stage1(tiny_bop, tmp_path):
    s1 = train_from_config(_cfg(tiny_bop, tmp_path / "s1", "stage=stage1", "trainer.epochs=1", "logger.enabled=false"))
    assert s1["val"]["voting"] == "ransac" and "loss/heatmap" not in s1["val"]
    init = tmp_path / "s1/checkpoints/last.pt"
    train_from_config(
        _cfg(
            tiny_bop,
            tmp_path / "s2",
            "stage=confidence",
            f"init_ckpt={init}",
            "trainer.epochs=1",
            "logger.enabled=false",
        )
    )
    a, b = _state(init), _state(tmp_path / "s2/checkpoints/last.pt")
    stage1 = [k for k in a if k.startswith("stage1.")]
    conf = [k for k in a if k.startswith("confidence.") and a[k].is_floating_point()]
    assert stage1 and conf
    assert all(torch.equal(a[k], b[k]) for k in stage1)  # frozen: weights and BatchNorm statistics
    assert any(not torch.equal(a[k], b[k]) for k in conf)
    with pytest.raises(ValueError, match="confidence net"):
        train_from_config(_cfg(tiny_bop, tmp_path / "s3", "stage=confidence", "model=pvnet"))


@pytest.mark.slow
def test_cli_smoke_writes_everything(tmp_path):
    """`hvnet train debug=smoke` on its own generated data, as a user types it."""
    out = tmp_path / "run"
    res = subprocess.run(
        ["hvnet", "train", "debug=smoke", f"hydra.run.dir={out}"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    for f in (
        "checkpoints/last.pt",
        "checkpoints/best.pt",
        "metrics.json",
        "split.json",
        "train.log",
        ".hydra/config.yaml",
        "smoke_data/train/000000/scene_gt.json",
    ):
        assert (out / f).is_file(), f
    events = list((out / "tb").glob("events.out.tfevents.*"))
    assert events
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(out / "tb"), size_guidance={"images": 0}).Reload()
    tags = set(acc.Tags()["scalars"])
    assert {
        "train/vector_field",
        "train/segmentation",
        "train/heatmap",
        "train/total",
        "train/lr",
        "train/images_per_s",
        "val/add_s_recall",
        "val/proj2d_recall",
        "val/loss/total",
    } <= tags
    # (val/kp_err_px is logged when finite: a random-weight smoke model may have no valid keypoint)
    assert {"train/panel", "val/panel"} <= set(acc.Tags()["images"])
    split = json.loads((out / "split.json").read_text())
    train_ids = {tuple(k) for k in split["train_images"]}
    val_ids = {tuple(k) for k in split["val_images"]}
    assert train_ids and val_ids and not train_ids & val_ids and len(train_ids | val_ids) == 8
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 4 and math.isfinite(metrics["history"][-1]["train"]["total"])
    assert "train" in (out / "train.log").read_text()


def test_missing_dataset_root_is_a_clear_error(tmp_path):
    cfg = compose_train([f"out_dir={tmp_path}"])
    with pytest.raises(ValueError, match="data.root: required"):
        train_from_config(cfg)
    cfg = compose_train([f"out_dir={tmp_path}", f"data.root={tmp_path / 'nope'}"])
    with pytest.raises(FileNotFoundError, match="dataset folder not found"):
        train_from_config(cfg)


@pytest.mark.slow
def test_ddp_two_processes_on_cpu(tiny_bop, tmp_path):
    """trainer.devices=2 spawns two gloo ranks from inside the job; rank 0 alone writes the outputs."""
    from hvnet.apps.train import run_train

    cfg = _cfg(tiny_bop, tmp_path, "trainer.devices=2", "trainer.threads=1", "logger.image_every=0")
    summary = run_train(cfg)
    assert summary["world_size"] == 2
    # 6 training images, DistributedSampler(drop_last) → 3 per rank → one batch of 2 per rank and epoch
    assert summary["steps"] == 2 and summary["epochs"] == 2
    c = load_checkpoint(tmp_path / "checkpoints/last.pt")
    assert c["global_step"] == 2 and not any(k.startswith("module.") for k in c["state_dict"])
    assert len(list((tmp_path / "tb").glob("events.*"))) == 1  # one writer: rank 0


@pytest.mark.slow
def test_torchrun_two_processes(tiny_bop, tmp_path):
    """README's multi-node command on one node (`torchrun --nnodes=1 --nproc_per_node=2 --rdzv_id=…
    --rdzv_backend=c10d --rdzv_endpoint=HOST:PORT -m hvnet train …`): the launcher's env:// group, one
    shared output folder."""
    import shutil
    import sys

    torchrun = shutil.which("torchrun")
    cmd = [torchrun] if torchrun else [sys.executable, "-m", "torch.distributed.run"]
    out = tmp_path / "run"
    res = subprocess.run(
        [
            *cmd,
            "--nnodes=1",
            "--nproc_per_node=2",
            "--rdzv_id=hvnet-test",
            "--rdzv_backend=c10d",
            "--rdzv_endpoint=127.0.0.1:0",
            "-m",
            "hvnet",
            "train",
            "debug=smoke",
            f"data.root={tiny_bop}",
            "trainer.epochs=1",
            "trainer.threads=1",
            "logger.image_every=0",
            f"hydra.run.dir={out}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 1
    assert load_checkpoint(out / "checkpoints/last.pt")["global_step"] == 1


def test_time_budget_stops_mid_epoch_and_still_saves(tiny_bop, tmp_path):
    s = train_from_config(
        _cfg(tiny_bop, tmp_path, "trainer.time_budget_min=0.0001", "trainer.epochs=5", "logger.enabled=false")
    )
    assert s["stopped_by_time_budget"] and s["epochs"] == 1 and s["steps"] == 1
    assert s["val"]["num_samples"] == 2  # the final validation ran
    assert load_checkpoint(tmp_path / "checkpoints/last.pt")["global_step"] == 1


def test_best_checkpoint_rule_breaks_ties_with_the_tiebreak_metric():
    from hvnet.engine.train import is_better

    assert is_better({"value": 0.0, "tiebreak": 30.0}, {})  # the first validation always counts
    assert is_better({"value": 0.1, "tiebreak": 90.0}, {"value": 0.0, "tiebreak": 10.0})  # the monitor decides
    assert not is_better({"value": 0.0, "tiebreak": 5.0}, {"value": 0.1, "tiebreak": 50.0})
    # Equal recall (0 early in a CPU run): the lower keypoint error wins, a worse or missing one does not.
    assert is_better({"value": 0.0, "tiebreak": 20.0}, {"value": 0.0, "tiebreak": 30.0})
    assert not is_better({"value": 0.0, "tiebreak": 40.0}, {"value": 0.0, "tiebreak": 30.0})
    assert not is_better({"value": 0.0, "tiebreak": None}, {"value": 0.0, "tiebreak": 30.0})
    assert is_better({"value": 0.0, "tiebreak": 40.0}, {"value": 0.0, "tiebreak": float("nan")})
    assert is_better({"value": 0.0, "tiebreak": 40.0}, {"value": 0.0, "tiebreak": 30.0}, tiebreak_mode="max")
    assert is_better({"value": 2.0, "tiebreak": None}, {"value": 3.0}, mode="min")
