"""hvnet.data.spec: the ``data:`` block as typed settings (defaults in the YAML only), the spec → source step."""

from __future__ import annotations

import dataclasses
import importlib
import inspect

import pytest

from hvnet.common.config import load_config
from hvnet.common.plain import to_plain
from hvnet.data.io.sources import bop_source, linemod_source
from hvnet.data.samples.augment import AugmentConfig, ZoomConfig
from hvnet.data.spec import (
    DATA_LOADER_KEYS,
    LEGACY_TARGETS,
    DataSettings,
    SourceSpec,
    ValSettings,
    source_function,
    source_kind,
)


def _data(*overrides) -> dict:
    return to_plain(load_config("train", list(overrides)).data)


@pytest.mark.parametrize(("group", "fn"), [("bop", bop_source), ("linemod", linemod_source)])
def test_the_packaged_data_blocks_are_typed_settings(group, fn):
    d = _data(f"data={group}")
    s = DataSettings.from_mapping(d)
    assert s.source.function is fn and s.source.where == "data"
    assert isinstance(s.val, ValSettings) and isinstance(s.zoom, ZoomConfig) and isinstance(s.augment, AugmentConfig)
    assert s.input_size == tuple(d["input_size"]) and all(type(v) is int for v in s.input_size)
    assert (s.batch_size, s.num_workers, s.on_error) == (d["batch_size"], d["num_workers"], d["on_error"])
    assert s.val.val_every == d["val"]["val_every"] and s.extra == () and s.extra_left_out == ()
    # every key of the YAML is read: a loader key, or a parameter of the source function (passed to it);
    # linemod.yaml turns bop.yaml's BOP-only keys off (null)
    params = set(inspect.signature(fn).parameters)
    assert all(d[k] is None for k in set(d) - set(DATA_LOADER_KEYS) - params)
    assert (group == "bop") == (set(d) <= set(DATA_LOADER_KEYS) | params)
    assert set(s.source.kwargs) == set(d) & params


def test_no_field_has_a_python_default():
    for cls in (DataSettings, ValSettings, SourceSpec):
        for f in dataclasses.fields(cls):
            assert f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING, (cls, f.name)


LOADER_KEYS = (
    "input_size",
    "sigma_px",
    "batch_size",
    "num_workers",
    "on_error",
    "val",
    "augment",
    "zoom",
    "symmetry_targets",
)


@pytest.mark.parametrize("key", [*LOADER_KEYS, "keypoints_file"])
def test_a_missing_loader_key_is_named(key):
    d = _data()
    del d[key]
    with pytest.raises(ValueError, match=rf"data\.{key}"):
        DataSettings.from_mapping(d)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"val_every": 1}, r"data\.val\.val_every: must be ≥ 2"),
        ({"max_images": 0}, r"data\.val\.max_images: must be >= 1"),
        ({"image_ids": "all"}, r"data\.val\.image_ids: expected a list"),
        ({"every": 3}, r"data\.val: unknown keys \['every'\]"),
    ],
)
def test_bad_validation_settings_name_the_key(change, match):
    d = _data()
    d["val"] = d["val"] | change
    with pytest.raises(ValueError, match=match):
        DataSettings.from_mapping(d)


def test_extra_entries_inherit_the_primary_keys_and_switches_leave_them_out(tmp_path):
    d = _data("data.split=test", "data.obj_id=5")
    d["extra"] = [None, {"type": "bop", "root": str(tmp_path), "enabled": False}, {"root": str(tmp_path / "gone")}]
    s = DataSettings.from_mapping(d)
    assert s.extra_left_out == (
        "data.extra[0]: null, left out of training",
        "data.extra[1]: enabled=false, left out of training",
    )
    (e,) = s.extra
    assert e.function is bop_source and e.where == "data.extra[2]"
    assert (e.kwargs["split"], e.kwargs["obj_id"], e.kwargs["root"]) == ("test", 5, str(tmp_path / "gone"))
    assert e.kwargs["min_visib_fract"] == d["min_visib_fract"] and e.kwargs["mask_source"] == d["mask_source"]
    # the root is checked when the source is read, not before (a debug=smoke run renders it first)
    with pytest.raises(FileNotFoundError, match=r"data\.extra\[2\]\.root: dataset folder not found"):
        e.build()
    d["extra"] = [{"root": str(tmp_path), "enabled": "yes"}]
    with pytest.raises(ValueError, match=r"data\.extra\[0\]\.enabled: expected true or false"):
        DataSettings.from_mapping(d)


def test_settings_are_frozen():
    s = DataSettings.from_mapping(_data())
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.batch_size = 2  # type: ignore[misc]


@pytest.mark.parametrize(("old", "new"), sorted(LEGACY_TARGETS.items()))
def test_the_paths_older_configs_record_name_the_same_functions(old, new):
    module, _, name = new.rpartition(".")
    fn = getattr(importlib.import_module(module), name)
    assert source_function({"_target_": old}) is fn is source_function({"_target_": new})
    assert f"{fn.__module__}.{fn.__name__}" == new


def test_source_kind_names_the_folder_layout_a_spec_reads():
    assert source_kind({"_target_": "hvnet.data.io.sources.bop_source"}) == "bop"
    assert source_kind({"_target_": "hvnet.data.sources.linemod_source"}) == "linemod"  # an older checkpoint's
    assert source_kind({"type": "linemod"}) == "linemod"
    with pytest.raises(ValueError, match=r"data\._target_: hvnet\.data\.synth\.sources\.fusion_source reads no"):
        source_kind({"_target_": "hvnet.data.synth.sources.fusion_source"})
    with pytest.raises(ValueError, match=r"data\._target_: cannot import 'hvnet\.nothing\.here'"):
        source_kind({"_target_": "hvnet.nothing.here"})
