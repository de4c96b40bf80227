"""Model tests: one intra-op thread (tiny tensors; on a shared 2-core machine two
OpenMP threads spin-waiting on a busy core made these files ~3x slower)."""

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
