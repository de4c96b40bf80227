"""The evaluation loop of ``hvnet eval``: every method on every sample, every PnP variant.

:func:`evaluate_models` runs every model of a mapping (e.g. ``{"hvnet": HVNet,
"pvnet": PVNet}``; ``"oracle"`` = the ground-truth 2D keypoints) on every sample
of a :class:`~hvnet.data.records.SampleSource` and solves each image's pose with
every PnP variant of :data:`hvnet.pose.PNP_VARIANTS`.  Conventions:
docs/ARCHITECTURE.md §1 (mm, ``X_cam = R_m2c X_model + t_m2c``, OpenCV camera,
pixels (x, y)).

Per instance and method (one :class:`~hvnet.eval.records.PoseRecord` per PnP variant)
--------------------------------------------------------------------------------------
* the network on the whole image (``input_size=None``) or on a crop of
  ``input_size`` centred on the object's visible mask (ground-truth
  localisation, as training validation crops; ``K`` shifted accordingly, the
  pose unchanged); each method gets the input kind it declares
  (:mod:`hvnet.eval.inputs`: normalised floats, or the uint8 bytes for an exported file);
* keypoints → pose through the one policy of the torch and the onboard side,
  :func:`hvnet.pose.keypoints_to_pose` with the variant's :class:`~hvnet.pose.PnPSpec`:
  ``no_object`` when the model's mask (where it gives one) has fewer than
  :data:`hvnet.pose.MIN_MASK_PIXELS` object pixels (:func:`hvnet.pose.count_mask_pixels`
  at the model's voting ``mask_threshold``, as the onboard runtime counts), then
  the keypoints whose ``valid`` flag is set (fewer than 4: status
  ``too_few_keypoints``); ``"weighted"`` uses the voting covariances (Mahalanobis
  reprojection error, PVNet §3.2) with eigenvalues floored at
  :data:`hvnet.pose.COVARIANCE_FLOOR_PX2`; a solver error or failure is ``pnp_failed``
  with the reason in the record's ``message``;
* errors against the ground truth: ADD(-S) in mm (ADD-S for symmetric objects),
  2D projection error in px, rotation error in degrees, translation error in mm,
  the mean keypoint pixel error (all K keypoints, against the projected
  ground-truth keypoints of the *model's* ``keypoints_3d``), and the timings of
  the network, the voting and the PnP.  A failed PnP has status ≠ ``"ok"`` and
  infinite errors.

Images or objects that cannot be evaluated (a reader error, an object missing
from ``objects``, keypoints behind the camera, …) are counted and listed in
:attr:`EvalResult.skipped`, never fatal.  The summary is :func:`hvnet.eval.summary.summarize`'s,
the HVNet paper's sequence tables :func:`hvnet.eval.sequence.sequence_tables`'.

Timings: the network time runs from the call to the end of the model's last
direct child module (forward hooks: stage 1, and HVNet's confidence net); the
rest of ``forward`` is the voting.  On CUDA each mark synchronises the device.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from hvnet.data.augment import augment_sample
from hvnet.eval.inputs import input_kind, method_input
from hvnet.eval.metrics import ModelPointIndex, add, proj2d, rotation_error_deg, translation_error
from hvnet.eval.records import ORACLE, EvalResult, PoseRecord
from hvnet.eval.sequence import find_sequence, sequence_tables
from hvnet.eval.summary import summarize
from hvnet.geometry import project
from hvnet.pose import (
    MIN_MASK_PIXELS,
    PNP_VARIANTS,
    ObjectInfo,
    count_mask_pixels,
    keypoints_to_pose,
    mask_threshold,
    pnp_spec,
)

__all__ = ["DEFAULT_PNP", "evaluate_models"]

log = logging.getLogger(__name__)

#: The PnP variants of :func:`evaluate_models` when none are given (configs/eval.yaml ``pnp``).
DEFAULT_PNP = ("epnp", "epnp_refine", "weighted")


# ----------------------------------------------------------------------------- arguments


@dataclass(frozen=True)
class _Object:
    """One evaluated object and its ADD-S index (symmetric objects only)."""

    info: ObjectInfo
    index: ModelPointIndex | None


def _check_objects(objects) -> dict[int, _Object]:
    if not isinstance(objects, Mapping) or not objects:
        raise ValueError("objects: expected a non-empty mapping obj_id -> hvnet.pose.ObjectInfo")
    out = {}
    for oid, o in objects.items():
        if not isinstance(o, ObjectInfo):
            raise ValueError(
                f"objects[{oid}]: expected an hvnet.pose.ObjectInfo (obj_id, name, diameter_mm, "
                f"symmetric, keypoints_3d, model_points), got {type(o).__name__}"
            )
        if o.model_points is None:
            raise ValueError(
                f"objects[{oid}].model_points: required (N, 3) mm for ADD(-S); ObjectInfo.with_model_points adds them"
            )
        if o.obj_id != int(oid):
            raise ValueError(f"objects[{oid}].obj_id: is {o.obj_id}, expected the key {oid}")
        out[int(oid)] = _Object(o, ModelPointIndex(o.model_points) if o.symmetric else None)
    return out


def _check_pnp(pnp) -> list[str]:
    names = [pnp] if isinstance(pnp, str) else list(pnp)
    if not names:
        raise ValueError(f"pnp: expected at least one of {sorted(PNP_VARIANTS)}")
    bad = [p for p in names if p not in PNP_VARIANTS]
    if bad:
        raise ValueError(f"pnp: unknown variant(s) {bad}; choose from {sorted(PNP_VARIANTS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"pnp: repeated variant in {names}")
    return names


def _check_models(models) -> None:
    if not isinstance(models, Mapping) or not models:
        raise ValueError("models: expected a non-empty mapping name -> model (or 'oracle')")
    for name, m in models.items():
        if not (isinstance(m, torch.nn.Module) or (isinstance(m, str) and m == ORACLE)):
            raise ValueError(f"models[{name!r}]: expected a torch.nn.Module or {ORACLE!r}, got {type(m).__name__}")
        if isinstance(m, torch.nn.Module):
            input_kind(m)


def _check_input_size(input_size) -> tuple[int, int] | None:
    if input_size is None:
        return None
    size = (int(input_size[0]), int(input_size[1]))
    if min(size) <= 0:
        raise ValueError(f"input_size: expected positive (H, W), got {size}")
    return size


def _check_indices(indices, n_total: int) -> list[int]:
    idx = list(range(n_total)) if indices is None else [int(i) for i in indices]
    bad = [i for i in idx if not 0 <= i < n_total]
    if bad:
        raise ValueError(f"indices: {bad[:5]} out of range for a source of {n_total} samples")
    return idx


def _example_indices(idx: list[int], num_examples: int) -> set[int]:
    """The sample indices kept for overlays: ``num_examples`` evenly spread."""
    if num_examples <= 0 or not idx:
        return set()
    return {idx[k] for k in np.unique(np.linspace(0, len(idx) - 1, num_examples).round().astype(int)).tolist()}


# ----------------------------------------------------------------------------- network


def _now(sync_cuda: bool) -> float:
    if sync_cuda:
        torch.cuda.synchronize()
    return time.perf_counter()


def _timed_forward(model, x, sync_cuda: bool):
    """``model(x, vote=True)`` → (outputs, network seconds, voting seconds) for the batch."""
    marks: list[float] = []
    hooks = [m.register_forward_hook(lambda *_: marks.append(_now(sync_cuda))) for m in model.children()]
    try:
        t0 = _now(sync_cuda)
        with torch.inference_mode():
            out = model(x, vote=True)
        t1 = _now(sync_cuda)
    finally:
        for h in hooks:
            h.remove()
    t_net = (max(marks) - t0) if marks else (t1 - t0)
    return out, t_net, max(0.0, t1 - t0 - t_net)


def _sample_ids(sample, index: int) -> tuple[int, int, int]:
    meta = getattr(sample, "meta", None) or {}
    return int(meta.get("scene_id", 0)), int(meta.get("im_id", index)), int(meta.get("gt_index", 0))


def _pose_errors(obj: _Object, R, t, R_gt, t_gt, K) -> dict:
    if R is None:
        return {"add_s_err_mm": math.inf, "proj2d_err_px": math.inf, "rot_err_deg": math.inf, "trans_err_mm": math.inf}
    pts = obj.info.model_points
    e = obj.index.adds(R, t, R_gt, t_gt) if obj.index is not None else add(R, t, R_gt, t_gt, pts)
    return {
        "add_s_err_mm": float(e),
        "proj2d_err_px": proj2d(R, t, R_gt, t_gt, pts, K),
        "rot_err_deg": rotation_error_deg(R, R_gt),
        "trans_err_mm": translation_error(t, t_gt),
    }


def _describe_source(source) -> dict:
    """The dataset facts of eval_info.json: type, root, name (a BOP folder's name; ``lm`` for the
    LINEMOD layout, its object in ``obj_name``), split, sample count."""
    root = getattr(source, "root", None)
    d = {
        "type": type(source).__name__,
        "root": None if root is None else str(root),
        "name": None if root is None else Path(str(root)).resolve().name,
        "split": getattr(source, "split", None),
        "num_samples": len(source),
    }
    if getattr(source, "obj_name", None):
        d["name"], d["obj_name"] = "lm", str(source.obj_name)
    return d


# ----------------------------------------------------------------------------- one run


@dataclass
class _Keypoints:
    """One method's keypoints of one instance (the oracle's: the ground truth's)."""

    kp2d: np.ndarray  # (K, 2) px
    cov: np.ndarray  # (K, 2, 2) px²
    conf: np.ndarray  # (K,)
    valid: np.ndarray  # (K,) bool
    t_net: float
    t_vote: float
    mask_pixels: int | None = None  # the model's object pixels (None: it gives no mask)


class _Run:
    """The state of one :func:`evaluate_models` call: its arguments, records, skips and examples."""

    def __init__(self, models, objs, variants, device, normalize, examples_at, progress, total):
        self.models, self.objs, self.variants = models, objs, variants
        self.device, self.sync = device, device.type == "cuda"
        self.normalize, self.examples_at = normalize, examples_at
        self.nets = {n: m for n, m in models.items() if not isinstance(m, str)}
        self.records: list[PoseRecord] = []
        self.skipped: list[dict] = []
        self.examples: list[dict] = []
        self._kp3d: dict[tuple[str, int], np.ndarray] = {}
        self.bar = tqdm(total=total, desc="hvnet eval", unit="img", disable=not progress)

    def skip(self, i, where, reason, method=None) -> None:
        self.skipped.append({"index": int(i), "source": where, "method": method, "reason": reason})
        log.warning("eval: skipping sample %d (%s)%s: %s", i, where, f" for {method}" if method else "", reason)

    def keypoints_3d(self, name: str, obj_id: int) -> np.ndarray:
        """A method's 3D keypoints: its own ``keypoints_3d`` buffer, else the object's."""
        key = (name, obj_id)
        if key not in self._kp3d:
            buf = getattr(self.nets.get(name), "keypoints_3d", None)
            self._kp3d[key] = (
                buf.detach().cpu().double().numpy() if buf is not None else self.objs[obj_id].info.keypoints_3d
            )
        return self._kp3d[key]

    # -- networks
    def forward_all(self, batch) -> dict:
        """``{method: (numpy outputs, network s, voting s) per image | None (oracle)}``; a failed method is absent."""
        inputs: dict[str, torch.Tensor] = {}
        outs = {}
        for name, m in self.models.items():
            if isinstance(m, str):
                outs[name] = None
                continue
            kind = input_kind(m)
            if kind not in inputs:
                inputs[kind] = method_input([s.rgb for _, s in batch], kind, self.normalize, self.device)
            try:
                out, t_net, t_vote = _timed_forward(m, inputs[kind], self.sync)
            except (RuntimeError, ValueError) as exc:
                for i, s in batch:
                    self.skip(i, s.source, f"forward failed: {type(exc).__name__}: {exc}", name)
                continue
            arrays = {k: out[k].detach().float().cpu().numpy() for k in ("keypoints", "covariance", "confidence")}
            arrays["valid"] = out["valid"].detach().cpu().numpy().astype(bool)
            if "mask" in out:
                thr = mask_threshold(getattr(m, "voting", None))
                masks = out["mask"].detach().float().cpu().numpy()
                arrays["mask_pixels"] = [count_mask_pixels(mk, thr) for mk in masks]
            outs[name] = (arrays, t_net / len(batch), t_vote / len(batch))
        return outs

    def method_keypoints(self, out, b: int, s, kp3d: np.ndarray, kp_gt: np.ndarray) -> _Keypoints:
        if out is None:  # the oracle
            return _Keypoints(
                kp_gt,
                np.broadcast_to(np.eye(2), (len(kp3d), 2, 2)).copy(),
                np.ones(len(kp3d)),
                (kp3d @ s.R_m2c.T + s.t_m2c)[:, 2] > 0,
                0.0,
                0.0,
            )
        o, t_net, t_vote = out
        mask_px = o["mask_pixels"][b] if "mask_pixels" in o else None
        return _Keypoints(
            o["keypoints"][b], o["covariance"][b], o["confidence"][b], o["valid"][b], t_net, t_vote, mask_px
        )

    # -- one instance
    def instance(self, i: int, b: int, s, outs: dict) -> None:
        """The records of sample ``s`` (batch position ``b``) for every method that ran."""
        scene_id, im_id, gt_index = _sample_ids(s, i)
        obj = self.objs[s.obj_id]
        example = (
            {
                "index": i,
                "rgb": s.rgb,
                "K": s.K,
                "R_gt": s.R_m2c,
                "t_gt": s.t_m2c,
                "obj_id": s.obj_id,
                "scene_id": scene_id,
                "im_id": im_id,
                "model_points": obj.info.model_points,
                "methods": {},
            }
            if i in self.examples_at
            else None
        )
        for name in self.models:
            if name not in outs:
                continue
            kp3d = self.keypoints_3d(name, s.obj_id)
            kp_gt = project(kp3d, s.K, s.R_m2c, s.t_m2c)
            k = self.method_keypoints(outs[name], b, s, kp3d, kp_gt)
            if k.kp2d.shape != kp_gt.shape:
                self.skip(
                    i, s.source, f"the model gives {k.kp2d.shape[0]} keypoints, keypoints_3d has {len(kp3d)}", name
                )
                continue
            if example is not None:
                example["methods"][name] = {"keypoints": k.kp2d, "keypoints_3d": kp3d, "valid": k.valid}
            ids = {
                "index": i,
                "scene_id": scene_id,
                "im_id": im_id,
                "gt_index": gt_index,
                "obj_id": s.obj_id,
                "method": name,
            }
            self.variant_records(ids, obj, s, kp3d, kp_gt, k, example)
        if example is not None:
            self.examples.append(example)

    def variant_records(self, ids: dict, obj: _Object, s, kp3d, kp_gt, k: _Keypoints, example) -> None:
        """One :class:`PoseRecord` per PnP variant, through :func:`hvnet.pose.keypoints_to_pose`."""
        kp_err = float(np.linalg.norm(k.kp2d - kp_gt, axis=1).mean())
        score = float(k.conf[k.valid].mean()) if k.valid.any() else 0.0
        for variant in self.variants:
            est = keypoints_to_pose(
                k.kp2d,
                kp3d,
                s.K,
                valid=k.valid,
                covariance=k.cov,
                spec=pnp_spec(variant),
                mask_pixels=k.mask_pixels,
                min_mask_pixels=MIN_MASK_PIXELS,
            )
            err = _pose_errors(obj, est.R, est.t, s.R_m2c, s.t_m2c, s.K)
            self.records.append(
                PoseRecord(
                    **ids,
                    pnp=variant,
                    status=est.status,
                    message=est.message,
                    R=est.R,
                    t=est.t,
                    kp_err_px=kp_err,
                    kp_valid=int(k.valid.sum()),
                    reproj_err_px=est.reprojection_error,
                    score=score,
                    time_network_s=k.t_net,
                    time_voting_s=k.t_vote,
                    time_pnp_s=est.time_pnp_s,
                    **err,
                )
            )
            if example is not None and variant == self.variants[0]:
                example["methods"][ids["method"]].update(R=est.R, t=est.t, status=est.status)

    def run_batch(self, batch) -> None:
        """batch: list of (index, sample); all images of one size."""
        outs = self.forward_all(batch)
        for b, (i, s) in enumerate(batch):
            self.instance(i, b, s, outs)
            self.bar.update()


def _samples(run: _Run, source, idx: list[int], input_size) -> Iterator[tuple[int, object]]:
    """The evaluable samples, cropped to ``input_size``; the others are skipped (listed, not fatal)."""
    for i in idx:
        try:
            s = source.get_sample(i)
        except Exception as exc:  # a reader's message names the file
            run.skip(i, f"sample {i}", f"get_sample failed: {type(exc).__name__}: {exc}")
            run.bar.update()
            continue
        reason = None
        if s.obj_id not in run.objs:
            reason = f"object {s.obj_id} is not in objects (have {sorted(run.objs)})"
        elif s.t_m2c[2] <= 0:
            reason = f"object origin behind the camera (t_m2c z = {s.t_m2c[2]} mm)"
        elif input_size is not None:
            try:
                s, _ = augment_sample(s, np.random.default_rng(0), None, input_size, train=False)
            except ValueError as exc:
                reason = f"crop failed: {exc}"
        if reason is not None:
            run.skip(i, s.source, reason)
            run.bar.update()
            continue
        yield i, s


def _batches(samples: Iterable, batch_size: int) -> Iterator[list]:
    """Consecutive samples, at most ``batch_size`` of one image size per batch."""
    batch: list = []
    for i, s in samples:
        if batch and (len(batch) >= batch_size or batch[0][1].rgb.shape != s.rgb.shape):
            yield batch
            batch = []
        batch.append((i, s))
    if batch:
        yield batch


# ----------------------------------------------------------------------------- entry


def evaluate_models(
    models: Mapping,
    source,
    *,
    objects: Mapping[int, ObjectInfo],
    pnp: Sequence[str] | str = DEFAULT_PNP,
    device="cpu",
    batch_size: int = 1,
    progress: bool = True,
    input_size=None,
    indices: Iterable[int] | None = None,
    num_examples: int = 6,
    normalize: Mapping | None = None,
) -> EvalResult:
    """Evaluate every model of ``models`` on ``source`` with every PnP variant (module docstring).

    models: ``{name: nn.Module}`` whose ``forward(image, vote=True)`` returns
        ``keypoints (B, K, 2)``, ``covariance (B, K, 2, 2)``, ``confidence (B, K)``,
        ``valid (B, K)`` (HVNet, PVNet; ``image`` of the module's ``input_kind``,
        :mod:`hvnet.eval.inputs`); a value equal to :data:`ORACLE` (``"oracle"``) is the
        ground-truth keypoints.  Models are moved to ``device`` and put in eval mode
        (their train/eval mode is restored).
    source: a SampleSource (``len``, ``get_sample(i)``).
    objects: ``{obj_id: ObjectInfo}`` carrying ``model_points`` (N, 3) mm.  A model's
        keypoints are its own ``keypoints_3d`` buffer, else the object's (the oracle's).
    pnp: variant names of :data:`hvnet.pose.PNP_VARIANTS`; the first is the default.
    batch_size: images per forward pass (consecutive images of one size).
    input_size: None (whole images) or (H, W): crops centred on the object.
    indices: the samples to evaluate (None: all).  num_examples: instances kept
        for overlay images (evenly spread).  normalize: ``{"mean", "std"}`` of the
        normalised input (None: ImageNet's).
    """
    objs = _check_objects(objects)
    variants = _check_pnp(pnp)
    _check_models(models)
    if int(batch_size) < 1:
        raise ValueError(f"batch_size: must be ≥ 1, got {batch_size}")
    input_size = _check_input_size(input_size)
    device = torch.device(device)
    idx = _check_indices(indices, len(source))
    run = _Run(models, objs, variants, device, normalize, _example_indices(idx, num_examples), progress, len(idx))
    modes = {n: m.training for n, m in run.nets.items()}
    for m in run.nets.values():
        m.to(device).eval()
    try:
        for batch in _batches(_samples(run, source, idx, input_size), int(batch_size)):
            run.run_batch(batch)
    finally:
        run.bar.close()
        for n, m in run.nets.items():
            m.train(modes[n])
    return _result(run, source, idx, input_size, int(batch_size))


def _result(run: _Run, source, idx: list[int], input_size, batch_size: int) -> EvalResult:
    """The :class:`EvalResult` of a finished run: summary, run facts and the sequence tables."""
    names = list(run.models)
    objects = {oid: o.info for oid, o in run.objs.items()}
    info = {
        "num_samples": len(idx),
        "num_skipped": len({d["index"] for d in run.skipped}),
        "device": str(run.device),
        "input_size": None if input_size is None else list(input_size),
        "batch_size": batch_size,
        "dataset": _describe_source(source),
    }
    result = EvalResult(
        records=run.records,
        methods=names,
        pnp=run.variants,
        objects=objects,
        skipped=run.skipped,
        summary=summarize(run.records, objects, names, run.variants),
        examples=run.examples,
        info=info,
    )
    seq = find_sequence(source, idx)
    if seq is not None:
        result.sequence = sequence_tables(result, seq)
    return result
