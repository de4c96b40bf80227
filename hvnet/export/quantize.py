"""int8 static quantisation of an exported fp32 graph (onnxruntime, QDQ format).

Choices (the timings behind them: docs/BENCHMARKS.md, "Inference"):

* **QDQ** format, activations **QUInt8** (asymmetric), weights **QInt8** per output
  channel (symmetric): U8S8, the AVX2 ``VPMADDUBSW`` path.
* only ``Conv`` nodes are quantised (``op_types``): the voting layer and the
  normalisation stay float32; the last convolutions — the stage-1 head (mask logits +
  vector field) and the confidence net's heatmap head — stay float32 by default
  (``exclude``: patterns matched against each Conv's weight name), since every
  keypoint and the mask threshold read them directly.
* pre-processing with ``quant_pre_process(..., skip_symbolic_shape=True)``: the symbolic
  shape inference fails on the voting layer's shape arithmetic; ONNX shape inference
  plus onnxruntime's graph optimisations (Conv+BN folding) are enough.
* calibration: MinMax over ``calibration_images`` (uint8 RGB, one at a time); a zoom-in graph
  (two inputs) takes one ``calibration_frames`` entry (the frame at the localiser's size) with
  each crop, so both branches see real data; its localiser head stays float32 as well.

The metadata of the fp32 file is carried over with ``precision = "int8"`` and the
quantisation settings added under ``export``.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hvnet.common.io import atomic_write
from hvnet.runtime.metadata import encode_metadata

__all__ = ["quantize_int8", "DEFAULT_EXCLUDE"]

#: Conv weight-name patterns kept in float32 by default: the output heads (the zoom-in
#: localiser's too; a whole-frame graph has none).
DEFAULT_EXCLUDE = ("stage1.head.", "confidence.head.", "localizer.head.")


def _excluded_nodes(model, patterns: Sequence[str]) -> list[str]:
    inits = {i.name for i in model.graph.initializer}
    names = []
    for node in model.graph.node:
        if node.op_type == "Conv" and len(node.input) > 1 and node.input[1] in inits:
            if any(p in node.input[1] for p in patterns):
                names.append(node.name)
    return names


def _check_calibration_images(calibration_images) -> list[np.ndarray]:
    images = [np.asarray(im) for im in calibration_images]
    if not images or any(im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8 for im in images):
        raise ValueError("calibration_images: expected a non-empty list of (H, W, 3) uint8 RGB images")
    return images


def _calibration_frames(frames, num_inputs: int, num_images: int) -> list[np.ndarray] | None:
    """The frames of a two-input (zoom-in) graph's calibration, checked; None for one input."""
    if num_inputs == 1:
        if frames is not None:
            raise ValueError("calibration_frames: this graph has one input; frames are for zoom-in graphs")
        return None
    if frames is None:
        raise ValueError("calibration_frames: a zoom-in graph needs a frame (localiser input) per calibration image")
    frames = _check_calibration_images(frames)
    if len(frames) != num_images:
        raise ValueError(f"calibration_frames: expected {num_images} frames (one per image), got {len(frames)}")
    return frames


def _calibration_reader(images: list[np.ndarray], input_names: list[str], input_format: str, bar, frames=None):
    """The onnxruntime calibration reader: one (1, 3, H, W) image at a time (with its frame for a
    zoom-in graph's second input), uint8 or [0, 1] float32."""
    from onnxruntime.quantization import CalibrationDataReader

    def tensor(im):
        x = np.ascontiguousarray(im.transpose(2, 0, 1)[None])
        return x if input_format == "uint8" else x.astype(np.float32) / np.float32(255.0)

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.i = 0

        def get_next(self):
            if self.i >= len(images):
                return None
            feed = {input_names[0]: tensor(images[self.i])}
            if frames is not None:
                feed[input_names[1]] = tensor(frames[self.i])
            self.i += 1
            bar.update()
            return feed

        def rewind(self):
            self.i = 0

    return Reader()


def _quantize_graph(fp32_path: Path, reader_for, exclude, op_types, per_channel: bool):
    """Pre-process and statically quantise (module docstring); returns the quantised
    model, the excluded Conv node names and the number of Conv nodes."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory(prefix="hvnet_int8_") as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        pre_model = onnx.load(str(pre))
        excluded = _excluded_nodes(pre_model, exclude)
        n_conv = sum(1 for n in pre_model.graph.node if n.op_type == "Conv")
        q_path = Path(tmp) / "int8.onnx"
        quantize_static(
            str(pre),
            str(q_path),
            reader_for(),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=bool(per_channel),
            op_types_to_quantize=list(op_types),
            nodes_to_exclude=excluded,
            calibrate_method=CalibrationMethod.MinMax,
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
        q = onnx.load(str(q_path))
    return q, excluded, n_conv


def _write_with_metadata(q, meta: dict, settings: dict, output: Path) -> None:
    """Carry the fp32 metadata over with ``precision = "int8"`` and ``export.int8 = settings``."""
    meta = dict(meta)
    export_info = json.loads(meta.get("export", "{}"))
    export_info["int8"] = settings
    meta.update(precision="int8", export=json.dumps(export_info))
    del q.metadata_props[:]
    for key, value in meta.items():
        q.metadata_props.add(key=key, value=value if isinstance(value, str) else encode_metadata({key: value})[key])
    output.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(output, lambda f: f.write(q.SerializeToString()))


def quantize_int8(
    fp32_path,
    output,
    calibration_images,
    *,
    input_format: str = "uint8",
    exclude: Sequence[str] = DEFAULT_EXCLUDE,
    op_types: Sequence[str] = ("Conv",),
    per_channel: bool = True,
    progress: bool = True,
    calibration_frames=None,
) -> dict:
    """Quantise ``fp32_path`` → ``output`` (module docstring); returns a summary dict
    (``output``, ``calibration_images``, ``excluded`` node names, ``quantized_convs``, ``fp32_convs``).
    calibration_frames: a zoom-in graph's frames at the localiser's size, one per calibration
    image (required for a graph with a second input, refused otherwise)."""
    import onnx
    from tqdm import tqdm

    images = _check_calibration_images(calibration_images)
    fp32_path, output = Path(fp32_path), Path(output)
    if not fp32_path.is_file():
        raise FileNotFoundError(2, "fp32 ONNX model not found", str(fp32_path))

    src = onnx.load(str(fp32_path))
    meta = {p.key: p.value for p in src.metadata_props}
    input_names = [i.name for i in src.graph.input]
    frames = _calibration_frames(calibration_frames, len(input_names), len(images))
    bar = tqdm(total=len(images), desc="int8 calibration", unit="img", disable=not progress)
    try:
        q, excluded, n_conv = _quantize_graph(
            fp32_path,
            lambda: _calibration_reader(images, input_names, input_format, bar, frames),
            exclude,
            op_types,
            per_channel,
        )
    finally:
        bar.close()
    settings = {
        "activations": "QUInt8",
        "weights": "QInt8",
        "per_channel": bool(per_channel),
        "format": "QDQ",
        "op_types": list(op_types),
        "excluded": excluded,
        "calibration_images": len(images),
        "calibration_size": list(images[0].shape[:2]),
        **({} if frames is None else {"calibration_frame_size": list(frames[0].shape[:2])}),
        "source": str(fp32_path),
    }
    _write_with_metadata(q, meta, settings, output)
    return {"output": str(output), "quantized_convs": n_conv - len(excluded), "fp32_convs": len(excluded), **settings}
