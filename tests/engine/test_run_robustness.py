"""A training run under bad input: bad samples skipped and counted (validation never substitutes),
orphaned temp files removed, settings checked before any work, resume refusals, strict metrics.json."""

from __future__ import annotations

import errno
import json
import logging
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_train

from hvnet.apps.data import build_training_data
from hvnet.apps.train import model_from_config, run_train, train_from_config
from hvnet.engine.distributed import DistInfo
from hvnet.engine.rundir import remove_orphaned_temp_files, resume_conflicts, strict_metrics
from hvnet.engine.settings import LossSettings
from hvnet.engine.train import evaluate, make_loader, make_val_loader


def _cfg(root, out, *extra):
    over = ["debug=smoke", f"out_dir={out}", "trainer.progress=false", "logger.enabled=false", *extra]
    return compose_train(over + ([f"data.root={root}"] if root is not None else []))


def _strict_load(text: str):
    def refuse(token):
        raise AssertionError(f"not strict JSON: {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def bad_bop(tiny_bop, tmp_path):
    """The tiny dataset with two unreadable images: im 4 (validation: images 0 and 4) and im 1 (training)."""
    root = tmp_path / "bad_data"
    shutil.copytree(tiny_bop, root)
    for im in (1, 4):
        (root / "train" / "000000" / "rgb" / f"{im:06d}.png").write_bytes(b"not a png")
    return root


# ----------------------------------------------------------------------------- bad samples


def test_validation_scores_each_good_sample_once_and_counts_the_bad_one(bad_bop, tmp_path):
    data = build_training_data(_cfg(bad_bop, tmp_path).data, seed=0)
    assert data.split["val_images"] == [[0, 0], [0, 4]]
    for workers in (0, 1):
        batches = list(make_val_loader(data.val, 2, workers))
        assert [int(i) for b in batches if "image" in b for i in b["index"]] == [0]  # never [0, 0]
        assert sum(int(b["skipped"]) for b in batches) == 1
    # every sample of a batch bad: the batch is only its count
    only_bad = list(make_val_loader(data.val, 1, 0))
    assert [sorted(b) for b in only_bad][1] == ["skipped"] and int(only_bad[1]["skipped"]) == 1
    cfg = _cfg(bad_bop, tmp_path)
    model = model_from_config(cfg.model, data.obj.keypoints_3d)
    m = evaluate(
        model,
        make_val_loader(data.val, 1, 0),
        loss=LossSettings.from_mapping(cfg.loss),
        obj=data.obj,
        stage=cfg.stage,
        sigma_px=cfg.data.sigma_px,
        num_images=cfg.logger.num_images,
    )
    assert m["num_samples"] == 1 and m["skipped"] == 1


def test_training_skips_are_counted_in_the_batches_with_workers(bad_bop, tmp_path):
    data = build_training_data(_cfg(bad_bop, tmp_path).data, seed=0)
    # training images 1, 2, 3, 5, 6, 7: sample 0 (im 1) is bad and replaced by the next good one
    loader = make_loader(data.train, 2, False, 1, 0, 0, DistInfo(), True)
    batches = list(loader)
    assert sum(int(b["skipped"].sum()) for b in batches) == 1
    assert [int(i) for i in batches[0]["index"]] == [1, 1]  # training may substitute (the batch keeps its size)


@pytest.mark.slow
def test_skips_are_in_the_log_and_metrics_json(bad_bop, tmp_path, caplog):
    out = tmp_path / "run"
    with caplog.at_level(logging.INFO, logger="hvnet.engine.train"):
        s = train_from_config(_cfg(bad_bop, out, "trainer.epochs=1", "trainer.shuffle=false"))
    m = _strict_load((out / "metrics.json").read_text())
    assert m["val_skipped"] == 1 and m["val"]["skipped"] == 1 and m["val"]["num_samples"] == 1
    assert m["train_skipped"] == 1 == s["history"][0]["skipped_samples"] == m["history"][0]["train"]["skipped"]
    assert "skipped bad samples: 1 training, 1 validation" in caplog.text


# ----------------------------------------------------------------------------- orphaned temp files


def test_orphaned_temp_files_of_interrupted_writes_are_removed(tmp_path, caplog):
    ck = tmp_path / "checkpoints"
    ck.mkdir()
    (ck / "last.pt").write_bytes(b"complete checkpoint")
    orphans = [ck / ".last.pt.k2j_x9q0.tmp", ck / ".best.pt.abcdefgh.tmp", tmp_path / ".metrics.json.0a1b2c3d.tmp"]
    kept = [ck / "last.pt", ck / ".notes.txt.abcdefgh.tmp", tmp_path / ".other.json.abcdefgh.tmp", ck / "x.tmp"]
    for p in orphans + kept[1:]:
        p.write_bytes(b"half a file")
    with caplog.at_level(logging.WARNING):
        removed = remove_orphaned_temp_files(tmp_path)
    assert sorted(removed) == sorted(orphans)
    assert not any(p.exists() for p in orphans) and all(p.exists() for p in kept)
    assert (ck / "last.pt").read_bytes() == b"complete checkpoint"
    assert ".last.pt.k2j_x9q0.tmp" in caplog.text and "interrupted write" in caplog.text
    assert remove_orphaned_temp_files(tmp_path / "nothing_here") == []


# ----------------------------------------------------------------------------- settings before any work


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("trainer.epochs=-1", "trainer.epochs: must be >= 1, got -1"),
        ("trainer.epochs=0", "trainer.epochs: must be >= 1, got 0"),
        ("trainer.epochs=abc", "trainer.epochs: expected an integer, got 'abc'"),
        ("trainer.epochs=2.5", "trainer.epochs: expected an integer, got 2.5"),
        ("trainer.limit_val_batches=0", "trainer.limit_val_batches"),
        ("trainer.threads=1.5", "trainer.threads"),
        ("data.batch_size=2.5", "data.batch_size: expected an integer, got 2.5"),
        ("data.batch_size=0", "data.batch_size: must be >= 1"),
        ("data.num_workers=-1", "data.num_workers"),
        ("data.sigma_px=abc", "data.sigma_px: expected a finite number > 0"),
        ("data.input_size=[64]", "data.input_size"),
        ("data.input_size=[64,6.5]", "data.input_size"),
        ("data.on_error=ignore", "data.on_error"),
        ("data.min_visib_fract=1.5", r"data.min_visib_fract: expected a finite number in \[0, 1\]"),
        ("data.obj_id=one", "data.obj_id"),
        ("data.val.max_images=0", "data.val.max_images"),
        ("data.val.val_every=1", "data.val.val_every: must be ≥ 2"),
        ("data.augment.rotation_deg=abc", "data.augment.rotation_deg"),
        ("data.augment.color_prob=2.0", "data.augment.color_prob"),
        ("data.image_ids=[1.5]", "data.image_ids"),
        ("smoke.num_images=abc", "smoke.num_images: expected an integer"),
        ("smoke.width=0", "smoke.width"),
        ("seed=-1", "seed: must be >= 0"),
        ("stage=both", "stage: expected one of"),
        ("optim.lr=abc", "optim: cannot build torch.optim.Adam"),
        ("sched.step_size=abc", "sched: cannot build torch.optim.lr_scheduler.StepLR"),
        ("loss.vector_field_beta=0", "loss.vector_field_beta"),
        ("logger.log_every=-1", "logger.log_every"),
        ("model.stage1.fc_dim=abc", "model.stage1.fc_dim: expected an integer, got 'abc'"),
        ("model.stage1.fc_dim=2.5", "model.stage1.fc_dim: expected an integer, got 2.5"),
        ("model.stage1.fc_dim=true", "model.stage1.fc_dim: expected an integer, got True"),
        ("model.stage1.normalize_vectors=maybe", "model.stage1.normalize_vectors: expected true or false"),
        ("model.stage1.input_scale=abc", "model.stage1.input_scale: expected a finite number"),
        ("model.stage1.pad_mode=1", "model.stage1.pad_mode: expected a string"),
        ("model.stage1.decoder_channels=16", "model.stage1.decoder_channels: expected a list"),
        ("model.stage1.decoder_channels=[16,x,8,8]", "model.stage1.decoder_channels item: expected an integer"),
        ("model.confidence.prior=abc", "model.confidence.prior: expected a finite number"),
        ("model.backbone=abc", "model.backbone: expected a mapping"),
        ("model.voting.num_seeds=ten", "model.voting.num_seeds: expected an integer, got 'ten'"),
        ("model.voting.candidates=many", "model.voting.candidates: expected an integer or null"),
        ("model.localizer.enabled=1", "model.localizer.enabled: expected true or false"),
        ("+model.stage1.fcdim=32", r"model.stage1.fcdim: unknown key \(the keys of model.stage1 in configs/model"),
        ("model.backbone.output_stride=7", r"model: cannot build hvnet.models.HVNet .*output_stride"),
        ("model.stage1.seg_channels=3", r"model: cannot build hvnet.models.HVNet .*seg_channels"),
        ("data.zoom.size=100000", "data.zoom.size: expected a crop side of 8 to 1024 px"),
        ("data.zoom.size=4", "data.zoom.size: expected a crop side of 8 to 1024 px"),
        ("data.zoom.enabled=false", "model.localizer.enabled=true with data.zoom.enabled=false"),
    ],
)
def test_bad_settings_fail_before_any_work_naming_the_key(tmp_path, override, match):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=match):
        train_from_config(_cfg(None, out, override))
    assert not out.exists()  # nothing rendered, no folder made


def test_model_settings_of_the_packaged_configs_pass_and_the_build_check_leaves_the_random_state(tmp_path):
    """Every packaged model and recipe passes the model check; a whole-frame model without a localiser, a
    documented null (Hough voting's every-pixel candidates) and an int for a float are accepted; building
    the model to check it draws no random number the run would see; PVNet's own keys are typed too."""
    from hvnet.apps.train import settings_from_config

    for extra in (
        [],
        ["model=pvnet"],
        ["experiment=lmo_cpu"],
        ["experiment=pvnet"],
        ["data.zoom.enabled=false", "model.localizer.enabled=false"],
        ["model.voting.candidates=null", "model.stage1.input_scale=1"],
    ):
        torch.manual_seed(3)
        before = torch.get_rng_state()
        settings_from_config(_cfg(None, tmp_path / "run", *extra))
        assert torch.equal(torch.get_rng_state(), before), extra
    with pytest.raises(ValueError, match="model.voting.num_hypotheses: expected an integer, got 2.5"):
        settings_from_config(_cfg(None, tmp_path / "run", "model=pvnet", "model.voting.num_hypotheses=2.5"))
    with pytest.raises(ValueError, match="model.voting.num_seeds: unknown key"):  # Hough voting's, not PVNet's
        settings_from_config(_cfg(None, tmp_path / "run", "model=pvnet", "+model.voting.num_seeds=3"))
    bad_pnp = r"^pnp: unknown PnP variant 'nope'; choose from \[.*'ransac'.*\]"
    with pytest.raises(ValueError, match=bad_pnp):
        settings_from_config(_cfg(None, tmp_path / "run", "pnp=nope"))
    assert not (tmp_path / "run").exists()


def test_bad_settings_fail_before_ranks_are_spawned(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match="trainer.devices: expected an integer, got 2.5"):
        run_train(_cfg(None, out, "trainer.devices=2.5"))
    with pytest.raises(FileNotFoundError, match="init_ckpt: checkpoint not found"):
        run_train(_cfg(None, out, f"init_ckpt={tmp_path / 'none.pt'}"))
    with pytest.raises(FileNotFoundError, match="trainer.resume=true: no checkpoint"):
        run_train(_cfg(None, out, "trainer.resume=true", "trainer.devices=2"))
    assert not out.exists()


def test_a_read_only_out_dir_fails_before_any_work(tmp_path, read_only):
    """A run folder on a read-only disk (simulated: the `read_only` fixture) ended in an OSError traceback once
    the data were built; now a ValueError naming out_dir before any work, by either entry."""
    ro = read_only(tmp_path / "ro")
    want = rf"out_dir: cannot write in {ro / 'run'} \(Read-only file system\); nothing was written"
    with pytest.raises(ValueError, match=want):
        train_from_config(_cfg(None, ro / "run"))
    with pytest.raises(ValueError, match=want):
        run_train(_cfg(None, ro / "run"))
    assert list(ro.iterdir()) == []


# ----------------------------------------------------------------------------- resume


@pytest.mark.slow
def test_resume_of_a_finished_run_and_of_a_changed_architecture(tiny_bop, tmp_path, caplog):
    out = tmp_path / "run"
    first = train_from_config(_cfg(tiny_bop, out, "trainer.epochs=1", "trainer.limit_train_batches=1"))
    text = (out / "metrics.json").read_text()
    orphan = out / "checkpoints" / ".last.pt.qwertyu1.tmp"
    orphan.write_bytes(b"killed mid-write")
    with caplog.at_level(logging.WARNING):
        again = train_from_config(_cfg(tiny_bop, out, "trainer.epochs=1", "trainer.resume=true"))
    assert "already finished (1 epochs done, trainer.epochs=1)" in caplog.text
    assert again["already_finished"] and again["val"] == _strict_load(text)["val"] == json.loads(
        json.dumps(first["val"])
    )
    assert (out / "metrics.json").read_text() == text  # kept, last validation included
    assert not orphan.exists()  # the start of the run folder removed it
    (out / "metrics.json").unlink()  # written again from the checkpoint's last validation
    train_from_config(_cfg(tiny_bop, out, "trainer.epochs=1", "trainer.resume=true"))
    assert _strict_load((out / "metrics.json").read_text())["val"] == _strict_load(text)["val"]
    with pytest.raises(ValueError, match=r"model\.stage1\.fc_dim: checkpoint 32, now 16"):
        train_from_config(_cfg(tiny_bop, out, "trainer.epochs=2", "trainer.resume=true", "model.stage1.fc_dim=16"))
    with pytest.raises(ValueError, match=r"smoke\.confidence_channels: checkpoint \[8, 8, 8, 8\], now \[4, 4, 4, 4\]"):
        train_from_config(
            _cfg(tiny_bop, out, "trainer.epochs=2", "trainer.resume=true", "smoke.confidence_channels=[4,4,4,4]")
        )
    # a voting setting may change on a resume (no parameter depends on it)
    s = train_from_config(
        _cfg(
            tiny_bop,
            out,
            "trainer.epochs=2",
            "trainer.resume=true",
            "trainer.limit_train_batches=1",
            "model.voting.num_seeds=5",
        )
    )
    assert s["epochs"] == 2 and not s.get("already_finished")


@pytest.mark.slow
def test_resume_refuses_what_changes_what_the_network_sees_before_any_data_is_built(tiny_bop, tmp_path, monkeypatch):
    """``trainer.resume=true`` with another zoom size, padding or roll axis, localiser input size, zoom on/off
    or object: refused naming the key, before the data is built; a training-only draw may change."""
    import hvnet.apps.train as train_app

    out = tmp_path / "run"
    train_from_config(_cfg(tiny_bop, out, "trainer.epochs=1", "trainer.limit_train_batches=1"))
    built = train_app.build_training_data

    def refuse(*a, **kw):
        raise AssertionError("the data was built before the resume was checked")

    monkeypatch.setattr(train_app, "build_training_data", refuse)
    resume = ("trainer.epochs=2", "trainer.resume=true", "trainer.limit_train_batches=1")
    for extra, match in (
        (["data.zoom.size=48"], r"data\.zoom\.size: checkpoint 64, now 48"),
        (["data.zoom.padding=0.25"], r"data\.zoom\.padding: checkpoint 0\.5, now 0\.25"),
        (["data.zoom.roll_axis=[1,0,0]"], r"data\.zoom\.roll_axis: checkpoint None, now \[1\.0, 0\.0, 0\.0\]"),
        (
            ["model.localizer.input_size=[24,32]"],
            r"model\.localizer\.input_size: checkpoint \[48, 64\], now \[24, 32\]",
        ),
        (
            ["data.zoom.enabled=false", "model.localizer.enabled=false"],
            r"data\.zoom\.enabled: checkpoint true, now false",
        ),
        (["data.obj_id=2"], r"data\.obj_id: checkpoint 1, now 2"),
    ):
        with pytest.raises(ValueError, match=f"trainer.resume: .* was trained with other settings: .*{match}"):
            train_from_config(_cfg(tiny_bop, out, *resume, *extra))
    monkeypatch.setattr(train_app, "build_training_data", built)
    s = train_from_config(_cfg(tiny_bop, out, *resume, "data.zoom.scale_jitter=0.1"))  # a training draw only
    assert s["epochs"] == 2


def test_resume_conflicts_name_what_the_network_would_see_differently():
    """The checkpoint's zoom, input size and object against the run's (``facts``), named by config key."""
    kp = np.zeros((9, 3))
    desc = {"class": "HVNet", "hparams": {"stage1": {"fc_dim": 32}}}
    zoomed = {
        "model": desc,
        "keypoints_3d": kp.tolist(),
        "config": {},
        "zoom": {"size": 64, "padding": 0.5, "roll_axis": [1.0, 0.0, 0.0]},
        "input": {"height": 64, "width": 64},
        "object": {"obj_id": 1, "name": "ring", "diameter_mm": 469.1, "symmetric": False},
    }
    same = {"zoom": {"size": 64, "padding": 0.5, "roll_axis": [1.0, 0.0, 0.0]}, "input_size": (64, 64), "obj_id": 1}
    assert resume_conflicts(zoomed, desc, kp, facts=same) == []
    assert resume_conflicts(zoomed, desc, kp, facts=same | {"zoom": {"size": 48, "padding": 0.25}}) == [
        "data.zoom.size: checkpoint 64, now 48",
        "data.zoom.padding: checkpoint 0.5, now 0.25",
        "data.zoom.roll_axis: checkpoint [1.0, 0.0, 0.0], now None",
    ]
    assert resume_conflicts(zoomed, desc, kp, facts=same | {"zoom": None, "input_size": (64, 64)}) == [
        "data.zoom.enabled: checkpoint true, now false"
    ]
    whole = zoomed | {"zoom": None, "input": {"height": 96, "width": 128}}
    assert resume_conflicts(whole, desc, kp, facts={"zoom": None, "input_size": (64, 64), "obj_id": 2}) == [
        "data.input_size: checkpoint [96, 128], now [64, 64]",
        "data.obj_id: checkpoint 1, now 2",
    ]
    from hvnet.pose import ObjectInfo

    plug = ObjectInfo(obj_id=1, name="plug", diameter_mm=192.5, symmetric=False, keypoints_3d=kp)
    (line,) = resume_conflicts(zoomed, desc, kp, facts=same | {"obj": plug})
    assert line.startswith("data.root: ") and "469.1 mm" in line and "192.5 mm" in line
    assert resume_conflicts(zoomed, desc, kp) == []  # no facts: only the network itself is compared


def test_resume_conflicts_without_a_config_name_the_hyper_parameter():
    kp = np.zeros((9, 3))
    ckpt = {
        "model": {"class": "HVNet", "hparams": {"stage1": {"fc_dim": 256}, "voting": {"num_seeds": 10}}},
        "keypoints_3d": kp.tolist(),
        "config": {},
    }
    now = {"class": "HVNet", "hparams": {"stage1": {"fc_dim": 32}, "voting": {"num_seeds": 3}}}
    assert resume_conflicts(ckpt, now, kp) == ["model hyper-parameter stage1.fc_dim: checkpoint 256, now 32"]
    assert resume_conflicts(ckpt, {"class": "PVNet", "hparams": {}}) == ["model class: checkpoint 'HVNet', now 'PVNet'"]
    assert resume_conflicts(ckpt, ckpt["model"], kp[:8])[0].startswith("keypoints_3d: checkpoint (9, 3) mm, now (8, 3)")


# ----------------------------------------------------------------------------- strict metrics.json


def test_undefined_validation_numbers_are_null_with_their_reason():
    from hvnet.engine.scoring import PoseErrors

    errors = PoseErrors()
    for _ in range(3):
        errors.n += 1
        errors.fail()
    m = errors.summary(100.0)
    assert m["kp_err_px"] is None and m["trans_err_mm_median"] is None and m["rot_err_deg_median"] == 180.0
    assert "no valid voted keypoint" in m["nulls"]["kp_err_px"]
    assert "3 of 3 PnP solves failed" in m["nulls"]["trans_err_mm_median"]
    assert m["kp_sigma_px"] is None and "not valid and in the image" in m["nulls"]["kp_sigma_px"]
    empty = PoseErrors().summary(100.0)
    assert empty["num_samples"] == 0 and set(empty["nulls"]) == {
        "kp_err_px",
        "kp_sigma_px",
        "rot_err_deg_median",
        "trans_err_mm_median",
    }


def test_metrics_json_text_is_strict_json_and_says_why_a_field_is_null():
    summary = {
        "val": {
            "kp_err_px": float("nan"),
            "trans_err_mm_median": float("inf"),
            "nulls": {"trans_err_mm_median": "2 of 2 PnP solves failed"},
        },
        "best": {"tiebreak": float("nan")},
        "history": [{"train": {"total": 1.0}}],
        "seconds": 3.5,
        "path": Path("/some/where"),
    }
    text = strict_metrics(summary)
    m = _strict_load(text)
    assert m["val"]["kp_err_px"] is None and m["best"]["tiebreak"] is None and m["val"]["trans_err_mm_median"] is None
    assert m["val"]["nulls"] == {"trans_err_mm_median": "2 of 2 PnP solves failed"}  # its own reason stays
    assert m["nulls"] == {"val.kp_err_px": "not a number (NaN)", "best.tiebreak": "not a number (NaN)"}
    assert m["path"] == "/some/where" and m["seconds"] == 3.5


# ----------------------------------------------------------------------------- a full disk


@pytest.mark.slow
def test_a_full_disk_at_a_checkpoint_write_ends_the_run_with_one_line_and_keeps_the_last_checkpoint(
    tiny_bop, tmp_path, monkeypatch, capsys
):
    """Epoch 2's ``last.pt`` write fails as a full disk does: ``hvnet train`` ends with exit code 2 and one
    line naming the file and the free space; epoch 1's ``last.pt`` is intact, no temp file is left, and
    ``trainer.resume=true`` continues from it."""
    import hvnet.checkpoint as ckpt_module
    from hvnet.checkpoint import load_checkpoint
    from hvnet.cli import main

    real = ckpt_module.atomic_write

    def full_at_the_second_last_pt(path, write, binary=True, **kw):
        if Path(path).name == "last.pt" and Path(path).exists():

            def write_until_full(f):
                f.write(b"\0" * 1000)
                raise OSError(errno.ENOSPC, "No space left on device")

            return real(path, write_until_full, binary, **kw)
        return real(path, write, binary, **kw)

    monkeypatch.setattr(ckpt_module, "atomic_write", full_at_the_second_last_pt)
    out = tmp_path / "run"
    args = [
        "debug=smoke",
        f"data.root={tiny_bop}",
        f"out_dir={out}",
        f"hydra.run.dir={tmp_path / 'hydra'}",
        "trainer.progress=false",
        "logger.enabled=false",
        "trainer.epochs=2",
        "trainer.limit_train_batches=1",
        "trainer.limit_val_batches=1",
    ]
    rc = main(["train", *args])
    err = capsys.readouterr().err
    last = out / "checkpoints" / "last.pt"
    assert rc == 2 and "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith("hvnet train: no space left on the device of ") and line.endswith(f": {last}")
    assert re.search(r"[\d.]+ MB free, [\d.]+ MB needed", line) and "epoch 2 is not saved" in line
    assert "trainer.resume=true" in line
    assert load_checkpoint(last)["epoch"] == 1  # the previous checkpoint intact
    assert not [p for p in (out / "checkpoints").iterdir() if p.name.endswith(".tmp")]
    monkeypatch.undo()
    s = train_from_config(_cfg(tiny_bop, out, *args[4:], "trainer.resume=true"))
    assert s["epochs"] == 2 and load_checkpoint(last)["epoch"] == 2
