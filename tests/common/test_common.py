"""hvnet.common: plain conversion, tables, the integer check, the one config loader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from hvnet.common.checks import check_int
from hvnet.common.config import load_config, override_value
from hvnet.common.machine import cpu_model, machine_info
from hvnet.common.plain import to_plain
from hvnet.common.tables import fmt_number, markdown_table, rows_table


def test_to_plain():
    cfg = OmegaConf.create({"a": [1, 2, {"b": 3}], "c": {"d": None}})
    value = {"cfg": cfg, "arr": np.arange(3), "f": np.float32(0.5), "t": (1, 2), "p": Path("/x")}
    assert to_plain(value) == {
        "cfg": {"a": [1, 2, {"b": 3}], "c": {"d": None}},
        "arr": [0, 1, 2],
        "f": 0.5,
        "t": [1, 2],
        "p": "/x",
    }
    with pytest.raises(TypeError, match=r"ckpt\.extra\.obj"):
        to_plain({"extra": {"obj": object()}}, "ckpt", strict=True)
    marker = object()
    assert to_plain({"k": marker}, keep=(object,))["k"] is marker


def test_tables():
    assert [fmt_number(v) for v in (None, math.nan, math.inf, 0.123456, 123456.7, 7, "x")] == [
        "–",
        "–",
        "–",
        "0.1235",
        "123457",
        "7",
        "x",
    ]
    assert fmt_number(3.14159, ".2f") == "3.14" and fmt_number(3.0, "d") == "3" and fmt_number(2e7, ".1f") == "2e+07"
    t = markdown_table(["a", "b"], [["1", "2"]], align_numbers=True).splitlines()
    assert t == ["| a | b |", "|---|--:|", "| 1 | 2 |"]
    assert rows_table([{"x": 1.5, "y": None}]).splitlines()[-1] == "| 1.5 | – |"
    assert rows_table([]) == "(no rows)"


def test_check_int():
    assert check_int(np.int64(3), "n", 1) == 3 and isinstance(check_int(np.int64(3), "n"), int)
    for bad in (True, 2.5, "3", None):
        with pytest.raises(ValueError, match="trainer.epochs: expected an integer"):
            check_int(bad, "trainer.epochs")
    with pytest.raises(ValueError, match="n: must be >= 1, got 0"):
        check_int(0, "n", 1)


def test_load_config_composes_defaults_and_overrides():
    cfg = load_config("train", ["data.root=/some/where", "trainer.epochs=3"])
    assert cfg.data.root == "/some/where" and cfg.trainer.epochs == 3
    assert "_target_" in cfg.model and "hydra" not in cfg  # the model group came from the defaults list
    with pytest.raises(FileNotFoundError, match="no_such_config"):
        load_config("no_such_config")
    with pytest.raises(ValueError, match="key=value"):
        load_config("train", ["trainer.epochs"])


def test_load_config_inside_a_running_hydra():
    from hydra import initialize_config_module

    with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
        assert load_config("synth", ["num_images=3"]).num_images == 3


def test_override_value_round_trips_through_hydra():
    v = {"fx": 1.5, "fy": 2.5, "cx": 3.0, "cy": -0.5}
    cfg = load_config(
        "synth",
        [
            f"camera={override_value(v)}",
            f"distractors.count={override_value([0, 0])}",
            f"sequence={override_value(True)}",
        ],
    )
    assert dict(cfg.camera) == v and list(cfg.distractors.count) == [0, 0] and cfg.sequence is True
    assert override_value(None) == "null"


def test_machine_info_names_the_cpu():
    info = machine_info()
    assert info["cpu"] == cpu_model() and info["cores"] >= 1
