"""The one loader of hvnet's packaged Hydra configs (``configs/`` = the package ``hvnet.configs``).

:func:`load_config` composes ``NAME.yaml`` with its defaults list and ``key=value``
overrides exactly as the command line does (Hydra's compose API), inside a running
Hydra app (``hvnet demo`` composing ``train``) and outside one (tests, library code that
needs a packaged default such as :func:`hvnet.data.synth.smoke.make_smoke_dataset`).  The
``hydra:`` block is not part of the result (unless ``hydra_block``); ``${hydra:…}`` interpolations are left
unresolved (callers set ``out_dir`` and the like explicitly).  hydra is imported lazily.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import PurePath

__all__ = ["load_config", "override_value", "quote_string"]


#: A string Hydra reads back unchanged without quotes: a bare word (a config group choice such as
#: ``cosine``) that is not one of the grammar's keywords.
_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
_KEYWORDS = {"true", "false", "null", "nan", "inf"}


def quote_string(s: str) -> str:
    """``s`` as a single-quoted Hydra string that parses back to exactly ``s``.

    Hydra's quoted-string grammar: a backslash escapes only the quote or the backslashes
    right before a quote (or before the closing quote); ``${`` would start an interpolation
    and is escaped as ``\\${`` (OmegaConf reads that back as the literal ``${``)."""
    s = s.replace("${", "\\${")
    s = re.sub(r"(\\*)'", lambda m: m.group(1) * 2 + "\\'", s)
    s = re.sub(r"(\\+)$", lambda m: m.group(1) * 2, s)
    return f"'{s}'"


def override_value(v) -> str:
    """A Python value as a Hydra override value: lists as flow YAML, None as null, bools lower-case.

    Paths are always quoted (:func:`quote_string`), strings unless they are a bare word that
    Hydra reads back as that same string (``cosine``, ``epnp``): so ``out_dir=`` +
    ``override_value(path)`` is safe for any path (``,``, ``=``, ``[``, spaces, quotes)."""
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(override_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{override_value(x)}" for k, x in v.items()) + "}"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, PurePath):
        return quote_string(str(v))
    if isinstance(v, str):
        bare = _BARE_WORD.fullmatch(v) and v.lower() not in _KEYWORDS
        return v if bare else quote_string(v)
    return str(v)


def load_config(name: str, overrides: Sequence[str] = (), *, hydra_block: bool = False):
    """``configs/{name}.yaml`` composed with its defaults and ``overrides`` (a DictConfig).

    hydra_block: keep the ``hydra:`` block (the job name, run directory …), as a running app sees it."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import MissingConfigException

    overrides = [str(o) for o in overrides]
    for o in overrides:
        if "=" not in o:
            raise ValueError(f"overrides: expected key=value, got {o!r}")
    try:
        if GlobalHydra.instance().is_initialized():
            return compose(config_name=name, overrides=overrides, return_hydra_config=hydra_block)
        with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
            return compose(config_name=name, overrides=overrides, return_hydra_config=hydra_block)
    except MissingConfigException as exc:
        raise FileNotFoundError(2, f"no packaged config {name!r} ({exc})", f"hvnet/configs/{name}.yaml") from None
