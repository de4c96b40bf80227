"""Boundary checks shared by every public function (docs/ARCHITECTURE.md §4.1, §4.4).

Each helper converts its input to a numpy array, checks it once and raises
``ValueError`` naming the argument and what it got.  Nothing here imports torch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields, is_dataclass
from typing import get_type_hints

import numpy as np

__all__ = [
    "as_float_array",
    "check_int",
    "check_positive",
    "check_shape",
    "check_finite",
    "check_camera_matrix",
    "check_rotation",
    "check_translation",
    "dataclass_from_mapping",
]


def _describe(arr: np.ndarray) -> str:
    return f"shape {tuple(arr.shape)} dtype {arr.dtype}"


def as_float_array(x, name: str, dtype=np.float64) -> np.ndarray:
    """``np.asarray(x, dtype)`` with a clear error for non-numeric input."""
    if x is None:
        raise ValueError(f"{name}: expected an array, got None")
    try:
        arr = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__} ({exc})") from None
    return arr


def check_shape(arr: np.ndarray, shape: Sequence[int | None], name: str) -> np.ndarray:
    """Check ``arr.shape`` against ``shape``; ``None`` matches any size, a leading
    ``...`` (Ellipsis) matches any number of leading (batch) dimensions."""
    shape = tuple(shape)
    if arr.shape == shape:  # fast path: fully specified and matching
        return arr
    if shape and shape[0] is Ellipsis:
        tail = shape[1:]
        ok = arr.ndim >= len(tail) and all(
            s is None or d == s for d, s in zip(arr.shape[arr.ndim - len(tail) :], tail, strict=True)
        )
    else:
        tail = shape
        ok = arr.ndim == len(shape) and all(s is None or d == s for d, s in zip(arr.shape, shape, strict=True))
    if not ok:
        dims = ", ".join("N" if s is None else str(s) for s in tail)
        want = f"(..., {dims})" if shape and shape[0] is Ellipsis else f"({dims})"
        raise ValueError(f"{name}: expected shape {want}, got {_describe(arr)}")
    return arr


def check_finite(arr: np.ndarray, name: str) -> np.ndarray:
    """Raise if ``arr`` holds NaN or inf, saying where the first one is."""
    # Fast path: a finite sum means every element is finite (an overflowing sum of
    # finite values falls through to the exact element-wise test).
    if math.isfinite(float(np.add.reduce(arr, axis=None))) if arr.size else True:
        return arr
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name}: must be finite, found {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return arr


def check_camera_matrix(K, name: str = "K") -> np.ndarray:
    """A pinhole intrinsic matrix (3, 3): finite, fx, fy > 0, last row [0, 0, 1]."""
    K = check_finite(check_shape(as_float_array(K, name), (3, 3), name), name)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{name}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if K[2, 0] != 0 or K[2, 1] != 0 or abs(K[2, 2] - 1.0) > 1e-9 or K[1, 0] != 0:
        raise ValueError(
            f"{name}: expected an upper-triangular intrinsic matrix with last row [0, 0, 1], got {K.tolist()}"
        )
    return K


ROTATION_ATOL = 2e-2


def check_rotation(R, name: str = "R", atol: float = ROTATION_ATOL, batch: bool = False) -> np.ndarray:
    """A rotation matrix (3, 3) (or (..., 3, 3) with ``batch``): orthonormal with det +1.

    ``atol`` bounds ``max |RᵀR − I|`` and ``|det R − 1|``.  The default 2e-2 is
    set by real data: 816 of the 1162 ground-truth rotations of LM-O scene 2
    (``../shared/data/lmo``) deviate by more than 1e-4, the worst by 9.4e-3
    (det 1.0137), and they must be accepted as given.  It still rejects real
    mistakes: a reflection (det −1), a scaled matrix (R·1.1 is off by 0.21),
    a 3×4 pose passed as R.  Snap such matrices with
    ``hvnet.geometry.orthonormalize`` where exactness matters.
    """
    R = as_float_array(R, name)
    check_shape(R, (..., 3, 3) if batch else (3, 3), name)
    check_finite(R, name)
    if R.ndim == 2:  # one matrix: plain floats beat numpy's per-call overhead on 3×3
        (a, b, c), (d, e, f), (g, h, i) = R.tolist()
        cols = ((a, d, g), (b, e, h), (c, f, i))
        orth = max(
            abs(sum(x * y for x, y in zip(cols[j], cols[k], strict=True)) - (1.0 if j == k else 0.0))
            for j in range(3)
            for k in range(j, 3)
        )
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if orth > atol or abs(det - 1.0) > atol:
            raise ValueError(
                f"{name}: not a rotation matrix (max |RᵀR − I| = {orth:.3g}, det = {det:.6g}; tolerance {atol:g})"
            )
        return R
    RtR = np.swapaxes(R, -1, -2) @ R
    orth_err = np.max(np.abs(RtR - np.eye(3)), axis=(-1, -2))
    det = np.linalg.det(R)
    bad = (orth_err > atol) | (np.abs(det - 1.0) > atol)
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        e = float(np.atleast_1d(orth_err)[tuple(idx)])
        d = float(np.atleast_1d(det)[tuple(idx)])
        where = f" at batch index {tuple(int(i) for i in idx)}" if R.ndim > 2 else ""
        raise ValueError(
            f"{name}: not a rotation matrix{where} (max |RᵀR − I| = {e:.3g}, det = {d:.6g}; tolerance {atol:g})"
        )
    return R


def check_translation(t, name: str = "t", batch: bool = False) -> np.ndarray:
    """A translation (3,) in mm (or (..., 3) with ``batch``); a (3, 1) column is accepted."""
    t = as_float_array(t, name)
    if not batch and t.shape == (3, 1):
        t = t.reshape(3)
    check_shape(t, (..., 3) if batch else (3,), name)
    return check_finite(t, name)


def check_points(points, dim: int, name: str, min_count: int = 0) -> np.ndarray:
    """Finite points (N, dim) with N >= ``min_count``."""
    arr = as_float_array(points, name)
    check_shape(arr, (None, dim), name)
    check_finite(arr, name)
    if arr.shape[0] < min_count:
        raise ValueError(f"{name}: need at least {min_count} points, got {arr.shape[0]}")
    return arr


def is_real_number(v) -> bool:
    """A finite int or float (numpy scalars included), not a bool."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(float(v))


def check_positive(value, name: str) -> float:
    """A finite number > 0 as a float (a bool is refused); ValueError naming ``name`` otherwise."""
    if isinstance(value, (bool, np.bool_)) or np.ndim(value) != 0:
        raise ValueError(f"{name}: expected a finite positive number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a finite positive number, got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name}: expected a finite positive number, got {value!r}")
    return v


def check_int(value, name: str, minimum: int | None = None) -> int:
    """An integer (not a bool, not a float such as 2.5) ≥ ``minimum``; ``ValueError`` naming ``name`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {value}")
    return int(value)


def _dataclass_fields(cls) -> tuple[list[str], dict[str, type]]:
    """``cls``'s field names and, for the fields typed as a dataclass, that type."""
    names = [f.name for f in fields(cls)]
    try:
        hints = get_type_hints(cls)
    except (NameError, TypeError):  # an annotation that cannot be resolved: no nesting
        hints = {}
    return names, {n: hints[n] for n in names if n in hints and is_dataclass(hints[n])}


def dataclass_from_mapping(
    cls,
    mapping,
    where: str,
    *,
    partial: bool = False,
    source: str | None = None,
    convert: Callable | None = None,
    noun: str = "keys",
):
    """``cls(**mapping)`` for a (frozen) config dataclass: THE from-mapping validator.

    mapping: a plain mapping or an OmegaConf ``DictConfig`` (None: empty); a field typed as a
    dataclass is built the same way from its sub-mapping.  Unknown keys, and missing keys unless
    ``partial`` (then the dataclass defaults fill them), raise ``ValueError`` naming ``where``
    and the keys by their dotted path below it (``"synth: unknown keys ['poses.azimuth']"``).
    source: where the keys are defined (e.g. ``"configs/synth.yaml"``), named in the message.
    convert: applied to every leaf value before construction.  noun: what the keys are called in
    the message (``"RANSAC voting parameters"``).  The dataclass validates the values itself.
    """
    if not is_dataclass(cls) or not isinstance(cls, type):
        raise ValueError(f"cls: expected a dataclass type, got {cls!r}")
    return _build(cls, mapping, where, "", partial, source, convert, noun)


def _build(cls, mapping, where, prefix, partial, source, convert, noun):
    at = prefix.rstrip(".")
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping) and type(mapping).__name__ != "DictConfig":
        raise ValueError(f"{where}{'.' + at if at else ''}: expected a mapping, got {mapping!r}")
    given = {str(k): v for k, v in mapping.items()}
    names, nested = _dataclass_fields(cls)
    unknown = [f"{prefix}{k}" for k in given if k not in names]
    if unknown:
        see = f"; see {source}" if source else ""
        raise ValueError(f"{where}: unknown {noun} {unknown} (known{' at ' + at if at else ''}: {names}{see})")
    missing = [f"{prefix}{k}" for k in names if k not in given]
    if missing and not partial:
        raise ValueError(f"{where}: missing {noun} {missing}" + (f" ({source} sets every one)" if source else ""))
    kwargs = {}
    for k, v in given.items():
        if k in nested and v is not None and not isinstance(v, nested[k]):
            kwargs[k] = _build(nested[k], v, where, f"{prefix}{k}.", partial, source, convert, noun)
        else:
            kwargs[k] = convert(v) if convert is not None else v
    return cls(**kwargs)
