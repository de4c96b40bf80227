"""hvnet.common: plain conversion, tables, the integer check, the one config loader."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from hvnet.common.checks import check_int, dataclass_from_mapping
from hvnet.common.config import load_config, override_value, quote_string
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


#: Paths Hydra's override grammar would split, reject or reinterpret when pasted unquoted.
AWKWARD_PATHS = [
    "/tmp/a,b",
    "/tmp/k=v",
    "/tmp/x[1]",
    "/tmp/with space",
    "/tmp/it's",
    'd"q',
    "C:\\dir\\",
    "${x}",
    "true",
]


@pytest.mark.parametrize("text", AWKWARD_PATHS)
def test_override_value_quotes_strings_and_paths(text):
    for value in (text, Path(text)):
        cfg = load_config("synth", [f"out_dir={override_value(value)}", f"object={override_value([value, 'x'])}"])
        assert cfg.out_dir == str(value) and list(cfg.object) == [str(value), "x"]
    assert quote_string(text).startswith("'") and quote_string(text).endswith("'")


def test_override_value_keeps_bare_words():
    """Group choices and plain words stay unquoted (``sched=cosine``); words Hydra would read
    as another type are quoted."""
    assert [override_value(v) for v in ("cosine", "epnp_refine", "a-b", 3, 0.5)] == [
        "cosine",
        "epnp_refine",
        "a-b",
        "3",
        "0.5",
    ]
    assert [override_value(v) for v in ("true", "null", "1", "nan", "", Path("pvnet"))] == [
        "'true'",
        "'null'",
        "'1'",
        "'nan'",
        "''",
        "'pvnet'",
    ]


@dataclass(frozen=True)
class Inner:
    a: int
    b: int = 2


@dataclass(frozen=True)
class Outer:
    inner: Inner
    name: str


def test_dataclass_from_mapping_names_keys_by_dotted_path():
    assert dataclass_from_mapping(Outer, {"inner": {"a": 1, "b": 3}, "name": "n"}, "cfg") == Outer(Inner(1, 3), "n")
    assert dataclass_from_mapping(Outer, OmegaConf.create({"inner": {"a": 1}, "name": "n"}), "cfg", partial=True) == (
        Outer(Inner(1, 2), "n")
    )
    with pytest.raises(
        ValueError, match=r"cfg: unknown keys \['inner\.c'\] \(known at inner: \['a', 'b'\]; see x\.yaml\)"
    ):
        dataclass_from_mapping(Outer, {"inner": {"a": 1, "b": 2, "c": 0}, "name": "n"}, "cfg", source="x.yaml")
    with pytest.raises(ValueError, match=r"cfg: missing keys \['inner\.b'\] \(x\.yaml sets every one\)"):
        dataclass_from_mapping(Outer, {"inner": {"a": 1}, "name": "n"}, "cfg", source="x.yaml")
    with pytest.raises(ValueError, match=r"cfg\.inner: expected a mapping"):
        dataclass_from_mapping(Outer, {"inner": 3, "name": "n"}, "cfg")
    with pytest.raises(ValueError, match=r"v: unknown parameters \['z'\]"):
        dataclass_from_mapping(Inner, {"a": 1, "z": 0}, "v", partial=True, noun="parameters")
    assert dataclass_from_mapping(Inner, {"a": "1"}, "v", partial=True, convert=int) == Inner(1)


def test_machine_info_names_the_cpu():
    info = machine_info()
    assert info["cpu"] == cpu_model() and info["cores"] >= 1


def test_json_ready_lives_in_common_and_eval_report_re_exports_it():
    from hvnet.common.jsonio import json_ready, strict_json
    from hvnet.eval import report

    assert report.json_ready is json_ready and report.strict_json is strict_json
    found = {}
    out = json_ready({"rel_x": None, "y": None, "z": (np.float64(np.inf), 1)}, found, null_reasons={"rel_": "why"})
    assert out == {"rel_x": None, "y": None, "z": [None, 1]}
    assert found == {"rel_x": "why", "y": "not available", "z[0]": "infinite (inf)"}
    assert strict_json({"a": [np.nan]}) == '{"a": [null]}'


def test_check_positive_takes_finite_numbers_above_zero_only():
    from hvnet.common.checks import check_positive

    assert check_positive(2, "x") == 2.0 and isinstance(check_positive(np.float32(0.5), "x"), float)
    for bad in (0, -1.0, float("nan"), float("inf"), True, np.array([1.0]), None, "many"):
        with pytest.raises(ValueError, match=r"^x: expected a finite positive number"):
            check_positive(bad, "x")
