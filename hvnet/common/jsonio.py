"""Strict JSON: plain, finite values only, and a record of why a field is null.

:func:`json_ready` turns numpy values, tuples and non-finite floats into what every JSON
reader accepts (NaN / ±inf become ``null``) and can record, per null, why it is null;
:func:`strict_json` is ``json.dumps`` of that with ``allow_nan=False``.  The run folders'
``metrics.json`` (hvnet.eval.report, hvnet.engine.rundir) and the beacon reports use them.
numpy and the standard library only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping

import numpy as np

__all__ = ["json_ready", "strict_json"]


def _null_reason(key: str, value, prefixes: Mapping[str, str]) -> str:
    if isinstance(value, float):
        return "not a number (NaN)" if math.isnan(value) else f"infinite ({value})"
    for prefix, why in prefixes.items():
        if str(key).startswith(prefix):
            return why
    return "not available"


def json_ready(value, nulls: dict | None = None, where: str = "", null_reasons: Mapping[str, str] | None = None):
    """``value`` as plain, strict-JSON-ready Python: numpy → Python, tuples → lists, keys → str,
    non-finite floats → None.

    nulls: when a dict, each None of the result that its mapping's own ``"nulls"`` map does not
    explain is recorded as ``nulls[path] = why`` (path: the keys from ``value`` down, joined by
    ``.``, list items as ``[i]``; ``where`` prefixes them).  null_reasons: ``{key prefix: why}``
    for a None whose key starts with that prefix (otherwise "not available"; NaN / inf say so).
    """
    prefixes = null_reasons or {}
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, dict):
        own = value.get("nulls") if isinstance(value.get("nulls"), dict) else {}
        out = {}
        for k, x in value.items():
            key = str(k)
            path = f"{where}.{key}" if where else key
            out[key] = _json_child(key, path, x, nulls, key in own or key == "nulls", prefixes)
        return out
    if isinstance(value, (list, tuple)):
        return [_json_child("", f"{where}[{i}]", x, nulls, False, prefixes) for i, x in enumerate(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _json_child(key: str, path: str, x, nulls: dict | None, explained: bool, prefixes: Mapping[str, str]):
    """One item of a mapping or list for :func:`json_ready`, its null recorded unless ``explained``."""
    out = json_ready(x, nulls, path, prefixes)
    if out is None and nulls is not None and not explained:
        nulls[path] = _null_reason(key, x.item() if isinstance(x, np.generic) else x, prefixes)
    return out


def strict_json(value, **kwargs) -> str:
    """``json.dumps`` of :func:`json_ready`'s ``value`` with ``allow_nan=False`` (no NaN / Infinity
    tokens: every reader's JSON).  kwargs: ``json.dumps``'s (``indent``, ``default``, …)."""
    return json.dumps(json_ready(value), allow_nan=False, **kwargs)
