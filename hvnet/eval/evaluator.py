"""`hvnet eval`: HVNet (Hough voting) against the PVNet baseline (RANSAC voting), side by side.

:func:`evaluate_models` runs every model of a mapping (e.g. ``{"hvnet": HVNet,
"pvnet": PVNet}``; ``"oracle"`` = the ground-truth 2D keypoints) on every sample
of a :class:`~hvnet.data.records.SampleSource` and solves each image's pose with
every PnP variant of :data:`PNP_VARIANTS`; :func:`run_eval` is the Hydra entry
(``configs/eval.yaml``) and :func:`hvnet.eval.report.write_reports` writes the
run directory.  Conventions: DESIGN.md §1 (mm, ``X_cam = R_m2c X_model + t_m2c``,
OpenCV camera, pixels (x, y)).

Per instance and method (one :class:`PoseRecord` per PnP variant)
------------------------------------------------------------------
* the network on the whole image (``input_size=None``) or on a crop of
  ``input_size`` centred on the object's visible mask (ground-truth
  localisation, as training validation crops; ``K`` shifted accordingly, the
  pose unchanged);
* the keypoints whose ``valid`` flag is set → PnP (fewer than 4: status
  ``too_few_keypoints``); ``"weighted"`` uses the voting covariances
  (Mahalanobis reprojection error, PVNet §3.2) with eigenvalues floored at
  :data:`COVARIANCE_FLOOR_PX2` (a degenerate RANSAC spread of zero stays usable);
* errors against the ground truth: ADD(-S) in mm (ADD-S for symmetric objects),
  2D projection error in px, rotation error in degrees, translation error in mm,
  the mean keypoint pixel error (all K keypoints, against the projected
  ground-truth keypoints of the *model's* ``keypoints_3d``), and the timings of
  the network, the voting and the PnP.  A failed PnP has status ≠ ``"ok"`` and
  infinite errors.

Summary (:func:`summarize`): per method, PnP variant, object and overall —
ADD(-S) < 0.1 d recall, 2D projection < 5 px recall, 5°/5 cm recall (failures
count as misses), mean / median rotation, translation, ADD(-S) and keypoint
errors (over the successful estimates; ``None`` when there are none), runtime
per image (network, voting, PnP, total, fps).

Images or objects that cannot be evaluated (a reader error, an object missing
from ``objects``, keypoints behind the camera, …) are counted and listed in
:attr:`EvalResult.skipped`, never fatal.

Seed 001's sequence protocol (§4.2): when the samples come from one scene of a
``hvnet synth sequence=true`` dataset (``sequence.json`` beside its
``scene_gt.json``), :func:`sequence_tables` computes its Table 1 (Δmax / Δmean /
Δstd per axis in mm, δ for z in %) and Table 2 (pitch / yaw / roll change
errors, degrees) for every method and PnP variant; the paper's published values
are :data:`PAPER_TABLE1` / :data:`PAPER_TABLE2`.

Timings: the network time runs from the call to the end of the model's last
direct child module (forward hooks: stage 1, and HVNet's confidence net); the
rest of ``forward`` is the voting.  On CUDA each mark synchronises the device.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from hvnet.eval.metrics import (
    ModelPointIndex,
    add,
    add_recall,
    cm_degree_recall,
    euler_sequence_errors,
    proj2d,
    proj2d_recall,
    rotation_error_deg,
    translation_error,
    translation_sequence_errors,
)
from hvnet.geometry import project, solve_pnp
from hvnet.runtime.estimator import COVARIANCE_FLOOR_PX2, floor_covariance

__all__ = [
    "ORACLE",
    "PNP_VARIANTS",
    "COVARIANCE_FLOOR_PX2",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PoseRecord",
    "EvalResult",
    "evaluate_models",
    "summarize",
    "find_sequence",
    "sequence_tables",
    "load_eval_models",
    "make_smoke_dataset",
    "run_eval",
]

log = logging.getLogger(__name__)

#: The pseudo-method whose 2D keypoints are the ground truth's projection (PnP and metrics check).
ORACLE = "oracle"

#: PnP variant name → :func:`hvnet.geometry.solve_pnp` arguments (``weights="covariance"``: the voting's).
PNP_VARIANTS: dict[str, dict] = {
    "epnp": {"method": "epnp"},
    "epnp_refine": {"method": "epnp", "refine": True},
    "weighted": {"method": "epnp", "weights": "covariance"},
    "sqpnp": {"method": "sqpnp"},
    "ransac": {"method": "epnp", "ransac": True, "refine": True},
}

#: Seed 001 (Zhang, Xiao, Li, Information 2022, 13, 95), Table 1 "Position error data":
#: per method and axis (Δmax, Δmean, Δstd) in mm and (δmax, δmean, δstd) in % (None: the paper's '-').
PAPER_TABLE1 = {
    "pvnet": {"x": (16.7, 8.9, 4.9, None, None, None), "y": (35.7, 16.3, 10.1, None, None, None),
              "z": (15.1, 8.1, 3.8, 46.0, 5.3, 7.2)},
    "hvnet": {"x": (16.5, 8.7, 4.8, None, None, None), "y": (34.6, 16.2, 9.9, None, None, None),
              "z": (10.3, 6.9, 2.5, 18.0, 4.2, 2.7)},
}
#: Seed 001, Table 2 "Angle error data": per method and angle (Δmax, Δmean, Δstd) in degrees.
PAPER_TABLE2 = {
    "pvnet": {"pitch": (18.6, 6.6, 4.8), "yaw": (5.8, 2.4, 1.5), "roll": (17.9, 6.6, 4.7)},
    "hvnet": {"pitch": (3.4, 1.5, 0.8), "yaw": (5.2, 2.2, 1.6), "roll": (3.4, 1.3, 0.9)},
}

#: 5°, 5 cm.
_CM_DEG = (5.0, 50.0)


# ----------------------------------------------------------------------------- records


@dataclass
class PoseRecord:
    """One (instance, method, PnP variant).

    R, t: the estimated ``R_m2c`` (3, 3) / ``t_m2c`` (3,) mm, None when PnP failed.
    add_s_err_mm: ADD-S for symmetric objects, ADD otherwise (inf on failure);
    proj2d_err_px, rot_err_deg, trans_err_mm likewise.  kp_err_px: mean over the
    K keypoints of the pixel distance to the projected ground truth (the same for
    every variant).  kp_valid: keypoints the voting marked valid.  score: mean
    confidence of the valid keypoints.  time_*_s: seconds per image.
    """

    index: int
    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    method: str
    pnp: str
    status: str
    R: np.ndarray | None
    t: np.ndarray | None
    add_s_err_mm: float
    proj2d_err_px: float
    rot_err_deg: float
    trans_err_mm: float
    kp_err_px: float
    kp_valid: int
    reproj_err_px: float
    score: float
    time_network_s: float
    time_voting_s: float
    time_pnp_s: float

    @property
    def success(self) -> bool:
        return self.status == "ok"

    @property
    def time_total_s(self) -> float:
        return self.time_network_s + self.time_voting_s + self.time_pnp_s


@dataclass
class EvalResult:
    """What :func:`evaluate_models` returns.

    records: one :class:`PoseRecord` per (instance, method, variant).  methods,
    pnp: their names in order (``pnp[0]`` is the default variant, reported at the
    top level of metrics.json).  objects: ``{obj_id: {"name", "diameter_mm",
    "symmetric"}}``.  skipped: ``[{"index", "source", "method", "reason"}]``.
    summary: :func:`summarize`'s output.  sequence: :func:`sequence_tables`'s or
    None.  examples: material for overlay images (image, K, ground truth and
    each method's keypoints and pose).  info: dataset and run facts.
    """

    records: list[PoseRecord]
    methods: list[str]
    pnp: list[str]
    objects: dict[int, dict]
    skipped: list[dict]
    summary: dict
    sequence: dict | None = None
    examples: list[dict] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def default_pnp(self) -> str:
        return self.pnp[0]

    def metrics(self, method: str, pnp: str | None = None, obj_id: int | None = None) -> dict:
        """The summary numbers of one method (default variant, all objects unless ``obj_id``)."""
        if method not in self.summary:
            raise KeyError(f"method: {method!r} not evaluated (have {self.methods})")
        by_variant = self.summary[method][pnp or self.default_pnp]
        return by_variant["overall"] if obj_id is None else by_variant["per_object"][int(obj_id)]


# ----------------------------------------------------------------------------- helpers


def _now(sync_cuda: bool) -> float:
    if sync_cuda:
        import torch

        torch.cuda.synchronize()
    return time.perf_counter()


def _timed_forward(model, x, sync_cuda: bool):
    """``model(x, vote=True)`` → (outputs, network seconds, voting seconds) for the batch."""
    import torch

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


def _image_tensor(rgb: np.ndarray, normalize: Mapping | None):
    import torch

    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).to(torch.float32).div_(255.0)
    if normalize is None:
        from hvnet.data.dataset import IMAGENET_MEAN as mean, IMAGENET_STD as std
    else:
        mean, std = normalize["mean"], normalize["std"]
    return (x - torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)) / torch.tensor(std, dtype=torch.float32).view(3, 1, 1)


def _check_objects(objects: Mapping) -> dict[int, dict]:
    if not isinstance(objects, Mapping) or not objects:
        raise ValueError("objects: expected a non-empty mapping obj_id -> {diameter_mm, symmetric, model_points, name}")
    out = {}
    for oid, o in objects.items():
        for key in ("diameter_mm", "model_points"):
            if key not in o:
                raise ValueError(f"objects[{oid}]: missing {key!r} (got {sorted(o)})")
        d = float(o["diameter_mm"])
        if not (math.isfinite(d) and d > 0):
            raise ValueError(f"objects[{oid}].diameter_mm: expected a positive number, got {o['diameter_mm']!r}")
        pts = np.asarray(o["model_points"], dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ValueError(f"objects[{oid}].model_points: expected finite (N, 3) mm, got shape {pts.shape}")
        sym = bool(o.get("symmetric", False))
        out[int(oid)] = {
            "name": str(o.get("name", f"obj_{int(oid):06d}")), "diameter_mm": d, "symmetric": sym,
            "points": pts, "index": ModelPointIndex(pts) if sym else None,
            "keypoints_3d": None if o.get("keypoints_3d") is None else np.asarray(o["keypoints_3d"], np.float64),
        }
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


def _sample_ids(sample, index: int) -> tuple[int, int, int]:
    meta = getattr(sample, "meta", None) or {}
    return int(meta.get("scene_id", 0)), int(meta.get("im_id", index)), int(meta.get("gt_index", 0))


def _solve(variant: str, kp3d, kp2d, cov, K):
    """One PnP variant on the valid keypoints → (status, R, t, reprojection error, seconds)."""
    args = dict(PNP_VARIANTS[variant])
    if args.get("weights") == "covariance":
        args["weights"] = floor_covariance(cov)  # the runtime's floor: eval and onboard weight PnP alike
    t0 = time.perf_counter()
    try:
        res = solve_pnp(kp3d, kp2d, K, **args)
    except ValueError as exc:
        return f"pnp_error: {exc}", None, None, math.inf, time.perf_counter() - t0
    dt = time.perf_counter() - t0
    if not res.success:
        return res.status, None, None, math.inf, dt
    return "ok", res.R, res.t, float(res.reprojection_error), dt


def _pose_errors(obj: dict, R, t, R_gt, t_gt, K) -> dict:
    if R is None:
        return {"add_s_err_mm": math.inf, "proj2d_err_px": math.inf, "rot_err_deg": math.inf, "trans_err_mm": math.inf}
    e = obj["index"].adds(R, t, R_gt, t_gt) if obj["symmetric"] else add(R, t, R_gt, t_gt, obj["points"])
    return {"add_s_err_mm": float(e), "proj2d_err_px": proj2d(R, t, R_gt, t_gt, obj["points"], K),
            "rot_err_deg": rotation_error_deg(R, R_gt), "trans_err_mm": translation_error(t, t_gt)}


# ----------------------------------------------------------------------------- evaluation


def evaluate_models(models: Mapping, source, *, objects: Mapping[int, dict],
                    pnp: Sequence[str] | str = ("epnp", "epnp_refine", "weighted"), device="cpu",
                    batch_size: int = 1, progress: bool = True, input_size=None, indices: Iterable[int] | None = None,
                    num_examples: int = 6, normalize: Mapping | None = None) -> EvalResult:
    """Evaluate every model of ``models`` on ``source`` with every PnP variant (module docstring).

    models: ``{name: nn.Module}`` whose ``forward(image (B, 3, H, W), vote=True)``
        returns ``keypoints (B, K, 2)``, ``covariance (B, K, 2, 2)``,
        ``confidence (B, K)``, ``valid (B, K)`` (HVNet, PVNet); a value equal to
        :data:`ORACLE` (``"oracle"``) is the ground-truth keypoints.  Models are
        moved to ``device`` and put in eval mode (their train/eval mode is restored).
    source: a SampleSource (``len``, ``get_sample(i)``, ``keypoints_3d(obj_id)``).
    objects: ``{obj_id: {"diameter_mm", "symmetric", "model_points" (N, 3) mm,
        "name"[, "keypoints_3d"]}}``.  A model's keypoints are its own
        ``keypoints_3d`` buffer, else ``objects[obj_id]["keypoints_3d"]``, else
        ``source.keypoints_3d(obj_id)`` (the oracle: the last two).
    pnp: variant names of :data:`PNP_VARIANTS`; the first is the default.
    batch_size: images per forward pass (consecutive images of one size).
    input_size: None (whole images) or (H, W): crops centred on the object.
    indices: the samples to evaluate (None: all).  num_examples: instances kept
        for overlay images (evenly spread).  normalize: ``{"mean", "std"}`` of the
        input (None: ImageNet's).
    """
    import torch

    objs = _check_objects(objects)
    variants = _check_pnp(pnp)
    if not isinstance(models, Mapping) or not models:
        raise ValueError("models: expected a non-empty mapping name -> model (or 'oracle')")
    for name, m in models.items():
        if not (isinstance(m, torch.nn.Module) or (isinstance(m, str) and m == ORACLE)):
            raise ValueError(f"models[{name!r}]: expected a torch.nn.Module or {ORACLE!r}, got {type(m).__name__}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size: must be ≥ 1, got {batch_size}")
    if input_size is not None:
        input_size = (int(input_size[0]), int(input_size[1]))
        if min(input_size) <= 0:
            raise ValueError(f"input_size: expected positive (H, W), got {input_size}")
    device = torch.device(device)
    sync = device.type == "cuda"
    idx = list(range(len(source))) if indices is None else [int(i) for i in indices]
    n_total = len(source)
    bad = [i for i in idx if not 0 <= i < n_total]
    if bad:
        raise ValueError(f"indices: {bad[:5]} out of range for a source of {n_total} samples")
    ex_at = set(np.unique(np.linspace(0, len(idx) - 1, num_examples).round().astype(int)).tolist()) \
        if num_examples > 0 and idx else set()
    ex_index = {idx[k] for k in ex_at}

    nets = {n: m for n, m in models.items() if not isinstance(m, str)}
    modes = {n: m.training for n, m in nets.items()}
    for m in nets.values():
        m.to(device).eval()
    kp_cache: dict[tuple[str, int], np.ndarray] = {}

    def keypoints_for(name: str, obj_id: int) -> np.ndarray:
        key = (name, obj_id)
        if key not in kp_cache:
            buf = getattr(nets.get(name), "keypoints_3d", None)
            if buf is not None:
                kp = buf.detach().cpu().double().numpy()
            elif objs[obj_id]["keypoints_3d"] is not None:
                kp = objs[obj_id]["keypoints_3d"]
            else:
                kp = np.asarray(source.keypoints_3d(obj_id), dtype=np.float64)
            kp_cache[key] = kp
        return kp_cache[key]

    records: list[PoseRecord] = []
    skipped: list[dict] = []
    examples: list[dict] = []
    bar = tqdm(total=len(idx), desc="hvnet eval", unit="img", disable=not progress)

    def skip(i, where, reason, method=None):
        skipped.append({"index": int(i), "source": where, "method": method, "reason": reason})
        log.warning("eval: skipping sample %d (%s)%s: %s", i, where, f" for {method}" if method else "", reason)

    def run_batch(batch):
        """batch: list of (index, sample); all images of one size."""
        x = torch.stack([_image_tensor(s.rgb, normalize) for _, s in batch]).to(device)
        outs = {}
        for name, m in models.items():
            if isinstance(m, str):
                outs[name] = None
                continue
            try:
                out, t_net, t_vote = _timed_forward(m, x, sync)
            except (RuntimeError, ValueError) as exc:
                for i, s in batch:
                    skip(i, s.source, f"forward failed: {type(exc).__name__}: {exc}", name)
                continue
            outs[name] = ({k: out[k].detach().float().cpu().numpy() for k in ("keypoints", "covariance", "confidence")}
                          | {"valid": out["valid"].detach().cpu().numpy().astype(bool)},
                          t_net / len(batch), t_vote / len(batch))
        for b, (i, s) in enumerate(batch):
            scene_id, im_id, gt_index = _sample_ids(s, i)
            obj = objs[s.obj_id]
            example = {"index": i, "rgb": s.rgb, "K": s.K, "R_gt": s.R_m2c, "t_gt": s.t_m2c, "obj_id": s.obj_id,
                       "scene_id": scene_id, "im_id": im_id, "model_points": obj["points"], "methods": {}} \
                if i in ex_index else None
            for name in models:
                if name not in outs:
                    continue
                kp3d = keypoints_for(name, s.obj_id)
                kp_gt = project(kp3d, s.K, s.R_m2c, s.t_m2c)
                if outs[name] is None:  # the oracle
                    kp2d, cov = kp_gt, np.broadcast_to(np.eye(2), (len(kp3d), 2, 2)).copy()
                    conf, valid = np.ones(len(kp3d)), (kp3d @ s.R_m2c.T + s.t_m2c)[:, 2] > 0
                    t_net = t_vote = 0.0
                else:
                    o, t_net, t_vote = outs[name]
                    kp2d, cov, conf, valid = o["keypoints"][b], o["covariance"][b], o["confidence"][b], o["valid"][b]
                    if kp2d.shape != kp_gt.shape:
                        skip(i, s.source, f"the model gives {kp2d.shape[0]} keypoints, keypoints_3d has {len(kp3d)}", name)
                        continue
                kp_err = float(np.linalg.norm(kp2d - kp_gt, axis=1).mean())
                score = float(conf[valid].mean()) if valid.any() else 0.0
                if example is not None:
                    example["methods"][name] = {"keypoints": kp2d, "keypoints_3d": kp3d, "valid": valid}
                for variant in variants:
                    if int(valid.sum()) < 4:
                        status, R, t, reproj, t_pnp = f"too_few_keypoints ({int(valid.sum())} valid)", None, None, math.inf, 0.0
                    else:
                        status, R, t, reproj, t_pnp = _solve(variant, kp3d[valid], kp2d[valid], cov[valid], s.K)
                    err = _pose_errors(obj, R, t, s.R_m2c, s.t_m2c, s.K)
                    records.append(PoseRecord(
                        index=i, scene_id=scene_id, im_id=im_id, gt_index=gt_index, obj_id=s.obj_id, method=name,
                        pnp=variant, status=status, R=R, t=t, kp_err_px=kp_err, kp_valid=int(valid.sum()),
                        reproj_err_px=reproj, score=score, time_network_s=t_net, time_voting_s=t_vote,
                        time_pnp_s=t_pnp, **err))
                    if example is not None and variant == variants[0]:
                        example["methods"][name].update(R=R, t=t, status=status)
            if example is not None:
                examples.append(example)
            bar.update()

    from hvnet.data.augment import augment_sample

    try:
        batch: list = []
        for i in idx:
            try:
                s = source.get_sample(i)
            except Exception as exc:  # a reader's message names the file
                skip(i, f"sample {i}", f"get_sample failed: {type(exc).__name__}: {exc}")
                bar.update()
                continue
            if s.obj_id not in objs:
                skip(i, s.source, f"object {s.obj_id} is not in objects (have {sorted(objs)})")
                bar.update()
                continue
            if s.t_m2c[2] <= 0:
                skip(i, s.source, f"object origin behind the camera (t_m2c z = {s.t_m2c[2]} mm)")
                bar.update()
                continue
            if input_size is not None:
                try:
                    s, _ = augment_sample(s, np.random.default_rng(0), None, input_size, train=False)
                except ValueError as exc:
                    skip(i, s.source, f"crop failed: {exc}")
                    bar.update()
                    continue
            if batch and (len(batch) >= int(batch_size) or batch[0][1].rgb.shape != s.rgb.shape):
                run_batch(batch)
                batch = []
            batch.append((i, s))
        if batch:
            run_batch(batch)
    finally:
        bar.close()
        for n, m in nets.items():
            m.train(modes[n])

    names = list(models)
    objects_out = {oid: {k: o[k] for k in ("name", "diameter_mm", "symmetric")} for oid, o in objs.items()}
    summary = summarize(records, objects_out, names, variants)
    seq = find_sequence(source, idx)
    info = {"num_samples": len(idx), "num_skipped": len({d["index"] for d in skipped}), "device": str(device),
            "input_size": None if input_size is None else list(input_size), "batch_size": int(batch_size),
            "dataset": _describe_source(source)}
    result = EvalResult(records=records, methods=names, pnp=variants, objects=objects_out, skipped=skipped,
                        summary=summary, examples=examples, info=info)
    if seq is not None:
        result.sequence = sequence_tables(result, seq)
    return result


def _describe_source(source) -> dict:
    root = getattr(source, "root", None)
    d = {"type": type(source).__name__, "root": None if root is None else str(root),
         "name": None if root is None else Path(str(root)).resolve().name,
         "split": getattr(source, "split", None), "num_samples": len(source)}
    if getattr(source, "obj_name", None):
        d["name"] = f"lm-{source.obj_name}"
    return d


# ----------------------------------------------------------------------------- summary


def _stat(values: np.ndarray, fn) -> float | None:
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else None


def _metrics(recs: list[PoseRecord], diameters: np.ndarray) -> dict:
    """The summary numbers of one group of records (one variant)."""
    col = lambda name: np.array([getattr(r, name) for r in recs], dtype=np.float64)  # noqa: E731
    add_e, p2d, rot, tr, kp = (col(n) for n in ("add_s_err_mm", "proj2d_err_px", "rot_err_deg", "trans_err_mm",
                                                 "kp_err_px"))
    t_net, t_vote, t_pnp = (col(n) * 1e3 for n in ("time_network_s", "time_voting_s", "time_pnp_s"))
    total = float(np.mean(t_net + t_vote + t_pnp))
    return {
        "num_images": len({(r.scene_id, r.im_id) for r in recs}),
        "num_instances": len(recs),
        "num_failed": int(sum(not r.success for r in recs)),
        "add_s_recall": add_recall(add_e, diameters, 0.1),
        "proj2d_recall": proj2d_recall(p2d, 5.0),
        "deg5_cm5_recall": cm_degree_recall(rot, tr, *_CM_DEG),
        "add_s_err_mm_mean": _stat(add_e, np.mean), "add_s_err_mm_median": _stat(add_e, np.median),
        "add_s_err_rel_mean": _stat(add_e / diameters, np.mean),
        "proj2d_err_px_mean": _stat(p2d, np.mean), "proj2d_err_px_median": _stat(p2d, np.median),
        "rot_err_deg_mean": _stat(rot, np.mean), "rot_err_deg_median": _stat(rot, np.median),
        "trans_err_mm_mean": _stat(tr, np.mean), "trans_err_mm_median": _stat(tr, np.median),
        "kp_err_px_mean": _stat(kp, np.mean), "kp_err_px_median": _stat(kp, np.median),
        "time_network_ms": float(np.mean(t_net)), "time_voting_ms": float(np.mean(t_vote)),
        "time_pnp_ms": float(np.mean(t_pnp)), "time_total_ms": total,
        "fps": 1e3 / total if total > 0 else None,
    }


def summarize(records: Sequence[PoseRecord], objects: Mapping[int, dict], methods: Sequence[str],
              pnp: Sequence[str]) -> dict:
    """``{method: {variant: {"overall": metrics, "per_object": {obj_id: metrics}}}}``.

    A (method, variant) without records has ``overall = None`` (everything was skipped).
    """
    out: dict = {}
    for m in methods:
        out[m] = {}
        for v in pnp:
            recs = [r for r in records if r.method == m and r.pnp == v]
            per_obj = {}
            for oid in sorted({r.obj_id for r in recs}):
                sub = [r for r in recs if r.obj_id == oid]
                per_obj[oid] = _metrics(sub, np.full(len(sub), objects[oid]["diameter_mm"]))
            diam = np.array([objects[r.obj_id]["diameter_mm"] for r in recs], dtype=np.float64)
            out[m][v] = {"overall": _metrics(recs, diam) if recs else None, "per_object": per_obj}
    return out


# ----------------------------------------------------------------------------- seed 001 sequence


def find_sequence(source, indices: Sequence[int] | None = None) -> dict | None:
    """The ``sequence.json`` of a synthetic translation sequence the samples come from, or None.

    Needs a :class:`~hvnet.data.bop.BopReader` whose selected samples all lie in
    one scene that holds ``sequence.json`` (``hvnet synth sequence=true``).
    Returns ``{"file", "scene_id", "step_mm", "offsets_real_mm" (N, 3), "euler_deg"}``;
    image id i is position i.
    """
    images, samples = getattr(source, "images", None), getattr(source, "samples", None)
    if images is None or samples is None:
        return None
    sel = range(len(samples)) if indices is None else indices
    dirs = {images[samples[i][0]].split_dir for i in sel}
    if len(dirs) != 1:
        return None
    sdir = next(iter(dirs))
    path = Path(sdir) / "sequence.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        offsets = np.asarray(data["offsets_real_mm"], dtype=np.float64)
        if offsets.ndim != 2 or offsets.shape[1] != 3:
            raise ValueError(f"offsets_real_mm: expected (N, 3), got {offsets.shape}")
    except (ValueError, KeyError, TypeError) as exc:
        log.warning("eval: ignoring %s: %s", path, exc)
        return None
    return {"file": str(path), "scene_id": int(images[samples[next(iter(sel))][0]].scene_id),
            "step_mm": float(data.get("step_mm", math.nan)), "offsets_real_mm": offsets,
            "euler_deg": data.get("euler_deg")}


def sequence_tables(result: EvalResult, seq: Mapping) -> dict:
    """Seed 001 Tables 1 and 2 for every method and PnP variant of ``result``.

    Positions whose estimate failed are left out (listed under ``missing``); the
    first remaining position is the reference (the paper's position 0).  Returns
    ``{"file", "step_mm", "num_positions", "methods": {method: {variant:
    {"table1": translation_sequence_errors(...), "table2": euler_sequence_errors(...),
    "positions": [...], "missing": [...]} | {"error": why}}}}``.
    """
    offsets = np.asarray(seq["offsets_real_mm"], dtype=np.float64)
    out = {"file": seq.get("file"), "step_mm": seq.get("step_mm"), "num_positions": int(len(offsets)), "methods": {}}
    for m in result.methods:
        out["methods"][m] = {}
        for v in result.pnp:
            recs = sorted((r for r in result.records if r.method == m and r.pnp == v), key=lambda r: r.im_id)
            all_pos = sorted({r.im_id for r in recs})
            ok = [r for r in recs if r.success and 0 <= r.im_id < len(offsets)]
            entry = {"positions": [r.im_id for r in ok], "missing": sorted(set(all_pos) - {r.im_id for r in ok})}
            if len(ok) < 2:
                entry["error"] = f"only {len(ok)} successful position(s); the tables need 2"
            else:
                entry["table1"] = translation_sequence_errors(np.stack([r.t for r in ok]),
                                                              offsets[[r.im_id for r in ok]])
                entry["table2"] = euler_sequence_errors(np.stack([r.R for r in ok]))
            out["methods"][m][v] = entry
    return out


# ----------------------------------------------------------------------------- Hydra entry


def load_eval_models(ckpt=None, pvnet_ckpt=None, oracle: bool = False, onnx=(),
                     onnx_threads: int | None = None) -> tuple[dict, dict | None]:
    """The methods of `hvnet eval` and the primary checkpoint dict.

    ckpt: an HVNet checkpoint → ``"hvnet"`` and ``"pvnet"`` (PVNet's RANSAC voting
    on the same stage 1, :func:`hvnet.engine.checkpoint.build_model`); a PVNet
    checkpoint → ``"pvnet"``.  pvnet_ckpt: a separately trained PVNet →
    ``"pvnet_own"``.  oracle: add ``"oracle"`` (ground-truth keypoints).
    onnx: ``hvnet export`` files → ``"onnx_<stem>"`` each (:mod:`hvnet.eval.onnx_model`:
    the onboard runtime's predictions, e.g. fp32 vs int8).  Without a checkpoint the
    first file's metadata names the object and keypoints (returned as the primary dict).
    """
    from hvnet.engine.checkpoint import build_model, load_checkpoint

    models: dict = {}
    primary = None
    if ckpt:
        primary = load_checkpoint(ckpt)
        if primary["model"]["class"] == "HVNet":
            models["hvnet"] = build_model(primary)
            models["pvnet"] = build_model(primary, "PVNet")
        else:
            models["pvnet"] = build_model(primary)
    if pvnet_ckpt:
        own = load_checkpoint(pvnet_ckpt)
        models["pvnet_own"] = build_model(own, "PVNet")
        if primary is None:
            primary = own
    if isinstance(onnx, (str, Path)):
        onnx = [onnx]
    for path in onnx or ():
        from hvnet.eval.onnx_model import OnnxPoseModel, onnx_method_name

        m = OnnxPoseModel(path, threads=onnx_threads)
        models[onnx_method_name(path, models)] = m
        if primary is None:
            i = m.info
            primary = {"keypoints_3d": np.asarray(i.keypoints_3d, np.float64).tolist(),
                       "object": {"obj_id": i.obj_id, "name": i.object_name, "diameter_mm": i.diameter_mm,
                                  "symmetric": i.symmetric},
                       "input": {"normalize": None}}
    if oracle:
        models[ORACLE] = ORACLE
    if not models:
        raise ValueError("ckpt: required (an HVNet or PVNet checkpoint; or pvnet_ckpt=PATH, onnx=[FILE.onnx], "
                         "oracle=true, or debug=smoke for a self-made tiny run)")
    return models, primary


def _plain_cfg(cfg) -> dict:
    from omegaconf import DictConfig, OmegaConf

    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)


def _out_dir(c: dict) -> Path:
    out = c.get("out_dir")
    if not out:
        from hydra.core.hydra_config import HydraConfig

        out = HydraConfig.get().runtime.output_dir
    return Path(out)


def make_smoke_dataset(out_dir, object: str = "docking_ring", num_images: int = 8, width: int = 128,
                       height: int = 96, seed: int = 0, sequence: bool = True, split: str = "test") -> Path:
    """A tiny ``hvnet synth`` BOP dataset in ``out_dir`` (configs/synth.yaml with the LINEMOD K scaled
    to ``width``); ``sequence``: seed 001's translation sequence of ``num_images`` positions.
    Returns ``out_dir``.  Used by ``debug=smoke`` (and the tests)."""
    from importlib.resources import files

    from omegaconf import OmegaConf

    from hvnet.data.synth import synthesize

    scfg = OmegaConf.to_container(OmegaConf.load(files("hvnet.configs") / "synth.yaml"), resolve=False)
    scfg.pop("hydra", None)
    s = int(width) / 640.0
    cam = scfg["camera"]
    scfg.update(object=object, out_dir=str(out_dir), split=split, width=int(width), height=int(height),
                progress=False, workers=1, seed=int(seed), sequence=bool(sequence), num_images=int(num_images),
                camera={k: float(cam[k]) * s for k in ("fx", "fy", "cx", "cy")})
    scfg["sequence_cfg"]["steps"] = int(num_images)
    synthesize(scfg)
    return Path(out_dir)


def _smoke_setup(c: dict, out_dir: Path) -> tuple[str, dict]:
    """debug=smoke: a tiny synthetic sequence and a random-weight HVNet checkpoint in ``out_dir``."""
    import torch

    from hvnet.data.bop import BopReader
    from hvnet.data.mesh import mesh_diameter
    from hvnet.engine.checkpoint import save_checkpoint
    from hvnet.models import HVNet

    sm = c["smoke"]
    w, h = int(sm.get("width", 128)), int(sm.get("height", 96))
    name = str(sm.get("object", "docking_ring"))
    root = make_smoke_dataset(out_dir / "smoke_data", name, int(sm.get("num_images", 8)), w, h, int(c.get("seed", 0)))
    reader = BopReader(root, split="test")
    kp = reader.keypoints_3d(1)
    torch.manual_seed(int(c.get("seed", 0)))
    stage1 = dict((c.get("model") or {}).get("stage1") or {"fc_dim": 32, "decoder_channels": [16, 16, 8, 8]})
    model = HVNet(num_keypoints=len(kp), keypoints_3d=kp, stage1=stage1, confidence={"channels": [8, 8, 8, 8]})
    info = reader.models_info.get(1, {})
    obj = {"obj_id": 1, "name": name, "symmetric": False,
           "diameter_mm": float(info.get("diameter") or mesh_diameter(reader.mesh(1).vertices))}
    ckpt = save_checkpoint(out_dir / "smoke_ckpt.pt", model, obj=obj, input_size=(h, w), camera_K=reader.images[0].K,
                           config={"smoke": True})
    data = dict(c.get("data") or {})
    data.update(type="bop", root=str(root), split="test", obj_id=1)
    return str(ckpt), data


def _build_eval_source(d: dict):
    from hvnet.engine.data import build_source

    spec = {k: v for k, v in d.items() if k not in ("max_images",)}
    return build_source(spec)


def run_eval(cfg) -> dict:
    """`hvnet eval` (Hydra, ``configs/eval.yaml``): evaluate, write the reports, print metrics.md.

    Returns ``{"metrics": metrics.json's dict, "paths": {name: Path}, "out_dir": Path, "result": EvalResult}``.
    """
    import torch

    from hvnet.engine.data import object_info
    from hvnet.eval.report import metrics_json, metrics_markdown, write_reports

    c = _plain_cfg(cfg)
    out_dir = _out_dir(c)
    out_dir.mkdir(parents=True, exist_ok=True)
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    ckpt, data = c.get("ckpt"), dict(c.get("data") or {})
    oracle = bool(c.get("oracle", False))
    if c.get("smoke") and not ckpt and not c.get("pvnet_ckpt"):
        ckpt, data = _smoke_setup(c, out_dir)
        oracle = True
    models, primary = load_eval_models(ckpt, c.get("pvnet_ckpt"), oracle, c.get("onnx") or (),
                                       int(c["threads"]) if c.get("threads") else None)
    if data.get("obj_id") is None:
        if primary is None:
            raise ValueError("data.obj_id: required when no checkpoint names the object")
        data["obj_id"] = int(primary["object"]["obj_id"])
    source = _build_eval_source(data)
    if len(source) == 0:
        raise ValueError(f"data: no samples of object {data['obj_id']} in {data.get('root')} split {data.get('split')}")
    obj_id = int(data["obj_id"])
    kp = None
    if primary is not None:
        kp = np.asarray(primary["keypoints_3d"], dtype=np.float64)
    max_pts = c.get("model_points_max")
    info = object_info(source, obj_id, kp, max_points=int(max_pts) if max_pts else 10**9)
    if primary is not None:
        d_ck = float(primary["object"]["diameter_mm"])
        if abs(d_ck - info.diameter_mm) > 0.01 * info.diameter_mm:
            log.warning("eval: the checkpoint's object diameter %.1f mm differs from the dataset's %.1f mm (obj %d)",
                        d_ck, info.diameter_mm, obj_id)
    objects = {obj_id: {"name": str(primary["object"]["name"]) if primary is not None else info.name,
                        "diameter_mm": info.diameter_mm, "symmetric": info.symmetric,
                        "model_points": info.model_points, "keypoints_3d": info.keypoints_3d}}
    n = len(source)
    max_images = data.get("max_images")
    indices = None
    if max_images is not None and n > int(max_images):
        indices = np.unique(np.linspace(0, n - 1, int(max_images)).round().astype(int)).tolist()
    device = str(c.get("device", "auto"))
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    normalize = (primary or {}).get("input", {}).get("normalize")
    from hvnet.eval.onnx_model import OnnxPoseModel

    for m in models.values():
        if isinstance(m, OnnxPoseModel):
            m.input_normalize = normalize  # undo exactly what the evaluator applies
    input_size = c.get("input_size")
    result = evaluate_models(models, source, objects=objects, pnp=tuple(c.get("pnp") or ("epnp",)), device=device,
                             batch_size=int(c.get("batch_size", 1)), progress=bool(c.get("progress", True)),
                             input_size=None if input_size is None else tuple(input_size), indices=indices,
                             num_examples=int(c.get("num_overlays", 6)), normalize=normalize)
    result.info.update(ckpt=None if ckpt is None else str(ckpt), pvnet_ckpt=c.get("pvnet_ckpt"),
                       onnx=[str(x) for x in c.get("onnx") or ()], obj_id=obj_id,
                       data={k: v for k, v in data.items()})
    paths = write_reports(result, out_dir)
    print(metrics_markdown(result))
    print(f"hvnet eval: reports in {out_dir}")
    return {"metrics": metrics_json(result), "paths": paths, "out_dir": out_dir, "result": result}
