"""Shared fixtures.  Real-data tests read ../shared/data/lmo (docs/ARCHITECTURE.md §2: tests/)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The repository root's parent holds shared/ (tests/conftest.py -> parents[1] is the repository root).
LMO_ROOT = (Path(__file__).resolve().parents[1] / "../shared/data/lmo").resolve()


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """The real LM-O files (BOP layout).

    A user's clone without ``../shared`` skips the real-data tests; CI (and
    ``HVNET_REQUIRE_LMO=1``) has the data and fails instead of skipping.
    """
    if not LMO_ROOT.is_dir():
        msg = f"real LM-O data not found at {LMO_ROOT}"
        if os.environ.get("HVNET_REQUIRE_LMO") == "1":
            pytest.fail(msg + " (HVNET_REQUIRE_LMO=1)")
        pytest.skip(msg)
    return LMO_ROOT


@pytest.fixture(scope="module")
def one_thread():
    """One torch intra-op thread for a module of tiny-tensor tests (on a shared 2-core
    machine two OpenMP threads spin-waiting on a busy core made them ~3x slower)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
