"""Keypoint voting layers: the Hough voting of the HVNet paper (Information 2022) and
PVNet's RANSAC voting (torch).

``hough_voting(mask_prob, vectors, heatmaps, num_seeds=10, mode="hard"|"soft") -> dict``
and ``ransac_voting(mask, vectors, params: RansacParams | None = None, **overrides) -> dict``
(e.g. ``ransac_voting(m, v, num_hypotheses=64, seed=1)``; docs/ARCHITECTURE.md §3).
Imported lazily so ``import hvnet.voting`` stays cheap.
"""

from __future__ import annotations

import importlib

__all__ = ["hough_voting", "ransac_voting"]

_LAZY = {"hough_voting": "hvnet.voting.hough", "ransac_voting": "hvnet.voting.ransac"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hvnet.voting' has no attribute {name!r}")
