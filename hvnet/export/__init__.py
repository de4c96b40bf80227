"""ONNX export of HVNet / PVNet for the onboard computer (tensor-only wrapper, metadata, parity, quantisation).

``export_onnx(ckpt_or_model, "model.onnx") -> ExportResult`` (``hvnet export`` is its Hydra
front end); the file runs with :class:`hvnet.runtime.PoseEstimator` and nothing else.
"""

from hvnet.export.graph import FIELD_OUTPUTS, HVNET_OUTPUTS, PVNET_OUTPUTS, InferenceGraph
from hvnet.export.onnx import ExportResult, export_onnx, load_images, run_export
from hvnet.export.parity import ParityError, parity_check
from hvnet.export.quantize import quantize_int8

__all__ = ["export_onnx", "ExportResult", "run_export", "load_images", "InferenceGraph", "parity_check",
           "ParityError", "quantize_int8", "HVNET_OUTPUTS", "FIELD_OUTPUTS", "PVNET_OUTPUTS"]
