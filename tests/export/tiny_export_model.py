"""Shared by tests/export: the tiny model and the constants of its checkpoint."""

from __future__ import annotations

import contextlib

import numpy as np
import torch

SIZE = (96, 128)  # the tiny checkpoint's input size (H, W)
SIZE2 = (64, 80)  # a second size for the dynamic-shape checks
K_TINY = np.array([[110.0, 0.0, 63.5], [0.0, 110.0, 47.5], [0.0, 0.0, 1.0]])
CONFIG = {"note": "tiny test checkpoint", "lr": 0.001, "data": {"obj_id": 1}}


def tiny_hvnet(seed: int = 0, norm: str = "batch"):
    from hvnet.data.synth.objects import builtin_object
    from hvnet.models import HVNet

    torch.manual_seed(seed)
    return HVNet(
        num_keypoints=9,
        keypoints_3d=builtin_object("docking_ring").keypoints_3d,
        stage1={"decoder_channels": [16, 16, 8, 8], "fc_dim": 32},
        confidence={"channels": [8, 8, 8, 8]},
        voting={"num_seeds": 5},
        norm=norm,
    ).eval()


ZOOM = {"size": 64, "padding": 0.5}  # the tiny zoom-in checkpoint's crop
LOC_SIZE = (24, 32)  # its localiser's input: SIZE frames / 4


def tiny_zoom_hvnet(seed: int = 0, norm: str = "batch"):
    """:func:`tiny_hvnet` with a tiny localiser (input :data:`LOC_SIZE`)."""
    from hvnet.data.synth.objects import builtin_object
    from hvnet.models import HVNet

    torch.manual_seed(seed)
    return HVNet(
        num_keypoints=9,
        keypoints_3d=builtin_object("docking_ring").keypoints_3d,
        stage1={"decoder_channels": [16, 16, 8, 8], "fc_dim": 32},
        confidence={"channels": [8, 8, 8, 8]},
        voting={"num_seeds": 5},
        localizer={"input_size": list(LOC_SIZE), "channels": [8, 8, 16]},
        norm=norm,
    ).eval()


def ring_object():
    """The tiny checkpoint's object: the docking ring (obj 1, 469 mm, not symmetric) with the model's keypoints."""
    from hvnet.data.synth.objects import builtin_object
    from hvnet.pose import ObjectInfo

    return ObjectInfo(
        obj_id=1,
        name="docking_ring",
        diameter_mm=469.0,
        symmetric=False,
        keypoints_3d=builtin_object("docking_ring").keypoints_3d,
    )


@contextlib.contextmanager
def torch_threads(n: int):
    """torch intra-op threads set to ``n`` inside the block (tiny tensors: one thread is fastest
    on a shared machine), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
