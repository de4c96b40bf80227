"""`hvnet export`: checkpoint → one self-contained ``.onnx`` file for the onboard computer.

:func:`export_onnx` is the library function (``hvnet demo`` and the benchmarks call it);
:func:`run_export` is the Hydra entry (``configs/export.yaml``).  One call:

1. reads the checkpoint with :mod:`hvnet.engine.checkpoint` (or takes a model);
2. exports :class:`~hvnet.export.graph.InferenceGraph` with ``torch.onnx.export(dynamo=True)``,
   opset ≥ 18, weights embedded (no external data), **dynamic batch, height and width**
   (traced with a batch of ``example_batch ≥ 2``; the file's input shape is checked to be
   symbolic — the exporter has been seen to fix the batch to 1 silently);
3. writes the metadata of :mod:`hvnet.runtime.metadata` (keypoints, object, input size,
   normalisation, camera, voting, config, version, …) so the runtime needs nothing else;
4. runs the **parity check** (:func:`hvnet.export.parity.parity_check`) on real images —
   a BOP dataset's images when ``dataset`` is given, else a few freshly rendered
   synthetic images of the checkpoint's object (:func:`hvnet.eval.evaluator.make_smoke_dataset`);
   a failed check raises :class:`~hvnet.export.parity.ParityError`, nothing is left at ``output``;
5. ``precision="int8"``: the checked fp32 graph is kept as ``<stem>.fp32.onnx`` and
   quantised (:func:`hvnet.export.quantize.quantize_int8`, calibration on
   ``num_calibration`` further images, disjoint from the parity images); the int8 graph's
   deviation from fp32 on the parity images is measured and stored.  ``"fp16"``: the
   networks run in half precision (for GPUs), checked against fp32 with ``atol_fields``
   (default 2e-2).

Export takes tens of seconds even for a tiny model (the dynamic-shape trace); the
parity check costs one torch and one onnxruntime pass over the parity images.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import tempfile
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

__all__ = ["ExportResult", "export_onnx", "run_export", "load_images", "MIN_OPSET"]

MIN_OPSET = 18
_SPLITS = ("test", "val", "train", "train_pbr")


@dataclass
class ExportResult:
    """What :func:`export_onnx` made.  ``parity``: the fp32/fp16 check's report;
    ``int8``: the int8 graph's deviation from fp32 (None unless ``precision="int8"``);
    ``metadata``: the entries written (decoded); ``fp32_path``: the fp32 graph an int8 file
    was made from."""

    path: Path
    parity: dict
    metadata: dict
    precision: str
    fp32_path: Path | None = None
    int8: dict | None = None
    quantization: dict | None = None
    seconds: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- inputs


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _resolve(source, variant, obj, input_size, normalize, camera_K, config):
    """(model, description dict with the checkpoint's keys) from a path, a checkpoint dict or a model."""
    from hvnet import __version__
    from hvnet.engine.checkpoint import build_model, load_checkpoint
    from hvnet.models import HVNet, PVNet

    cls = {"pvnet": "PVNet", "hvnet": None, None: None}.get(variant, "?")
    if cls == "?":
        raise ValueError(f"variant: expected 'hvnet', 'pvnet' or None, got {variant!r}")
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        ckpt = load_checkpoint(path)
        desc = dict(ckpt, source=str(path), source_sha256=_sha256(path))
        return build_model(ckpt, cls), desc
    if isinstance(source, Mapping):
        return build_model(source, cls), dict(source, source="<checkpoint dict>")
    if isinstance(source, (HVNet, PVNet)):
        if obj is None or "obj_id" not in obj or "diameter_mm" not in obj:
            raise ValueError("obj: exporting a model (not a checkpoint) needs obj={'obj_id', 'diameter_mm', "
                             "'symmetric', 'name'}")
        if source.keypoints_3d is None:
            raise ValueError("source: the model has no keypoints_3d; build it with keypoints_3d=(K, 3) mm")
        model = source
        if variant == "pvnet" and isinstance(source, HVNet):
            model = PVNet.from_stage1(source)
        h, w = (int(v) for v in (input_size or (480, 640)))
        from hvnet.data.dataset import IMAGENET_MEAN, IMAGENET_STD

        desc = {"keypoints_3d": source.keypoints_3d.detach().double().tolist(),
                "object": {"obj_id": int(obj["obj_id"]), "name": str(obj.get("name", f"obj_{int(obj['obj_id']):06d}")),
                           "diameter_mm": float(obj["diameter_mm"]), "symmetric": bool(obj.get("symmetric", False))},
                "input": {"height": h, "width": w,
                          "normalize": dict(normalize or {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)})},
                "camera_K": None if camera_K is None else np.asarray(camera_K, float).reshape(3, 3).tolist(),
                "config": dict(config or {}), "metrics": {}, "hvnet_version": __version__, "source": "<model>"}
        return model.eval(), desc
    raise ValueError(f"source: expected a checkpoint path, a checkpoint dict or an HVNet/PVNet, got {type(source).__name__}")


def _dataset_images(root: Path, split: str | None, obj_id: int, n: int, seed: int) -> tuple[list, np.ndarray, Path]:
    import cv2

    from hvnet.data.bop import BopReader, read_image

    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(2, "dataset folder not found", str(root))
    splits = [split] if split else [s for s in _SPLITS if (root / s).is_dir()]
    if not splits:
        raise FileNotFoundError(2, f"no split folder ({', '.join(_SPLITS)}) in the dataset", str(root))
    reader = BopReader(root, split=splits[0], obj_ids=[int(obj_id)])
    idx = sorted({i for i, _ in reader.samples})
    if not idx:
        raise ValueError(f"dataset: {root}/{splits[0]} has no image of object {obj_id}")
    pick = np.random.default_rng(seed).permutation(len(idx))[:n]
    images = [cv2.cvtColor(read_image(reader.images[idx[j]].rgb_path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
              for j in sorted(pick)]
    sizes = {im.shape for im in images}
    if len(sizes) > 1:
        h, w = images[0].shape[:2]
        images = [im for im in images if im.shape[:2] == (h, w)]
    return images, reader.images[idx[0]].K, root / splits[0]


def load_images(desc: Mapping, n: int, *, dataset=None, split=None, size=None, seed: int = 0,
                workdir=None) -> tuple[list[np.ndarray], np.ndarray | None, str]:
    """``n`` real (H, W, 3) uint8 RGB images of the checkpoint's object for parity / calibration.

    dataset: a BOP folder (its ``split``, default the first of test, val, train, train_pbr;
    images chosen at random with ``seed``), else ``n`` images rendered with ``hvnet synth``'s
    pipeline (background, lighting, noise) at ``size`` (default: the checkpoint's input size)
    of the checkpoint's built-in object.  Returns ``(images, K of the first image, where)``.
    """
    obj = desc["object"]
    if dataset not in (None, ""):
        images, K, where = _dataset_images(Path(str(dataset)), split, int(obj["obj_id"]), n, seed)
        return images, K, str(where)
    from hvnet.data.objects import BUILTIN_OBJECTS

    name = str(obj.get("name", ""))
    if name not in BUILTIN_OBJECTS:
        raise ValueError(f"dataset: the checkpoint's object {name!r} is not a built-in object "
                         f"({sorted(BUILTIN_OBJECTS)}); give a BOP dataset folder holding its images")
    import cv2

    from hvnet.data.bop import BopReader, read_image
    from hvnet.eval.evaluator import make_smoke_dataset

    h, w = (int(v) for v in (size or (desc["input"]["height"], desc["input"]["width"])))
    with tempfile.TemporaryDirectory(prefix="hvnet_export_images_", dir=workdir) as tmp:
        root = make_smoke_dataset(Path(tmp) / "data", name, num_images=n, width=w, height=h, seed=seed,
                                  sequence=False, split="test")
        reader = BopReader(root, split="test")
        images = [cv2.cvtColor(read_image(im.rgb_path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for im in reader.images]
        K = reader.images[0].K
    return images, K, f"{n} synthetic {name} images ({h}x{w}, seed {seed})"


def _bbox_3d(desc: Mapping, dataset, mesh) -> tuple[list, str]:
    """Model-frame 3D box for overlays: a mesh (given, the dataset's, the built-in object's), else the keypoints'."""
    from hvnet.data.mesh import load_mesh
    from hvnet.data.objects import BUILTIN_OBJECTS, builtin_object

    obj = desc["object"]
    verts = None
    if mesh not in (None, ""):
        verts = load_mesh(str(mesh)).vertices
    elif dataset not in (None, ""):
        p = Path(str(dataset)) / "models" / f"obj_{int(obj['obj_id']):06d}.ply"
        if p.is_file():
            verts = load_mesh(p).vertices
    if verts is None and obj.get("name") in BUILTIN_OBJECTS:
        verts = builtin_object(obj["name"]).mesh.vertices
    src = "mesh"
    if verts is None:
        verts, src = np.asarray(desc["keypoints_3d"], float), "keypoints"
    v = np.asarray(verts, dtype=np.float64)
    return [v.min(0).tolist(), v.max(0).tolist()], src


# ----------------------------------------------------------------------------- export


def _trace(graph, example: torch.Tensor, opset: int, dynamic: bool = True):
    """torch.onnx.export (dynamo) with dynamic batch / height / width (or the example's static
    shape) → onnx.ModelProto."""
    dims = {0: torch.export.Dim("batch", min=1), 2: torch.export.Dim("height", min=2),
            3: torch.export.Dim("width", min=2)} if dynamic else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(graph, (example,), dynamo=True, dynamic_shapes={"image": dims} if dims else None,
                                 opset_version=int(opset), input_names=["image"],
                                 output_names=list(graph.output_names), external_data=False, optimize=True,
                                 verbose=False)
    return prog.model_proto


def _check_dynamic(proto) -> list:
    shape = [d.dim_param or d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim]
    if len(shape) != 4 or any(not isinstance(shape[i], str) or not shape[i] for i in (0, 2, 3)) or shape[1] != 3:
        raise RuntimeError(f"export: the ONNX input shape came out as {shape}; batch, height and width must be "
                           "symbolic (the exporter specialised a dimension)")
    return shape


def _write(proto, path: Path, entries: Mapping) -> None:
    from hvnet.common.io import atomic_write
    from hvnet.runtime.metadata import encode_metadata

    del proto.metadata_props[:]
    for key, value in encode_metadata(dict(entries)).items():
        proto.metadata_props.add(key=key, value=value)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(proto.SerializeToString()))


def _metadata(desc, model, variant, precision, input_format, opset, shape, bbox, bbox_src, camera_K, extra) -> dict:
    from hvnet import __version__
    from hvnet.runtime.metadata import FORMAT, FORMAT_VERSION

    obj = desc["object"]
    stride = int(model.stage1.output_stride)
    norm = desc["input"].get("normalize")
    if not norm:
        from hvnet.data.dataset import IMAGENET_MEAN, IMAGENET_STD

        norm = {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)}
    kp = np.asarray(desc["keypoints_3d"], dtype=np.float64)
    return {
        "hvnet_format": FORMAT, "hvnet_format_version": FORMAT_VERSION, "hvnet_version": __version__,
        "model_name": desc.get("model", {}).get("class", type(model).__name__), "variant": variant,
        "precision": precision, "num_keypoints": int(kp.shape[0]), "keypoints_3d": kp,
        "obj_id": int(obj["obj_id"]), "object_name": str(obj.get("name", "")),
        "diameter_mm": float(obj["diameter_mm"]), "symmetric": bool(obj.get("symmetric", False)),
        "bbox_3d": bbox, "bbox_3d_source": bbox_src,
        "input_size": [int(desc["input"]["height"]), int(desc["input"]["width"])], "input_format": input_format,
        "normalize": {"mean": [float(v) for v in norm["mean"]], "std": [float(v) for v in norm["std"]]},
        "output_stride": stride, "min_size": 2 * stride,
        "camera_K": None if camera_K is None else np.asarray(camera_K, float).reshape(3, 3),
        "voting": dict(getattr(model, "voting", {}) or {}),
        "outputs": list(extra["outputs"]), "config": desc.get("config") or {}, "metrics": desc.get("metrics") or {},
        "export": {"opset": int(opset), "input_shape": shape, "source": desc.get("source"),
                   "source_sha256": desc.get("source_sha256"), "checkpoint_hvnet_version": desc.get("hvnet_version"),
                   "torch": torch.__version__, "date": datetime.datetime.now().isoformat(timespec="seconds"),
                   "include_voting": extra["include_voting"], "dynamic": extra["dynamic"],
                   "images": extra["images_from"]},
    }


def _int8_deviation(int8_path, fp32_path, images, variant, input_format: str = "uint8") -> dict:
    """int8 vs fp32 onnxruntime outputs on the same images (mean / max |Δ| of the fields,
    mask agreement at 0.5, keypoint shifts)."""
    from hvnet.export.parity import FIELDS, _batch, run_onnx

    x = _batch(images)
    a, b = (run_onnx(p, x, input_format) for p in (fp32_path, int8_path))
    rep = {"images": len(images)}
    for f in FIELDS:
        if f in a:
            d = np.abs(a[f].astype(np.float64) - b[f])
            rep[f"{f}_mean_abs"], rep[f"{f}_max_abs"] = float(d.mean()), float(d.max())
    rep["mask_agreement"] = float(np.mean((a["mask"] > 0.5) == (b["mask"] > 0.5)))
    if variant == "hvnet" and "keypoints" in a:
        both = a["valid"].astype(bool) & b["valid"].astype(bool)
        e = np.linalg.norm(a["keypoints"] - b["keypoints"], axis=-1)[both]
        rep.update(keypoints_shift_median_px=float(np.median(e)) if e.size else None,
                   keypoints_shift_max_px=float(e.max()) if e.size else None,
                   keypoints_within_1px=float(np.mean(e <= 1.0)) if e.size else None)
    return rep


def export_onnx(source, output, *, variant: str | None = None, precision: str = "fp32", input_format: str = "uint8",
                opset: int = MIN_OPSET, include_voting: bool = True, dynamic: bool = True, example_batch: int = 2,
                images: Sequence[np.ndarray] | None = None, calibration_images: Sequence[np.ndarray] | None = None,
                dataset=None, split: str | None = None, num_images: int = 4, num_calibration: int = 16,
                image_size: Sequence[int] | None = None, parity: bool = True, atol_fields: float | None = None,
                atol_px: float = 0.05, max_near_tie_fraction: float = 0.05, int8_exclude: Sequence[str] | None = None,
                obj: Mapping | None = None, input_size=None, normalize: Mapping | None = None, camera_K=None,
                config: Mapping | None = None, mesh=None, seed: int = 0, threads: int | None = None,
                progress: bool = True) -> ExportResult:
    """Export a checkpoint (path or dict) or an HVNet / PVNet to ``output`` (module docstring).

    variant: ``"hvnet"`` (whole graph with Hough voting) or ``"pvnet"`` (stage 1; RANSAC in the
    runtime); None: the checkpoint's own class.  precision: ``"fp32"`` | ``"int8"`` | ``"fp16"``.
    input_format: ``"uint8"`` RGB 0–255 (default) or ``"float32"`` RGB in [0, 1].
    dynamic: symbolic batch / height / width (default); False: fixed to the parity images' size
    and ``example_batch`` (a fixed camera; the trace is several times faster).
    images / calibration_images: (H, W, 3) uint8 RGB for the parity check / int8 calibration;
    None: :func:`load_images` (``dataset``/``split``, else synthetic at ``image_size``).
    atol_fields: field tolerance (default 1e-4, fp16 2e-2); atol_px: keypoint tolerance.
    obj / input_size / normalize / camera_K / config: describe a bare model (checkpoints carry them).
    mesh: a mesh file for the overlay box (default: the dataset's or built-in object's).
    Returns :class:`ExportResult`; raises ``ParityError`` when the check fails.
    """
    from tqdm import tqdm

    from hvnet.export.graph import InferenceGraph
    from hvnet.export.parity import parity_check, torch_reference, _batch
    from hvnet.export.quantize import DEFAULT_EXCLUDE, quantize_int8

    if precision not in ("fp32", "int8", "fp16"):
        raise ValueError(f"precision: expected 'fp32', 'int8' or 'fp16', got {precision!r}")
    if int(opset) < MIN_OPSET:
        raise ValueError(f"opset: must be ≥ {MIN_OPSET}, got {opset}")
    if dynamic and int(example_batch) < 2:
        raise ValueError(f"example_batch: must be ≥ 2 (a batch of 1 lets the exporter fix it), got {example_batch}")
    output = Path(output)
    if output.suffix != ".onnx":
        raise ValueError(f"output: expected a .onnx file name, got {output}")
    times = {}
    t0 = time.perf_counter()
    model, desc = _resolve(source, variant, obj, input_size, normalize, camera_K, config)
    model = model.float().cpu().eval()
    from hvnet.models import HVNet

    variant = variant or ("hvnet" if isinstance(model, HVNet) else "pvnet")
    if variant == "hvnet" and not isinstance(model, HVNet):
        raise ValueError(f"variant: 'hvnet' needs an HVNet checkpoint (confidence net + Hough voting), "
                         f"this one holds a {type(model).__name__}; use variant=pvnet")
    norm = desc["input"].get("normalize") or None
    steps = ["images", "export", "parity"] + (["int8"] if precision == "int8" else [])
    bar = tqdm(total=len(steps), desc="hvnet export", unit="step", disable=not progress)

    # -- images: parity (+ calibration, disjoint)
    bar.set_postfix_str("images")
    n_cal = int(num_calibration) if precision == "int8" and calibration_images is None else 0
    images_from = "given"
    K_data = None
    if images is None or n_cal:
        loaded, K_data, images_from = load_images(desc, int(num_images) + n_cal, dataset=dataset, split=split,
                                                  size=image_size, seed=seed)
        if images is None:
            images = loaded[:int(num_images)]
        if n_cal:
            calibration_images = loaded[-n_cal:]
    images = list(images)
    times["images_s"] = time.perf_counter() - t0
    bar.update()

    # -- trace and write
    bar.set_postfix_str("torch.onnx.export")
    t = time.perf_counter()
    graph_precision = "fp16" if precision == "fp16" else "fp32"
    graph = InferenceGraph(model, variant, input_format, norm, graph_precision, include_voting).eval()
    x_all = _batch(images)
    n_example = int(example_batch) if dynamic else 1  # a static graph runs one image at a time
    reps = -(-n_example // len(x_all))
    example = torch.from_numpy(np.concatenate([x_all] * reps)[:n_example])
    if input_format == "float32":
        example = example.float() / 255.0
    proto = _trace(graph, example, opset, dynamic)
    shape = _check_dynamic(proto) if dynamic else [int(v) for v in example.shape]
    bbox, bbox_src = _bbox_3d(desc, dataset, mesh)
    camera = desc.get("camera_K") if desc.get("camera_K") is not None else K_data
    entries = _metadata(desc, model, variant, graph_precision, input_format, opset, shape, bbox, bbox_src, camera,
                        {"outputs": graph.output_names, "include_voting": include_voting, "images_from": images_from,
                         "dynamic": bool(dynamic)})
    graph_path = output.with_name(output.stem + ".fp32.onnx") if precision == "int8" else output
    tmp_path = graph_path.with_name(f".{graph_path.name}.unchecked")
    _write(proto, tmp_path, entries)
    times["export_s"] = time.perf_counter() - t
    bar.update()

    # -- parity (a failure leaves nothing at graph_path)
    bar.set_postfix_str("parity")
    t = time.perf_counter()
    ref = torch_reference(model, x_all, norm or entries["normalize"], variant)
    tol = atol_fields if atol_fields is not None else (2e-2 if graph_precision == "fp16" else 1e-4)
    try:
        report = parity_check(tmp_path, model, images, normalize=entries["normalize"], variant=variant,
                              input_format=input_format, atol_fields=tol, atol_px=atol_px,
                              check_keypoints=graph_precision == "fp32", max_near_tie_fraction=max_near_tie_fraction,
                              threads=threads, raise_on_fail=bool(parity), reference=ref)
    except Exception:
        tmp_path.unlink(missing_ok=True)
        raise
    report["images_from"] = images_from
    entries["parity"] = report
    _write(proto, graph_path, entries)
    tmp_path.unlink(missing_ok=True)
    times["parity_s"] = time.perf_counter() - t
    bar.update()
    result = ExportResult(path=graph_path, parity=report, metadata=entries, precision=graph_precision, seconds=times)

    if precision == "int8":
        bar.set_postfix_str("int8")
        t = time.perf_counter()
        q = quantize_int8(graph_path, output, calibration_images, input_format=input_format,
                          exclude=DEFAULT_EXCLUDE if int8_exclude is None else tuple(int8_exclude), progress=progress)
        dev = _int8_deviation(output, graph_path, images, variant, input_format)
        import onnx

        qp = onnx.load(str(output))
        meta = {p.key: p.value for p in qp.metadata_props}
        par = json.loads(meta["parity"])
        par["int8_vs_fp32"] = dev
        entries_int8 = dict(entries, precision="int8", parity=par, export=json.loads(meta["export"]))
        _write(qp, output, entries_int8)
        times["int8_s"] = time.perf_counter() - t
        bar.update()
        result = ExportResult(path=output, parity=report, metadata=entries_int8, precision="int8",
                              fp32_path=graph_path, int8=dev, quantization=q, seconds=times)
    bar.close()
    times["total_s"] = time.perf_counter() - t0
    return result


def run_export(cfg) -> dict:
    """`hvnet export` (Hydra, ``configs/export.yaml``): prints and returns a summary dict."""
    from omegaconf import DictConfig, OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    if c.get("ckpt") in (None, ""):
        raise ValueError("ckpt: required, e.g. `hvnet export ckpt=outputs/train/…/checkpoints/best.pt output=model.onnx`")
    p = c.get("parity") or {}
    q = c.get("int8") or {}
    res = export_onnx(
        c["ckpt"], c["output"], variant=c.get("variant"), precision=str(c.get("precision", "fp32")),
        input_format=str(c.get("input_format", "uint8")), opset=int(c.get("opset", MIN_OPSET)),
        include_voting=bool(c.get("include_voting", True)), dynamic=bool(c.get("dynamic", True)),
        example_batch=int(c.get("example_batch", 2)),
        dataset=p.get("dataset"), split=p.get("split"), num_images=int(p.get("num_images", 4)),
        image_size=p.get("image_size"), parity=bool(p.get("enabled", True)), atol_fields=p.get("atol_fields"),
        atol_px=float(p.get("atol_px", 0.05)), max_near_tie_fraction=float(p.get("max_near_tie_fraction", 0.05)),
        num_calibration=int(q.get("num_calibration", 16)), int8_exclude=q.get("exclude"), mesh=c.get("mesh"),
        seed=int(c.get("seed", 0)), threads=c.get("threads"), progress=bool(c.get("progress", True)))
    size_mb = res.path.stat().st_size / 2**20
    summary = {"output": str(res.path), "precision": res.precision, "size_mb": round(size_mb, 2),
               "variant": res.metadata["variant"], "parity": res.parity, "int8_vs_fp32": res.int8,
               "fp32_path": None if res.fp32_path is None else str(res.fp32_path), "seconds": res.seconds}
    par = res.parity
    line = (f"hvnet export: {res.path} ({size_mb:.1f} MB, {res.metadata['variant']}, {res.precision}); parity on "
            f"{par['images']} images {par['size'][0]}x{par['size'][1]}: "
            + ", ".join(f"{k} max|Δ| {v:.2g}" for k, v in par["max_abs"].items()))
    if "keypoints_max_px" in par:
        line += f", keypoints max {par['keypoints_max_px']:.3g} px ({par.get('near_ties', 0)} near ties)"
    print(line + (" — passed" if par["passed"] else " — FAILED (parity.enabled=false)"))
    if res.int8 is not None:
        print("int8 vs fp32: " + ", ".join(f"{k} {v:.3g}" for k, v in res.int8.items() if isinstance(v, float)))
    return summary
