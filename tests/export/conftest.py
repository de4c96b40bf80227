"""Tiny checkpoints and their exports, made once per session (tracing a dynamic-shape graph
takes tens of seconds even for a tiny model, so every export test shares these)."""

from __future__ import annotations

import pytest
import torch
from tiny_export_model import (
    CONFIG,
    K_TINY,
    LOC_SIZE,
    SIZE,
    SIZE2,
    ZOOM,
    ring_object,
    tiny_hvnet,
    tiny_zoom_hvnet,
    torch_threads,
)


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


@pytest.fixture(scope="session")
def zoom_ckpt(tmp_path_factory):
    """A random-weight zoom-in HVNet checkpoint of the docking ring: 64×64 crops, a 24×32 localiser,
    frames of 96×128 (its camera).  The localiser's head bias is shifted so that about a fifth of
    a rendered frame's pixels come out as object: random weights then give real boxes to compare."""
    import cv2

    from hvnet.checkpoint import save_checkpoint
    from hvnet.data.samples.dataset import normalize_image
    from hvnet.export import load_images

    model = tiny_zoom_hvnet()
    frame = load_images(1, obj_id=1, object_name="docking_ring", size=SIZE, seed=3)[0][0]
    small = cv2.resize(frame, LOC_SIZE[::-1], interpolation=cv2.INTER_AREA)
    with torch.no_grad():
        logits = model.localizer(normalize_image(small)[None])["loc_logits"]
        model.localizer.head.bias -= torch.quantile(logits.flatten(), 0.8)
    path = tmp_path_factory.mktemp("zoom_ckpt") / "zoom.pt"
    save_checkpoint(
        path,
        model,
        obj=ring_object(),
        input_size=(ZOOM["size"], ZOOM["size"]),
        camera_K=K_TINY,
        camera_size=SIZE,
        zoom=ZOOM,
        config=CONFIG,
    )
    return path


@pytest.fixture(scope="session")
def zoom_export(zoom_ckpt, tmp_path_factory):
    """The zoom-in checkpoint as one int8 file (``zoom.onnx``) and the checked fp32 graph it was made
    from (``zoom.fp32.onnx``): one trace serves the fp32 and the int8 tests."""
    from hvnet.export import GraphOptions, Int8Options, ParityOptions, export_onnx

    return export_onnx(
        zoom_ckpt,
        tmp_path_factory.mktemp("zoom") / "zoom.onnx",
        graph=GraphOptions(precision="int8"),
        parity=ParityOptions(num_images=3),
        int8=Int8Options(num_calibration=4),
        progress=False,
    )
