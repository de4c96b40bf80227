"""`hvnet eval` (Hydra, ``configs/eval.yaml``): config → the typed library of :mod:`hvnet.eval`.

:func:`run_eval` reads the config (every default lives in ``configs/eval.yaml``), loads the
methods (:func:`hvnet.eval.methods.load_eval_models`), builds the sample source
(:func:`hvnet.data.spec.source_from_spec`) and the object the metrics measure with
(:func:`hvnet.eval.metric_objects.metric_object`: ``models_eval/`` points when the BOP dataset
has them, ``eval.diameters``; a checkpoint of another object — its diameter not the dataset's — is
refused unless ``allow_object_mismatch=true``, which metrics.json and eval_info.json then record),
runs :func:`hvnet.eval.loop.evaluate_models`
and writes the run directory (:func:`hvnet.eval.report.write_reports`).  A zoom-in checkpoint
is evaluated on whole frames through its two passes (``crop``: ``auto`` = its localiser;
``gt`` = the oracle-localisation ablation), ``track=true`` adds the tracking pass
(:mod:`hvnet.eval.crops`).

``debug=smoke`` (``configs/debug/smoke.yaml``'s ``smoke:`` block) first makes its own
tiny run in ``out_dir``: the HVNet paper's translation sequence rendered by
:func:`hvnet.data.synth.smoke.make_smoke_dataset` and a random-weight HVNet checkpoint
(:func:`smoke_checkpoint`); the oracle is added.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from hvnet.checkpoint import save_checkpoint
from hvnet.common.plain import to_plain
from hvnet.data.io.linemod import LINEMOD_OBJ_IDS
from hvnet.data.io.sources import bop_source, object_info, source_camera
from hvnet.data.spec import source_from_spec
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.engine.device import resolve_device
from hvnet.eval.loop import DEFAULT_PNP, evaluate_models, mesh_track_points
from hvnet.eval.methods import EvalMethods, load_eval_models
from hvnet.eval.metric_objects import MetricModel, metric_object
from hvnet.eval.report import metrics_json, metrics_markdown, write_reports
from hvnet.geometry.zoom import RECENTRE_PASSES, ROLL_PASSES, check_recentre_passes, check_roll_passes
from hvnet.models import HVNet
from hvnet.pose import PNP_VARIANTS, ObjectInfo

__all__ = ["run_eval", "smoke_checkpoint"]

log = logging.getLogger(__name__)

#: The smoke dataset's split and object (one object per generated dataset).
_SMOKE_SPLIT, _SMOKE_OBJ_ID = "test", 1


def smoke_checkpoint(
    out_dir,
    *,
    object: str,
    num_images: int,
    width: int,
    height: int,
    seed: int,
    stage1: Mapping,
    confidence_channels: Sequence[int],
) -> tuple[Path, Path]:
    """A tiny translation sequence and a random-weight HVNet checkpoint of its object in ``out_dir``.

    object: ``docking_ring`` | ``shore_plug`` | a PLY path; num_images positions of
    ``width`` × ``height`` px.  seed: the rendering's and the weights' seed.  stage1:
    :class:`hvnet.models.HVNet`'s ``stage1`` options; confidence_channels: its confidence
    net's.  Returns ``(checkpoint path, dataset root)`` (``smoke_ckpt.pt``, ``smoke_data/``).
    """
    out_dir = Path(out_dir)
    root = make_smoke_dataset(
        out_dir / "smoke_data",
        object,
        num_images=num_images,
        width=width,
        height=height,
        seed=seed,
        sequence=True,
        split=_SMOKE_SPLIT,
    )
    reader = bop_source(root, _SMOKE_SPLIT, _SMOKE_OBJ_ID)
    obj = dataclasses.replace(object_info(reader, _SMOKE_OBJ_ID), name=str(object), symmetric=False)
    torch.manual_seed(int(seed))
    model = HVNet(
        num_keypoints=obj.num_keypoints,
        keypoints_3d=obj.keypoints_3d,
        stage1=dict(stage1),
        confidence={"channels": list(confidence_channels)},
    )
    ckpt = save_checkpoint(
        out_dir / "smoke_ckpt.pt",
        model,
        obj=obj,
        input_size=(height, width),
        camera_K=source_camera(reader),
        config={"smoke": True},
    )
    return ckpt, root


def _out_dir(c: dict) -> Path:
    out = c["out_dir"]
    if not out:
        from hydra.core.hydra_config import HydraConfig

        out = HydraConfig.get().runtime.output_dir
    return Path(out)


def _smoke_run(c: dict, out_dir: Path) -> tuple[str, dict]:
    """``debug=smoke``: ``(checkpoint, data spec)`` of a self-made tiny run."""
    sm = c["smoke"]
    ckpt, root = smoke_checkpoint(
        out_dir,
        object=sm["object"],
        num_images=sm["num_images"],
        width=sm["width"],
        height=sm["height"],
        seed=c["seed"],
        stage1=c["model"]["stage1"],
        confidence_channels=sm["confidence_channels"],
    )
    return str(ckpt), dict(c["data"]) | {"root": str(root), "split": _SMOKE_SPLIT, "obj_id": _SMOKE_OBJ_ID}


def _source_spec(data: dict) -> dict:
    """The data spec of the sample source: ``data.type`` (bop | linemod), when given, names it instead of
    the data group's ``_target_``."""
    spec = {k: v for k, v in data.items() if k != "max_images"}
    if spec.get("type") is not None:
        spec.pop("_target_", None)
    else:
        spec.pop("type", None)
    return spec


#: The most the object diameter a model describes may differ from the dataset's (a fraction of the
#: dataset's) and still be the same object: the BOP datasets' ``models/`` and ``models_eval/`` meshes
#: of one object agree far closer than this, another object differs by far more.
OBJECT_DIAMETER_TOLERANCE = 0.01


def _object_mismatch(
    described: ObjectInfo, mm: MetricModel, obj_id: int, described_by: str, allow: bool
) -> dict | None:
    """None when the model's object is the dataset's (same diameter within
    :data:`OBJECT_DIAMETER_TOLERANCE`); else ``ValueError`` naming both diameters, unless ``allow``
    (``allow_object_mismatch=true``): then the mismatch as metrics.json and eval_info.json record it."""
    model_d, data_d = float(described.diameter_mm), float(mm.dataset_diameter_mm)
    if abs(model_d - data_d) <= OBJECT_DIAMETER_TOLERANCE * data_d:
        return None
    if not allow:
        raise ValueError(
            f"data: {described_by} describes object {described.obj_id} ({described.name!r}) {model_d:.1f} mm across, "
            f"the dataset's object {obj_id} is {data_d:.1f} mm across: another object, whose keypoints and metrics "
            "would not fit; evaluate on that object's data (data.root, data.obj_id), or pass "
            "allow_object_mismatch=true to evaluate anyway (recorded in metrics.json and eval_info.json)"
        )
    log.warning(
        "eval: allow_object_mismatch=true: %s describes an object %.1f mm across, the dataset's object %d is "
        "%.1f mm across (recorded in metrics.json)",
        described_by,
        model_d,
        obj_id,
        data_d,
    )
    return {
        "allowed_by": "allow_object_mismatch=true",
        "described_by": described_by,
        "model_object": {"obj_id": described.obj_id, "name": described.name, "diameter_mm": model_d},
        "dataset_object": {"obj_id": int(obj_id), "diameter_mm": data_d},
    }


def _eval_object(
    source,
    obj_id: int,
    described: ObjectInfo | None,
    max_points: int | None,
    diameters: str,
    *,
    described_by: str = "the checkpoint",
    allow_mismatch: bool = False,
) -> tuple[ObjectInfo, MetricModel, dict | None]:
    """The evaluated object, where its metric points and diameter come from
    (:func:`hvnet.eval.metric_objects.metric_object`: ``models_eval/`` when the BOP dataset has it;
    ``eval.diameters``) and the object mismatch allowed (None: none); name and keypoints from the
    checkpoint (or exported file) when there is one, which must describe the dataset's object
    (:func:`_object_mismatch`)."""
    info, mm = metric_object(
        source,
        obj_id,
        keypoints_3d=None if described is None else described.keypoints_3d,
        diameters=diameters,
        max_points=max_points,
    )
    if described is None:
        return info, mm, None
    mismatch = _object_mismatch(described, mm, obj_id, described_by, allow_mismatch)
    return dataclasses.replace(info, name=described.name), mm, mismatch


def _described_by(c: dict, ckpt) -> str:
    """Which file describes the evaluated object (the methods' primary checkpoint, else the first export)."""
    if ckpt:
        return f"the checkpoint {ckpt}"
    if c["pvnet_ckpt"]:
        return f"the checkpoint {c['pvnet_ckpt']}"
    onnx = [c["onnx"]] if isinstance(c["onnx"], str) else list(c["onnx"] or ())
    return f"the exported file {onnx[0]}" if onnx else "the model"


def _spread_indices(n: int, max_images: int | None) -> list[int] | None:
    """At most ``max_images`` evenly spaced sample indices of ``n`` (None: all)."""
    if max_images is None or n <= int(max_images):
        return None
    return np.unique(np.linspace(0, n - 1, int(max_images)).round().astype(int)).tolist()


def _data_with_object(data: dict, methods: EvalMethods) -> dict:
    """``data`` with ``obj_id`` filled in when the config leaves it null: the checkpoint's object, else
    LINEMOD's id of ``data.obj_name`` (a LINEMOD-layout folder, as ``configs/data/linemod.yaml`` says)."""
    if data["obj_id"] is not None:
        return data
    if methods.obj is None and data.get("obj_name") in LINEMOD_OBJ_IDS:
        return data | {"obj_id": LINEMOD_OBJ_IDS[data["obj_name"]]}
    if methods.obj is None:
        raise ValueError("data.obj_id: required when no checkpoint names the object")
    return data | {"obj_id": methods.obj.obj_id}


def run_eval(cfg) -> dict:
    """`hvnet eval` (Hydra, ``configs/eval.yaml``): evaluate, write the reports, print metrics.md.

    Returns ``{"metrics": metrics.json's dict, "paths": {name: Path}, "out_dir": Path, "result": EvalResult}``.
    """
    c = to_plain(cfg)
    allow_mismatch = c["allow_object_mismatch"]
    if not isinstance(allow_mismatch, bool):
        raise ValueError(f"allow_object_mismatch: expected true or false, got {allow_mismatch!r}")
    out_dir = _out_dir(c)
    out_dir.mkdir(parents=True, exist_ok=True)
    if c["threads"]:
        torch.set_num_threads(int(c["threads"]))
    ckpt, data, oracle = c["ckpt"], dict(c["data"]), bool(c["oracle"])
    if c["smoke"] and not ckpt and not c["pvnet_ckpt"]:
        ckpt, data = _smoke_run(c, out_dir)
        oracle = True
    roll_passes = check_roll_passes(c.get("roll_passes", ROLL_PASSES), "roll_passes")
    recentre_passes = check_recentre_passes(c.get("recentre_passes", RECENTRE_PASSES), "recentre_passes")
    pnp = None if c["pnp"] is None else [c["pnp"]] if isinstance(c["pnp"], str) else list(c["pnp"])
    if pnp is not None and not pnp:
        raise ValueError(f"pnp: expected at least one of {sorted(PNP_VARIANTS)} (or null: the methods' own first)")
    methods = load_eval_models(
        ckpt,
        c["pvnet_ckpt"],
        oracle,
        c["onnx"] or (),
        int(c["threads"]) if c["threads"] else None,
        roll_passes,
        pnp=None if pnp is None else str(pnp[0]),
    )
    if pnp is None:  # the variant the methods recommend (their recipe's) first, then the usual columns
        pnp = [methods.pnp, *(v for v in DEFAULT_PNP if v != methods.pnp)]
    data = _data_with_object(data, methods)
    source = source_from_spec(_source_spec(data))
    if len(source) == 0:
        raise ValueError(f"data: no samples of object {data['obj_id']} in {data['root']} split {data['split']}")
    obj_id = int(data["obj_id"])
    obj, metric_model, mismatch = _eval_object(
        source,
        obj_id,
        methods.obj,
        c["model_points_max"],
        str(c["eval"]["diameters"]),
        described_by=_described_by(c, ckpt),
        allow_mismatch=allow_mismatch,
    )
    input_size = c["input_size"]
    zoom = methods.zoom
    if zoom is not None and not bool(c.get("roll_pass", True)):  # the one-pass ablation of roll normalisation
        zoom = {k: v for k, v in zoom.items() if k != "roll_axis"}
    elif zoom is not None and zoom.get("roll_axis") is not None:
        zoom = dict(zoom, roll_passes=roll_passes)
    result = evaluate_models(
        methods.models,
        source,
        objects={obj_id: obj},
        pnp=tuple(pnp),
        device=resolve_device(str(c["device"])),
        batch_size=int(c["batch_size"]),
        progress=bool(c["progress"]),
        input_size=None if input_size is None else tuple(input_size),
        indices=_spread_indices(len(source), data["max_images"]),
        num_examples=int(c["num_overlays"]),
        normalize=methods.normalize,
        zoom=zoom,
        crop=str(c["crop"]),
        localizer=methods.localizer,
        track=bool(c["track"]),
        track_min_iou=float(c["track_min_iou"]),
        track_relocalize_every=int(c["track_relocalize_every"]),
        recentre_passes=recentre_passes,
        # the torch methods track and fit the mask with the points their export writes (the dataset's mesh), not
        # with the metrics' model points (models_eval/ on a BOP dataset: another sampling)
        track_points=None if zoom is None else {obj_id: mesh_track_points(source, obj_id)},
    )
    result.info.update(
        ckpt=None if ckpt is None else str(ckpt),
        pvnet_ckpt=c["pvnet_ckpt"],
        onnx=[str(x) for x in c["onnx"] or ()],
        obj_id=obj_id,
        data=data,
        metric_model={obj_id: metric_model.to_dict()},
        allow_object_mismatch=allow_mismatch,
        object_mismatch=mismatch,
    )
    paths = write_reports(result, out_dir)
    print(metrics_markdown(result))
    print(f"hvnet eval: reports in {out_dir}")
    return {"metrics": metrics_json(result), "paths": paths, "out_dir": out_dir, "result": result}
