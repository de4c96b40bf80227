"""A tiny generated BOP dataset and composed train configs shared by the engine tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _few_threads():
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)


def compose_train(overrides=()):
    from hydra import compose, initialize_config_module

    with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


@pytest.fixture(scope="session")
def tiny_bop(tmp_path_factory):
    """8 renders (128×96) of the docking ring, as debug=smoke makes them."""
    from hvnet.engine.train import _smoke_dataset

    out = tmp_path_factory.mktemp("engine_data")
    cfg = compose_train(["debug=smoke"])
    return _smoke_dataset(cfg, out)
