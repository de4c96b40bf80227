"""The methods ``hvnet eval`` compares, from checkpoints and exported files.

:func:`load_eval_models` turns the command line's ``ckpt``, ``pvnet_ckpt``, ``onnx`` and
``oracle`` into the ``{name: model}`` mapping of :func:`hvnet.eval.loop.evaluate_models`
and the object they describe (:class:`EvalMethods`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from torch import nn

from hvnet.checkpoint import build_model, keypoint_calibration, load_checkpoint, object_from_checkpoint
from hvnet.eval.onnx_model import OnnxPoseModel, onnx_method_name
from hvnet.eval.records import ORACLE
from hvnet.geometry.zoom import ROLL_PASSES
from hvnet.pose import DEFAULT_PNP_VARIANT, VECTOR_FIELD, ObjectInfo, recommended_pnp, require_calibration

__all__ = ["EvalMethods", "load_eval_models"]


@dataclass(frozen=True)
class EvalMethods:
    """What :func:`load_eval_models` returns.

    models: ``{name: nn.Module | "oracle"}`` in table order.  obj: the object the primary
    checkpoint (else the first exported file) describes — id, name, diameter, symmetry,
    keypoints; no model points — or None (only the oracle).  normalize: the primary
    checkpoint's input normalisation ``{"mean", "std"}`` (None: ImageNet's).  zoom: the
    primary checkpoint's ``zoom`` (``{"size", "padding"}``: its methods are zoom-in models,
    :mod:`hvnet.eval.crops`; None: whole-frame ones).  localizer: the primary checkpoint's
    pass 1 (``model.localizer``; None when it has none).  pnp: the PnP variant the files run
    (:func:`load_eval_models`' ``pnp``, else the one the methods recommend: the primary checkpoint's
    training config's ``pnp``, else the first file's metadata ``pnp``, else ``"weighted"``).
    """

    models: dict[str, nn.Module | str]
    obj: ObjectInfo | None
    normalize: dict | None
    zoom: dict | None = None
    localizer: nn.Module | None = None
    pnp: str = DEFAULT_PNP_VARIANT


def _has_vector_field_form(model) -> bool:
    """Whether a keypoints model says how to be a vector-field one (``as_vector_field_model``)."""
    try:
        model.as_vector_field_model()
    except ValueError:
        return False
    return True


def load_eval_models(
    ckpt=None,
    pvnet_ckpt=None,
    oracle: bool = False,
    onnx: Sequence = (),
    onnx_threads: int | None = None,
    roll_passes: int = ROLL_PASSES,
    pnp: str | None = None,
) -> EvalMethods:
    """The methods of `hvnet eval` and the object they describe.

    ckpt: a checkpoint → its model under its ``method_name`` (the model contract,
    :class:`hvnet.models.KeypointModel`: ``"hvnet"``, ``"pvnet"``, …) and, for a keypoints model
    with a vector-field form, that too (HVNet's: ``"pvnet"``, PVNet's RANSAC voting on the same
    stage 1, :func:`hvnet.checkpoint.build_model`).  pvnet_ckpt: a separately trained model's
    vector-field form (PVNet) → ``"pvnet_own"``.  oracle: add ``"oracle"`` (ground-truth keypoints).
    onnx: ``hvnet export`` files → ``"onnx_<stem>"`` each (:mod:`hvnet.eval.onnx_model`:
    the onboard runtime's predictions, e.g. fp32 vs int8).  Without a checkpoint the
    first file's metadata names the object and keypoints.  onnx_threads: onnxruntime
    intra-op threads (None: its default).  roll_passes: a roll-normalised file's most turned passes
    (:meth:`hvnet.runtime.PoseEstimator.configure`).  pnp: the files' PnP variant for roll settling and
    tracking (``hvnet eval``'s first ``pnp`` column, which steers its torch methods too); None: the one the
    methods recommend (:class:`EvalMethods`' ``pnp``).

    A zoom-in checkpoint (``ckpt["zoom"]`` set) and a separate ``pvnet_ckpt`` must share one
    ``zoom`` (every torch method sees the same crop); otherwise ValueError naming ``pvnet_ckpt``.
    """
    models: dict = {}
    primary = None
    if ckpt:
        primary = load_checkpoint(ckpt)
        model = build_model(primary)
        models[model.method_name] = model
        if model.output_contract != VECTOR_FIELD and _has_vector_field_form(model):
            baseline = build_model(primary, VECTOR_FIELD)
            models.setdefault(baseline.method_name, baseline)
    if pvnet_ckpt:
        own = load_checkpoint(pvnet_ckpt)
        if primary is not None and primary.get("zoom") != own.get("zoom"):
            raise ValueError(
                f"pvnet_ckpt: its zoom {own.get('zoom')} differs from ckpt's {primary.get('zoom')}; every torch "
                "method of a run sees the same input (whole frames, or the same S×S crops): evaluate them separately"
            )
        models["pvnet_own"] = build_model(own, VECTOR_FIELD)
        if primary is None:
            primary = own
    obj = None if primary is None else object_from_checkpoint(primary)
    normalize = None if primary is None else primary["input"].get("normalize")
    zoom = None if primary is None else primary.get("zoom")
    localizer = next((getattr(m, "localizer", None) for m in models.values()), None)
    if pnp is None and primary is not None:  # the checkpoint's recipe
        pnp = recommended_pnp((primary.get("config") or {}).get("pnp"), f"ckpt: {ckpt or pvnet_ckpt} (config pnp)")
        require_calibration(
            pnp,
            keypoint_calibration(primary),
            f"ckpt: {ckpt or pvnet_ckpt} (config pnp)",
            "the checkpoint (metrics.val.kp_sigma_px: an older one)",
            "name the variants, e.g. pnp=[ransac,weighted]",
        )
    for path in [onnx] if isinstance(onnx, (str, Path)) else list(onnx or ()):
        m = OnnxPoseModel(path, threads=onnx_threads, roll_passes=roll_passes, pnp=pnp)  # None: the file's own
        pnp = m.info.pnp if pnp is None else pnp  # no checkpoint: the first file's, for every file
        models[onnx_method_name(path, models)] = m
        if obj is None:
            obj = m.info.object  # the metadata's object
    if oracle:
        models[ORACLE] = ORACLE
    if not models:
        raise ValueError(
            "ckpt: required (an HVNet or PVNet checkpoint; or pvnet_ckpt=PATH, onnx=[FILE.onnx], "
            "oracle=true, or debug=smoke for a self-made tiny run)"
        )
    return EvalMethods(models, obj, normalize, zoom, localizer, pnp or DEFAULT_PNP_VARIANT)
