"""Typed training settings: one default per setting (the YAML's), validated at the boundary."""

from __future__ import annotations

import pytest
from conftest import compose_train

from hvnet.engine.settings import LogSettings, LossSettings, TrainerSettings


def test_dataclass_defaults_are_the_packaged_yaml_defaults():
    cfg = compose_train()
    assert TrainerSettings.from_mapping(cfg.trainer) == TrainerSettings()
    assert LossSettings.from_mapping(cfg.loss) == LossSettings()
    assert LogSettings.from_mapping(cfg.logger) == LogSettings()


def test_experiment_settings_read_from_the_config():
    cfg = compose_train(["experiment=pvnet", "logger=none"])
    t = TrainerSettings.from_mapping(cfg.trainer)
    assert (t.epochs, t.grad_clip) == (240, 40.0)
    assert LossSettings.from_mapping(compose_train(["experiment=seed001"]).loss).heatmap_reduction == "per_keypoint"
    assert not LogSettings.from_mapping(cfg.logger).enabled


@pytest.mark.parametrize(("cls", "given", "match"), [
    (TrainerSettings, {"epochz": 3}, r"trainer: unknown keys \['epochz'\]"),
    (TrainerSettings, {"monitor_mode": "up"}, "trainer.monitor_mode"),
    (TrainerSettings, {"devices": 0}, "trainer.devices"),
    (TrainerSettings, {"amp": "yes"}, "trainer.amp"),
    (LossSettings, {"weights": {"vector_feld": 1.0}}, "loss.weights: unknown terms"),
    (LossSettings, {"weights": {"heatmap": -1.0}}, "loss.weights.heatmap"),
    (LossSettings, {"heatmap_reduction": "max"}, "loss.heatmap_reduction"),
    (LogSettings, {"log_every": 1.5}, "logger.log_every"),
])
def test_bad_settings_name_the_key(cls, given, match):
    with pytest.raises(ValueError, match=match):
        cls.from_mapping(given)
