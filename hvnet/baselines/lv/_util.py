"""The packaged ``configs/beacon.yaml`` as the defaults of the L–V parameter dataclasses.

The YAML is the one place for the values; a dataclass used as a library without a config
(``ExtractionParams()``, ``PipelineParams(region="mask")``) takes each missing field from
the YAML through :func:`yaml_default` (read once per process with
:func:`hvnet.common.config.load_config`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import field
from functools import cache


@cache
def _beacon_node(node: str) -> dict:
    from hvnet.common.config import load_config
    from hvnet.common.plain import to_plain

    return to_plain(load_config("beacon")[node], f"configs/beacon.yaml: {node}", strict=True)


def yaml_default(node: str, key: str, convert: Callable | None = None):
    """A dataclass field whose default is ``configs/beacon.yaml``'s ``node.key`` (``convert`` applied)."""

    def factory():
        value = _beacon_node(node)[key]
        return convert(value) if convert is not None else value

    return field(default_factory=factory)
