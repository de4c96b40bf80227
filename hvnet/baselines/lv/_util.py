"""Small helpers shared by the L–V modules."""

from __future__ import annotations

from collections.abc import Callable


def dataclass_from_mapping(cls, cfg, section: str, convert: Callable | None = None):
    """``cls(**cfg)`` from a plain mapping (a ``configs/beacon.yaml`` node): unknown keys
    raise ``ValueError`` naming ``section``; ``convert(value)`` is applied to each value."""
    cfg = dict(cfg or {})
    known = set(cls.__dataclass_fields__)
    unknown = set(cfg) - known
    if unknown:
        raise ValueError(f"{section}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    return cls(**{k: convert(v) if convert else v for k, v in cfg.items()})
