"""Tiny checkpoints and their exports, made once per session (tracing a dynamic-shape graph
takes tens of seconds even for a tiny model, so every export test shares these)."""

from __future__ import annotations

import pytest
import torch
from tiny_export_model import CONFIG, K_TINY, SIZE, SIZE2, ring_object, tiny_hvnet, torch_threads


@pytest.fixture(autouse=True, scope="module")
def _single_torch_thread():
    with torch_threads(1):
        yield


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory):
    """A random-weight HVNet checkpoint of the docking ring (input 96×128, with a camera and a config)."""
    from hvnet.checkpoint import save_checkpoint

    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(
        path,
        tiny_hvnet(),
        obj=ring_object(),
        input_size=SIZE,
        camera_K=K_TINY,
        config=CONFIG,
        metrics={"add_s_recall": 0.0},
    )
    return path


@pytest.fixture(scope="session")
def hvnet_export(tiny_ckpt, tmp_path_factory):
    """The whole HVNet graph, dynamic batch/height/width, parity-checked on 3 synthetic images."""
    from hvnet.export import ParityOptions, export_onnx

    with torch.no_grad():
        return export_onnx(
            tiny_ckpt,
            tmp_path_factory.mktemp("hvnet") / "model.onnx",
            parity=ParityOptions(num_images=3),
            progress=False,
        )


@pytest.fixture(scope="session")
def pvnet_export(tiny_ckpt, tmp_path_factory):
    """The PVNet variant (stage 1) of the same checkpoint, static 96×128 (the dynamic trace is
    exercised by ``hvnet_export``, whose stage 1 is the same code)."""
    from hvnet.export import GraphOptions, ParityOptions, export_onnx

    return export_onnx(
        tiny_ckpt,
        tmp_path_factory.mktemp("pvnet") / "pvnet.onnx",
        graph=GraphOptions(variant="pvnet", dynamic=False),
        parity=ParityOptions(num_images=2),
        progress=False,
    )


@pytest.fixture(scope="session")
def ring_images():
    """Fresh synthetic docking-ring images (not the export's parity images): 3 at SIZE, 3 at SIZE2."""
    from hvnet.export import load_images

    a, K_a, _ = load_images(3, obj_id=1, object_name="docking_ring", size=SIZE, seed=11)
    b, K_b, _ = load_images(3, obj_id=1, object_name="docking_ring", size=SIZE2, seed=12)
    return {"size1": a, "size2": b, "K1": K_a, "K2": K_b}
