"""The module that is exported: image in, tensors out (no dicts, no Python-side logic).

:class:`InferenceGraph` wraps an HVNet / PVNet for ``torch.onnx.export``:

* input ``image`` (B, 3, H, W): ``input_format="uint8"`` RGB 0–255 (the default: the
  camera's bytes go straight in) or ``"float32"`` RGB in [0, 1]; the checkpoint's
  normalisation ``(x/255 − mean) / std`` happens inside the graph, as one multiply-add;
* ``variant="hvnet"``: stage 1 → confidence net → the HVNet paper's Hough voting (the model's
  ``voting`` arguments) → outputs :data:`HVNET_OUTPUTS` (``include_voting=False``: only
  the fields, :data:`FIELD_OUTPUTS`);
* ``variant="pvnet"``: stage 1 only → :data:`PVNET_OUTPUTS`; RANSAC voting is not
  traceable (data-dependent sizes) and runs in the runtime (numpy);
* ``precision="fp16"``: the networks run in float16 (a deep copy of them; the caller's
  model is not changed); normalisation, voting and every output stay float32.

:class:`ZoomInferenceGraph` is the zoom-in model's graph: the same keypoint branch on the
S×S crop (input ``image``) and, independent of it, the localiser (pass 1) on the frame resized
to its input size (input ``frame``, the same uint8 / float32 format and normalisation), whose
output ``loc_logits`` (B, 1, h, w) follows the keypoint branch's outputs.  The runtime runs pass 1
with a dummy crop and pass 2 with a dummy frame (an empty batch, hvnet/runtime/estimator.py).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD
from hvnet.models import HVNet, PVNet
from hvnet.voting import hough_voting

__all__ = [
    "InferenceGraph",
    "ZoomInferenceGraph",
    "HVNET_OUTPUTS",
    "FIELD_OUTPUTS",
    "PVNET_OUTPUTS",
    "LOCALIZER_OUTPUT",
    "FRAME_INPUT",
    "output_names",
]

HVNET_OUTPUTS = ("keypoints", "scores", "confidence", "covariance", "valid", "mask", "vectors", "heatmaps")
FIELD_OUTPUTS = ("mask", "vectors", "heatmaps")
PVNET_OUTPUTS = ("mask", "vectors")
#: The zoom-in graph's localiser output and frame input.
LOCALIZER_OUTPUT = "loc_logits"
FRAME_INPUT = "frame"


def output_names(variant: str, include_voting: bool = True) -> tuple[str, ...]:
    if variant == "pvnet":
        return PVNET_OUTPUTS
    return HVNET_OUTPUTS if include_voting else FIELD_OUTPUTS


class InferenceGraph(nn.Module):
    """Tensor-only inference wrapper (module docstring).

    model: an :class:`hvnet.models.HVNet` (variant ``"hvnet"`` or ``"pvnet"``: its stage 1)
    or :class:`hvnet.models.PVNet` (variant ``"pvnet"``).  normalize: ``{"mean", "std"}``
    (3 each, applied after /255).
    """

    def __init__(
        self,
        model: nn.Module,
        variant: str = "hvnet",
        input_format: str = "uint8",
        normalize: dict | None = None,
        precision: str = "fp32",
        include_voting: bool = True,
    ):
        super().__init__()
        if variant not in ("hvnet", "pvnet"):
            raise ValueError(f"variant: expected 'hvnet' or 'pvnet', got {variant!r}")
        if variant == "hvnet" and not isinstance(model, HVNet):
            raise ValueError(
                f"variant: 'hvnet' needs an HVNet (confidence net + Hough voting), got {type(model).__name__}"
            )
        if not isinstance(model, (HVNet, PVNet)):
            raise ValueError(f"model: expected an hvnet.models.HVNet or PVNet, got {type(model).__name__}")
        if input_format not in ("uint8", "float32"):
            raise ValueError(f"input_format: expected 'uint8' or 'float32', got {input_format!r}")
        if precision not in ("fp32", "fp16"):
            raise ValueError(
                f"precision: the exported graph is 'fp32' or 'fp16' (int8 is made from fp32), got {precision!r}"
            )
        self.variant, self.input_format, self.precision = variant, input_format, precision
        self.include_voting = bool(include_voting)
        norm = normalize or {"mean": IMAGENET_MEAN, "std": IMAGENET_STD}
        mean = torch.tensor([float(v) for v in norm["mean"]], dtype=torch.float64).view(1, 3, 1, 1)
        std = torch.tensor([float(v) for v in norm["std"]], dtype=torch.float64).view(1, 3, 1, 1)
        if mean.numel() != 3 or std.numel() != 3 or bool((std <= 0).any()):
            raise ValueError(f"normalize: expected 3 means and 3 positive stds, got {norm}")
        div = 255.0 if input_format == "uint8" else 1.0
        self.register_buffer("scale", (1.0 / (div * std)).float())  # x · scale − shift = (x/div − mean)/std
        self.register_buffer("shift", (mean / std).float())
        self.stage1 = model.stage1
        self.confidence = model.confidence if variant == "hvnet" else None
        self._confidence_input = model.confidence_input if variant == "hvnet" else None
        self.voting = dict(getattr(model, "voting", {}) or {}) if variant == "hvnet" else {}
        if precision == "fp16":
            self.stage1 = copy.deepcopy(model.stage1).half()
            if self.confidence is not None:
                self.confidence = copy.deepcopy(model.confidence).half()
        self.output_names = output_names(variant, self.include_voting)

    def normalize(self, image: torch.Tensor) -> torch.Tensor:
        """uint8 / [0, 1] RGB → the network's normalised input (float16 for an fp16 graph)."""
        x = image.to(torch.float32) * self.scale - self.shift
        return x.half() if self.precision == "fp16" else x

    def forward(self, image: torch.Tensor):
        x = image.to(torch.float32) * self.scale - self.shift
        if self.precision == "fp16":
            x = x.half()
        s1 = self.stage1(x)
        mask = s1["mask_prob"].float()
        vectors = s1["vectors"].float()
        if self.variant == "pvnet":
            return mask, vectors
        heatmaps = self.confidence(self._confidence_input(s1))["heatmaps"].float()
        if not self.include_voting:
            return mask, vectors, heatmaps
        v = hough_voting(mask, vectors, heatmaps, **self.voting)
        return v["keypoints"], v["scores"], v["confidence"], v["covariance"], v["valid"], mask, vectors, heatmaps


class ZoomInferenceGraph(InferenceGraph):
    """The zoom-in graph (module docstring): ``forward(image, frame)`` → the keypoint branch's
    outputs on the crops ``image`` (B, 3, S, S), then ``loc_logits`` (B', 1, h, w) of the frames
    ``frame`` (B', 3, h, w).  model: an HVNet / PVNet with a ``localizer``."""

    def __init__(self, model: nn.Module, *args, **kwargs):
        super().__init__(model, *args, **kwargs)
        if getattr(model, "localizer", None) is None:
            raise ValueError("model: a zoom-in graph needs a model with a localizer (model.localizer.enabled=true)")
        self.localizer = copy.deepcopy(model.localizer).half() if self.precision == "fp16" else model.localizer
        self.output_names = (*self.output_names, LOCALIZER_OUTPUT)

    def forward(self, image: torch.Tensor, frame: torch.Tensor):
        out = super().forward(image)
        logits = self.localizer(self.normalize(frame))["loc_logits"].float()
        return (*out, logits)
