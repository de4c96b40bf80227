"""An exported ``.onnx`` file as a method of :func:`hvnet.eval.loop.evaluate_models`.

What flies is the ONNX file, not the checkpoint: fp32, fp16 and int8 exports differ from
the PyTorch model (int8 by design), so `hvnet eval onnx=[model.onnx,model_int8.onnx]`
scores each file with exactly the evaluator, PnP variants and reports the PyTorch
methods get — the int8 accuracy cost is then a column of the same table.

:class:`OnnxPoseModel` is a ``torch.nn.Module`` only so that the evaluator treats it like
the other methods; it holds no parameters.  It declares ``input_kind =``
:data:`~hvnet.eval.inputs.INPUT_RGB_UINT8`: the evaluator gives it the camera's uint8
bytes of the same crops the torch methods see (the exported graph normalises inside
itself, with the normalisation stored in its metadata), and it runs
:meth:`hvnet.runtime.PoseEstimator.predict` per image — the onboard runtime's own
code: onnxruntime for the network (+ Hough voting in the HVNet graph), numpy RANSAC
voting for a PVNet-variant file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from hvnet.eval.inputs import INPUT_RGB_UINT8
from hvnet.runtime import PoseEstimator

__all__ = ["OnnxPoseModel", "onnx_method_name"]


def onnx_method_name(path, taken=()) -> str:
    """``onnx_<file stem>`` (``onnx_<stem>_2`` … if taken)."""
    base = "onnx_" + "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in Path(path).stem)
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    return name


class OnnxPoseModel(nn.Module):
    """An ``hvnet export`` file behind the evaluator's model interface (module docstring).

    Args:
        path: the ``.onnx`` file (``FileNotFoundError`` if missing; the runtime's
            ``ValueError`` if it is not an hvnet export).
        threads: onnxruntime intra-op threads (None: its default).
    """

    input_kind = INPUT_RGB_UINT8

    def __init__(self, path, threads: int | None = None):
        super().__init__()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"onnx: no such file {path}")
        self.path = path
        self.estimator = PoseEstimator(path, providers=["CPUExecutionProvider"], threads=threads)
        self.info = self.estimator.info
        self.register_buffer("keypoints_3d", torch.as_tensor(np.asarray(self.info.keypoints_3d, np.float64)))

    @property
    def voting(self) -> dict:
        """The export's voting arguments (its ``mask_threshold`` counts the mask's object pixels)."""
        return dict(self.estimator.voting)

    def forward(self, image, vote: bool = True) -> dict:
        """image: (B, H, W, 3) uint8 RGB (tensor or array) → the evaluator's output dict
        (``keypoints (B, K, 2)``, ``covariance (B, K, 2, 2)``, ``confidence``, ``valid (B, K)``,
        ``mask (B, 1, H, W)``)."""
        rgb = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
        if rgb.ndim != 4 or rgb.shape[3] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"image: expected (B, H, W, 3) uint8 RGB, got {rgb.dtype} {tuple(rgb.shape)}")
        outs = [self.estimator.predict(x) for x in rgb]
        stack = lambda key, dtype: torch.as_tensor(np.stack([o[key] for o in outs]), dtype=dtype)  # noqa: E731
        return {
            "keypoints": stack("keypoints", torch.float32),
            "covariance": stack("covariance", torch.float32),
            "confidence": stack("confidence", torch.float32),
            "valid": stack("valid", torch.bool),
            "mask": stack("mask", torch.float32)[:, None],
        }

    def extra_repr(self) -> str:
        return f"path={self.path}, variant={self.info.variant}"
