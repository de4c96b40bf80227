"""What each method of ``hvnet eval`` is given: the input kind a method declares.

A method (a ``torch.nn.Module``) may set the class attribute ``input_kind``:

* :data:`INPUT_NORMALIZED` (the default, HVNet / PVNet): ``(B, 3, H, W)`` float32 on the
  evaluation device, /255 then ``(x - mean) / std`` with the checkpoint's normalisation;
* :data:`INPUT_RGB_UINT8` (an exported ONNX file, :class:`hvnet.eval.onnx_model.OnnxPoseModel`):
  the camera's bytes, ``(B, H, W, 3)`` uint8 RGB on the CPU (the graph normalises itself);
* :data:`INPUT_FRAME` (a zoom-in export): the method runs its own two-pass pipeline on the
  whole frame — its ``estimator``'s ``estimate(rgb, K, box=None)`` (:class:`hvnet.eval.onnx_model.OnnxPoseModel`)
  — and gives keypoints in the frame's pixels; the evaluator gives it the frame, its K and,
  with ``crop=gt`` or while tracking, the box to crop.

Either way the images are the same crops (or whole images) of the same samples.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD

__all__ = ["INPUT_NORMALIZED", "INPUT_RGB_UINT8", "INPUT_FRAME", "INPUT_KINDS", "input_kind", "method_input"]

#: (B, 3, H, W) float32, normalised (torch models).
INPUT_NORMALIZED = "normalized"
#: (B, H, W, 3) uint8 RGB, the camera's bytes (exported files).
INPUT_RGB_UINT8 = "rgb_uint8"
#: The whole frame, its K and an optional box: the method crops and maps back itself (zoom-in exports).
INPUT_FRAME = "frame"
INPUT_KINDS = (INPUT_NORMALIZED, INPUT_RGB_UINT8, INPUT_FRAME)


def input_kind(model) -> str:
    """The input ``model`` takes (its ``input_kind`` attribute, default :data:`INPUT_NORMALIZED`)."""
    kind = getattr(model, "input_kind", INPUT_NORMALIZED)
    if kind not in INPUT_KINDS:
        raise ValueError(f"input_kind: expected one of {INPUT_KINDS}, got {kind!r} ({type(model).__name__})")
    return kind


def _normalized(rgb: np.ndarray, mean, std) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).to(torch.float32).div_(255.0)
    m = torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
    return (x - m) / torch.tensor(std, dtype=torch.float32).view(3, 1, 1)


def method_input(
    rgbs: Sequence[np.ndarray], kind: str, normalize: Mapping | None = None, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """One batch of (H, W, 3) uint8 RGB images as ``kind`` (module docstring).

    normalize: ``{"mean", "std"}`` (3 each; None: ImageNet's), used by :data:`INPUT_NORMALIZED`.
    """
    if kind == INPUT_RGB_UINT8:
        return torch.from_numpy(np.stack([np.ascontiguousarray(r, dtype=np.uint8) for r in rgbs]))
    if kind != INPUT_NORMALIZED:
        raise ValueError(
            f"kind: expected {INPUT_NORMALIZED!r} or {INPUT_RGB_UINT8!r} (a {INPUT_FRAME!r} method takes the frame "
            f"itself), got {kind!r}"
        )
    mean, std = (IMAGENET_MEAN, IMAGENET_STD) if normalize is None else (normalize["mean"], normalize["std"])
    return torch.stack([_normalized(r, mean, std) for r in rgbs]).to(device)
