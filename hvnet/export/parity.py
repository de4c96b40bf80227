"""Parity of an exported graph with the PyTorch model it came from, on real images.

:func:`parity_check` runs the *model's own forward* on the images normalised in torch — a
keypoints model (the model contract's ``"keypoints"``: HVNet) with its voting, a vector-field one
(PVNet) its ``forward_fields`` — and the ``.onnx`` file in onnxruntime on the raw uint8 images
(one batch: the dynamic batch is exercised), and compares:

* the fields — the model's ``field_names`` (HVNet: ``mask`` (probability), ``vectors``,
  ``heatmaps``; a vector field: ``mask``, ``vectors``): max |Δ| ≤ ``atol_fields`` (1e-4 for fp32);
* a keypoints graph's keypoints: ``valid`` must agree, and every valid keypoint within ``atol_px``
  (0.05 px).  Voting by arg-max (HVNet's Hough voting over candidates) lets two nearly equal
  candidate scores swap under float32 noise far below ``atol_fields``.  Such a
  keypoint is counted as a ``near_tie`` and not as a failure **only if** the model's torch
  voting, run on onnxruntime's own fields, lands on onnxruntime's keypoint (≤ ``atol_px``):
  the voting in the graph is then exact and the networks agree to ``atol_fields``, so the
  difference is the arg-max's sensitivity, not the export.  More than
  ``max_near_tie_fraction`` of the keypoints as near ties fails as well.

A failed check raises :class:`ParityError` (a ``ValueError``) carrying the report.
fp16 graphs are compared with the fp32 model with the fp16 tolerances of the caller
(keypoints reported, not checked: half-precision fields move arg-maxes).

A zoom-in graph (two inputs) is checked on real crops (``images``: S×S crops of the object's
box) and real frames (``frames``: whole frames resized to the localiser's size), both
branches at once: the keypoint branch as above, the localiser as ``loc_prob`` (the sigmoid of
``loc_logits``, a probability like ``mask``) within ``atol_fields``.
"""

from __future__ import annotations

import numpy as np
import torch

from hvnet.pose import KEYPOINTS, VECTOR_FIELD, output_contract
from hvnet.runtime.session import open_session

__all__ = ["ParityError", "as_batch", "parity_check", "run_onnx", "torch_reference", "FIELDS", "LOC_FIELD"]

#: HVNet's fields (a model's own are its ``field_names``).
FIELDS = ("mask", "vectors", "heatmaps")
#: The localiser's compared field: the object probability, sigmoid of the graph's ``loc_logits``.
LOC_FIELD = "loc_prob"


def _with_loc_prob(out: dict) -> dict:
    if "loc_logits" in out:
        out[LOC_FIELD] = 1.0 / (1.0 + np.exp(-out["loc_logits"].astype(np.float64)))
    return out


class ParityError(ValueError):
    """The exported graph disagrees with the PyTorch model; ``.report`` holds the numbers."""

    def __init__(self, message: str, report: dict):
        super().__init__(message)
        self.report = report


def as_batch(images) -> np.ndarray:
    """Equal-size (H, W, 3) uint8 RGB images → one (B, 3, H, W) uint8 batch (``ValueError`` otherwise)."""
    arr = [np.asarray(im) for im in images]
    if not arr:
        raise ValueError("images: need at least one image for the parity check")
    shapes = {a.shape for a in arr}
    if len(shapes) != 1 or arr[0].ndim != 3 or arr[0].shape[2] != 3 or arr[0].dtype != np.uint8:
        raise ValueError(f"images: expected equal-size (H, W, 3) uint8 RGB images, got shapes {sorted(shapes)}")
    return np.stack(arr).transpose(0, 3, 1, 2).copy()  # (B, 3, H, W) uint8


def _normalized(images_bchw: np.ndarray, normalize: dict) -> torch.Tensor:
    x = torch.from_numpy(images_bchw).to(torch.float32).div_(255.0)
    mean = torch.tensor([float(v) for v in normalize["mean"]]).view(1, 3, 1, 1)
    std = torch.tensor([float(v) for v in normalize["std"]]).view(1, 3, 1, 1)
    return (x - mean) / std


def _as_contract(model, variant: str):
    """``model`` with the output contract ``variant`` (a keypoints model's vector-field form)."""
    contract = output_contract(variant)
    return model if contract == model.output_contract else model.as_vector_field_model()


def _field_names(model) -> tuple[str, ...]:
    return tuple(model.field_names) if model.output_contract == KEYPOINTS else ("mask", "vectors")


def torch_reference(
    model, images_bchw: np.ndarray, normalize: dict, variant: str, frames_bchw: np.ndarray | None = None
) -> dict:
    """The model's own forward on (B, 3, H, W) uint8 images (normalised in torch, float32) → numpy
    dict; frames_bchw: (B', 3, h, w) uint8 frames at the localiser's size → also ``loc_logits``
    and ``loc_prob`` (``model.localizer``'s)."""
    x = _normalized(images_bchw, normalize)
    model = _as_contract(model, variant)
    with torch.inference_mode():
        if model.output_contract == VECTOR_FIELD:
            out = model.forward_fields(x)
        else:
            out = model(x)
        if frames_bchw is not None:
            out = dict(out, loc_logits=model.localizer(_normalized(frames_bchw, normalize))["loc_logits"])
    ref = {k: v.detach().float().numpy() if v.dtype != torch.bool else v.numpy() for k, v in out.items()}
    return _with_loc_prob(ref)


def run_onnx(
    onnx_path,
    images_bchw: np.ndarray,
    input_format: str = "uint8",
    threads: int | None = None,
    frames_bchw: np.ndarray | None = None,
) -> dict:
    """All outputs of ``onnx_path`` (CPU) on (B, 3, H, W) uint8 images, as one batch — or one
    image per call when the graph's batch is fixed (a static export).  A zoom-in graph also
    needs ``frames_bchw`` (B, 3, h, w) uint8 (its ``frame`` input, one per image; the output
    adds ``loc_prob``)."""
    sess, _ = open_session(onnx_path, providers=["CPUExecutionProvider"], threads=threads)
    names = [o.name for o in sess.get_outputs()]
    inputs = sess.get_inputs()
    inp = inputs[0]
    if len(inputs) > 1 and (frames_bchw is None or len(frames_bchw) != len(images_bchw)):
        raise ValueError(f"frames_bchw: {onnx_path} is a zoom-in graph; give one frame per image")

    def as_input(x):
        return x if input_format == "uint8" else x.astype(np.float32) / np.float32(255.0)

    feed = as_input(images_bchw)
    frames = None if len(inputs) == 1 else as_input(frames_bchw)
    step = inp.shape[0] if isinstance(inp.shape[0], int) else len(feed)
    runs = []
    for i in range(0, len(feed), step):
        f = {inp.name: feed[i : i + step]}
        if frames is not None:
            f[inputs[1].name] = frames[i : i + step]
        runs.append(sess.run(names, f))
    return _with_loc_prob({n: np.concatenate([r[j] for r in runs]) for j, n in enumerate(names)})


def parity_check(
    onnx_path,
    model,
    images,
    *,
    normalize: dict,
    variant: str,
    input_format: str = "uint8",
    atol_fields: float = 1e-4,
    atol_px: float = 0.05,
    check_keypoints: bool = True,
    max_near_tie_fraction: float = 0.05,
    threads: int | None = None,
    raise_on_fail: bool = True,
    reference: dict | None = None,
    frames=None,
) -> dict:
    """Compare ``onnx_path`` (onnxruntime) with ``model`` (torch) on ``images`` (module docstring).

    images: list of equal-size (H, W, 3) uint8 RGB.  reference: a precomputed
    :func:`torch_reference` (reused across precisions).  frames: a zoom-in graph's frames at the
    localiser's size (h, w, 3) uint8, one per image (module docstring).  Returns the report dict
    (``passed`` True/False, ``max_abs`` per field, ``keypoints_max_px``, ``near_ties``, …).
    """
    x = as_batch(images)
    fx = None if frames is None else as_batch(frames)
    ref = reference if reference is not None else torch_reference(model, x, normalize, variant, fx)
    got = run_onnx(onnx_path, x, input_format, threads, fx)
    model = _as_contract(model, variant)
    B, _, H, W = x.shape
    report = {
        "images": int(B),
        "size": [int(H), int(W)],
        "atol_fields": atol_fields,
        "atol_px": atol_px,
        "max_abs": {},
        "passed": True,
        "failures": [],
    }
    for f in (*_field_names(model), LOC_FIELD):
        if f in got and f in ref:
            if got[f].shape != ref[f].shape:
                report["failures"].append(f"{f}: shape {got[f].shape} vs torch {ref[f].shape}")
                continue
            d = float(np.max(np.abs(got[f].astype(np.float64) - ref[f].astype(np.float64))))
            report["max_abs"][f] = d
            if not d <= atol_fields:
                report["failures"].append(f"{f}: max |onnx - torch| = {d:.3g} > {atol_fields:g}")
    if model.output_contract == KEYPOINTS and "keypoints" in got:
        _compare_keypoints(model, got, ref, report, atol_px, check_keypoints, max_near_tie_fraction)
    report["passed"] = not report["failures"]
    if raise_on_fail and not report["passed"]:
        raise ParityError(f"parity check failed for {onnx_path}: " + "; ".join(report["failures"]), report)
    return report


def _compare_keypoints(model, got, ref, report, atol_px, check, max_tie_fraction) -> None:
    valid_o, valid_t = got["valid"].astype(bool), ref["valid"].astype(bool)
    both = valid_o & valid_t
    err = np.linalg.norm(got["keypoints"].astype(np.float64) - ref["keypoints"].astype(np.float64), axis=-1)
    err = np.where(both, err, 0.0)
    report["keypoints_max_px"] = float(err.max()) if both.any() else 0.0
    report["keypoints_valid_mismatch"] = int(np.count_nonzero(valid_o != valid_t))
    far = both & (err > atol_px)
    ties = 0
    if far.any():
        with torch.inference_mode():
            again = model.vote({f: torch.from_numpy(got[f]) for f in _field_names(model)})
        e2 = np.linalg.norm(again["keypoints"].numpy().astype(np.float64) - got["keypoints"], axis=-1)
        explained = far & (e2 <= atol_px)
        ties = int(np.count_nonzero(explained))
        unexplained = int(np.count_nonzero(far & ~explained))
        if unexplained and check:
            report["failures"].append(
                f"keypoints: {unexplained} differ by > {atol_px:g} px (max {report['keypoints_max_px']:.3g} px) "
                "and torch's voting on onnxruntime's own fields does not reproduce them"
            )
    report["near_ties"] = ties
    report["keypoints_checked"] = int(np.count_nonzero(both))
    if not check:
        return
    if report["keypoints_valid_mismatch"]:
        report["failures"].append(
            f"keypoints: the valid flag differs for {report['keypoints_valid_mismatch']} keypoints"
        )
    if both.any() and ties > max_tie_fraction * np.count_nonzero(both):
        report["failures"].append(
            f"keypoints: {ties} of {int(np.count_nonzero(both))} are near ties (> {max_tie_fraction:.0%})"
        )
