"""The network behind the one inference pipeline (:class:`hvnet.runtime.PoseEstimator`): a small interface.

The pipeline — frame → localiser box → crop → network → keypoints and covariances in the frame →
:func:`hvnet.pose.keypoints_to_pose` → roll settling → tracking — is written once, in
:mod:`hvnet.runtime.estimator`; what runs the networks is a *backend*.  Two exist:

* :class:`OnnxBackend` (here): an ``hvnet export`` file in onnxruntime — what the onboard computer runs;
* ``hvnet.eval.torch_backend.TorchBackend``: a torch model (a checkpoint's), so ``hvnet eval`` and the
  benchmarks run torch models through exactly the onboard pipeline (docs/ARCHITECTURE.md §2.3).

A backend has

* ``info``: the :class:`~hvnet.runtime.metadata.ModelInfo` the pipeline reads (keypoints, object, zoom,
  localiser, voting, tracking points, normalisation);
* ``name``: what messages call the model (a file path, ``<torch HVNet>``);
* ``static_hw``: the (h, w) the keypoint network is fixed to, ``(None, None)`` for any size;
* ``keypoints(images)``: ``images`` (B, h, w, 3) uint8 RGB, one size → a dict of batched numpy arrays,
  either the *keypoint contract* — ``keypoints (B, K, 2)`` px of the input, ``confidence (B, K)``,
  ``covariance (B, K, 2, 2)`` px², ``valid (B, K)`` bool, ``mask (B, h', w')`` object probability (optional)
  — or the *vector-field contract*: ``mask (B, h', w')`` and ``vectors (B, 2K, h', w')``, which the
  pipeline votes on with numpy RANSAC (:func:`hvnet.runtime.ransac.ransac_voting_np`); a ``"voting_ms"``
  entry (float) is the part of the call that was voting;
* ``localizer(images)``: zoom-in models' pass 1, ``images`` (B, h, w, 3) uint8 at the localiser's input
  size → (B, h, w) float32 object probability.

Neither method checks its input: the pipeline does (:meth:`PoseEstimator.check_image`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hvnet.pose.contract import REQUIRED_OUTPUTS
from hvnet.runtime.metadata import ModelInfo, parse_metadata
from hvnet.runtime.session import open_session
from hvnet.runtime.zoom import sigmoid

__all__ = ["OnnxBackend", "DUMMY_SIDE"]

#: Side (px) of the dummy a zoom-in pass feeds the graph input it does not need, where that input's
#: height / width are symbolic (the trace's smallest); ``hvnet export`` writes zoom-in files with
#: fixed sizes (the S×S crop, the localiser's input), and a fixed size is kept.  The graph's two
#: branches are independent, but onnxruntime runs every node whatever the outputs asked for, so the
#: dummy is an *empty batch* (0, 3, h, w): the unused branch then costs its nodes' dispatch only; a
#: graph or execution provider that refuses an empty batch (probed when the file is opened) gets
#: one black image, (1, 3, h, w), instead — on a fixed-size file a whole pass of the other branch
#: (docs/BENCHMARKS.md "Zoom-in onboard runtime" measures both).
DUMMY_SIDE = 2
_INPUT_TYPES = {"uint8": "tensor(uint8)", "float32": "tensor(float)"}


def _quiet_run():
    """onnxruntime run options that log nothing below FATAL (a probe expected to fail may)."""
    import onnxruntime as ort

    opts = ort.RunOptions()
    opts.log_severity_level = 4
    return opts


class OnnxBackend:
    """An ``hvnet export`` file in onnxruntime (module docstring).

    Args:
        onnx_path: the ``.onnx`` file; its metadata is the :class:`ModelInfo`.
        providers, threads, memory_pattern, spinning: :func:`hvnet.runtime.session.open_session`'s.
    """

    def __init__(self, onnx_path, providers=None, threads=None, memory_pattern=False, spinning=True):
        self.path = Path(onnx_path)
        self.name = str(self.path)
        self.session, self.providers = open_session(self.path, providers, threads, memory_pattern, spinning)
        self.info: ModelInfo = parse_metadata(self.session.get_modelmeta().custom_metadata_map, str(self.path))
        names = [o.name for o in self.session.get_outputs()]
        need = REQUIRED_OUTPUTS[self.info.variant]  # by the output contract (hvnet.pose.contract)
        missing = [n for n in need if n not in names]
        if missing:
            raise ValueError(f"model: {self.path} ({self.info.variant}) lacks the outputs {missing} (has {names})")
        self.outputs = list(need)
        if self.info.is_zoom and self.info.localizer.output not in names:
            out = self.info.localizer.output
            raise ValueError(f"model: {self.path} (zoom-in) lacks the output {out!r} (has {names})")
        self._dummy_frame: dict = {}
        self._dummy_crop: dict = {}
        inp = self._bind_inputs(self.session.get_inputs())
        self.static_hw = tuple(d if isinstance(d, int) else None for d in inp.shape[2:4])
        self.fixed_batch = isinstance(inp.shape[0], int)

    # ------------------------------------------------------------------ inputs

    def _bind_inputs(self, inputs):
        """Check the graph's inputs against the metadata (one image input; zoom-in: the crop
        input and the localiser's frame input) and prepare a zoom-in pass's dummies; returns the
        keypoint graph's input."""
        want = 2 if self.info.is_zoom else 1
        if len(inputs) != want:
            what = "a crop input and a frame input (zoom-in)" if want == 2 else "one image input"
            raise ValueError(f"model: {self.path} has {len(inputs)} inputs, expected {what}")
        for i in inputs:
            if i.type != _INPUT_TYPES[self.info.input_format]:
                raise ValueError(
                    f"model: {self.path}: the metadata's input_format {self.info.input_format!r} contradicts "
                    f"the graph's input type {i.type} (input {i.name!r}; a corrupted or hand-edited export)"
                )
        if not self.info.is_zoom:
            self.input_name = inputs[0].name
            return inputs[0]
        frame_name = self.info.localizer.input
        frame = [i for i in inputs if i.name == frame_name]
        if not frame:
            raise ValueError(f"model: {self.path} has no input {frame_name!r} (the localiser's frame input)")
        crop = next(i for i in inputs if i.name != frame_name)
        self.input_name, self.frame_input = crop.name, frame_name
        frame_shape = frame.pop().shape
        for batch in (0, 1):  # an empty batch where the graph takes one (module docstring)
            self._dummy_frame = {frame_name: self._dummy(frame_shape, batch)}
            self._dummy_crop = {crop.name: self._dummy(crop.shape, batch)}
            try:
                self.session.run(None, {**self._dummy_frame, **self._dummy_crop}, _quiet_run())
                break
            except Exception:  # onnxruntime's own exception types; one black image is the fallback
                if batch == 1:
                    raise
        return crop

    def _dummy(self, shape, batch: int) -> np.ndarray:
        """A black input of the graph's smallest accepted shape (symbolic batch → ``batch``,
        symbolic height / width → :data:`DUMMY_SIDE`)."""
        smallest = (batch, 3, DUMMY_SIDE, DUMMY_SIDE)
        dims = [d if isinstance(d, int) else s for d, s in zip(shape, smallest, strict=True)]
        return np.zeros(dims, np.uint8 if self.info.input_format == "uint8" else np.float32)

    @property
    def dummy_shapes(self) -> dict:
        """A zoom-in file's dummies: ``{input name: shape}`` fed to the input a pass does not use
        (:data:`DUMMY_SIDE`); empty for whole-frame files."""
        return {k: tuple(v.shape) for k, v in (self._dummy_frame | self._dummy_crop).items()}

    def _tensor(self, images: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(np.asarray(images).transpose(0, 3, 1, 2))  # (B, 3, H, W)
        return x if self.info.input_format == "uint8" else x.astype(np.float32) / np.float32(255.0)

    # ------------------------------------------------------------------ the two networks

    def _run(self, outputs: list, name: str, x: np.ndarray, dummies: dict) -> list:
        if not self.fixed_batch or len(x) == 1:
            return self.session.run(outputs, {name: x, **dummies})
        parts = [self.session.run(outputs, {name: x[b : b + 1], **dummies}) for b in range(len(x))]
        return [np.concatenate([p[j] for p in parts]) for j in range(len(outputs))]

    def keypoints(self, images: np.ndarray) -> dict:
        """The keypoint graph on (B, h, w, 3) uint8 images (module docstring); a zoom-in file's frame
        input gets the dummy."""
        outs = self._run(self.outputs, self.input_name, self._tensor(images), self._dummy_frame)
        res = dict(zip(self.outputs, outs, strict=True))
        res["mask"] = res["mask"][:, 0]
        return res

    def localizer(self, images: np.ndarray) -> np.ndarray:
        """Pass 1 on (B, h, w, 3) uint8 frames at the localiser's input size → (B, h, w) probability."""
        (logits,) = self._run([self.info.localizer.output], self.frame_input, self._tensor(images), self._dummy_crop)
        return sigmoid(logits[:, 0])
