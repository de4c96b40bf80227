"""The one loader of hvnet's packaged Hydra configs (``configs/`` = the package ``hvnet.configs``).

:func:`load_config` composes ``NAME.yaml`` with its defaults list and ``key=value``
overrides exactly as the command line does (Hydra's compose API), inside a running
Hydra app (``hvnet demo`` composing ``train``) and outside one (tests, library code that
needs a packaged default such as :func:`hvnet.data.smoke.make_smoke_dataset`).  The
``hydra:`` block is not part of the result; ``${hydra:…}`` interpolations are left
unresolved (callers set ``out_dir`` and the like explicitly).  hydra is imported lazily.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["load_config", "override_value"]


def override_value(v) -> str:
    """A Python value as a Hydra override value: lists as flow YAML, None as null, bools lower-case."""
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(override_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{override_value(x)}" for k, x in v.items()) + "}"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def load_config(name: str, overrides: Sequence[str] = ()):
    """``configs/{name}.yaml`` composed with its defaults and ``overrides`` (a DictConfig)."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import MissingConfigException

    overrides = [str(o) for o in overrides]
    for o in overrides:
        if "=" not in o:
            raise ValueError(f"overrides: expected key=value, got {o!r}")
    try:
        if GlobalHydra.instance().is_initialized():
            return compose(config_name=name, overrides=overrides)
        with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
            return compose(config_name=name, overrides=overrides)
    except MissingConfigException as exc:
        raise FileNotFoundError(2, f"no packaged config {name!r} ({exc})", f"hvnet/configs/{name}.yaml") from None
