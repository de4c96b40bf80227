"""The module that is exported: image in, tensors out (no dicts, no Python-side logic).

:class:`InferenceGraph` wraps a :class:`~hvnet.models.KeypointModel` (the model contract,
:mod:`hvnet.models.contract`) for ``torch.onnx.export``; what it traces follows the model's
``output_contract``, never its name:

* input ``image`` (B, 3, H, W): ``input_format="uint8"`` RGB 0–255 (the default: the
  camera's bytes go straight in) or ``"float32"`` RGB in [0, 1]; the checkpoint's
  normalisation ``(x/255 − mean) / std`` happens inside the graph, as one multiply-add;
* ``"keypoints"`` (HVNet): the model's fields (``forward_fields``: stage 1 → confidence net)
  → its voting (``vote``: the HVNet paper's Hough voting with the model's ``voting`` arguments)
  → outputs :data:`~hvnet.pose.VOTE_OUTPUTS` + its ``field_names`` (HVNet's:
  :data:`HVNET_OUTPUTS`; ``include_voting=False``: only the fields, :data:`FIELD_OUTPUTS`);
* ``"vector_field"`` (PVNet): the fields only, ``mask`` and ``vectors`` → :data:`PVNET_OUTPUTS`;
  RANSAC voting is not traceable (data-dependent sizes) and runs in the runtime (numpy);
* ``precision="fp16"``: the networks run in float16 (a deep copy of the model; the caller's
  model is not changed); normalisation, voting and every output stay float32.

The graph holds the model's child modules as its own (so the file's weight names are the
model's: ``stage1.head.weight``, …, which int8's exclude patterns match) and calls the model's
``forward_fields`` and ``vote``; a whole-frame graph leaves the ``localizer`` out.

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
from hvnet.models import KeypointModel
from hvnet.pose import KEYPOINTS, VECTOR_FIELD, VOTE_OUTPUTS, output_contract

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

#: HVNet's keypoints graph: the votes, then its fields (:data:`FIELD_OUTPUTS`).
HVNET_OUTPUTS = (*VOTE_OUTPUTS, "mask", "vectors", "heatmaps")
FIELD_OUTPUTS = ("mask", "vectors", "heatmaps")
#: A vector-field graph.
PVNET_OUTPUTS = ("mask", "vectors")
#: The zoom-in graph's localiser output and frame input.
LOCALIZER_OUTPUT = "loc_logits"
FRAME_INPUT = "frame"


def output_names(variant: str, include_voting: bool = True, field_names=FIELD_OUTPUTS) -> tuple[str, ...]:
    """The graph outputs of a contract (``"keypoints"`` | ``"vector_field"``, or the older
    ``"hvnet"`` | ``"pvnet"``); field_names: a keypoints model's ``field_names`` (default HVNet's)."""
    if output_contract(variant) == VECTOR_FIELD:
        return PVNET_OUTPUTS
    return (*VOTE_OUTPUTS, *field_names) if include_voting else tuple(field_names)


class InferenceGraph(nn.Module):
    """Tensor-only inference wrapper (module docstring).

    model: a :class:`~hvnet.models.KeypointModel`.  variant: the contract to trace, the model's
    own (``"keypoints"`` | ``"vector_field"``, or the older ``"hvnet"`` | ``"pvnet"``); a keypoints
    model traced as ``"vector_field"`` is its ``as_vector_field_model()``.  normalize:
    ``{"mean", "std"}`` (3 each, applied after /255).
    """

    def __init__(
        self,
        model: nn.Module,
        variant: str = KEYPOINTS,
        input_format: str = "uint8",
        normalize: dict | None = None,
        precision: str = "fp32",
        include_voting: bool = True,
    ):
        super().__init__()
        if not isinstance(model, KeypointModel):
            raise ValueError(
                f"model: expected an hvnet.models.KeypointModel (HVNet, PVNet, …), got {type(model).__name__}"
            )
        variant = output_contract(variant)
        if variant != model.output_contract:
            if variant != VECTOR_FIELD:
                raise ValueError(
                    f"variant: {variant!r} needs a model that votes itself, {type(model).__name__} outputs a "
                    f"{model.output_contract!r}"
                )
            model = model.as_vector_field_model()
        if input_format not in ("uint8", "float32"):
            raise ValueError(f"input_format: expected 'uint8' or 'float32', got {input_format!r}")
        if precision not in ("fp32", "fp16"):
            raise ValueError(
                f"precision: the exported graph is 'fp32' or 'fp16' (int8 is made from fp32), got {precision!r}"
            )
        self.variant, self.input_format, self.precision = variant, input_format, precision
        self.include_voting = bool(include_voting) and variant == KEYPOINTS
        norm = normalize or {"mean": IMAGENET_MEAN, "std": IMAGENET_STD}
        mean = torch.tensor([float(v) for v in norm["mean"]], dtype=torch.float64).view(1, 3, 1, 1)
        std = torch.tensor([float(v) for v in norm["std"]], dtype=torch.float64).view(1, 3, 1, 1)
        if mean.numel() != 3 or std.numel() != 3 or bool((std <= 0).any()):
            raise ValueError(f"normalize: expected 3 means and 3 positive stds, got {norm}")
        div = 255.0 if input_format == "uint8" else 1.0
        self.register_buffer("scale", (1.0 / (div * std)).float())  # x · scale − shift = (x/div − mean)/std
        self.register_buffer("shift", (mean / std).float())
        self.voting = dict(getattr(model, "voting", {}) or {}) if variant == KEYPOINTS else {}
        if precision == "fp16":
            model = copy.deepcopy(model).half()
        self.field_names = tuple(model.field_names) if variant == KEYPOINTS else PVNET_OUTPUTS
        for name, child in model.named_children():
            if name != "localizer":
                self.add_module(name, child)
        self._model = (model,)  # called, not registered: its children above are the graph's weights
        self.output_names = output_names(variant, self.include_voting, self.field_names)

    @property
    def model(self) -> KeypointModel:
        """The model whose ``forward_fields`` / ``vote`` the graph runs (fp16: the half copy)."""
        return self._model[0]

    def normalize(self, image: torch.Tensor) -> torch.Tensor:
        """uint8 / [0, 1] RGB → the network's normalised input (float16 for an fp16 graph)."""
        x = image.to(torch.float32) * self.scale - self.shift
        return x.half() if self.precision == "fp16" else x

    def forward(self, image: torch.Tensor):
        out = self.model.forward_fields(self.normalize(image))
        fields = {name: out[name].float() for name in self.field_names}
        if not self.include_voting:
            return tuple(fields.values())
        v = self.model.vote(fields)
        return (*(v[name] for name in VOTE_OUTPUTS), *fields.values())


class ZoomInferenceGraph(InferenceGraph):
    """The zoom-in graph (module docstring): ``forward(image, frame)`` → the keypoint branch's
    outputs on the crops ``image`` (B, 3, S, S), then ``loc_logits`` (B', 1, h, w) of the frames
    ``frame`` (B', 3, h, w).  model: a :class:`~hvnet.models.KeypointModel` with a ``localizer``."""

    def __init__(self, model: nn.Module, *args, **kwargs):
        if getattr(model, "localizer", None) is None:
            raise ValueError("model: a zoom-in graph needs a model with a localizer (model.localizer.enabled=true)")
        super().__init__(model, *args, **kwargs)
        self.localizer = self.model.localizer
        self.output_names = (*self.output_names, LOCALIZER_OUTPUT)

    def forward(self, image: torch.Tensor, frame: torch.Tensor):
        out = super().forward(image)
        logits = self.localizer(self.normalize(frame))["loc_logits"].float()
        return (*out, logits)
