"""``hvnet demo``: the whole framework on its built-in default, small enough for a CPU.

Stages (each the app the dedicated command runs, on its own packaged config with the
overrides of ``configs/demo.yaml`` ``stages:``):

1. **data** — ``hvnet synth``: the HVNet paper's docking ring (8 sparse circle keypoints +
   centre) under halogen lighting, a ``train`` and a ``test`` split in BOP layout under ``OUT/data``;
2. **train** — ``hvnet train``: HVNet (stage 1 + confidence net, the HVNet paper's loss) on
   zoom-in crops of the ring's box (``train.zoom``, ``train.zoom_size``) with its whole-frame
   localiser, for a few epochs or ``train.time_budget_min``; the PVNet baseline is RANSAC voting on the *same*
   stage 1 (the fair comparison), or its own separately trained PVNet with ``pvnet.train=true``;
3. **eval** — ``hvnet eval``: both methods on the held-out test split's whole frames (pass 1
   localises, pass 2 runs on the crop; again with ground-truth boxes, ``crop=gt``, as the
   oracle-localisation ablation in ``eval_crop_gt/``) (ADD(-S), 2D projection,
   errors; the PnP variants of ``eval.pnp`` as columns, the first — the uncertainty-weighted pose fitted to the
   network's mask too, ``weighted_mask`` — the report's and the exported file's) → ``metrics.json``,
   ``metrics.md``, CSVs, error CDFs, overlays in OUT;
4. **export** — ``hvnet export``: one self-contained ``OUT/model.onnx``, parity-checked
   against PyTorch on test images (a failure stops the demo);
5. **onboard** — :class:`hvnet.runtime.PoseEstimator` (onnxruntime + numpy only) on the held-out
   images: poses, errors against the ground truth, latency, overlays in ``OUT/onboard/``;

then ``OUT/report.md`` ties it together.  ``hvnet demo out_dir=DIR data.train_images=N
train.epochs=E train.time_budget_min=M`` scales it (``configs/demo.yaml``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from hvnet.apps.eval import run_eval
from hvnet.apps.export import export_from_config
from hvnet.apps.train import train_from_config
from hvnet.common.config import load_config, override_value
from hvnet.common.plain import to_plain
from hvnet.common.tables import fmt_number, markdown_table
from hvnet.data.io.bop import BopReader, read_keypoints_json
from hvnet.data.synth.config import SynthConfig
from hvnet.data.synth.objects import BUILTIN_OBJECTS
from hvnet.data.synth.scenes import synthesize
from hvnet.eval.metrics import (
    ADD_RECALL_FRACTION,
    PROJ2D_RECALL_PX,
    add,
    add_recall,
    proj2d,
    proj2d_recall,
    rotation_error_deg,
    translation_error,
)
from hvnet.geometry.pnp import is_coplanar
from hvnet.pose import PNP_VARIANTS, pnp_spec
from hvnet.runtime import PoseEstimator
from hvnet.runtime.overlay import draw_pose_overlay

__all__ = [
    "run_demo",
    "demo",
    "demo_config",
    "mapping_overrides",
    "stage_config",
    "synth_config",
    "mirror_line",
    "keypoint_pnp",
    "STAGE_CONFIGS",
]

#: What ``configs/demo.yaml`` must hold beside ``stages``.
_REQUIRED = ("object", "units", "seed", "out_dir", "progress", "data", "pvnet", "onboard", "stages")
#: The stage blocks of ``configs/demo.yaml`` ``stages:`` → the packaged config each overrides.
STAGE_CONFIGS = {"synth": "synth", "train": "train", "train_hvnet": "train", "eval": "eval", "export": "export"}
#: The test split is rendered with the demo's seed plus this.
TEST_SEED_OFFSET = 1000


# ----------------------------------------------------------------------------- configs


def mapping_overrides(mapping: Mapping, prefix: str = "") -> list[str]:
    """A nested mapping → ``key.sub=value`` Hydra overrides (lists are values; an empty mapping gives none).

    ``{"trainer": {"epochs": 2}, "sched": "cosine"}`` → ``["trainer.epochs=2", "sched=cosine"]``
    (a top-level string value of a config group is that group's choice, as on the command line).
    """
    if not isinstance(mapping, Mapping):
        raise ValueError(f"{prefix or 'stages'}: expected a mapping of config keys, got {type(mapping).__name__}")
    out = []
    for key, value in mapping.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            out += mapping_overrides(value, name)
        else:
            out.append(f"{name}={override_value(value)}")
    return out


def stage_config(
    c: Mapping, stage: str, wiring: Sequence[str] = (), blocks: Sequence[str] | None = None, choices: Sequence[str] = ()
):
    """The packaged config of ``stage`` (:data:`STAGE_CONFIGS`) composed with ``choices`` (config
    groups, e.g. ``model=pvnet``), the ``c["stages"]`` blocks ``blocks`` (default: the stage's own)
    and then ``wiring`` (``key=value``: the paths, counts and seeds the demo decides) — a
    DictConfig for that stage's app."""
    overrides = list(choices)
    for name in blocks or (stage,):
        overrides += mapping_overrides(c["stages"].get(name) or {})
    return load_config(STAGE_CONFIGS[stage], overrides + list(wiring))


def demo_config(cfg) -> dict:
    """A composed ``configs/demo.yaml`` (interpolations resolved) or a plain mapping → a checked plain dict."""
    if not isinstance(cfg, Mapping):
        raise ValueError(f"cfg: expected a config mapping (configs/demo.yaml), got {type(cfg).__name__}")
    c = to_plain(cfg, "cfg")
    missing = [k for k in _REQUIRED if k not in c]
    if missing:
        raise ValueError(f"cfg: missing {missing} (configs/demo.yaml)")
    unknown = sorted(set(c["stages"]) - set(STAGE_CONFIGS))
    if unknown:
        raise ValueError(f"stages: unknown stage(s) {unknown}; known: {sorted(STAGE_CONFIGS)}")
    return c


@dataclass(frozen=True)
class StageConfigs:
    """The composed config of every stage (the report reads what actually ran)."""

    synth_train: SynthConfig
    synth_test: SynthConfig
    train_hvnet: object  # DictConfig of configs/train.yaml
    train_pvnet: object | None


# ----------------------------------------------------------------------------- stages


def synth_config(c: Mapping, out: Path, split: str, n: int, seed: int) -> SynthConfig:
    """The ``hvnet synth`` config of one split into ``out``, the principal point at the image centre."""
    wiring = [
        f"num_images={int(n)}",
        f"out_dir={override_value(Path(out))}",
        f"split={override_value(str(split))}",
        f"seed={int(seed)}",
    ]
    cfg = SynthConfig.from_mapping(stage_config(c, "synth", wiring))
    return replace(cfg, camera=replace(cfg.camera, cx=(cfg.width - 1) / 2.0, cy=(cfg.height - 1) / 2.0))


def synth_stage(c: Mapping, out: Path, split: str, n: int, seed: int) -> SynthConfig:
    """``hvnet synth`` of one split into ``out``; returns the config it ran."""
    cfg = synth_config(c, out, split, n, seed)
    synthesize(cfg)
    return cfg


def train_stage(c: Mapping, data_root: Path, out: Path, model: str):
    """``hvnet train`` of ``model`` (hvnet | pvnet) on ``data_root``'s train split; (summary, config)."""
    cfg = stage_config(
        c,
        "train",
        [f"data.root={override_value(Path(data_root))}", f"out_dir={override_value(Path(out))}"],
        blocks=("train", "train_hvnet") if model == "hvnet" else ("train",),
        choices=[f"model={override_value(str(model))}"],
    )
    return train_from_config(cfg), cfg


def eval_stage(
    c: Mapping, ckpt: Path, data_root: Path, out: Path, pvnet_ckpt: Path | None, crop: str | None = None
) -> dict:
    """``hvnet eval`` of the checkpoint(s) on ``data_root``'s test split, reports into ``out``
    (``crop``: the eval config's ``crop`` key, None: its default — a zoom-in model's localiser)."""
    wiring = [
        f"ckpt={override_value(Path(ckpt))}",
        f"data.root={override_value(Path(data_root))}",
        f"out_dir={override_value(Path(out))}",
    ]
    if pvnet_ckpt is not None:
        wiring.append(f"pvnet_ckpt={override_value(Path(pvnet_ckpt))}")
    if crop is not None:
        wiring.append(f"crop={override_value(str(crop))}")
    return run_eval(stage_config(c, "eval", wiring))


def gt_crop_stage(c: Mapping, ckpt: Path, data_root: Path, out: Path, pvnet_ckpt: Path | None) -> dict | None:
    """A zoom-in model only: the same evaluation with ground-truth boxes (``crop=gt``, the
    oracle-localisation ablation) into ``out``; None for a whole-frame model."""
    if not c["train"]["zoom"]:
        return None
    return eval_stage(c, ckpt, data_root, out, pvnet_ckpt, crop="gt")


def export_stage(c: Mapping, ckpt: Path, data_root: Path, output: Path):
    """``hvnet export`` of ``ckpt`` to ``output``, parity-checked on ``data_root``'s images."""
    return export_from_config(
        stage_config(
            c,
            "export",
            [
                f"ckpt={override_value(Path(ckpt))}",
                f"output={override_value(Path(output))}",
                f"parity.dataset={override_value(Path(data_root))}",
            ],
        )
    )


def onboard_stage(onboard: Mapping, onnx_path: Path, data_root: Path, out: Path) -> dict:
    """The onboard runtime on the held-out images: pose errors vs ground truth, latency, overlays."""
    est = PoseEstimator(onnx_path, threads=onboard["threads"])
    src = BopReader(data_root, split="test", obj_ids=[1])
    pts = np.asarray(src.mesh(1).vertices)
    diameter = float(src.models_info[1]["diameter"])
    n = len(src) if onboard["num_images"] is None else min(int(onboard["num_images"]), len(src))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(n):
        s = src.get_sample(i)
        r = est.estimate(s.rgb, s.K)
        row = {
            "index": i,
            "source": s.source,
            "status": r.status,
            "total_ms": r.timings.get("total"),
            "network_ms": r.timings.get("network"),
            "pnp_ms": r.timings.get("pnp"),
        }
        if r.success:
            row.update(
                add_mm=add(r.R, r.t, s.R_m2c, s.t_m2c, pts),
                proj2d_px=proj2d(r.R, r.t, s.R_m2c, s.t_m2c, pts, s.K),
                rot_err_deg=float(rotation_error_deg(r.R, s.R_m2c)),
                trans_err_mm=float(translation_error(r.t, s.t_m2c)),
            )
        rows.append(row)
        if i < int(onboard["num_overlays"]):
            img = draw_pose_overlay(s.rgb, r, s.K, getattr(est.info, "bbox_3d", None), est.info.keypoints_3d)
            cv2.imwrite(str(out / f"{i:03d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    summary = _onboard_summary(rows, n, diameter, est.providers)
    (out / "onboard.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary


def _onboard_summary(rows: list[dict], n: int, diameter: float, providers) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    lat = [r["total_ms"] for r in rows[1:] or rows]  # the first call includes onnxruntime's warm-up
    missed = [math.inf] * (n - len(ok))  # no pose: a miss of both recalls
    return {
        "images": n,
        "ok": len(ok),
        "add_recall": add_recall([r["add_mm"] for r in ok] + missed, diameter, ADD_RECALL_FRACTION) if n else 0.0,
        "proj2d_recall": proj2d_recall([r["proj2d_px"] for r in ok] + missed, PROJ2D_RECALL_PX) if n else 0.0,
        "latency_ms_median": float(np.median(lat)) if lat else None,
        "latency_ms_p90": float(np.percentile(lat, 90)) if lat else None,
        "providers": list(providers),
        "rows": rows,
    }


# ----------------------------------------------------------------------------- report


def _poses_text(poses) -> str:
    """The synth config's poses (:class:`~hvnet.data.synth.config.PoseConfig`) in words."""
    if poses.mode == "euler":
        e = poses.euler_deg
        return (
            "an approach corridor ("
            + ", ".join(f"{k} {v[0]:g}…{v[1]:g}°" for k, v in (("pitch", e.pitch), ("yaw", e.yaw), ("roll", e.roll)))
            + ")"
        )
    return "the view sphere (configs/synth.yaml)"


def _object_text(c: Mapping) -> str:
    """The demo's object in words: a built-in one, or the mesh file with its unit."""
    name = str(c["object"])
    if name.startswith("docking_ring"):
        return f"The HVNet paper's docking ring ({name})"
    if name in BUILTIN_OBJECTS:
        return f"The built-in object {name}"
    return f"The mesh `{name}` (units={c['units']}; PVNet's FPS keypoints + centre)"


def _report_head(c: Mapping, stages: StageConfigs, timings: dict) -> list[str]:
    s = stages.synth_train
    return [
        "# hvnet demo report",
        "",
        f"{_object_text(c)}, {s.num_images} training and "
        f"{stages.synth_test.num_images} held-out test renders at {s.width}×{s.height} "
        f"({s.lighting} lighting), dataset in `data/` (BOP layout); poses: {_poses_text(s.poses)}.",
        "",
        "Everything below was measured in this run. A few CPU minutes of training from random",
        "initialisation give a weak model: the point is that every stage is real and connected.",
        "",
        "## Stages",
        "",
        markdown_table(["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in timings.items()]),
    ]


def _input_text(t) -> str:
    """What the network saw: zoom-in crops (and the localiser's frames) or the fixed input size."""
    if t.data.zoom.enabled:
        loc = t.model.get("localizer")
        where = f", localiser on {list(loc.input_size)} frames" if loc is not None and loc.enabled else ""
        return f"{int(t.data.zoom.size)}² zoom-in crops of the object's box{where}"
    return str(list(t.data.input_size))


def _report_training(stages: StageConfigs, train_summ: dict, pvnet_summ: dict | None) -> list[str]:
    t = stages.train_hvnet
    val = train_summ["val"]
    lines = [
        "",
        "## Training",
        "",
        f"HVNet: {train_summ['epochs']} epochs, {train_summ['steps']} steps in {train_summ['seconds']:.0f} s "
        f"(input {_input_text(t)}, batch {int(t.data.batch_size)}, output stride "
        f"{int(t.model.backbone.output_stride)}); last validation ADD(-S) recall "
        f"{fmt_number(val.get('add_s_recall'), '.3f')}, keypoint error {fmt_number(val.get('kp_err_px'), '.2f')} px.",
        "",
    ]
    if pvnet_summ is not None:
        lines += [f"PVNet (own training, same budget): {pvnet_summ['epochs']} epochs, {pvnet_summ['steps']} steps.", ""]
    else:
        lines += [
            "PVNet baseline: RANSAC voting on HVNet's stage 1 (same network, same data: the fair comparison).",
            "",
        ]
    return lines


def _eval_rows(metrics: Mapping, suffix: str = "") -> list[list[str]]:
    return [
        [
            name + suffix,
            fmt_number(v["add_s_recall"], ".3f"),
            fmt_number(v["proj2d_recall"], ".3f"),
            fmt_number(v.get("rot_err_deg_median"), ".2f"),
            fmt_number(v.get("trans_err_mm_median"), ".1f"),
            fmt_number(v.get("kp_err_px_mean"), ".2f"),
            str(v.get("num_images")),
        ]
        for name, v in metrics.items()
        if isinstance(v, dict) and "add_s_recall" in v
    ]


def _box_line(metrics: Mapping) -> list[str]:
    """The localiser's box recall (a zoom-in run's metrics carry it per method; every method shares the boxes)."""
    for v in metrics.values():
        if isinstance(v, dict) and v.get("box_recall") is not None:
            return [
                f"Pass 1 (the localiser on whole frames, no ground truth): box recall (IoU ≥ 0.5) "
                f"{fmt_number(v['box_recall'], '.3f')}, mean IoU {fmt_number(v.get('box_iou_mean'), '.3f')}, "
                f"{fmt_number(v.get('time_localize_ms'), '.1f')} ms per frame.",
                "",
            ]
    return []


def mirror_line(metrics: Mapping) -> list[str]:
    """The report's line on how many ADD(-S) misses of each method are the planar mirror pose: ``[sentence, ""]``
    from ``metrics`` (metrics.json's ``{method: {...}}``), or ``[]`` when no method has mirror numbers (keypoints
    that are not coplanar)."""
    parts = []
    for name, v in metrics.items():
        if isinstance(v, dict) and v.get("mirror_num") and v.get("add_s_recall") is not None:
            misses = round(v["num_instances"] * (1.0 - v["add_s_recall"]))
            parts.append(f"{name} {v['mirror_failures']} of its {misses}")
    if not parts:
        return []
    return [
        "ADD(-S) misses on the keypoints' planar mirror pose (coplanar keypoints, such as the ring's circle "
        "points, image nearly alike under two poses: a single circle's two-fold ambiguity, the HVNet paper §2.1; "
        "`mirror_*` in metrics.json): " + ", ".join(parts) + ".",
        "",
    ]


def _report_eval(metrics: Mapping, metrics_gt: Mapping | None = None) -> list[str]:
    header = [
        "method",
        "ADD(-S) recall",
        "2D proj recall",
        "rot. err. median (°)",
        "trans. err. median (mm)",
        "kp err. mean (px)",
        "images",
    ]
    rows = _eval_rows(metrics)
    gt = []
    if metrics_gt is not None:
        rows += _eval_rows(metrics_gt, " (crop=gt)")
        gt = [
            "Rows marked crop=gt are the oracle-localisation ablation (ground-truth boxes, `eval_crop_gt/`): "
            "what a perfect localiser would give, not the deployed pipeline.",
            "",
        ]
    pnps = sorted({v["pnp"] for v in metrics.values() if isinstance(v, dict) and v.get("pnp")})
    pnp = f" PnP: `{'`, `'.join(pnps)}` (docs/ONNX.md §10)." if pnps else ""
    return [
        "## Evaluation on the held-out test split (`metrics.json`, `metrics.md`)",
        "",
        "Whole frames in, no ground truth before the metrics"
        + (" (zoom-in: localise → crop → keypoints → PnP in the frame)." if metrics_gt is not None else ".")
        + pnp,
        "",
        markdown_table(header, rows),
        "",
        *gt,
        *mirror_line(metrics),
        *_box_line(metrics),
        "Full tables (PnP variants as columns, runtime): `metrics.md`; plots: `plots/`; overlays: `overlays/`.",
        "",
    ]


def _report_export_onboard(export_res, onboard: dict) -> list[str]:
    par = export_res.parity
    scalars = {k: v for k, v in par.items() if not isinstance(v, (list, dict))}
    return [
        "## Export (`model.onnx`)",
        "",
        f"Size {Path(export_res.path).stat().st_size / 1e6:.1f} MB, precision {export_res.precision}; parity "
        f"against PyTorch on test images: {json.dumps(scalars, default=str)}.",
        "",
        "## Onboard runtime (onnxruntime + numpy, no torch)",
        "",
        f"{onboard['ok']}/{onboard['images']} poses; ADD recall {fmt_number(onboard['add_recall'], '.3f')}, "
        f"2D proj recall {fmt_number(onboard['proj2d_recall'], '.3f')}; latency median "
        f"{fmt_number(onboard['latency_ms_median'], '.1f')} ms, p90 {fmt_number(onboard['latency_ms_p90'], '.1f')} ms "
        f"({', '.join(onboard['providers'])}). Overlays: `onboard/`.",
        "",
    ]


def write_report(
    out: Path,
    c: Mapping,
    stages: StageConfigs,
    timings: dict,
    train_summ: dict,
    eval_res: dict,
    export_res,
    onboard: dict,
    pvnet_summ: dict | None,
    eval_gt: dict | None = None,
) -> Path:
    """``out/report.md`` from every stage's results; returns its path."""
    lines = (
        _report_head(c, stages, timings)
        + _report_training(stages, train_summ, pvnet_summ)
        + _report_eval(eval_res["metrics"], None if eval_gt is None else eval_gt["metrics"])
        + _report_export_onboard(export_res, onboard)
    )
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


# ----------------------------------------------------------------------------- the demo


class _Clock:
    """Seconds per named stage, in order."""

    def __init__(self):
        self.timings: dict[str, float] = {}

    def stage(self, name: str, fn, *args):
        t0 = time.perf_counter()
        result = fn(*args)
        self.timings[name] = time.perf_counter() - t0
        return result


def _data(c: Mapping, data_root: Path):
    """Both splits (kept when ``data_root`` already holds a test split); their configs."""
    seed, d = int(c["seed"]), c["data"]
    step = synth_config if (data_root / "test" / "000000" / "scene_gt.json").is_file() else synth_stage
    return (
        step(c, data_root, "train", int(d["train_images"]), seed),
        step(c, data_root, "test", int(d["test_images"]), seed + TEST_SEED_OFFSET),
    )


def keypoint_pnp(c: Mapping, keypoints_3d) -> dict:
    """``c`` with its PnP variants (``eval.pnp`` and every stage's ``pnp``) fit for the object's keypoints: a
    one-sided mask-fitting variant (``weighted_mask``) is for coplanar keypoints only
    (:data:`hvnet.pose.MASK_FIT_COPLANAR`), so for others — a mesh file's farthest-point keypoints — it becomes
    the same variant without the mask fit (``weighted``), a repeated name kept once (a two-sided one,
    ``ransac_weighted_mask``, stays).  Coplanar keypoints: ``c`` as it is."""
    if is_coplanar(keypoints_3d):
        return dict(c)
    plain = {v: k for k, v in PNP_VARIANTS.items()}

    def fit(value):
        if isinstance(value, str):
            spec = pnp_spec(value)
            return plain[replace(spec, mask_weight=0.0)] if spec.needs_coplanar else value
        return list(dict.fromkeys(fit(v) for v in value))

    out = {**c, "eval": {**c["eval"], "pnp": fit(c["eval"]["pnp"])}, "stages": dict(c["stages"])}
    for name, block in c["stages"].items():
        if isinstance(block, Mapping) and "pnp" in block:
            out["stages"][name] = {**block, "pnp": fit(block["pnp"])}
    return out


def demo(cfg) -> dict:
    """Run every stage (module docstring) of a ``configs/demo.yaml`` config; returns the paths and summaries."""
    c = demo_config(cfg)
    out = Path(str(c["out_dir"]))
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / "data"
    clock = _Clock()
    synth_train, synth_test = clock.stage("data (synth)", _data, c, data_root)
    c = keypoint_pnp(
        c, read_keypoints_json(data_root / "keypoints_3d.json")[int(c["stages"]["eval"]["data"]["obj_id"])]
    )
    hv, hv_cfg = clock.stage("train HVNet", train_stage, c, data_root, out / "train_hvnet", "hvnet")
    pv, pv_cfg, pv_ckpt = None, None, None
    if c["pvnet"]["train"]:
        pv, pv_cfg = clock.stage("train PVNet", train_stage, c, data_root, out / "train_pvnet", "pvnet")
        pv_ckpt = Path(pv["checkpoints"]["best"])
    ckpt = Path(hv["checkpoints"]["best"])
    ev = clock.stage("eval", eval_stage, c, ckpt, data_root, out, pv_ckpt)
    ev_gt = clock.stage("eval crop=gt", gt_crop_stage, c, ckpt, data_root, out / "eval_crop_gt", pv_ckpt)
    ex = clock.stage("export + parity", export_stage, c, ckpt, data_root, out / "model.onnx")
    ob = clock.stage("onboard runtime", onboard_stage, c["onboard"], out / "model.onnx", data_root, out / "onboard")
    stages = StageConfigs(synth_train, synth_test, hv_cfg, pv_cfg)
    report = write_report(out, c, stages, clock.timings, hv, ev, ex, ob, pv, ev_gt)
    (out / "timings.json").write_text(json.dumps(clock.timings, indent=1))
    print(report.read_text())
    print(f"hvnet demo: report in {report}")
    return {
        "out_dir": out,
        "report": report,
        "metrics": ev["metrics"],
        "metrics_crop_gt": None if ev_gt is None else ev_gt["metrics"],
        "train": hv,
        "export": ex,
        "onboard": ob,
        "timings": clock.timings,
    }


def run_demo(cfg) -> dict:
    """The ``hvnet demo`` entry (Hydra, ``configs/demo.yaml``)."""
    return demo(cfg)
