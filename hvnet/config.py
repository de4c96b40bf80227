"""Packaged Hydra configs read without a Hydra app (for code already inside one).

``hvnet bench`` runs inside Hydra, where ``compose()`` cannot start a second
Hydra; :func:`packaged_config` reads ``configs/NAME.yaml`` from the installed
package with OmegaConf instead, drops its ``hydra:`` block and applies
``key=value`` overrides (values parsed as YAML, as on the command line).
"""

from __future__ import annotations

from importlib import resources


def packaged_config(name: str, overrides=()):
    """``hvnet/configs/{name}.yaml`` as a DictConfig with ``overrides`` applied."""
    from omegaconf import OmegaConf

    path = resources.files("hvnet.configs") / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(2, "no packaged config", str(path))
    cfg = OmegaConf.create(path.read_text())
    cfg.pop("hydra", None)
    for item in overrides:
        key, sep, value = str(item).partition("=")
        if not sep or not key:
            raise ValueError(f"overrides: expected key=value, got {item!r}")
        parsed = OmegaConf.create(f"v: {value}")["v"] if value else None  # YAML, as Hydra parses values
        OmegaConf.update(cfg, key, parsed, force_add=True)
    return cfg
