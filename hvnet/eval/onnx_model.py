"""An exported ``.onnx`` file as a method of :func:`hvnet.eval.loop.evaluate_models`.

What flies is the ONNX file, not the checkpoint: fp32, fp16 and int8 exports differ from
the PyTorch model (int8 by design), so `hvnet eval onnx=[model.onnx,model_int8.onnx]`
scores each file with exactly the evaluator, PnP variants and reports the PyTorch
methods get — the int8 accuracy cost is then a column of the same table.

:class:`OnnxPoseModel` is a ``torch.nn.Module`` only so that the evaluator treats it like
the other methods; it holds no parameters.  Its :attr:`~OnnxPoseModel.estimator` is the onboard
runtime itself (:class:`hvnet.runtime.PoseEstimator`), and the evaluator runs every frame through it —
the same pipeline its torch methods run through (:mod:`hvnet.eval.torch_backend`): a zoom-in file
localises, crops, maps keypoints back to the frame, settles the roll and tracks as onboard, a
whole-frame file sees the (whole or ground-truth-centred) image; with ``crop=gt`` the evaluator gives
the box.  The evaluator solves every PnP variant itself from the returned frame keypoints, as for the
other methods.  ``forward`` (the runtime's :meth:`~hvnet.runtime.PoseEstimator.predict` on a batch of
uint8 images) is the file's network alone, for comparisons with a torch model on the same inputs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from hvnet.eval.inputs import INPUT_FRAME, INPUT_RGB_UINT8
from hvnet.geometry.zoom import ROLL_PASSES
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
        roll_passes: a roll-normalised file's most turned passes
            (:meth:`hvnet.runtime.PoseEstimator.configure`).
        pnp: the PnP variant whose pose steers roll settling and tracking (``hvnet eval``: its first
            ``pnp`` column, as for its torch methods); None: the file's own (its metadata ``pnp``).

    ``zoom``: the export's ``{"size", "padding"}`` (None: a whole-frame export);
    ``input_kind``: :data:`~hvnet.eval.inputs.INPUT_FRAME` for a zoom-in export, else
    :data:`~hvnet.eval.inputs.INPUT_RGB_UINT8`.  :meth:`from_estimator` wraps an estimator
    that is already open (a :class:`~hvnet.runtime.PoseEstimator` or one with its interface).
    """

    input_kind = INPUT_RGB_UINT8

    def __init__(self, path, threads: int | None = None, roll_passes: int = ROLL_PASSES, pnp: str | None = None):
        super().__init__()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"onnx: no such file {path}")
        estimator = PoseEstimator(
            path, providers=["CPUExecutionProvider"], threads=threads, roll_passes=roll_passes, pnp=pnp
        )
        self._setup(estimator, path)

    @classmethod
    def from_estimator(cls, estimator, path=None) -> OnnxPoseModel:
        """The method of an open estimator (``info``, ``voting``, ``predict``, ``estimate``); path: names it
        (default: the estimator's ``path``)."""
        self = cls.__new__(cls)
        nn.Module.__init__(self)
        self._setup(estimator, Path(path if path is not None else getattr(estimator, "path", "estimator")))
        return self

    def _setup(self, estimator, path: Path) -> None:
        self.path = path
        self.estimator = estimator
        self.info = estimator.info
        zoom = getattr(self.info, "zoom", None)
        self.zoom = None if zoom is None else zoom.entry()
        self.input_kind = INPUT_FRAME if self.zoom is not None else INPUT_RGB_UINT8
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
        zoom = "" if self.zoom is None else f", zoom={self.zoom}"
        return f"path={self.path}, variant={self.info.variant}{zoom}"
