"""ONNX export of HVNet / PVNet for the onboard computer (tensor-only wrapper, metadata, parity, quantisation).

``export_onnx(ckpt_or_model, "model.onnx", graph=GraphOptions(...), parity=ParityOptions(...))
-> ExportResult`` (``hvnet export`` is its Hydra front end, :mod:`hvnet.apps.export`); the
file runs with :class:`hvnet.runtime.PoseEstimator` and nothing else.  Its parity images come
from :func:`plan_images` (:mod:`hvnet.export.images`).  A zoom-in checkpoint becomes one file with
both passes (:class:`ZoomInferenceGraph`: the keypoint graph on crops, the localiser on frames).
"""

from hvnet.export.graph import FIELD_OUTPUTS, HVNET_OUTPUTS, PVNET_OUTPUTS, InferenceGraph, ZoomInferenceGraph
from hvnet.export.images import ImagePlan, load_planned_frames, plan_images
from hvnet.export.onnx import (
    MIN_OPSET,
    ExportResult,
    GraphOptions,
    Int8Options,
    ModelDescription,
    ParityOptions,
    export_onnx,
    load_images,
)
from hvnet.export.parity import ParityError, as_batch, parity_check, run_onnx, torch_reference
from hvnet.export.quantize import quantize_int8

__all__ = [
    "export_onnx",
    "ExportResult",
    "GraphOptions",
    "ParityOptions",
    "Int8Options",
    "ModelDescription",
    "MIN_OPSET",
    "load_images",
    "plan_images",
    "ImagePlan",
    "InferenceGraph",
    "ZoomInferenceGraph",
    "load_planned_frames",
    "parity_check",
    "ParityError",
    "as_batch",
    "run_onnx",
    "torch_reference",
    "quantize_int8",
    "HVNET_OUTPUTS",
    "FIELD_OUTPUTS",
    "PVNET_OUTPUTS",
]
