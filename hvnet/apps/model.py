"""The ``model`` config (``configs/model/*.yaml``) checked before any work.

A model config is the keyword arguments of its ``_target_`` (:class:`hvnet.models.HVNet` /
:class:`~hvnet.models.PVNet`), instantiated by Hydra only once the data is built.  So that a bad
value fails first, naming its key, :func:`check_model_config` types every ``model.*`` setting
against the packaged YAML of the same ``_target_`` (the one place its defaults live): a key that
file does not have is unknown; where it sets an integer the value must be one (``2.5``, ``'abc'``
and ``true`` are refused), a float a finite number, a bool true or false, a string a string, a list
a list of that kind, a block a mapping (or null: the model's own defaults).  A key the file leaves
null takes any value (the model checks it), a key of :data:`NULLABLE_MODEL_KEYS` null too.  Ranges
and the combinations of values are the model's to check: the training adapter builds it once
(:func:`hvnet.apps.train.settings_from_config`).
"""

from __future__ import annotations

import functools
import importlib.resources
import math
from collections.abc import Mapping

from hvnet.common.checks import check_int
from hvnet.common.config import load_config
from hvnet.common.plain import to_plain

__all__ = ["NULLABLE_MODEL_KEYS", "check_model_config", "packaged_model_config"]

#: Keys below ``model`` that the packaged YAML sets but that also take null (their comments say what
#: null means): HVNet's Hough voting candidates (null: every pixel, exact).
NULLABLE_MODEL_KEYS = ("voting.candidates",)


@functools.cache
def _packaged_models() -> dict[str, tuple[str, dict]]:
    """``{_target_: (option, the plain packaged config)}`` of every ``configs/model/*.yaml``."""
    folder = importlib.resources.files("hvnet.configs").joinpath("model")
    out = {}
    for entry in sorted(folder.iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".yaml"):
            option = entry.name.removesuffix(".yaml")
            cfg = to_plain(load_config(f"model/{option}").model)
            out[str(cfg.get("_target_"))] = (option, cfg)
    return out


def packaged_model_config(target: str) -> tuple[str, dict] | None:
    """``(option, config)`` of the packaged ``configs/model/<option>.yaml`` whose ``_target_`` is
    ``target``; None when no packaged model config builds that class."""
    return _packaged_models().get(str(target))


def _kind(value) -> str | None:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, (list, tuple)):
        return "list"
    if isinstance(value, Mapping):
        return "mapping"
    return None


_EXPECTED = {
    "bool": "true or false",
    "int": "an integer",
    "float": "a finite number",
    "str": "a string",
    "list": "a list",
    "mapping": "a mapping",
}


def _check_scalar(value, kind: str, key: str, nullable: bool, example) -> None:
    if value is None and nullable:
        return
    null = " or null" if nullable else ""
    ok = {
        "bool": lambda v: isinstance(v, bool),
        "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
        "str": lambda v: isinstance(v, str),
    }[kind](value)
    if kind == "int" and not ok and not nullable:
        check_int(value, key)  # the trainer's wording: "expected an integer, got 2.5"
    if not ok:
        raise ValueError(f"{key}: expected {_EXPECTED[kind]}{null} (the packaged default: {example!r}), got {value!r}")


def _check_list(value, default: list, key: str, nullable: bool) -> None:
    if value is None and nullable:
        return
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        null = " or null" if nullable else ""
        raise ValueError(f"{key}: expected a list{null} (the packaged default: {default!r}), got {value!r}")
    kinds = {_kind(v) for v in default}
    if len(kinds) != 1 or None in kinds or "list" in kinds or "mapping" in kinds:
        return  # an empty or mixed default says nothing about the items
    (kind,) = kinds
    for v in value:
        _check_scalar(v, kind, f"{key} item", False, default)


def _check_node(given: Mapping, default: Mapping, prefix: str, source: str) -> None:
    for k, v in given.items():
        key = f"{prefix}.{k}"
        if k not in default:
            raise ValueError(f"{key}: unknown key (the keys of {prefix} in {source}: {sorted(default)})")
        d = default[k]
        kind = _kind(d)
        below = key.split(".", 1)[1]
        nullable = below in NULLABLE_MODEL_KEYS
        if d is None or kind is None:
            continue  # null in the packaged file: the model checks what it is given
        if kind == "mapping":
            if v is None:
                continue  # a block left out: the model's own defaults
            if not isinstance(v, Mapping):
                raise ValueError(f"{key}: expected a mapping of {sorted(d)}, got {v!r}")
            _check_node(v, d, key, source)
        elif kind == "list":
            _check_list(v, d, key, nullable)
        else:
            _check_scalar(v, kind, key, nullable, d)


def check_model_config(cfg_model, where: str = "model") -> dict:
    """``cfg.model`` as a plain dict, every setting typed against the packaged YAML of its ``_target_``
    (module docstring); ``ValueError`` naming the key (``model.stage1.fc_dim: expected an integer, got
    'abc'``).  A ``_target_`` that no packaged model config has is passed through unchecked (the
    build names it)."""
    m = to_plain(cfg_model)
    if not isinstance(m, Mapping):
        raise ValueError(f"{where}: expected a mapping (a configs/model/*.yaml config), got {m!r}")
    target = m.get("_target_")
    if not isinstance(target, str) or not target:
        raise ValueError(f"{where}._target_: expected the model class (e.g. hvnet.models.HVNet), got {target!r}")
    packaged = packaged_model_config(target)
    if packaged is not None:
        option, default = packaged
        _check_node({k: v for k, v in m.items() if k != "_target_"}, default, where, f"configs/model/{option}.yaml")
    return dict(m)
