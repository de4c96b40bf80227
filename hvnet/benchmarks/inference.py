"""End-to-end inference benchmark: torch eager vs the onboard ONNX runtime (numbers: docs/BENCHMARKS.md).

For each **configuration** (:data:`CONFIGS`) and **backend** (:data:`BACKENDS`), one image at a
time (batch 1), ``threads`` CPU threads:

* **end-to-end latency**: median and p90 of ``repeats`` (≥ 30) calls of
  ``estimate(image, K)`` after ``warmup`` calls, over a few different real images (synthetic
  docking-ring scenes, or a dataset's); throughput = calls / wall time of the timed loop;
* **breakdown**: ``network`` (stage 1 + confidence net), ``voting`` (Hough for HVNet, RANSAC
  for PVNet), ``pnp`` (covariance-weighted EPnP), ``preprocess``.  The same post-processing
  code serves every backend (:class:`TorchEstimator` is a :class:`hvnet.runtime.PoseEstimator`
  whose ``predict`` runs the torch model).  In the HVNet ONNX graph the Hough voting is inside
  the graph: its share is timed on a voting-only ONNX graph fed with the network's own
  fields (the int8 graph keeps the voting in float32, so the same number serves it);
* **HVNet pipeline vs PVNet pipeline** in the same run: PVNet = the same stage 1 + RANSAC voting
  (torch's :func:`hvnet.voting.ransac_voting`, or the runtime's numpy version);
* **random weights** see no object, so the parts whose cost depends on the content — RANSAC
  voting (its pixel count) and PnP (reached only with ≥ 4 valid keypoints) — are timed on
  realistic input instead (:func:`_content_costs`) and swapped into every call's total (the
  ``note`` column says so); Hough voting costs the same on any field (set by H·W);
* **peak RSS**: the whole process's resident-set peak (``VmHWM``) after importing, loading the
  model and 3 calls, in a fresh subprocess per case — for the ONNX backends a process that
  imports only :mod:`hvnet.runtime` (the onboard footprint; it also reports whether torch was
  imported); **model size**: the ``.onnx`` file, or the float32 parameters for torch;
* **compute floor**: the networks' FLOPs (``torch.utils.flop_counter``, convolutions and
  matmuls) ÷ this machine's measured dense-convolution rate (:func:`dense_conv_rate`: one
  3×3 convolution, 128→128 channels at 120×160, in onnxruntime fp32, int8 QDQ and torch), and
  the measured network time ÷ that floor;
* **accuracy cost** (when ``ckpt`` is a trained checkpoint and ``dataset`` a BOP folder with
  ground truth): mean keypoint error (px, against the projected ground-truth keypoints),
  ADD(-S) < 0.1 d recall, 2D-projection < 5 px recall, per backend on the same images.  With
  random weights this table says so instead of printing meaningless numbers.

Weights are random unless ``ckpt`` / ``light_ckpt`` is given: timings do not depend on them.
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from hvnet.benchmarks.models import count_flops, has_bf16_hw, synthetic_scene, time_call
from hvnet.checkpoint import build_model, load_checkpoint, object_from_checkpoint
from hvnet.common.machine import machine_info
from hvnet.common.tables import rows_table
from hvnet.data.io.bop import BopReader
from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD
from hvnet.data.synth.objects import builtin_object
from hvnet.eval.metrics import add_or_adds, add_recall, proj2d, proj2d_recall
from hvnet.eval.torch_backend import TorchBackend
from hvnet.export import GraphOptions, ModelDescription, ParityOptions, export_onnx, load_images
from hvnet.geometry import euler_to_matrix, project
from hvnet.models import HVNet
from hvnet.pose import KEYPOINTS, VECTOR_FIELD, VOTE_OUTPUTS, ObjectInfo, keypoints_to_pose
from hvnet.runtime.estimator import PoseEstimator
from hvnet.runtime.metadata import read_metadata
from hvnet.runtime.ransac import ransac_voting_np
from hvnet.runtime.session import open_session
from hvnet.voting import ransac_voting

__all__ = [
    "CONFIGS",
    "BACKENDS",
    "ConfigModel",
    "TorchEstimator",
    "dense_conv_rate",
    "build_config_model",
    "bench_inference",
    "format_inference_report",
]

#: name → architecture, output contract (hvnet.pose.contract) and input size.  "hvnet": the HVNet paper's
#: full model; "pvnet": its stage 1 with RANSAC voting (the vector-field contract: the fair PVNet baseline,
#: ``as_vector_field_model``); "hvnet_light": output stride 16, the narrow confidence net, 240×320 input.
CONFIGS = {
    "hvnet": {"contract": KEYPOINTS, "output_stride": 8, "confidence": [32, 64, 128, 256], "size": [480, 640]},
    "pvnet": {"contract": VECTOR_FIELD, "output_stride": 8, "confidence": [32, 64, 128, 256], "size": [480, 640]},
    "hvnet_light": {"contract": KEYPOINTS, "output_stride": 16, "confidence": [16, 32, 64, 128], "size": [240, 320]},
}
#: torch eager (NCHW, channels_last, bf16 autocast + channels_last) and onnxruntime (fp32, int8).
BACKENDS = ("torch", "torch_cl", "torch_bf16_cl", "ort_fp32", "ort_int8")


def _stats_ms(times_s: Sequence[float]) -> dict:
    ms = sorted(1e3 * t for t in times_s)
    p90 = ms[min(len(ms) - 1, int(math.ceil(0.9 * len(ms))) - 1)]
    return {"median_ms": statistics.median(ms), "p90_ms": p90, "min_ms": ms[0], "n": len(ms)}


# ----------------------------------------------------------------------------- torch backend


class TorchEstimator(PoseEstimator):
    """The PyTorch model behind the runtime's pipeline (:class:`hvnet.eval.torch_backend.TorchBackend`): same
    checks, statuses and PnP (:meth:`PoseEstimator.estimate`), network and voting in torch.  ``info``: the
    :class:`~hvnet.runtime.ModelInfo` of the model's export (keypoints, normalisation, voting)."""

    def __init__(self, model, info, *, channels_last: bool = False, bf16: bool = False, **post):
        self.model = model.eval()
        if channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        backend = TorchBackend(
            self.model,
            info,
            localizer=getattr(self.model, "localizer", None),
            channels_last=channels_last,
            bf16=bf16,
        )
        self._attach(backend, post)


# ----------------------------------------------------------------------------- machine


def dense_conv_rate(threads: int = 2, repeats: int = 10, channels: int = 128, size=(120, 160)) -> dict:
    """GFLOP/s of one dense 3×3 convolution (``channels`` → ``channels``, 1 × C × H × W) in
    onnxruntime fp32, onnxruntime int8 (QDQ U8S8, per-channel) and torch — the best of ``repeats``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    C, (H, W) = int(channels), (int(size[0]), int(size[1]))
    gflop = 2.0 * C * C * 9 * H * W / 1e9
    rng = np.random.default_rng(0)
    w = (rng.standard_normal((C, C, 3, 3)) * 0.05).astype(np.float32)
    x = rng.standard_normal((1, C, H, W)).astype(np.float32)
    graph = helper.make_graph(
        [helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])],
        "conv",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, C, H, W])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, C, H, W])],
        [numpy_helper.from_array(w, "w")],
    )
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])

    def best(fn):  # seconds, the fastest call
        return time_call(fn, warmup=1, repeats=repeats)["min_ms"] / 1e3

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.left = [{"x": rng.standard_normal((1, C, H, W)).astype(np.float32)} for _ in range(2)]

        def get_next(self):
            return self.left.pop() if self.left else None

    out = {"conv": f"3x3 {C}->{C} at {H}x{W} ({gflop:.2f} GFLOP)"}
    with tempfile.TemporaryDirectory() as tmp:
        fp32, int8 = Path(tmp) / "conv.onnx", Path(tmp) / "conv_int8.onnx"
        onnx.save(proto, str(fp32))
        quantize_static(
            str(fp32),
            str(int8),
            Reader(),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
        )
        for name, path in (("ort_fp32", fp32), ("ort_int8", int8)):
            sess, _ = open_session(path, providers=["CPUExecutionProvider"], threads=threads)
            out[f"{name}_gflops"] = gflop / best(lambda s=sess: s.run(None, {"x": x}))
    prev = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        conv = torch.nn.Conv2d(C, C, 3, padding=1, bias=False).eval()
        xt = torch.from_numpy(x)
        with torch.inference_mode():
            out["torch_fp32_gflops"] = gflop / best(lambda: conv(xt))
    finally:
        torch.set_num_threads(prev)
    return out


# ----------------------------------------------------------------------------- models and images


@dataclass(frozen=True)
class ConfigModel:
    """A configuration's model and what its export needs: the object, the normalisation, the
    config recorded in the metadata; ``ckpt`` the checkpoint it came from (None: random weights)."""

    model: torch.nn.Module
    obj: ObjectInfo
    normalize: dict
    config: dict
    ckpt: Path | None

    @property
    def trained(self) -> bool:
        return self.ckpt is not None

    def export_source(self, size: tuple[int, int]) -> tuple[object, ModelDescription | None]:
        """(``export_onnx``'s source, its ``describe``): the checkpoint file, or the bare model at ``size``."""
        if self.ckpt is not None:
            return self.ckpt, None
        return self.model, ModelDescription(obj=self.obj, input_size=size, normalize=self.normalize, config=self.config)


def build_config_model(name: str, ckpt=None, seed: int = 0) -> ConfigModel:
    """A configuration (:data:`CONFIGS`): the checkpoint's weights when ``ckpt`` is given (vector-field
    configs: its ``as_vector_field_model``), else random weights of the configuration's
    architecture around the docking ring's keypoints."""
    if name not in CONFIGS:
        raise ValueError(f"name: unknown configuration {name!r}; available: {sorted(CONFIGS)}")
    spec = CONFIGS[name]
    if ckpt not in (None, ""):
        c = load_checkpoint(ckpt)
        return ConfigModel(
            build_model(c, spec["contract"]),
            object_from_checkpoint(c),
            dict(c["input"]["normalize"]),
            dict(c.get("config") or {}),
            Path(ckpt),
        )
    ring = builtin_object("docking_ring")
    torch.manual_seed(seed)
    model = HVNet(
        num_keypoints=len(ring.keypoints_3d),
        keypoints_3d=ring.keypoints_3d,
        backbone={"output_stride": spec["output_stride"]},
        confidence={"channels": spec["confidence"]},
    )
    if spec["contract"] == VECTOR_FIELD:
        model = model.as_vector_field_model()
    obj = ObjectInfo(
        obj_id=1,
        name="docking_ring",
        diameter_mm=float(ring.info["diameter"]),
        symmetric=False,
        keypoints_3d=ring.keypoints_3d,
    )
    return ConfigModel(
        model.eval(), obj, {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)}, {"benchmark": name}, None
    )


def _ground_truth_samples(dataset, split, obj_id, n, size, seed):
    """``n`` samples (rgb, K, R_m2c, t_m2c) of a BOP dataset, resized to ``size`` (K scaled)."""
    reader = BopReader(dataset, split=split or "test", obj_ids=[int(obj_id)])
    idx = np.random.default_rng(seed).permutation(len(reader))[:n]
    out = []
    for i in sorted(idx):
        s = reader.get_sample(int(i))
        rgb, K = s.rgb, s.K.copy()
        h, w = size
        if rgb.shape[:2] != (h, w):
            sx, sy = w / rgb.shape[1], h / rgb.shape[0]
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
            K[0] *= sx
            K[1] *= sy
        out.append({"rgb": rgb, "K": K, "R": s.R_m2c, "t": s.t_m2c})
    return out, reader


# ----------------------------------------------------------------------------- measurements


def _time_estimator(est, images, K, warmup: int, repeats: int, replace: dict | None = None) -> dict:
    """Latency row of ``repeats`` estimates.  replace: ``{"voting": ms, "pnp": ms}`` — the per-call
    time of these parts is swapped for the given one (random weights: content-dependent parts
    timed on realistic fields instead, see :func:`_content_costs`)."""
    for i in range(int(warmup)):
        est.estimate(images[i % len(images)], K)
    parts = {k: [] for k in ("preprocess", "network", "voting", "pnp", "total")}
    statuses = []
    t0 = time.perf_counter()
    for i in range(int(repeats)):
        r = est.estimate(images[i % len(images)], K)
        statuses.append(r.status)
        for k in parts:
            parts[k].append(r.timings.get(k, 0.0) / 1e3)
    wall = time.perf_counter() - t0
    for k, ms in (replace or {}).items():
        parts["total"] = [tot - old + ms / 1e3 for tot, old in zip(parts["total"], parts[k], strict=True)]
        wall += len(parts[k]) * ms / 1e3 - sum(parts[k])
        parts[k] = [ms / 1e3] * len(parts[k])
    row = {f"{k}_ms": statistics.median(1e3 * v for v in parts[k]) for k in ("preprocess", "network", "voting", "pnp")}
    row.update(_stats_ms(parts["total"]))
    row["images_per_s"] = int(repeats) / wall
    row["ok_fraction"] = statuses.count("ok") / len(statuses)
    return row


def _onnx_voting_ms(model, images, info, warmup: int, repeats: int, threads: int) -> float:
    """Median onnxruntime time of a keypoints model's voting alone (HVNet: the Hough voting; a static
    voting-only graph) on the network's own fields of the benchmark images."""
    est = TorchEstimator(model, info)
    names = tuple(model.field_names)
    fields = []
    with torch.inference_mode():
        for img in images:
            x = ((torch.from_numpy(img).permute(2, 0, 1).float() / 255.0 - est._mean) / est._std)[None]
            f = model.forward_fields(x)
            fields.append(tuple(f[n].float().contiguous() for n in names))

    class Voting(torch.nn.Module):
        def forward(self, *tensors):
            v = model.vote(dict(zip(names, tensors, strict=True)))
            return tuple(v[k] for k in VOTE_OUTPUTS)

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "voting.onnx"
        torch.onnx.export(
            Voting(),
            fields[0],
            str(path),
            dynamo=True,
            opset_version=18,
            verbose=False,
            input_names=list(names),
        )
        sess, _ = open_session(path, providers=["CPUExecutionProvider"], threads=threads)
        feeds = [{n: t.numpy() for n, t in zip(names, f, strict=True)} for f in fields]
        for i in range(int(warmup)):
            sess.run(None, feeds[i % len(feeds)])
        ts = []
        for i in range(int(repeats)):
            t0 = time.perf_counter()
            sess.run(None, feeds[i % len(feeds)])
            ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def _content_costs(model, info, backend: str, size, K, warmup: int, repeats: int) -> dict:
    """Median ms of the parts whose cost depends on what the network sees, on realistic input:
    PnP on the object's keypoints projected at a typical pose (+ 1 px noise, covariance-weighted),
    and — PVNet — RANSAC voting on a synthetic object field (:func:`hvnet.benchmarks.models.synthetic_scene`:
    an object covering 7.5 % of the image, 30 % random directions, 2° noise), in the backend's
    implementation (torch layer or the runtime's numpy one)."""

    def median_ms(fn):
        return time_call(fn, warmup=max(int(warmup), 1), repeats=repeats)["median_ms"]

    kp3d = info.keypoints_3d
    z = 2.5 * info.diameter_mm * float(K[0, 0]) / size[1]  # the object spans ≈ 40 % of the width
    kp2d = project(kp3d, K, euler_to_matrix([25.0, -10.0, 40.0]), np.array([0.05 * z, -0.03 * z, z]))
    kp2d = kp2d + np.random.default_rng(0).normal(0, 1.0, kp2d.shape)
    cov = np.tile(np.eye(2), (len(kp3d), 1, 1))
    out = {"pnp": median_ms(lambda: keypoints_to_pose(kp2d, kp3d, K, covariance=cov, spec="weighted"))}
    if info.variant == VECTOR_FIELD:
        sc = synthetic_scene(size[0], size[1], len(kp3d), outlier_fraction=0.3, noise_deg=2.0, seed=0)
        if backend.startswith("ort"):
            m, v = sc["mask"][0, 0].numpy(), sc["vectors"][0].numpy()
            out["voting"] = median_ms(lambda: ransac_voting_np(m, v, **info.voting))
        else:
            with torch.inference_mode():
                out["voting"] = median_ms(lambda: ransac_voting(sc["mask"], sc["vectors"], **model.voting))
    return out


_RUNTIME_RSS_CHILD = """
import json, sys
from hvnet.runtime import PoseEstimator
import cv2, numpy as np
args = json.loads(sys.argv[1])
est = PoseEstimator(args["onnx"], threads=args["threads"])
img = np.load(args["image"])
K = np.asarray(args["K"])
for _ in range(3):
    r = est.estimate(img, K)
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(json.dumps({"peak_rss_mb": hwm / 1024, "status": r.status,
                  "torch_imported": any(m.split(".")[0] == "torch" for m in sys.modules)}))
"""


def _torch_rss_child(args: dict) -> None:
    """Subprocess body for a torch backend's peak RSS (see :func:`_peak_rss`)."""
    torch.set_num_threads(int(args["threads"]))
    model = build_config_model(args["config"], args.get("ckpt")).model
    est = TorchEstimator(model, read_metadata(args["onnx"]), channels_last=args["channels_last"], bf16=args["bf16"])
    img, K = np.load(args["image"]), np.asarray(args["K"])
    for _ in range(3):
        r = est.estimate(img, K)
    hwm = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM:"))
    print(json.dumps({"peak_rss_mb": hwm / 1024, "status": r.status, "torch_imported": True}))


def _peak_rss(args: dict, timeout_s: float = 1800.0) -> dict:
    """Peak RSS (MB) of a fresh process that loads one backend and runs 3 estimates."""
    if args["backend"].startswith("ort"):
        cmd = [sys.executable, "-c", _RUNTIME_RSS_CHILD, json.dumps(args)]
    else:
        code = (
            "import sys, json; from hvnet.benchmarks.inference import _torch_rss_child; "
            "_torch_rss_child(json.loads(sys.argv[1]))"
        )
        cmd = [sys.executable, "-c", code, json.dumps(args)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=True)
        return json.loads(res.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError) as exc:
        return {"peak_rss_mb": None, "error": str(exc)[:200]}


def _accuracy(estimators: dict, samples, kp3d, reader, obj_id: int) -> list[dict]:
    """Keypoint error, ADD(-S) and 2D-projection recalls of every backend on the same samples."""
    pts = reader.mesh(obj_id).vertices
    info = reader.models_info.get(obj_id, {})
    diameter = float(info.get("diameter") or 0.0)
    rows = []
    for name, est in estimators.items():
        kp_err, add_err, p2d = [], [], []
        for s in samples:
            r = est.estimate(s["rgb"], s["K"])
            gt = project(kp3d, s["K"], s["R"], s["t"])
            kp_err.append(float(np.mean(np.linalg.norm(r.keypoints - gt, axis=1))))
            if r.success:
                add_err.append(add_or_adds(r.R, r.t, s["R"], s["t"], pts, info))
                p2d.append(proj2d(r.R, r.t, s["R"], s["t"], pts, s["K"]))
            else:
                add_err.append(math.inf)
                p2d.append(math.inf)
        rows.append(
            {
                "backend": name,
                "images": len(samples),
                "kp_err_px_mean": statistics.fmean(kp_err),
                "add_s_recall": add_recall(np.array(add_err), diameter) if diameter else None,
                "proj2d_recall": proj2d_recall(np.array(p2d)),
                "pose_ok_fraction": float(np.mean(np.isfinite(add_err))),
            }
        )
    return rows


# ----------------------------------------------------------------------------- the run


def _machine(threads: int) -> dict:
    """:func:`hvnet.common.machine.machine_info` + torch, onnxruntime, threads and bf16 hardware."""
    import onnxruntime

    machine = machine_info()
    machine.update(
        torch=torch.__version__,
        threads=int(threads),
        amx_or_avx512_bf16=has_bf16_hw(),
        cpu_capability=torch.backends.cpu.get_cpu_capability(),
        onnxruntime=onnxruntime.__version__,
    )
    return machine


def _export_config(
    cm: ConfigModel,
    cname: str,
    variant: str,
    images,
    size,
    work: Path,
    want_int8: bool,
    num_calibration: int,
    threads: int,
    progress: bool,
) -> tuple[dict, dict | None]:
    """The configuration's ONNX files (``{"ort_fp32": path[, "ort_int8": path]}``) and the int8
    graph's deviation from fp32 (None without int8)."""
    src, describe = cm.export_source(size)
    parity = ParityOptions(threads=threads)
    if not want_int8:
        res = export_onnx(
            src,
            work / f"{cname}.onnx",
            graph=GraphOptions(variant=variant),
            parity=parity,
            images=images,
            describe=describe,
            progress=progress,
        )
        return {"ort_fp32": res.path}, None
    cal = load_images(int(num_calibration), obj_id=cm.obj.obj_id, object_name=cm.obj.name, size=size, seed=2)[0]
    res = export_onnx(
        src,
        work / f"{cname}_int8.onnx",
        graph=GraphOptions(variant=variant, precision="int8"),
        parity=parity,
        images=images,
        calibration_images=cal,
        describe=describe,
        progress=progress,
    )
    return {"ort_int8": res.path, "ort_fp32": res.fp32_path}, res.int8


def _estimator(b: str, model, info, onnx_paths: dict, threads: int):
    """(estimator, model MB) of backend ``b``: the ONNX file in onnxruntime, or the torch model."""
    if b.startswith("ort"):
        return PoseEstimator(onnx_paths[b], threads=threads), onnx_paths[b].stat().st_size / 2**20
    est = TorchEstimator(model, info, channels_last=b != "torch", bf16=b == "torch_bf16_cl")
    return est, sum(p.numel() * p.element_size() for p in model.parameters()) / 2**20


def _latency_row(
    est,
    b: str,
    cname: str,
    cm: ConfigModel,
    info,
    size,
    images,
    K,
    gflop: float,
    hough_ms,
    rate: dict,
    warmup: int,
    repeats: int,
) -> dict:
    """One latency row: timings, the voting share of an ONNX graph, the FLOP floor."""
    row = {"config": cname, "backend": b, "input": f"{size[0]}x{size[1]}", "GFLOP": gflop}
    replace = None
    if not cm.trained:  # random weights: no real object in the fields
        replace = _content_costs(cm.model, info, b, size, K, warmup, max(10, int(repeats)))
        row["note"] = (
            "random weights: PnP"
            + (" and RANSAC" if info.variant == VECTOR_FIELD else "")
            + " timed on realistic input (synthetic object field / keypoints)"
        )
    row.update(_time_estimator(est, images, K, warmup, repeats, replace))
    if b.startswith("ort") and hough_ms is not None:  # the graph holds the voting
        row["voting_ms"] = hough_ms
        row["network_ms"] = max(row["network_ms"] - hough_ms, 0.0)
    conv = rate["ort_int8_gflops"] if b == "ort_int8" else rate["ort_fp32_gflops"]
    row["floor_ms"] = 1e3 * gflop / conv
    row["network_over_floor"] = row["network_ms"] / row["floor_ms"]
    return row


def _accuracy_rows(
    cname: str, cm: ConfigModel, info, estimators: dict, int8_dev, dataset, split, accuracy_images: int, size, log
) -> list[dict]:
    """The accuracy table's rows of one configuration (int8 vs fp32; per backend with a trained
    checkpoint and a dataset; a note for random weights)."""
    rows = []
    if int8_dev is not None:
        rows.append(
            {
                "config": cname,
                "backend": "ort_int8 vs ort_fp32 (same images)",
                "weights": "trained" if cm.trained else "random",
                **{k: v for k, v in int8_dev.items() if not isinstance(v, dict)},
            }
        )
    if cm.trained and dataset not in (None, ""):
        log(f"{cname}: accuracy on {accuracy_images} images of {dataset}")
        samples, reader = _ground_truth_samples(dataset, split, info.obj_id, int(accuracy_images), size, 3)
        rows += [
            {"config": cname, "weights": "trained", **r}
            for r in _accuracy(estimators, samples, info.keypoints_3d, reader, info.obj_id)
        ]
    elif not cm.trained:
        rows.append(
            {
                "config": cname,
                "backend": "all",
                "weights": "random",
                "note": "accuracy not measured: no trained checkpoint for this configuration",
            }
        )
    return rows


@dataclass(frozen=True)
class _Run:
    """The settings every configuration of one :func:`bench_inference` run shares."""

    backends: tuple[str, ...]
    repeats: int
    warmup: int
    threads: int
    num_images: int
    num_calibration: int
    run_bf16: bool
    memory: bool
    dataset: object
    split: str | None
    accuracy_images: int
    work: Path
    rate: dict
    progress: bool

    def log(self, msg: str) -> None:
        if self.progress:
            print(f"[bench_inference] {msg}", file=sys.stderr, flush=True)


def _bench_config(cname: str, cm: ConfigModel, size: tuple[int, int], run: _Run) -> tuple[list, list, list]:
    """Export one configuration and time it on every backend: (latency, memory, accuracy) rows."""
    spec = CONFIGS[cname]
    images, K, _ = load_images(run.num_images, obj_id=cm.obj.obj_id, object_name=cm.obj.name, size=size, seed=1)
    variant = spec["contract"]
    with torch.inference_mode():
        x = torch.zeros(1, 3, *size)
        gflop = count_flops(lambda: cm.model.forward(x, vote=False)) / 1e9
    want_int8 = "ort_int8" in run.backends
    run.log(f"{cname} {size[0]}x{size[1]}: {gflop:.1f} GFLOP; export fp32" + (" + int8" if want_int8 else ""))
    onnx_paths, int8_dev = _export_config(
        cm, cname, variant, images, size, run.work, want_int8, run.num_calibration, run.threads, run.progress
    )
    info = read_metadata(onnx_paths["ort_fp32"])
    hough_ms = None
    if variant == KEYPOINTS and any(b.startswith("ort") for b in run.backends):
        run.log(f"{cname}: Hough voting alone in onnxruntime")
        hough_ms = _onnx_voting_ms(cm.model, images, info, run.warmup, max(10, run.repeats // 3), run.threads)
    img_path = run.work / f"{cname}_image.npy"
    np.save(img_path, images[0])
    latency, memory_rows, estimators = [], [], {}
    for b in run.backends:
        if b == "torch_bf16_cl" and not run.run_bf16:
            latency.append(
                {
                    "config": cname,
                    "backend": b,
                    "input": f"{size[0]}x{size[1]}",
                    "note": "skipped: no AVX512-BF16/AMX (emulated bf16 is 5-100x slower here)",
                }
            )
            continue
        est, file_mb = _estimator(b, cm.model, info, onnx_paths, run.threads)
        estimators[b] = est
        run.log(f"{cname} {b}: {run.warmup} warm-up + {run.repeats} timed calls")
        row = _latency_row(est, b, cname, cm, info, size, images, K, gflop, hough_ms, run.rate, run.warmup, run.repeats)
        row["model_MB"] = file_mb
        latency.append(row)
        if run.memory:
            run.log(f"{cname} {b}: peak RSS (fresh process)")
            m = _peak_rss(
                {
                    "backend": b,
                    "onnx": str(onnx_paths.get(b, onnx_paths["ort_fp32"])),
                    "config": cname,
                    "ckpt": None if cm.ckpt is None else str(cm.ckpt),
                    "threads": run.threads,
                    "channels_last": b != "torch",
                    "bf16": b == "torch_bf16_cl",
                    "image": str(img_path),
                    "K": np.asarray(K).tolist(),
                }
            )
            memory_rows.append(
                {
                    "config": cname,
                    "backend": b,
                    "peak_rss_MB": m.get("peak_rss_mb"),
                    "torch_imported": m.get("torch_imported"),
                    "model_MB": file_mb,
                }
            )
    accuracy = _accuracy_rows(
        cname, cm, info, estimators, int8_dev, run.dataset, run.split, run.accuracy_images, size, run.log
    )
    return latency, memory_rows, accuracy


def bench_inference(
    configs: Sequence[str] = ("hvnet", "pvnet", "hvnet_light"),
    backends: Sequence[str] = BACKENDS,
    *,
    repeats: int = 30,
    warmup: int = 3,
    threads: int = 2,
    num_images: int = 4,
    num_calibration: int = 8,
    bf16: str | bool = "auto",
    memory: bool = True,
    ckpt=None,
    light_ckpt=None,
    dataset=None,
    split: str | None = None,
    accuracy_images: int = 30,
    sizes: dict | None = None,
    out_dir=None,
    progress: bool = True,
) -> dict:
    """Run every configuration × backend (module docstring).  Returns
    ``{"machine", "conv_rate", "latency", "memory", "accuracy", "targets"}`` (lists of rows).

    bf16: ``"auto"`` runs the bf16 backend only on CPUs with AVX512-BF16 / AMX (elsewhere it is
    emulated, minutes per image); True / False force it.  sizes: ``{config: [H, W]}`` overrides
    (e.g. a quick run).  ckpt / light_ckpt: trained checkpoints (full / light architecture).
    dataset: a BOP folder with ground truth for the accuracy table (``split``, default test).
    out_dir: where the exported ``.onnx`` files are kept (default: a temporary folder).
    """
    unknown = [c for c in configs if c not in CONFIGS] + [b for b in backends if b not in BACKENDS]
    if unknown:
        raise ValueError(f"configs/backends: unknown {unknown}; configs {sorted(CONFIGS)}, backends {list(BACKENDS)}")
    if int(repeats) < 1 or int(warmup) < 0:
        raise ValueError(f"repeats ≥ 1 and warmup ≥ 0 required, got {repeats}, {warmup}")
    machine = _machine(threads)
    run_bf16 = machine["amx_or_avx512_bf16"] if bf16 == "auto" else bool(bf16)
    if progress:
        print("[bench_inference] dense-conv rate", file=sys.stderr, flush=True)
    rate = dense_conv_rate(threads=threads)
    tmp = tempfile.TemporaryDirectory(prefix="hvnet_bench_inference_") if out_dir is None else None
    work = Path(tmp.name if tmp else out_dir)
    work.mkdir(parents=True, exist_ok=True)
    run = _Run(
        tuple(backends),
        int(repeats),
        int(warmup),
        int(threads),
        int(num_images),
        int(num_calibration),
        run_bf16,
        bool(memory),
        dataset,
        split,
        int(accuracy_images),
        work,
        rate,
        progress,
    )
    latency, memory_rows, accuracy = [], [], []
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        for cname in configs:
            size = tuple(int(v) for v in (sizes or {}).get(cname, CONFIGS[cname]["size"]))
            cm = build_config_model(cname, light_ckpt if cname == "hvnet_light" else ckpt)
            lat, mem, acc = _bench_config(cname, cm, size, run)
            latency += lat
            memory_rows += mem
            accuracy += acc
    finally:
        torch.set_num_threads(prev_threads)
        if tmp is not None:
            tmp.cleanup()
    return {
        "machine": machine,
        "conv_rate": [rate],
        "latency": latency,
        "memory": memory_rows,
        "accuracy": accuracy,
        "targets": _targets(latency),
    }


def _targets(latency: list[dict]) -> list[dict]:
    """The targets (docs/BENCHMARKS.md), from the rows of this run."""

    def row(config, backend):
        return next(
            (r for r in latency if r["config"] == config and r["backend"] == backend and "median_ms" in r), None
        )

    out = []
    h = row("hvnet", "ort_fp32")
    if h:
        out.append(
            {
                "target": "HVNet graph in onnxruntime fp32 within 2x of its FLOP floor",
                "measured": f"network {h['network_ms']:.0f} ms vs floor {h['floor_ms']:.0f} ms "
                f"= {h['network_over_floor']:.2f}x",
                "met": h["network_over_floor"] <= 2.0,
            }
        )
    t = row("hvnet", "torch")
    onboard = [r for r in (row("hvnet", "ort_fp32"), row("hvnet", "ort_int8")) if r]
    if t and onboard:
        best = min(onboard, key=lambda r: r["median_ms"])
        sp = t["median_ms"] / best["median_ms"]
        out.append(
            {
                "target": "onboard path (fp32 or int8) >= 2x faster than torch eager NCHW, end to end (HVNet)",
                "measured": f"{best['backend']} {best['median_ms']:.0f} ms vs torch {t['median_ms']:.0f} ms "
                f"= {sp:.2f}x",
                "met": sp >= 2.0,
            }
        )
    light = [r for r in (row("hvnet_light", "ort_fp32"), row("hvnet_light", "ort_int8")) if r]
    if light:
        best = max(light, key=lambda r: r["images_per_s"])
        out.append(
            {
                "target": "light configuration (os 16, conf 16-128, 240x320) >= 10 images/s",
                "measured": f"{best['backend']} {best['images_per_s']:.1f} images/s ({best['GFLOP']:.1f} GFLOP)",
                "met": best["images_per_s"] >= 10.0,
            }
        )
    hv, pv = row("hvnet", "ort_fp32"), row("pvnet", "ort_fp32")
    if hv and pv:
        out.append(
            {
                "target": "(comparison) HVNet vs PVNet pipeline, onnxruntime fp32, end to end",
                "measured": f"HVNet {hv['median_ms']:.0f} ms (voting {hv['voting_ms']:.1f}) vs PVNet "
                f"{pv['median_ms']:.0f} ms (RANSAC {pv['voting_ms']:.1f})",
                "met": None,
            }
        )
    return out


def format_inference_report(result: dict) -> str:
    """Markdown: the machine line and the tables."""
    m = result["machine"]
    head = (
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['threads']} threads, torch {m['torch']} (CPU capability "
        f"{m.get('cpu_capability')}, bf16 hardware: {'yes' if m.get('amx_or_avx512_bf16') else 'no'}), "
        f"onnxruntime {m.get('onnxruntime')}; batch 1; latency = median / p90 of the timed calls after warm-up."
    )
    lat_cols = [
        "config",
        "backend",
        "input",
        "median_ms",
        "p90_ms",
        "n",
        "images_per_s",
        "network_ms",
        "voting_ms",
        "pnp_ms",
        "preprocess_ms",
        "GFLOP",
        "floor_ms",
        "network_over_floor",
        "model_MB",
        "note",
    ]
    return "\n".join(
        [
            head,
            "",
            "## Dense-convolution rate (the compute floor's denominator)",
            "",
            rows_table(result["conv_rate"]),
            "",
            "## End-to-end latency and breakdown",
            "",
            rows_table(result["latency"], lat_cols),
            "",
            "## Peak RSS (fresh process per backend)",
            "",
            rows_table(result["memory"]) if result["memory"] else "(not measured)",
            "",
            "## Accuracy cost",
            "",
            rows_table(_uniform(result["accuracy"])),
            "",
            "## Targets",
            "",
            rows_table(result["targets"]),
        ]
    )


def _uniform(rows: list[dict]) -> list[dict]:
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    return [{c: r.get(c) for c in cols} for r in rows]
