"""A torch model behind the one inference pipeline (:mod:`hvnet.runtime.backend`'s interface).

``hvnet eval`` and the benchmarks run a checkpoint's model through exactly the pipeline the onboard
computer runs (:class:`hvnet.runtime.PoseEstimator`: localiser box → crop → network → keypoints and
covariances in the frame → PnP → roll settling → tracking); only the networks run in torch:

* :class:`TorchBackend`: ``keypoints(images)`` runs ``model(x, vote=True)`` (the model's own voting:
  Hough voting for HVNet, torch RANSAC for PVNet) on the images as the model's ``input_kind`` wants
  them (:mod:`hvnet.eval.inputs`: normalised floats, or the uint8 bytes), ``localizer(images)`` the
  zoom-in model's pass 1 (``{"loc_logits"}`` → sigmoid);
* :func:`torch_model_info`: the :class:`~hvnet.runtime.ModelInfo` the pipeline reads, built from what an
  export would write for the model (keypoints, object, zoom, localiser threshold and size, the tracking
  points of :func:`hvnet.pose.object.track_points_3d`, the voting's ``mask_threshold``);
* :func:`torch_pipeline`: both, as a :class:`~hvnet.runtime.PoseEstimator`.

Timings: the network time runs from the call to the end of the model's last direct child module
(forward hooks: stage 1, and HVNet's confidence net); the rest of ``forward`` is the voting
(``voting_ms``).  On CUDA each mark synchronises the device.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from contextlib import nullcontext

import numpy as np
import torch

from hvnet.eval.inputs import INPUT_NORMALIZED, input_kind, method_input
from hvnet.geometry.zoom import Zoom
from hvnet.pose import KEYPOINTS, ObjectInfo
from hvnet.pose.localize import LOCALIZER_MIN_PIXELS, LOCALIZER_THRESHOLD
from hvnet.pose.object import track_points_3d
from hvnet.runtime import LocalizerInfo, ModelInfo, PoseEstimator

__all__ = ["TorchBackend", "torch_model_info", "torch_pipeline"]


def _now(sync_cuda: bool) -> float:
    if sync_cuda:
        torch.cuda.synchronize()
    return time.perf_counter()


class TorchBackend:
    """A torch keypoint model (+ a zoom-in model's localiser) for :class:`hvnet.runtime.PoseEstimator`.

    model: an ``nn.Module`` whose ``forward(image, vote=True)`` returns ``keypoints (B, K, 2)``,
        ``covariance (B, K, 2, 2)``, ``confidence (B, K)``, ``valid (B, K)`` and optionally ``mask``
        ``(B, 1, h, w)`` (HVNet, PVNet, or any network with that output contract).
    info: the pipeline's :class:`~hvnet.runtime.ModelInfo` (:func:`torch_model_info`).
    localizer: a zoom-in model's pass 1 (``forward(image) → {"loc_logits": (B, 1, h, w)}``), or None.
    device: where the networks run.  channels_last, bf16: CPU speed options (benchmarks).
    """

    def __init__(self, model, info: ModelInfo, *, localizer=None, device="cpu", channels_last=False, bf16=False):
        if not isinstance(model, torch.nn.Module):
            raise ValueError(f"model: expected a torch.nn.Module, got {type(model).__name__}")
        if localizer is not None and not isinstance(localizer, torch.nn.Module):
            raise ValueError(f"localizer: expected a torch module (model.localizer), got {type(localizer).__name__}")
        self.model, self.localizer_module = model, localizer
        self.info = info
        self.name = f"<torch {type(model).__name__}>"
        self.static_hw = (None, None)
        self.kind = input_kind(model)
        self.device = torch.device(device)
        self.sync = self.device.type == "cuda"
        self.channels_last, self.bf16 = bool(channels_last), bool(bf16)
        self.normalize = {"mean": list(info.mean), "std": list(info.std)}

    def _input(self, images: np.ndarray, kind: str) -> torch.Tensor:
        x = method_input(list(images), kind, self.normalize, self.device)
        if self.channels_last and kind == INPUT_NORMALIZED:
            x = x.contiguous(memory_format=torch.channels_last)
        return x

    def keypoints(self, images: np.ndarray) -> dict:
        """``model(x, vote=True)`` on (B, h, w, 3) uint8 images (module docstring)."""
        x = self._input(images, self.kind)
        marks: list[float] = []
        hooks = [c.register_forward_hook(lambda *_: marks.append(_now(self.sync))) for c in self.model.children()]
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16 else nullcontext()
        try:
            t0 = _now(self.sync)
            with torch.inference_mode(), autocast:
                out = self.model(x, vote=True)
            t1 = _now(self.sync)
        finally:
            for h in hooks:
                h.remove()
        t_net = (max(marks) - t0) if marks else (t1 - t0)
        res = {k: out[k].detach().float().cpu().numpy() for k in ("keypoints", "covariance", "confidence")}
        res["valid"] = out["valid"].detach().cpu().numpy().astype(bool)
        res["mask"] = out["mask"].detach().float().cpu().numpy()[:, 0] if "mask" in out else None
        res["voting_ms"] = 1e3 * max(0.0, t1 - t0 - t_net)
        return res

    def localizer(self, images: np.ndarray) -> np.ndarray:
        """Pass 1 on (B, h, w, 3) uint8 frames at the localiser's input size → (B, h, w) probability."""
        if self.localizer_module is None:
            raise ValueError(f"localizer: {self.name} has no localiser (model.localizer), so it cannot find a box")
        x = self._input(images, INPUT_NORMALIZED)
        with torch.inference_mode():
            logits = self.localizer_module(x)["loc_logits"][:, 0].float()
        return torch.sigmoid(logits).cpu().numpy()


def torch_model_info(
    model,
    obj: ObjectInfo,
    *,
    keypoints_3d=None,
    zoom=None,
    localizer=None,
    normalize: Mapping | None = None,
    track_points=None,
) -> ModelInfo:
    """The :class:`~hvnet.runtime.ModelInfo` of a torch model, as its export would say it.

    obj: the object (its ``model_points`` give the tracking points, :func:`hvnet.pose.object.track_points_3d`;
    else its ``bbox_3d`` corners, else the keypoints).  track_points: (N, 3) mm, the tracking (and mask-fit)
    points to use instead — what the export writes, :func:`~hvnet.pose.object.track_points_3d` of the mesh's
    vertices, where the metrics' ``model_points`` are another sampling (BOP's ``models_eval``).
    keypoints_3d: (K, 3) mm the model predicts (None: its
    ``keypoints_3d`` buffer, else the object's).  zoom: a :class:`hvnet.geometry.zoom.Zoom` or a checkpoint's
    ``zoom`` entry (None: a whole-frame model); its localiser size and tracking points are set here.
    localizer: the zoom-in model's pass 1 (its ``input_size`` (h, w)).
    normalize: ``{"mean", "std"}`` (None: ImageNet's).  The model's ``keypoint_sigma_px`` (set by
    :func:`hvnet.checkpoint.build_model`; None: none) is its calibration, as its export's metadata says it."""
    from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD

    if keypoints_3d is None:
        buf = getattr(model, "keypoints_3d", None)
        keypoints_3d = buf.detach().cpu().double().numpy() if buf is not None else obj.keypoints_3d
    kp = np.asarray(keypoints_3d, dtype=np.float64)
    zoom = Zoom.from_entry(zoom)
    loc = None
    if zoom is not None:
        if track_points is not None:
            track = np.asarray(track_points, dtype=np.float64)
        else:
            track = None if obj.model_points is None else track_points_3d(obj.model_points)
        loc_size = None if localizer is None else tuple(int(v) for v in localizer.input_size)
        zoom = Zoom(zoom.size, zoom.padding, zoom.roll_axis, loc_size, track)
        if loc_size is not None:
            loc = LocalizerInfo(loc_size, LOCALIZER_THRESHOLD, LOCALIZER_MIN_PIXELS)
    mean, std = (IMAGENET_MEAN, IMAGENET_STD) if normalize is None else (normalize["mean"], normalize["std"])
    stage1 = getattr(model, "stage1", None)
    stride = int(getattr(stage1, "output_stride", 1) or 1)
    voting = dict(getattr(model, "voting", None) or {})
    size = (zoom.size, zoom.size) if zoom is not None else (0, 0)
    return ModelInfo(
        model_name=type(model).__name__,
        variant=KEYPOINTS,  # the keypoint contract: the torch model votes itself (PVNet: torch RANSAC)
        precision="fp32",
        keypoints_3d=kp,
        obj_id=obj.obj_id,
        object_name=obj.name,
        diameter_mm=obj.diameter_mm,
        symmetric=obj.symmetric,
        input_size=size,
        input_format="uint8",
        mean=tuple(float(v) for v in mean),
        std=tuple(float(v) for v in std),
        outputs=(),
        output_stride=stride,
        min_size=2 * stride if stage1 is not None else 1,
        bbox_3d=obj.bbox_3d,
        voting=voting,
        keypoint_sigma_px=getattr(model, "keypoint_sigma_px", None),
        zoom=zoom,
        localizer=loc,
        raw={} if zoom is None or zoom.track_points is None else {"track_points_source": "mesh"},
    )


def torch_pipeline(
    model,
    obj: ObjectInfo,
    *,
    keypoints_3d=None,
    zoom=None,
    localizer=None,
    normalize: Mapping | None = None,
    device="cpu",
    channels_last: bool = False,
    bf16: bool = False,
    track_points=None,
    **settings,
) -> PoseEstimator:
    """The onboard pipeline on a torch model: :func:`torch_model_info` (``track_points`` its) + :class:`TorchBackend`;
    settings: :meth:`hvnet.runtime.PoseEstimator.configure`'s (``pnp``, ``roll_passes``, …)."""
    info = torch_model_info(
        model,
        obj,
        keypoints_3d=keypoints_3d,
        zoom=zoom,
        localizer=localizer,
        normalize=normalize,
        track_points=track_points,
    )
    backend = TorchBackend(model, info, localizer=localizer, device=device, channels_last=channels_last, bf16=bf16)
    return PoseEstimator.from_backend(backend, **settings)
