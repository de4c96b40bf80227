"""Moved to :mod:`hvnet.checkpoint` (the checkpoint layer, docs/ARCHITECTURE.md §2); this path keeps working."""

from hvnet.checkpoint import FORMAT as FORMAT
from hvnet.checkpoint import FORMAT_VERSION as FORMAT_VERSION
from hvnet.checkpoint import CheckpointError as CheckpointError
from hvnet.checkpoint import build_model as build_model
from hvnet.checkpoint import load_checkpoint as load_checkpoint
from hvnet.checkpoint import load_model as load_model
from hvnet.checkpoint import model_description as model_description
from hvnet.checkpoint import model_target as model_target
from hvnet.checkpoint import object_from_checkpoint as object_from_checkpoint
from hvnet.checkpoint import rng_state as rng_state
from hvnet.checkpoint import save_checkpoint as save_checkpoint
from hvnet.checkpoint import set_rng_state as set_rng_state

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "build_model",
    "load_model",
    "model_description",
    "model_target",
    "object_from_checkpoint",
    "rng_state",
    "set_rng_state",
]
