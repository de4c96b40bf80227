"""``hvnet demo``: the whole framework on its built-in default, small enough for a CPU.

Stages (each the library function the dedicated command runs, only smaller):

1. **data** — ``hvnet synth``: seed 001's docking ring (8 sparse circle keypoints + centre) under
   halogen lighting, a ``train`` and a ``test`` split in BOP layout under ``OUT/data``;
2. **train** — ``hvnet train``: HVNet (stage 1 + confidence net, seed 001's loss) for a few
   epochs or ``train.time_budget_min``; the PVNet baseline is RANSAC voting on the *same*
   stage 1 (the fair comparison), or its own separately trained PVNet with ``pvnet.train=true``;
3. **eval** — ``hvnet eval``: both methods on the held-out test split (ADD(-S), 2D projection,
   errors, EPnP / EPnP + refine / uncertainty-weighted columns) → ``metrics.json``, ``metrics.md``,
   CSVs, error CDFs, overlays in OUT;
4. **export** — ``hvnet export``: one self-contained ``OUT/model.onnx``, parity-checked
   against PyTorch on test images (a failure stops the demo);
5. **onboard** — :class:`hvnet.runtime.PoseEstimator` (onnxruntime + numpy only) on the held-out
   images: poses, errors against the ground truth, latency, overlays in ``OUT/onboard/``;

then ``OUT/report.md`` ties it together.  ``hvnet demo out_dir=DIR data.train_images=N
train.epochs=E train.time_budget_min=M`` scales it (``configs/demo.yaml``).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

__all__ = ["run_demo", "demo"]

log = logging.getLogger(__name__)


def _compose(config_name: str, overrides: list[str]):
    """A packaged config composed with its defaults (works inside and outside a Hydra app)."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return compose(config_name=config_name, overrides=overrides)
    with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
        return compose(config_name=config_name, overrides=overrides)


def _q(v) -> str:
    """A Hydra override value: lists/dicts as flow YAML."""
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_q(x) for x in v) + "]"
    if v is None:
        return "null"
    return str(v)


def _synth(c: dict, out: Path, split: str, n: int, seed: int) -> None:
    from omegaconf import OmegaConf

    from hvnet.common.config import packaged_config
    from hvnet.data.synth import synthesize

    d = c["data"]
    w, h = int(d["width"]), int(d["height"])
    f = float(d["focal_px"])
    cfg = packaged_config("synth", [f"object={c['object']}", f"num_images={n}", f"out_dir={out}", f"split={split}",
                                    f"seed={seed}", f"width={w}", f"height={h}", f"lighting={d['lighting']}",
                                    f"workers={int(d['workers'])}", f"progress={str(bool(c['progress'])).lower()}"])
    poses = d.get("poses") or {}
    for key, value in poses.items():  # e.g. the approach corridor: mode=euler + euler_deg ranges
        OmegaConf.update(cfg, f"poses.{key}", value, merge=True)
    cfg.camera = {"fx": f, "fy": f, "cx": (w - 1) / 2.0, "cy": (h - 1) / 2.0}
    synthesize(cfg)


def _train(c: dict, data_root: Path, out: Path, model: str) -> dict:
    from hvnet.engine.train import train

    t = c["train"]
    overrides = [
        f"model={model}", f"data.root={data_root}", "data.split=train", "data.obj_id=1",
        f"data.input_size={_q(t['input_size'])}", f"data.batch_size={int(t['batch_size'])}",
        f"data.num_workers={int(t['num_workers'])}", "data.val.val_every=8", "data.val.max_images=16",
        f"trainer.epochs={int(t['epochs'])}", f"trainer.time_budget_min={_q(t['time_budget_min'])}",
        f"trainer.limit_train_batches={_q(t['limit_train_batches'])}", "trainer.device=cpu",
        f"trainer.threads={_q(t['threads'])}", f"trainer.progress={str(bool(c['progress'])).lower()}",
        f"optim.lr={float(t['lr'])}", "sched=cosine", f"seed={int(c['seed'])}", f"out_dir={out}",
        f"model.backbone.output_stride={int(t['output_stride'])}", "logger.image_every=50",
        f"data.sigma_px={float(t.get('sigma_px', 1.0))}",
        f"data.augment.rotation_deg={float(t.get('augment_rotation_deg', 30.0))}",
    ]
    if model == "hvnet" and t.get("confidence_channels"):
        overrides.append(f"+model.confidence.channels={_q(t['confidence_channels'])}")
    overrides += [f"model.stage1.fc_dim={int(t['fc_dim'])}", f"model.stage1.decoder_channels={_q(t['decoder_channels'])}"]
    return train(_compose("train", overrides))


def _eval(c: dict, ckpt: Path, data_root: Path, out: Path, pvnet_ckpt: Path | None) -> dict:
    from hvnet.eval.evaluator import run_eval

    e = c["eval"]
    overrides = [f"ckpt={ckpt}", f"data.root={data_root}", "data.split=test", "data.obj_id=1", f"out_dir={out}",
                 f"pnp={_q(e['pnp'])}", f"progress={str(bool(c['progress'])).lower()}", "device=cpu",
                 f"num_overlays={int(e['num_overlays'])}"]
    if pvnet_ckpt is not None:
        overrides.append(f"pvnet_ckpt={pvnet_ckpt}")
    return run_eval(_compose("eval", overrides))


def _onboard(c: dict, onnx_path: Path, data_root: Path, out: Path) -> dict:
    """The onboard runtime on the held-out images: pose errors vs ground truth, latency, overlays."""
    import cv2

    from hvnet.data.bop import BopReader
    from hvnet.eval.metrics import add, proj2d, rotation_error_deg, translation_error
    from hvnet.runtime import PoseEstimator
    from hvnet.runtime.overlay import draw_pose_overlay

    est = PoseEstimator(onnx_path, threads=c["onboard"].get("threads"))
    src = BopReader(data_root, split="test", obj_ids=[1])
    mesh = src.mesh(1)
    pts = np.asarray(mesh.vertices)
    diameter = float(src.models_info[1]["diameter"])
    n = min(int(c["onboard"]["num_images"]), len(src))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(n):
        s = src.get_sample(i)
        r = est.estimate(s.rgb, s.K)
        row = {"index": i, "source": s.source, "status": r.status, "total_ms": r.timings.get("total"),
               "network_ms": r.timings.get("network"), "pnp_ms": r.timings.get("pnp")}
        if r.success:
            row.update(add_mm=add(r.R, r.t, s.R_m2c, s.t_m2c, pts), proj2d_px=proj2d(r.R, r.t, s.R_m2c, s.t_m2c, pts, s.K),
                       rot_err_deg=float(rotation_error_deg(r.R, s.R_m2c)),
                       trans_err_mm=float(translation_error(r.t, s.t_m2c)))
        rows.append(row)
        if i < int(c["onboard"]["num_overlays"]):
            img = draw_pose_overlay(s.rgb, r, s.K, getattr(est.info, "bbox_3d", None), est.info.keypoints_3d)
            cv2.imwrite(str(out / f"{i:03d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    ok = [r for r in rows if r["status"] == "ok"]
    lat = [r["total_ms"] for r in rows[1:] or rows]  # the first call includes onnxruntime's warm-up
    summary = {
        "images": n, "ok": len(ok),
        "add_recall": float(np.mean([r["add_mm"] < 0.1 * diameter for r in ok] + [False] * (n - len(ok)))) if n else 0.0,
        "proj2d_recall": float(np.mean([r["proj2d_px"] < 5.0 for r in ok] + [False] * (n - len(ok)))) if n else 0.0,
        "latency_ms_median": float(np.median(lat)) if lat else None,
        "latency_ms_p90": float(np.percentile(lat, 90)) if lat else None,
        "providers": list(est.providers), "rows": rows,
    }
    (out / "onboard.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary


def _fmt(v, f=".3f") -> str:
    return "–" if v is None else (format(v, f) if isinstance(v, (int, float)) else str(v))


def _poses_text(poses: dict) -> str:
    if poses.get("mode") == "euler":
        e = poses.get("euler_deg", {})
        return "an approach corridor (" + ", ".join(f"{k} {v[0]:g}…{v[1]:g}°" for k, v in e.items()) + ")"
    return "the view sphere (configs/synth.yaml)"


def _report(out: Path, c: dict, timings: dict, train_summ: dict, eval_res: dict, export_res, onboard: dict,
            pvnet_summ: dict | None) -> Path:
    m = eval_res["metrics"]
    lines = [
        "# hvnet demo report", "",
        f"Seed 001's docking ring ({c['object']}), {c['data']['train_images']} training and "
        f"{c['data']['test_images']} held-out test renders at {c['data']['width']}×{c['data']['height']} "
        f"({c['data']['lighting']} lighting), dataset in `data/` (BOP layout); poses: "
        f"{_poses_text(c['data'].get('poses') or {})}.", "",
        "Everything below was measured in this run. A few CPU minutes of training from random",
        "initialisation give a weak model: the point is that every stage is real and connected.", "",
        "## Stages", "", "| stage | seconds |", "|---|---|",
    ]
    lines += [f"| {k} | {v:.1f} |" for k, v in timings.items()]
    lines += ["", "## Training", "",
              f"HVNet: {train_summ['epochs']} epochs, {train_summ['steps']} steps in {train_summ['seconds']:.0f} s "
              f"(input {c['train']['input_size']}, batch {c['train']['batch_size']}, output stride "
              f"{c['train']['output_stride']}); last validation ADD(-S) recall "
              f"{_fmt(train_summ['val'].get('add_s_recall'))}, keypoint error {_fmt(train_summ['val'].get('kp_err_px'), '.2f')} px.",
              ""]
    if pvnet_summ is not None:
        lines += [f"PVNet (own training, same budget): {pvnet_summ['epochs']} epochs, {pvnet_summ['steps']} steps.", ""]
    else:
        lines += ["PVNet baseline: RANSAC voting on HVNet's stage 1 (same network, same data: the fair comparison).", ""]
    lines += ["## Evaluation on the held-out test split (`metrics.json`, `metrics.md`)", "",
              "| method | ADD(-S) recall | 2D proj recall | rot. err. median (°) | trans. err. median (mm) | kp err. mean (px) | images |",
              "|---|---|---|---|---|---|---|"]
    for name, v in m.items():
        if isinstance(v, dict) and "add_s_recall" in v:
            lines.append(f"| {name} | {_fmt(v['add_s_recall'])} | {_fmt(v['proj2d_recall'])} | "
                         f"{_fmt(v.get('rot_err_deg_median'), '.2f')} | {_fmt(v.get('trans_err_mm_median'), '.1f')} | "
                         f"{_fmt(v.get('kp_err_px_mean'), '.2f')} | {v.get('num_images')} |")
    lines += ["", "Full tables (PnP variants as columns, runtime): `metrics.md`; plots: `plots/`; overlays: `overlays/`.", ""]
    par = export_res.parity if export_res is not None else {}
    lines += ["## Export (`model.onnx`)", "",
              f"Size {Path(export_res.path).stat().st_size / 1e6:.1f} MB, precision {export_res.precision}; parity "
              f"against PyTorch on test images: {json.dumps({k: v for k, v in par.items() if not isinstance(v, (list, dict))}, default=str)}.",
              "", "## Onboard runtime (onnxruntime + numpy, no torch)", "",
              f"{onboard['ok']}/{onboard['images']} poses; ADD recall {_fmt(onboard['add_recall'])}, 2D proj recall "
              f"{_fmt(onboard['proj2d_recall'])}; latency median {_fmt(onboard['latency_ms_median'], '.1f')} ms, "
              f"p90 {_fmt(onboard['latency_ms_p90'], '.1f')} ms ({', '.join(onboard['providers'])}). "
              "Overlays: `onboard/`.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def demo(cfg) -> dict:
    """Run every stage (module docstring); returns the paths and summaries."""
    from omegaconf import OmegaConf

    from hvnet.export.onnx import export_onnx

    c = OmegaConf.to_container(cfg, resolve=True) if not isinstance(cfg, dict) else cfg
    out = Path(str(c["out_dir"]))
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / "data"
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if not (data_root / "test" / "000000" / "scene_gt.json").is_file():
        _synth(c, data_root, "train", int(c["data"]["train_images"]), int(c["seed"]))
        _synth(c, data_root, "test", int(c["data"]["test_images"]), int(c["seed"]) + 1000)
    timings["data (synth)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    hv = _train(c, data_root, out / "train_hvnet", "hvnet")
    timings["train HVNet"] = time.perf_counter() - t0
    pv_ckpt, pv = None, None
    if c["pvnet"]["train"]:
        t0 = time.perf_counter()
        pv = _train(c, data_root, out / "train_pvnet", "pvnet")
        pv_ckpt = Path(pv["checkpoints"]["best"])
        timings["train PVNet"] = time.perf_counter() - t0
    ckpt = Path(hv["checkpoints"]["best"])

    t0 = time.perf_counter()
    ev = _eval(c, ckpt, data_root, out, pv_ckpt)
    timings["eval"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    x = c["export"]
    ex = export_onnx(ckpt, out / "model.onnx", precision=str(x["precision"]), dataset=data_root, split="test",
                     num_images=int(x["parity_images"]), dynamic=bool(x["dynamic"]), progress=bool(c["progress"]))
    timings["export + parity"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    ob = _onboard(c, out / "model.onnx", data_root, out / "onboard")
    timings["onboard runtime"] = time.perf_counter() - t0
    report = _report(out, c, timings, hv, ev, ex, ob, pv)
    (out / "timings.json").write_text(json.dumps(timings, indent=1))
    print(report.read_text())
    print(f"hvnet demo: report in {report}")
    return {"out_dir": out, "report": report, "metrics": ev["metrics"], "train": hv, "export": ex, "onboard": ob,
            "timings": timings}


def run_demo(cfg) -> dict:
    """The ``hvnet demo`` entry (Hydra, ``configs/demo.yaml``)."""
    return demo(cfg)
