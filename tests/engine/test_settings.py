"""Typed training settings: one default per setting (the YAML's), validated at the boundary."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml
from conftest import compose_train

from hvnet.engine.settings import LogSettings, LossSettings, TrainerSettings

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
GROUPS = {"trainer": TrainerSettings, "loss": LossSettings, "logger": LogSettings}


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_every_yaml_key_is_a_field_and_every_field_a_yaml_key(group):
    cls = GROUPS[group]
    names = [f.name for f in dataclasses.fields(cls)]
    # No Python default: the YAML is the one place a default is set.
    assert all(
        f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING for f in dataclasses.fields(cls)
    )
    files = sorted((CONFIGS / group).glob("*.yaml"))
    assert files
    for path in files:
        given = yaml.safe_load(path.read_text())
        assert set(given) == set(names), (path.name, sorted(set(given) ^ set(names)))
        assert isinstance(cls.from_mapping(given), cls)
    assert isinstance(cls.from_mapping(compose_train()[group]), cls)


def test_experiment_settings_read_from_the_config():
    cfg = compose_train(["experiment=pvnet", "logger=none"])
    t = TrainerSettings.from_mapping(cfg.trainer)
    assert (t.epochs, t.grad_clip) == (240, 40.0)
    assert LossSettings.from_mapping(compose_train(["experiment=seed001"]).loss).heatmap_reduction == "per_keypoint"
    assert not LogSettings.from_mapping(cfg.logger).enabled


@pytest.mark.parametrize(
    ("cls", "given", "match"),
    [
        (TrainerSettings, {"epochz": 3}, r"trainer: unknown keys \['epochz'\]"),
        (TrainerSettings, {"monitor_mode": "up"}, "trainer.monitor_mode"),
        (TrainerSettings, {"devices": 0}, "trainer.devices"),
        (TrainerSettings, {"amp": "yes"}, "trainer.amp"),
        (TrainerSettings, {"epochs": -1}, "trainer.epochs: must be >= 1"),
        (TrainerSettings, {"epochs": 0}, "trainer.epochs: must be >= 1"),
        (TrainerSettings, {"epochs": "abc"}, "trainer.epochs: expected an integer, got 'abc'"),
        (TrainerSettings, {"epochs": 2.5}, "trainer.epochs: expected an integer, got 2.5"),
        (TrainerSettings, {"val_every": 0}, "trainer.val_every"),
        (TrainerSettings, {"limit_train_batches": 1.5}, "trainer.limit_train_batches"),
        (TrainerSettings, {"time_budget_min": "soon"}, "trainer.time_budget_min"),
        (TrainerSettings, {"grad_clip": float("nan")}, "trainer.grad_clip"),
        (TrainerSettings, {"dist_port": 70000}, "trainer.dist_port"),
        (TrainerSettings, {"monitor": "val/add_recall"}, "trainer.monitor: expected val/<metric>"),
        (LossSettings, {"weights": {"vector_feld": 1.0}}, "loss.weights: unknown terms"),
        (LossSettings, {"weights": {"heatmap": -1.0}}, "loss.weights.heatmap"),
        (LossSettings, {"heatmap_reduction": "max"}, "loss.heatmap_reduction"),
        (LossSettings, {"vector_field_beta": "abc"}, "loss.vector_field_beta"),
        (LogSettings, {"log_every": 1.5}, "logger.log_every"),
    ],
)
def test_bad_settings_name_the_key(cls, given, match):
    group = {TrainerSettings: "trainer", LossSettings: "loss", LogSettings: "logger"}[cls]
    with pytest.raises(ValueError, match=match):
        cls.from_mapping(compose_train()[group], **given)


def test_missing_keys_are_named():
    with pytest.raises(ValueError, match=r"logger: missing keys \['image_every', 'num_images'\]"):
        LogSettings.from_mapping({"enabled": True, "log_every": 1})
    assert TrainerSettings.from_mapping(compose_train()["trainer"], monitor_tiebreak="val/loss/total")
