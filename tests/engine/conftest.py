"""A tiny generated BOP dataset and composed train configs shared by the engine tests."""

from __future__ import annotations

import os

import pytest
import torch


@pytest.fixture(autouse=True)
def _few_threads():
    n = torch.get_num_threads()
    torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else 2)  # one a core: tests/conftest.py
    yield
    torch.set_num_threads(n)


def compose_train(overrides=()):
    from hvnet.common.config import load_config

    return load_config("train", overrides)


@pytest.fixture(scope="session")
def tiny_bop(tmp_path_factory):
    """8 renders (128×96) of the docking ring, as debug=smoke makes them."""
    from hvnet.apps.train import smoke_data_root

    cfg = compose_train(["debug=smoke"])
    return smoke_data_root(cfg.smoke, tmp_path_factory.mktemp("engine_data"), int(cfg.seed))
