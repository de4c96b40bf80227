"""An exported ``.onnx`` file as a method of :func:`hvnet.eval.evaluate_models`.

What flies is the ONNX file, not the checkpoint: fp32, fp16 and int8 exports differ from
the PyTorch model (int8 by design), so `hvnet eval onnx=[model.onnx,model_int8.onnx]`
scores each file with exactly the evaluator, PnP variants and reports the PyTorch
methods get — the int8 accuracy cost is then a column of the same table.

:class:`OnnxPoseModel` is a ``torch.nn.Module`` only so that the evaluator treats it like
the other methods; it holds no parameters.  Its forward takes the evaluator's
normalised float images, restores the camera's uint8 bytes (the exported graph
normalises inside itself, with the normalisation stored in its metadata) and runs
:meth:`hvnet.runtime.PoseEstimator.predict` per image — the onboard runtime's own
code: onnxruntime for the network (+ Hough voting in the HVNet graph), numpy RANSAC
voting for a PVNet-variant file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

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
        input_normalize: ``{"mean", "std"}`` the *evaluator* applied to the images it
            passes in (None: ImageNet's, the evaluator's default); undone exactly
            before the bytes go to the file.
    """

    def __init__(self, path, threads: int | None = None, input_normalize: dict | None = None):
        super().__init__()
        from hvnet.runtime import PoseEstimator

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"onnx: no such file {path}")
        self.path = path
        self.estimator = PoseEstimator(path, providers=["CPUExecutionProvider"], threads=threads)
        self.info = self.estimator.info
        self.register_buffer("keypoints_3d", torch.as_tensor(np.asarray(self.info.keypoints_3d, np.float64)))
        self.input_normalize = input_normalize

    def _to_uint8(self, image: torch.Tensor) -> np.ndarray:
        """(B, 3, H, W) normalised float → (B, H, W, 3) uint8 RGB."""
        if self.input_normalize is None:
            from hvnet.data.dataset import IMAGENET_MEAN as mean, IMAGENET_STD as std
        else:
            mean, std = self.input_normalize["mean"], self.input_normalize["std"]
        m = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
        s = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
        rgb = ((image.detach().float().cpu() * s + m) * 255.0).round().clamp(0.0, 255.0)
        return rgb.to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()

    def forward(self, image: torch.Tensor, vote: bool = True) -> dict:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"image: expected (B, 3, H, W), got {tuple(image.shape)}")
        outs = [self.estimator.predict(rgb) for rgb in self._to_uint8(image)]
        stack = lambda key, dtype: torch.as_tensor(np.stack([o[key] for o in outs]), dtype=dtype)  # noqa: E731
        return {"keypoints": stack("keypoints", torch.float32), "covariance": stack("covariance", torch.float32),
                "confidence": stack("confidence", torch.float32), "valid": stack("valid", torch.bool),
                "mask": stack("mask", torch.float32)[:, None]}

    def extra_repr(self) -> str:
        return f"path={self.path}, variant={self.info.variant}"
