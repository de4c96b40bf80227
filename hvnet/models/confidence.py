"""Stage 2 of HVNet: the heatmap "confidence net" (the HVNet paper, Information 2022,
§3.2, Fig. 11).

A symmetric encoder–decoder on the stage-1 output: input (B, C_in, H, W) with
C_in = 2K + 1 (unit vectors + mask probability, in that order) or 2K + 1 + F
when the stage-1 decoder features (F channels) are appended; output K heatmaps.

Layout, channels ``channels`` = (c0, c1, c2, c3) (default 32, 64, 128, 256; the
light variant 16, 32, 64, 128), ReLU:

* ``stem``: 3×3 conv-BN-ReLU at full resolution → c0 (skip 0)
* ``down1..3``: 3×3 stride-2 conv-BN-ReLU → c1 @ 1/2 (skip 1), c2 @ 1/4
  (skip 2), c3 @ 1/8 — the paper's three downsamplings to 1/8
* ``bottom``: ``num_res_blocks`` (2) residual blocks at 1/8
* ``up3..1``: ×2 bilinear, concatenate the same-resolution skip, 3×3
  conv-BN-ReLU → c2 @ 1/4, c1 @ 1/2, c0 @ 1/1 (three upsamplings with skips)
* ``head``: 1×1 conv → K logits.

At 480×640 with K = 9 this is 85.6 GFLOP (32–256) / 22.3 GFLOP (16–128)
(``torch.utils.flop_counter``), the two sizes this project targets; the bottom's
residual blocks are a quarter of it, the three full-/half-/quarter-resolution
fusion convs most of the rest.

Output: ``heatmaps = sigmoid(heatmap_logits)``.  The targets are Gaussians
with peak 1 (``hvnet.data.samples.targets.heatmaps``) trained with the paper's L2
loss, so the net predicts values in [0, 1] directly: the sigmoid keeps them in
the target's range and — what matters for Hough voting — non-negative, since
``score_k(p) = H_k(p) · Σ cos`` would flip the vote's sign under a negative
raw output.  ``heatmap_logits`` are returned too, for a loss that prefers
logits (BCE / focal).  The head's bias starts at logit(``prior``) = logit(0.1),
so the initial maps are near the (mostly 0) targets instead of 0.5 everywhere.
Any H, W: padded right/bottom to a multiple of 8 and cropped back, as stage 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from hvnet.models.resnet_stage import ResidualBlock, conv_bn_act, pad_to_multiple, upsample2

__all__ = ["ConfidenceNet", "CONFIDENCE_CHANNELS", "CONFIDENCE_CHANNELS_LIGHT"]

CONFIDENCE_CHANNELS = (32, 64, 128, 256)
CONFIDENCE_CHANNELS_LIGHT = (16, 32, 64, 128)


class ConfidenceNet(nn.Module):
    """Heatmap regression net (HVNet §3.2): (B, C_in, H, W) → K heatmaps (B, K, H, W).

    Args:
        num_keypoints: K.
        in_channels: input channels; default 2K + 1 (vectors + mask probability).
        channels: (c0, c1, c2, c3) widths at strides 1, 2, 4, 8.
        num_res_blocks: residual blocks at 1/8 (the paper: 2).
        prior: initial heatmap value everywhere (sets the head bias).
        pad_mode: padding to a multiple of 8 (see :func:`pad_to_multiple`).

    ``forward(x)`` → ``{"heatmaps": (B, K, H, W) in [0, 1], "heatmap_logits": (B, K, H, W)}``.
    """

    def __init__(
        self,
        num_keypoints: int = 9,
        in_channels: int | None = None,
        channels: Sequence[int] = CONFIDENCE_CHANNELS,
        num_res_blocks: int = 2,
        prior: float = 0.1,
        pad_mode: str = "replicate",
    ):
        super().__init__()
        if int(num_keypoints) < 1:
            raise ValueError(f"num_keypoints: must be ≥ 1, got {num_keypoints}")
        channels = tuple(int(c) for c in channels)
        if len(channels) != 4 or min(channels) < 1:
            raise ValueError(f"channels: expected 4 positive ints (c0, c1, c2, c3), got {channels}")
        if not 0.0 < float(prior) < 1.0:
            raise ValueError(f"prior: expected a probability in (0, 1), got {prior}")
        if int(num_res_blocks) < 0:
            raise ValueError(f"num_res_blocks: must be ≥ 0, got {num_res_blocks}")
        self.num_keypoints = int(num_keypoints)
        self.in_channels = int(in_channels) if in_channels is not None else 2 * self.num_keypoints + 1
        if self.in_channels < 1:
            raise ValueError(f"in_channels: must be ≥ 1, got {in_channels}")
        self.pad_mode = pad_mode
        #: Constructor arguments as plain Python (``ConfidenceNet(**config)`` rebuilds it).
        self.config = {
            "num_keypoints": self.num_keypoints,
            "in_channels": self.in_channels,
            "channels": list(channels),
            "num_res_blocks": int(num_res_blocks),
            "prior": float(prior),
            "pad_mode": pad_mode,
        }
        pad_to_multiple(torch.zeros(1, 1, 1, 1), 8, pad_mode)  # validates pad_mode now, not at the first forward

        c0, c1, c2, c3 = channels
        self.stem = conv_bn_act(self.in_channels, c0, act="relu")
        self.down1 = conv_bn_act(c0, c1, 2, "relu")
        self.down2 = conv_bn_act(c1, c2, 2, "relu")
        self.down3 = conv_bn_act(c2, c3, 2, "relu")
        self.bottom = nn.Sequential(*[ResidualBlock(c3, act="relu") for _ in range(int(num_res_blocks))])
        self.up3 = conv_bn_act(c3 + c2, c2, act="relu")
        self.up2 = conv_bn_act(c2 + c1, c1, act="relu")
        self.up1 = conv_bn_act(c1 + c0, c0, act="relu")
        self.head = nn.Conv2d(c0, self.num_keypoints, 1)
        nn.init.constant_(self.head.bias, math.log(prior / (1.0 - prior)))

    def forward(self, x: torch.Tensor) -> dict:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"x: expected shape (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        h, w = x.shape[-2], x.shape[-1]
        xp = pad_to_multiple(x, 8, self.pad_mode)
        s0 = self.stem(xp)
        s1 = self.down1(s0)
        s2 = self.down2(s1)
        y = self.bottom(self.down3(s2))
        y = self.up3(torch.cat([upsample2(y), s2], dim=1))
        y = self.up2(torch.cat([upsample2(y), s1], dim=1))
        y = self.up1(torch.cat([upsample2(y), s0], dim=1))
        logits = self.head(y)[..., :h, :w]
        return {"heatmaps": torch.sigmoid(logits), "heatmap_logits": logits}
