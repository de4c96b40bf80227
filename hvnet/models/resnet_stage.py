"""Stage 1 of HVNet / the whole PVNet network: ResNet18 vector-field stage (the HVNet paper,
§3.1).

Architecture (PVNet-compatible, Peng et al. CVPR 2019; HVNet Fig. 11)
---------------------------------------------------------------------
Encoder: torchvision ``resnet18(weights=None)`` made fully convolutional.

* output stride 8 (default): ``layer3`` and ``layer4`` lose their stride (first
  block's 3×3 conv *and* its 1×1 downsample conv get stride 1); every 3×3 conv
  of ``layer3`` is dilated 2 (padding 2), every one of ``layer4`` dilated 4
  (padding 4) — PVNet's choice.  torchvision's ``replace_stride_with_dilation``
  raises ``NotImplementedError`` for ``BasicBlock``, so the convolutions are
  edited after construction (which keeps every weight shape, so torchvision's
  resnet18 ``state_dict`` loads unchanged).
* output stride 16: only ``layer4`` is un-strided and dilated 2.
* ``avgpool``/``fc`` are replaced by ``fc``: 3×3 conv 512→``fc_dim`` (256) + BN + ReLU.

Decoder (channels ``decoder_channels`` = (c8, c4, c2, c1), PVNet 128/64/32/32,
LeakyReLU 0.1): fuse ``fc`` with the stride-8 ``layer2`` features (3×3 conv +
BN + LeakyReLU), ×2 bilinear → fuse with the stride-4 ``layer1`` features,
×2 → fuse with the stride-2 ``conv1`` features, ×2 → fuse with the raw image.
The HVNet paper (§3.1) embeds residual blocks in the decoder "to prevent overfitting":
``decoder_res_blocks`` (default 1) :class:`ResidualBlock` s follow the fusion
conv at strides 8, 4 and 2 (none at full resolution, where one costs as much as
the whole rest of the decoder; 0 gives PVNet's plain decoder).  At output
stride 16 the ``fc`` map is first upsampled ×2 to stride 8.  Heads: one 1×1 conv
→ segmentation logits (``seg_channels`` = 1: sigmoid; 2: PVNet's softmax) and
the vector field (2K) at input resolution.

Input sizes
-----------
Any H, W.  The encoder needs H, W divisible by the output stride (8, or 16 at
output stride 16): the input is padded on the **right and bottom only**
(``pad_mode``: ``"replicate"`` default, ``"zeros"`` = the ImageNet mean colour
for a normalised image, ``"reflect"``), and every output is cropped back to
``[:H, :W]``.  Padding right/bottom keeps pixel coordinates unchanged, so the
vectors and keypoints need no shift.  The pad is always applied (possibly with
zero width), so traced/exported graphs stay valid for every size.
``input_scale`` < 1 runs the network on a bilinearly downscaled image and
upsamples its outputs back to H×W (a lighter variant: ≈ scale² of the FLOPs).

Vectors
-------
``normalize_vectors=False`` (default, as PVNet): the head's raw 2-vectors are
returned; the smooth-L1 loss pulls them towards the unit targets, and both
voting layers normalise them (cosines / line directions).  ``True`` divides each
2-vector by its length (clamped at 1e-6) inside ``forward``.
:func:`unit_vectors` does the same for callers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "VectorFieldStage",
    "ResidualBlock",
    "conv_bn_act",
    "pad_to_multiple",
    "upsample2",
    "unit_vectors",
    "mask_probability",
    "load_backbone_weights",
]

PAD_MODES = {"replicate": "replicate", "zeros": "constant", "reflect": "reflect"}


# ----------------------------------------------------------------------------- building blocks


def _act(kind: str) -> nn.Module:
    if kind == "leaky":
        return nn.LeakyReLU(0.1, inplace=True)
    if kind == "relu":
        return nn.ReLU(inplace=True)
    raise ValueError(f"act: expected 'leaky' or 'relu', got {kind!r}")


def conv_bn_act(in_ch: int, out_ch: int, stride: int = 1, act: str = "leaky") -> nn.Sequential:
    """3×3 conv (no bias) + BatchNorm + activation (``"leaky"`` = LeakyReLU 0.1, ``"relu"``)."""
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(out_ch), _act(act)
    )


class ResidualBlock(nn.Module):
    """``act(x + BN(conv(act(BN(conv(x))))))`` with 3×3 convs, channels unchanged."""

    def __init__(self, channels: int, act: str = "leaky"):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.act = _act(act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act(self.bn1(self.conv1(x)))
        return self.act(x + self.bn2(self.conv2(y)))


# ----------------------------------------------------------------------------- functional helpers


def pad_to_multiple(x: torch.Tensor, multiple: int, mode: str = "replicate") -> torch.Tensor:
    """Pad (..., C, H, W) on the right and bottom to H, W divisible by ``multiple``.

    Always pads (possibly by zero), so a traced graph is valid for any size; crop
    back with ``y[..., :H, :W]``.  ``mode``: ``"replicate"``, ``"zeros"``, ``"reflect"``.
    """
    if mode not in PAD_MODES:
        raise ValueError(f"pad_mode: expected one of {sorted(PAD_MODES)}, got {mode!r}")
    if int(multiple) < 1:
        raise ValueError(f"multiple: must be ≥ 1, got {multiple}")
    h, w = x.shape[-2], x.shape[-1]
    pad_h = (multiple - h % multiple) % multiple
    pad_w = (multiple - w % multiple) % multiple
    return F.pad(x, (0, pad_w, 0, pad_h), mode=PAD_MODES[mode])


def upsample2(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) → (B, C, 2H, 2W), bilinear (``align_corners=False``): the decoders' ×2 step."""
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)


def unit_vectors(vectors: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(B, 2K, H, W) raw 2-vectors → unit 2-vectors (each (x, y) pair divided by its
    length, clamped at ``eps``, so a zero vector stays zero: no NaN)."""
    b, c, h, w = vectors.shape
    if c % 2:
        raise ValueError(f"vectors: expected an even channel count 2K, got shape {tuple(vectors.shape)}")
    v = vectors.reshape(b, c // 2, 2, h, w)
    n = torch.sqrt((v * v).sum(dim=2, keepdim=True)).clamp_min(eps)
    return (v / n).reshape(b, c, h, w)


def mask_probability(seg_logits: torch.Tensor) -> torch.Tensor:
    """Segmentation logits (B, 1, H, W) → sigmoid, or (B, 2, H, W) → softmax channel 1: (B, 1, H, W)."""
    if seg_logits.shape[1] == 1:
        return torch.sigmoid(seg_logits)
    if seg_logits.shape[1] == 2:
        return torch.softmax(seg_logits, dim=1)[:, 1:2]
    raise ValueError(f"seg_logits: expected 1 or 2 channels, got shape {tuple(seg_logits.shape)}")


def load_backbone_weights(net: nn.Module, path) -> None:
    """Load torchvision's resnet18 ``state_dict`` from a local file into ``net``
    (a torchvision ResNet before surgery), strictly: every key must match.

    Accepts a plain state_dict or a dict holding one under ``"state_dict"`` /
    ``"model"``; a ``"module."`` prefix (DataParallel) is stripped.  Nothing is
    downloaded.  Raises FileNotFoundError (with the path) or ValueError.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise FileNotFoundError(2, "backbone weights file not found", str(p))
    sd = torch.load(p, map_location="cpu", weights_only=True)
    if isinstance(sd, Mapping):
        for key in ("state_dict", "model"):
            if key in sd and isinstance(sd[key], Mapping):
                sd = sd[key]
                break
    if not isinstance(sd, Mapping) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ValueError(f"backbone_weights: {p} does not hold a state_dict of tensors")
    sd = {k[7:] if k.startswith("module.") else k: v for k, v in sd.items()}
    try:
        net.load_state_dict(sd, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"backbone_weights: {p} is not a torchvision resnet18 state_dict ({exc})") from None


def _dilate_layer(layer: nn.Sequential, dilation: int) -> None:
    """Remove the stride of a torchvision ResNet layer and dilate its 3×3 convs."""
    for block in layer:
        for conv in (block.conv1, block.conv2):
            conv.stride = (1, 1)
            conv.dilation = (dilation, dilation)
            conv.padding = (dilation, dilation)
        if block.downsample is not None:
            block.downsample[0].stride = (1, 1)
        block.stride = 1


# ----------------------------------------------------------------------------- the stage


class VectorFieldStage(nn.Module):
    """ResNet18 encoder–decoder → segmentation logits + vector field (HVNet §3.1, PVNet).

    Args:
        num_keypoints: K (the vector field has 2K channels, docs/ARCHITECTURE.md §1).
        seg_channels: 1 (sigmoid BCE, default) or 2 (PVNet's softmax CE).
        output_stride: 8 (layer3/4 dilated 2/4) or 16 (layer4 dilated 2).
        backbone_weights: path of a LOCAL torchvision resnet18 state_dict (.pth);
            None = random init (nothing is ever downloaded).
        fc_dim: channels of the 3×3 conv replacing avgpool/fc (256).
        decoder_channels: (c8, c4, c2, c1) fusion channels (PVNet 128, 64, 32, 32).
        decoder_res_blocks: residual blocks after each fusion at strides 8, 4, 2.
        normalize_vectors: return unit vectors instead of the raw head output.
        pad_mode: how the input is padded to a multiple of the output stride.
        input_scale: run on the image resized by this factor (≤ 1 for lighter runs).

    ``forward(image (B, 3, H, W) float, ImageNet-normalised)`` → dict:
        ``seg_logits`` (B, seg_channels, H, W), ``mask_prob`` (B, 1, H, W) in [0, 1],
        ``vectors`` (B, 2K, H, W) channels [x_0, y_0, x_1, …] (raw unless
        ``normalize_vectors``), ``features`` (B, c1, H, W) the last decoder map.
    """

    def __init__(
        self,
        num_keypoints: int = 9,
        seg_channels: int = 1,
        output_stride: int = 8,
        backbone_weights: str | Path | None = None,
        fc_dim: int = 256,
        decoder_channels: Sequence[int] = (128, 64, 32, 32),
        decoder_res_blocks: int = 1,
        normalize_vectors: bool = False,
        pad_mode: str = "replicate",
        input_scale: float = 1.0,
    ):
        super().__init__()
        import torchvision

        if int(num_keypoints) < 1:
            raise ValueError(f"num_keypoints: must be ≥ 1, got {num_keypoints}")
        if int(seg_channels) not in (1, 2):
            raise ValueError(f"seg_channels: expected 1 or 2, got {seg_channels}")
        if int(output_stride) not in (8, 16):
            raise ValueError(f"output_stride: expected 8 or 16, got {output_stride}")
        decoder_channels = tuple(int(c) for c in decoder_channels)
        if len(decoder_channels) != 4 or min(decoder_channels) < 1:
            raise ValueError(f"decoder_channels: expected 4 positive ints (c8, c4, c2, c1), got {decoder_channels}")
        if int(fc_dim) < 1 or int(decoder_res_blocks) < 0:
            raise ValueError(f"fc_dim ≥ 1 and decoder_res_blocks ≥ 0 required, got {fc_dim}, {decoder_res_blocks}")
        if pad_mode not in PAD_MODES:
            raise ValueError(f"pad_mode: expected one of {sorted(PAD_MODES)}, got {pad_mode!r}")
        if not 0.0 < float(input_scale) <= 4.0:
            raise ValueError(f"input_scale: expected a factor in (0, 4], got {input_scale}")

        self.num_keypoints = int(num_keypoints)
        self.seg_channels = int(seg_channels)
        self.output_stride = int(output_stride)
        self.normalize_vectors = bool(normalize_vectors)
        self.pad_mode = pad_mode
        self.input_scale = float(input_scale)
        self.feature_channels = decoder_channels[3]
        #: Constructor arguments as plain Python (``VectorFieldStage(**config)`` rebuilds the
        #: architecture; ``backbone_weights`` is left out: a checkpoint carries the weights).
        self.config = {
            "num_keypoints": self.num_keypoints,
            "seg_channels": self.seg_channels,
            "output_stride": self.output_stride,
            "fc_dim": int(fc_dim),
            "decoder_channels": list(decoder_channels),
            "decoder_res_blocks": int(decoder_res_blocks),
            "normalize_vectors": self.normalize_vectors,
            "pad_mode": pad_mode,
            "input_scale": self.input_scale,
        }

        net = torchvision.models.resnet18(weights=None)
        if backbone_weights is not None and str(backbone_weights) != "":
            load_backbone_weights(net, backbone_weights)
        if self.output_stride == 8:
            _dilate_layer(net.layer3, 2)
            _dilate_layer(net.layer4, 4)
        else:
            _dilate_layer(net.layer4, 2)
        # Keep torchvision's module names (conv1, bn1, layer1..4) so its state_dict maps 1:1.
        self.conv1, self.bn1, self.relu, self.maxpool = net.conv1, net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4

        c8, c4, c2, c1 = decoder_channels
        nres = int(decoder_res_blocks)
        self.fc = nn.Sequential(
            nn.Conv2d(512, fc_dim, 3, padding=1, bias=False), nn.BatchNorm2d(fc_dim), nn.ReLU(inplace=True)
        )
        self.fuse8 = nn.Sequential(conv_bn_act(fc_dim + 128, c8), *[ResidualBlock(c8) for _ in range(nres)])
        self.fuse4 = nn.Sequential(conv_bn_act(c8 + 64, c4), *[ResidualBlock(c4) for _ in range(nres)])
        self.fuse2 = nn.Sequential(conv_bn_act(c4 + 64, c2), *[ResidualBlock(c2) for _ in range(nres)])
        self.fuse1 = conv_bn_act(c2 + 3, c1)
        self.head = nn.Conv2d(c1, self.seg_channels + 2 * self.num_keypoints, 1)

    @property
    def pad_multiple(self) -> int:
        """H, W of the (scaled) input are padded to a multiple of this (the output stride)."""
        return self.output_stride

    def encode(self, x: torch.Tensor) -> dict:
        """Padded image → encoder features {s2, s4, s8, fc} (strides 2, 4, 8, output stride)."""
        s2 = self.relu(self.bn1(self.conv1(x)))
        s4 = self.layer1(self.maxpool(s2))
        s8 = self.layer2(s4)
        fc = self.fc(self.layer4(self.layer3(s8)))
        return {"s2": s2, "s4": s4, "s8": s8, "fc": fc}

    def _run(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h, w = x.shape[-2], x.shape[-1]
        xp = pad_to_multiple(x, self.pad_multiple, self.pad_mode)
        e = self.encode(xp)
        fm = e["fc"]
        if self.output_stride == 16:
            fm = upsample2(fm)
        fm = self.fuse8(torch.cat([fm, e["s8"]], dim=1))
        fm = self.fuse4(torch.cat([upsample2(fm), e["s4"]], dim=1))
        fm = self.fuse2(torch.cat([upsample2(fm), e["s2"]], dim=1))
        feats = self.fuse1(torch.cat([upsample2(fm), xp], dim=1))
        out = self.head(feats)
        return out[..., :h, :w], feats[..., :h, :w]

    def forward(self, image: torch.Tensor) -> dict:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"image: expected shape (B, 3, H, W), got {tuple(image.shape)}")
        if not image.is_floating_point():
            raise ValueError(f"image: expected a float tensor (ImageNet-normalised), got {image.dtype}")
        if self.input_scale != 1.0:
            h, w = image.shape[-2], image.shape[-1]
            small = F.interpolate(image, scale_factor=self.input_scale, mode="bilinear", align_corners=False)
            out, feats = self._run(small)
            out = F.interpolate(out, size=(h, w), mode="bilinear", align_corners=False)
            feats = F.interpolate(feats, size=(h, w), mode="bilinear", align_corners=False)
        else:
            out, feats = self._run(image)
        seg_logits = out[:, : self.seg_channels]
        vectors = out[:, self.seg_channels :]
        if self.normalize_vectors:
            vectors = unit_vectors(vectors)
        return {
            "seg_logits": seg_logits,
            "mask_prob": mask_probability(seg_logits),
            "vectors": vectors,
            "features": feats,
        }
