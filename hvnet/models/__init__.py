"""Networks (torch): the ResNet18 vector-field stage, the confidence net and the
HVNet / PVNet assemblies (docs/ARCHITECTURE.md §2).  ``forward`` returns dicts of tensors,
never losses (those live in :mod:`hvnet.losses`).  :class:`KeypointModel` is the model
contract every network the engine, checkpoints, export and eval handle follows
(:mod:`hvnet.models.contract`)."""

from hvnet.models.assemblies import HVNet, PVNet
from hvnet.models.confidence import CONFIDENCE_CHANNELS, CONFIDENCE_CHANNELS_LIGHT, ConfidenceNet
from hvnet.models.contract import KeypointModel
from hvnet.models.resnet_stage import (
    ResidualBlock,
    VectorFieldStage,
    load_backbone_weights,
    mask_probability,
    pad_to_multiple,
    unit_vectors,
    upsample2,
)

__all__ = [
    "HVNet",
    "PVNet",
    "KeypointModel",
    "VectorFieldStage",
    "ConfidenceNet",
    "CONFIDENCE_CHANNELS",
    "CONFIDENCE_CHANNELS_LIGHT",
    "ResidualBlock",
    "load_backbone_weights",
    "mask_probability",
    "pad_to_multiple",
    "unit_vectors",
    "upsample2",
]
