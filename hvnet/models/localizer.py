"""Pass 1 of the zoom-in pipeline: a small whole-frame segmentation network (the localiser).

It sees the whole frame resized to ``input_size`` (H, W) — e.g. 120×160 for a 480×640
frame — and returns the object's mask logits at that resolution; the object's box is the
bounding box of the mask's best connected component (:func:`hvnet.pose.localize.box_from_probability`),
mapped back to the frame (:func:`hvnet.geometry.zoom.box_to_frame`).  Pass 2, the keypoint
network, then runs on the scale-normalised crop of that box.

Why a separate network and not the stage-1 mask head on a downscaled frame: the stage-1
network at 120×160 costs as much as the keypoint pass itself (120·160 ≈ 128², the default
crop), while this one is a few per cent of it (docs/BENCHMARKS.md "Zoom-in"), and tracking
skips it altogether.  It is trained in the same ``hvnet train`` run, on the same samples'
whole frames, and lives in the same checkpoint (``model.localizer``).

Architecture: strided 3×3 conv-BN-ReLU encoder to stride 8 with ``channels`` (c2, c4, c8)
(+ one residual block at strides 4 and 8, two dilated ones at stride 8 for context), a
stride-4 skip fusion, a 1×1 logit head, bilinear ×4 back to the input size.  Input: the
ImageNet-normalised frame, any H, W (padded right / bottom to a multiple of 8, outputs
cropped back, as the stage-1 network does).  The head's bias starts at logit(:data:`PRIOR`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from hvnet.models.resnet_stage import ResidualBlock, conv_bn_act, pad_to_multiple

__all__ = ["Localizer", "LOCALIZER_CHANNELS"]

LOCALIZER_CHANNELS = (16, 32, 64)
#: Initial object probability (head bias = logit(PRIOR)): most of a frame is background, so the
#: loss starts near its background value instead of at p = 0.5 everywhere.
PRIOR = 0.05


class _Dilated(nn.Module):
    def __init__(self, channels: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm2d(channels)

    def forward(self, x):
        return F.relu(x + self.bn(self.conv(x)))


class Localizer(nn.Module):
    """Whole-frame object segmentation for the zoom-in's pass 1.

    Args: ``input_size`` (H, W) the frame is resized to (recorded for export and the
    runtime); ``channels`` (c2, c4, c8).  ``forward(image (B, 3, H, W))`` →
    ``{"loc_logits": (B, 1, H, W)}``.  ``config`` holds the constructor arguments.
    """

    def __init__(self, input_size: Sequence[int] = (120, 160), channels: Sequence[int] = LOCALIZER_CHANNELS):
        super().__init__()
        size = tuple(int(v) for v in input_size)
        if len(size) != 2 or min(size) < 8:
            raise ValueError(f"localizer.input_size: expected (H, W) of at least 8 px each, got {list(input_size)}")
        ch = tuple(int(c) for c in channels)
        if len(ch) != 3 or min(ch) < 1:
            raise ValueError(f"localizer.channels: expected three positive widths (c2, c4, c8), got {list(channels)}")
        self.input_size = size
        self.channels = ch
        c2, c4, c8 = ch
        self.stem = conv_bn_act(3, c2, stride=2, act="relu")
        self.down4 = nn.Sequential(conv_bn_act(c2, c4, stride=2, act="relu"), ResidualBlock(c4, act="relu"))
        self.down8 = nn.Sequential(
            conv_bn_act(c4, c8, stride=2, act="relu"), ResidualBlock(c8, act="relu"), _Dilated(c8, 2), _Dilated(c8, 4)
        )
        self.fuse = conv_bn_act(c8 + c4, c4, act="relu")
        self.head = nn.Conv2d(c4, 1, 1)
        nn.init.constant_(self.head.bias, math.log(PRIOR / (1.0 - PRIOR)))

    @property
    def config(self) -> dict:
        return {"input_size": list(self.input_size), "channels": list(self.channels)}

    def forward(self, image: torch.Tensor) -> dict:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"image: expected shape (B, 3, H, W), got {tuple(image.shape)}")
        H, W = image.shape[-2:]
        x = pad_to_multiple(image, 8)
        f4 = self.down4(self.stem(x))
        f8 = self.down8(f4)
        up = F.interpolate(f8, size=f4.shape[-2:], mode="bilinear", align_corners=False)
        logits = self.head(self.fuse(torch.cat([up, f4], dim=1)))
        logits = F.interpolate(logits, scale_factor=4.0, mode="bilinear", align_corners=False)
        return {"loc_logits": logits[..., :H, :W]}
