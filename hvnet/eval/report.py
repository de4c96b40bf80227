"""`hvnet eval`'s run directory: metrics.json, metrics.md, per-image CSV, BOP19 CSVs, plots, overlays.

:func:`write_reports` writes (paths relative to ``out_dir``):

======================================  ====================================================================
file                                    content
======================================  ====================================================================
``metrics.json``                        ``{method: {...}}`` (docs/ARCHITECTURE.md §3): the default PnP variant's overall
                                        numbers at the top level (``add_s_recall``, ``proj2d_recall``,
                                        ``rot_err_deg_mean``, ``trans_err_mm_mean``, ``kp_err_px_mean``,
                                        ``num_images``, …), ``"pnp"`` (the default's name), ``"variants"``
                                        (every variant's overall numbers), ``"per_object"`` (obj id →
                                        ``{"name", **default numbers, "variants"}``) and, for a synthetic
                                        sequence, ``"sequence"`` (the HVNet paper's Tables 1–2 of every variant);
                                        ``"model_points"`` / ``"diameters"``: what the metrics measured with
                                        (:mod:`hvnet.eval.metric_objects`); ``"nulls"``: why a field is null
``metrics.md``                          the tables, PnP variants as columns; the HVNet paper's Tables 1–2
                                        beside its published values; the instances that could not be evaluated
``per_image.csv``                       one row per (instance, method, variant): ids, status, errors,
                                        timings, ``R`` (9 numbers row-major), ``t`` (mm) and the
                                        status ``message`` (why a variant failed)
``bop19/{method}_{dataset}-{split}.csv``  BOP19 results (``scene_id,im_id,obj_id,score,R,t,time``; ``R`` 9
                                        numbers row-major space-separated, ``t`` mm, ``time`` seconds per
                                        image, the same for every estimate of an image), default variant;
                                        named by bop_toolkit's rule (:func:`bop_result_name`)
``per_image_tracking.csv``              the tracking pass's rows (``track=True``), the same columns
``eval_info.json``                      dataset, methods, variants, objects, skipped instances, run facts
``plots/error_cdfs.png``                error CDFs (ADD(-S)/d, 2D proj, rotation, translation, keypoints)
``plots/fig16_position_error.png``      the HVNet paper's Fig. 16-style curves (sequence datasets only)
``plots/fig17_angle_error.png``         the HVNet paper's Fig. 17-style curves (sequence datasets only;
                                        ``*_tracking.png``: the tracking pass's)
``overlays/*.png``                      a few images: ground truth and each method's keypoints + 3D box
======================================  ====================================================================

A zoom-in run (:mod:`hvnet.eval.crops`) says which boxes pass 2 cropped everywhere: eval_info.json's
``crop`` / ``crop_label`` / ``zoom`` / ``localizer`` (pass 1's box recall and time per frame) /
``recentre_passes``, each method's ``"crop"`` / ``"crop_label"`` / ``"recentre_passes"`` in metrics.json, the
table titles of metrics.md (``crop=gt``, the oracle-localisation ablation, is named so wherever its numbers
are), and the per-image columns
:data:`ZOOM_COLUMNS`; with ``track=True`` each method's metrics.json entry holds ``"tracking"`` (the
tracking pass's default numbers, ``"variants"``, ``"sequence"``) and metrics.md a tracking section.

Every JSON file is strict JSON (``json.dumps(..., allow_nan=False)``): a number that does not
exist (no successful estimate, a relative error of a zero offset, NaN, infinity) is ``null``,
and the ``"nulls"`` map beside it (``{field: why}``; in a method's entry keyed by the path
below it, e.g. ``"variants.weighted"``) says why; metrics.md lists the reasons of its empty
cells.

The HVNet paper: Zhang, Xiao, Li, "Satellite Pose Estimation via Only a Single Spatial
Circle", Information 2022, 13, 95.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np

from hvnet.common.io import atomic_write
from hvnet.common.jsonio import json_ready, strict_json
from hvnet.common.tables import fmt_number, markdown_table
from hvnet.eval.crops import CROP_LABELS, CROP_NONE
from hvnet.eval.metric_objects import MetricModel, caller_metric_model
from hvnet.eval.metrics import CHI2_6DOF_SIGMA, SIGMA_PROBABILITIES
from hvnet.eval.plots import plot_error_cdfs, plot_sequence_curves, write_overlays
from hvnet.eval.records import EvalResult
from hvnet.eval.sequence import PAPER_TABLE1, PAPER_TABLE2

__all__ = [
    "metrics_json",
    "metrics_markdown",
    "sequence_markdown",
    "bop_rows",
    "bop_result_name",
    "parse_bop_result_name",
    "bop_dataset_split",
    "metric_conventions",
    "json_ready",
    "strict_json",
    "write_reports",
    "PER_IMAGE_COLUMNS",
    "ZOOM_COLUMNS",
]

#: Columns of per_image.csv.
PER_IMAGE_COLUMNS = (
    "index",
    "scene_id",
    "im_id",
    "gt_index",
    "obj_id",
    "method",
    "pnp",
    "status",
    "add_s_err_mm",
    "proj2d_err_px",
    "rot_err_deg",
    "trans_err_mm",
    "kp_err_px",
    "kp_valid",
    "reproj_err_px",
    "score",
    "time_network_s",
    "time_voting_s",
    "time_pnp_s",
    "R",
    "t",
    "message",
    "mirror_err_deg",
)
#: Columns per_image.csv adds in a zoom-in run (:class:`~hvnet.eval.records.PoseRecord`'s box fields).
ZOOM_COLUMNS = ("crop", "box", "box_iou", "time_localize_s", "time_crop_s")

#: metrics.md rows: (key, label, format spec) shown with the PnP variants as columns.
_TABLE_ROWS = (
    ("add_s_recall", "ADD(-S) < 0.1 d recall", ".3f"),
    ("proj2d_recall", "2D projection < 5 px recall", ".3f"),
    ("deg5_cm5_recall", "5°, 5 cm recall", ".3f"),
    ("rot_err_deg_mean", "rotation error mean (°)", ".2f"),
    ("rot_err_deg_median", "rotation error median (°)", ".2f"),
    ("trans_err_mm_mean", "translation error mean (mm)", ".1f"),
    ("trans_err_mm_median", "translation error median (mm)", ".1f"),
    ("add_s_err_mm_mean", "ADD(-S) mean (mm)", ".1f"),
    ("proj2d_err_px_mean", "2D projection error mean (px)", ".2f"),
    ("num_failed", "PnP failures", "d"),
)
#: metrics.md rows of an object with a planar mirror pose (coplanar keypoints), shown when a method has them.
_MIRROR_ROWS = (
    ("mirror_fraction", "estimates nearer the planar mirror pose", ".3f"),
    ("mirror_failures", "ADD(-S) misses on the planar mirror pose", "d"),
)


#: Why a relative sequence error is null (the HVNet paper's '-').
_REL_NULL = "the true offset along this axis is 0 at every position: no relative error (the paper's '-')"


def _metric_models(result: EvalResult) -> dict[int, dict]:
    """``{obj_id: MetricModel dict}``: what run_eval recorded (``info["metric_model"]``), else the caller's objects."""
    given = result.info.get("metric_model") or {}
    out = {}
    for oid, o in result.objects.items():
        mm = given.get(oid, given.get(str(oid)))
        out[oid] = (
            (mm.to_dict() if isinstance(mm, MetricModel) else dict(mm))
            if mm is not None
            else caller_metric_model(o).to_dict()
        )
    return out


def _one_or_each(values: dict):
    """The common value of ``{obj_id: value}``, or the mapping when they differ."""
    distinct = set(values.values())
    return next(iter(distinct)) if len(distinct) == 1 else values


def metric_conventions(result: EvalResult) -> dict:
    """metrics.json's ``"model_points"`` (folder, count per object) and ``"diameters"`` (source,
    values per object, mm) of ``result`` (:mod:`hvnet.eval.metric_objects`); ``"object_mismatch"`` when
    ``result.info`` has one (``hvnet eval allow_object_mismatch=true``: the model's object is not the
    dataset's)."""
    mms = _metric_models(result)
    points = {
        "folder": _one_or_each({o: m["points_folder"] for o, m in mms.items()}),
        "count": {o: m["num_points"] for o, m in mms.items()},
        "files": {o: m["points_file"] for o, m in mms.items() if m["points_file"] is not None},
    }
    notes = {o: m["note"] for o, m in mms.items() if m.get("note")}
    if notes:
        points["notes"] = notes
    diameters = {
        "source": _one_or_each({o: m["diameter_source"] for o, m in mms.items()}),
        "values": {o: m["diameter_mm"] for o, m in mms.items()},
        "dataset_values": {o: m["dataset_diameter_mm"] for o, m in mms.items()},
    }
    out = {"model_points": points, "diameters": diameters}
    if result.info.get("object_mismatch"):  # hvnet eval allow_object_mismatch=true: the model describes another object
        out["object_mismatch"] = result.info["object_mismatch"]
    return out


def _crop_mode(result: EvalResult) -> str:
    """The run's crop mode (``"none"``: whole frames, :mod:`hvnet.eval.crops`)."""
    return str(result.info.get("crop") or CROP_NONE)


def _crop_title(result: EvalResult) -> str:
    """What metrics.md's table titles add in a zoom-in run: the crop mode, named."""
    mode = _crop_mode(result)
    return "" if mode == CROP_NONE else f" — crop={mode}: {CROP_LABELS.get(mode, mode)}"


def _tracking_entry(result: EvalResult, m: str) -> dict:
    """One method's ``"tracking"`` entry: the tracking pass's default numbers, variants and sequence tables."""
    tr = result.tracking
    by_v = tr.summary[m]
    entry = dict(by_v[tr.default_pnp]["overall"] or {"num_images": 0, "num_instances": 0})
    entry["pnp"] = tr.default_pnp
    entry["box_source"] = "the method's previous estimate (re-localised when it was not ok)"
    entry["variants"] = {v: by_v[v]["overall"] for v in tr.pnp}
    if tr.sequence is not None:
        entry["sequence"] = {v: _sequence_entry(tr.sequence["methods"][m][v]) for v in tr.pnp}
    return entry


def _method_entry(result: EvalResult, m: str, conventions: dict) -> dict:
    """One method's metrics.json entry, with its ``"nulls"`` map (why a field is null)."""
    default = result.default_pnp
    by_v = result.summary[m]
    nulls = {}
    top = dict(by_v[default]["overall"] or {"num_images": 0, "num_instances": 0})
    nulls.update(top.pop("nulls", {}))
    skipped = "no instance of this method was evaluated (all skipped: eval_info.json lists why)"
    top["pnp"] = default
    top["variants"] = {v: by_v[v]["overall"] for v in result.pnp}
    nulls.update({f"variants.{v}": skipped for v in result.pnp if by_v[v]["overall"] is None})
    per_obj = {}
    for oid in sorted({o for v in result.pnp for o in by_v[v]["per_object"]}):
        default_obj = dict(by_v[default]["per_object"].get(oid) or {})
        entry = {"name": result.objects[oid].name, **default_obj}
        entry["variants"] = {v: by_v[v]["per_object"].get(oid) for v in result.pnp}
        nulls.update(
            {f"per_object.{oid}.variants.{v}": skipped for v in result.pnp if by_v[v]["per_object"].get(oid) is None}
        )
        per_obj[oid] = entry
    top["per_object"] = per_obj
    if result.sequence is not None:
        top["sequence"] = {v: _sequence_entry(result.sequence["methods"][m][v]) for v in result.pnp}
    if _crop_mode(result) != CROP_NONE:
        top["crop"] = _crop_mode(result)
        top["crop_label"] = CROP_LABELS.get(top["crop"], top["crop"])
        if "recentre_passes" in result.info:
            top["recentre_passes"] = result.info["recentre_passes"]
    if result.tracking is not None:
        top["tracking"] = _tracking_entry(result, m)
    top.update(conventions)
    top["nulls"] = nulls
    found: dict = {}
    out = json_ready(top, found, null_reasons={"rel_": _REL_NULL})
    out["nulls"] = found | out["nulls"]  # the explicit reasons win over the generic ones
    if not out["nulls"]:
        del out["nulls"]
    return out


def metrics_json(result: EvalResult) -> dict:
    """The metrics.json dict (module docstring): strict-JSON-ready, every null explained in a ``"nulls"`` map."""
    conventions = metric_conventions(result)
    return {m: _method_entry(result, m, conventions) for m in result.methods}


def _sequence_entry(entry: dict) -> dict:
    if "error" in entry:
        return {"error": entry["error"], "positions": entry["positions"], "missing": entry["missing"]}
    t1 = {
        axis: {k: v for k, v in d.items() if k != "delta"} | {"curve_mm": d["delta"]}
        for axis, d in entry["table1"].items()
    }
    t2 = {
        ang: {k: v for k, v in d.items() if k != "delta"} | {"curve_deg": d["delta"]}
        for ang, d in entry["table2"].items()
    }
    return {"table1": t1, "table2": t2, "positions": entry["positions"], "missing": entry["missing"]}


# ----------------------------------------------------------------------------- markdown


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table (numbers right-aligned) as lines."""
    return markdown_table(header, rows, align_numbers=True).split("\n")


def _variant_tables(result, get) -> list[str]:
    """One block: rows = (metric, method), columns = PnP variants; ``get(method, variant)`` → metrics or None."""
    rows = []
    mirror = any("mirror_fraction" in (get(m, v) or {}) for m in result.methods for v in result.pnp)
    for key, label, f in _TABLE_ROWS + (_MIRROR_ROWS if mirror else ()):
        for m in result.methods:
            rows.append(
                [label if m == result.methods[0] else "", m]
                + [fmt_number((get(m, v) or {}).get(key), f) for v in result.pnp]
            )
    return _table(["metric", "method", *result.pnp], rows)


def _runtime_table(result) -> list[str]:
    rows = []
    d = result.default_pnp
    zoomed = _crop_mode(result) != CROP_NONE
    for m in result.methods:
        o = result.summary[m][d]["overall"] or {}
        pnp_ms = [fmt_number((result.summary[m][v]["overall"] or {}).get("time_pnp_ms"), ".2f") for v in result.pnp]
        zoom_ms = [fmt_number(o.get(k), ".1f") for k in ("time_localize_ms", "time_crop_ms")] if zoomed else []
        rows.append(
            [
                m,
                fmt_number(o.get("kp_err_px_mean"), ".2f"),
                fmt_number(o.get("kp_err_px_median"), ".2f"),
                *zoom_ms,
                fmt_number(o.get("time_network_ms"), ".1f"),
                fmt_number(o.get("time_voting_ms"), ".1f"),
                *pnp_ms,
                fmt_number(o.get("time_total_ms"), ".1f"),
                fmt_number(o.get("fps"), ".1f"),
            ]
        )
    return _table(
        [
            "method",
            "kp err mean (px)",
            "kp err median (px)",
            *(["pass 1 (ms)", "crop (ms)"] if zoomed else []),
            "network (ms)",
            "voting (ms)",
            *[f"PnP {v} (ms)" for v in result.pnp],
            f"total, {d} (ms)",
            "images/s",
        ],
        rows,
    )


def _conventions_line(result: EvalResult) -> str:
    """Which model points and diameters the metrics used (metrics.json's ``model_points`` / ``diameters``)."""
    c = metric_conventions(result)
    pts, dia = c["model_points"], c["diameters"]
    objs = ", ".join(f"obj {o}: {pts['count'][o]} points, d = {dia['values'][o]:.3f} mm" for o in sorted(pts["count"]))
    if pts["folder"] == "caller" and dia["source"] == "caller":
        line = f"Model points and diameters: the objects given to the evaluator ({objs})."
    else:
        line = f"Model points: `{pts['folder']}`; diameters: `{dia['source']}` ({objs})."
    mis = c.get("object_mismatch")
    if mis:
        line += (
            f" **Another object** (`{mis['allowed_by']}`): {mis['described_by']} describes one "
            f"{mis['model_object']['diameter_mm']:.1f} mm across, the dataset's is "
            f"{mis['dataset_object']['diameter_mm']:.1f} mm."
        )
    return line


def _empty_cells(result: EvalResult) -> list[str]:
    """Why a cell of the overall table is empty ("–": null in metrics.json), one line per reason."""
    keys = {key for key, _, _ in _TABLE_ROWS} | {"kp_err_px_mean", "kp_err_px_median", "fps"}
    lines = []
    for m in result.methods:
        for v in result.pnp:
            o = result.summary[m][v]["overall"]
            if o is None:
                lines.append(f"- {m}, {v}: every cell: no instance of this method was evaluated")
                continue
            by_reason: dict[str, list[str]] = {}
            for key, why in (o.get("nulls") or {}).items():
                if key in keys:
                    by_reason.setdefault(why, []).append(key)
            lines += [f"- {m}, {v}: {', '.join(ks)}: {why}" for why, ks in by_reason.items()]
    return ["", "Empty cells (–, null in metrics.json):", "", *lines] if lines else []


def _input_words(result: EvalResult) -> str:
    """metrics.md's words for what pass 2 saw."""
    mode = _crop_mode(result)
    if mode != CROP_NONE:
        z = result.info.get("zoom") or {}
        size = f" ({z['size']}×{z['size']} px, padding {z['padding']:g})" if z else ""
        return f"{CROP_LABELS.get(mode, mode)}{size}, keypoints mapped back to the frame (its K and pixels)"
    return "whole images" if result.info.get("input_size") is None else "crops " + str(result.info["input_size"])


def _box_rows(result: EvalResult) -> list[list[str]]:
    d = result.default_pnp
    rows = []
    for m in result.methods:
        o = result.summary[m][d]["overall"] or {}
        rows.append(
            [
                m,
                fmt_number(o.get("box_recall"), ".3f"),
                fmt_number(o.get("box_iou_mean"), ".3f"),
                fmt_number(o.get("num_no_box"), "d"),
                fmt_number(o.get("num_tracked"), "d"),
                fmt_number(o.get("time_localize_ms"), ".1f"),
                fmt_number(o.get("time_crop_ms"), ".2f"),
            ]
        )
    return rows


_BOX_HEADER = [
    "method",
    "box recall (IoU ≥ 0.5)",
    "box IoU mean",
    "no box (no_object)",
    "tracked boxes",
    "pass 1 (ms)",
    "crop (ms)",
]


def _boxes_section(result: EvalResult) -> list[str]:
    """Pass 1: the localiser's box recall and time (eval_info.json ``localizer``), and each method's boxes."""
    lines = ["", f"## Boxes (pass 1){_crop_title(result)}", ""]
    loc = result.info.get("localizer")
    if loc:
        lines.append(
            f"Localiser (the checkpoint's pass 1, input {loc.get('input_size')}): "
            f"{loc['num_localized']} of {loc['num_frames']} frames localised, box recall (IoU ≥ "
            f"{loc['iou_threshold']} with the ground-truth visible-mask box) {fmt_number(loc['box_recall'], '.3f')}, "
            f"mean IoU of its boxes {fmt_number(loc['box_iou_mean'], '.3f')}, {fmt_number(loc['time_ms'], '.1f')} ms "
            "per frame."
        )
        lines.append("")
    if _crop_mode(result) == "gt":
        lines += [
            "The boxes are the ground truth's (crop=gt, the oracle-localisation ablation): recall 1 by design.",
            "",
        ]
    lines += _table(_BOX_HEADER, _box_rows(result))
    return lines


def _tracking_section(result: EvalResult) -> list[str]:
    """metrics.md's tracking pass: the same tables, each frame's box from the method's previous estimate."""
    tr = result.tracking
    title = f" — crop={_crop_mode(result)} for the first and lost frames" if _crop_mode(result) != CROP_NONE else ""
    lines = [
        "",
        f"## Tracking{title}",
        "",
        "The frames in order; each method's box is its previous frame's estimate (default PnP "
        f"`{tr.default_pnp}`) projected (its model points' box) while that estimate was ok, else the frame's own "
        "box (re-localisation).",
        "",
    ]
    lines += _variant_tables(tr, lambda m, v: tr.summary[m][v]["overall"])
    lines += ["", "Boxes and runtime of the tracking pass:", ""]
    lines += _table(_BOX_HEADER, _box_rows(tr))
    if tr.sequence is not None:
        lines += ["", sequence_markdown(tr, heading="The HVNet paper's translation sequence, tracking")]
    return lines


def _calibration_section(result: EvalResult) -> list[str]:
    """How well each (method, variant)'s propagated pose covariance fits its errors (summary ``cov_*``);
    nothing when no estimate had a covariance."""
    rows = []
    for m in result.methods:
        for v in result.pnp:
            o = result.summary[m][v]["overall"] or {}
            if not o.get("cov_num"):
                continue
            rows.append(
                [
                    m,
                    v,
                    fmt_number(o["cov_num"], "d"),
                    *(fmt_number(o.get(f"cov_within_{k}sigma"), ".3f") for k in (1, 2, 3)),
                    fmt_number(o.get("cov_mahalanobis_sq_median"), ".2f"),
                ]
            )
    if not rows:
        return []
    p, q = SIGMA_PROBABILITIES, CHI2_6DOF_SIGMA
    lines = ["", f"## Pose covariance calibration{_crop_title(result)}", ""]
    lines.append(
        "Each ok estimate's error (the ground truth as `R = exp([δr]×) · R̂`, `t = t̂ + δt`, camera frame) against its "
        "6×6 covariance propagated from the keypoint covariances: the fraction inside the 1σ / 2σ / 3σ "
        f"ellipsoids (6-dof Mahalanobis d² ≤ {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}; calibrated: "
        f"{p[0]:.3f} / {p[1]:.3f} / {p[2]:.3f}, median d² 5.35). Symmetric objects and the oracle are left out."
    )
    lines.append("")
    header = ["method", "PnP", "estimates", "within 1σ", "within 2σ", "within 3σ", "median d²"]
    return lines + _table(header, rows)


def metrics_markdown(result: EvalResult) -> str:
    """metrics.md: overall and per-object tables (PnP variants as columns), runtime, the HVNet paper's
    sequence tables, skips."""
    ds = result.info.get("dataset", {})
    lines = ["# hvnet eval", ""]
    lines.append(
        f"Dataset: `{ds.get('root')}` split `{ds.get('split')}` ({ds.get('type')}); "
        f"{result.info.get('num_samples')} instances, {result.info.get('num_skipped', 0)} of them not evaluated; "
        f"device {result.info.get('device')}; input {_input_words(result)}."
    )
    lines.append(
        f"Methods: {', '.join(result.methods)}. PnP variants (columns): {', '.join(result.pnp)}; "
        f"`{result.default_pnp}` is the one at the top level of metrics.json."
    )
    lines.append("Recalls count PnP failures as misses; means and medians are over the successful estimates.")
    lines.append(_conventions_line(result))
    lines += ["", f"## All objects{_crop_title(result)}", ""]
    lines += _variant_tables(result, lambda m, v: result.summary[m][v]["overall"])
    lines += _empty_cells(result)
    lines += ["", f"## Keypoints and runtime per image{_crop_title(result)}", ""]
    lines += _runtime_table(result)
    lines += _calibration_section(result)
    if _crop_mode(result) != CROP_NONE:
        lines += _boxes_section(result)
    obj_ids = sorted({o for m in result.methods for v in result.pnp for o in result.summary[m][v]["per_object"]})
    if len(obj_ids) > 1:
        for oid in obj_ids:
            o = result.objects[oid]
            sym = ", symmetric: ADD-S" if o.symmetric else ""
            lines += ["", f"## Object {oid} ({o.name}, {o.diameter_mm:.1f} mm{sym}){_crop_title(result)}", ""]
            lines += _variant_tables(result, lambda m, v, oid=oid: result.summary[m][v]["per_object"].get(oid))
    if result.sequence is not None:
        lines += ["", sequence_markdown(result)]
    if result.tracking is not None:
        lines += _tracking_section(result)
    if result.skipped:
        lines += ["", f"## Not evaluated ({len(result.skipped)})", ""]
        lines += [
            f"- sample {s['index']} ({s['source']}){' ' + s['method'] if s.get('method') else ''}: {s['reason']}"
            for s in result.skipped[:100]
        ]
        if len(result.skipped) > 100:
            lines.append(f"- … and {len(result.skipped) - 100} more (eval_info.json lists all)")
    return "\n".join(lines) + "\n"


def sequence_markdown(result: EvalResult, variant: str | None = None, heading: str | None = None) -> str:
    """The HVNet paper's Tables 1 and 2 (our numbers for ``variant``, default the default PnP) beside its values.

    heading: the section's title (default: "The HVNet paper's translation sequence" and, in a
    zoom-in run, its crop mode)."""
    seq = result.sequence
    v = variant or result.default_pnp
    heading = heading or f"The HVNet paper's translation sequence{_crop_title(result)}"
    lines = [
        f"## {heading} ({seq['num_positions']} positions, {seq['step_mm']} mm steps; PnP `{v}`)",
        "",
        "Table 1 (position error: Δ = |ΔT_real − ΔT_m| per axis, δ = Δ / |ΔT_real|, – on an axis whose "
        "true offset is 0, null in metrics.json); "
        '"paper" rows: Zhang, Xiao, Li, Information 2022, Table 1 (real docking ring, real images).',
        "",
    ]
    rows1, rows2 = [], []
    for m in result.methods:
        e = seq["methods"][m][v]
        paper_key = "pvnet" if m.startswith("pvnet") else m
        for axis in ("x", "y", "z"):
            if "error" in e:
                rows1.append([f"{m} ({axis})", "ours", *["–"] * 6])
            else:
                d = e["table1"][axis]
                rows1.append(
                    [f"{m} ({axis})", "ours"]
                    + [
                        fmt_number(d[k], ".1f")
                        for k in ("delta_max", "delta_mean", "delta_std", "rel_max", "rel_mean", "rel_std")
                    ]
                )
            if paper_key in PAPER_TABLE1:
                rows1.append([f"{m} ({axis})", "paper"] + [fmt_number(x, ".1f") for x in PAPER_TABLE1[paper_key][axis]])
        for ang in ("pitch", "yaw", "roll"):
            if "error" in e:
                rows2.append([f"{m} ({ang})", "ours", *["–"] * 3])
            else:
                d = e["table2"][ang]
                rows2.append([f"{m} ({ang})", "ours"] + [fmt_number(d[k], ".2f") for k in ("max", "mean", "std")])
            if paper_key in PAPER_TABLE2:
                rows2.append([f"{m} ({ang})", "paper"] + [fmt_number(x, ".1f") for x in PAPER_TABLE2[paper_key][ang]])
        if e.get("missing"):
            lines.append(f"- {m}: positions {e['missing']} failed and are left out")
    lines += [
        "",
        *_table(
            ["method (axis)", "source", "Δmax (mm)", "Δmean (mm)", "Δstd (mm)", "δmax (%)", "δmean (%)", "δstd (%)"],
            rows1,
        ),
    ]
    lines += [
        "",
        "Table 2 (angle change error |(θ_i − θ_0)| per Euler angle, the paper's order R = Rz·Ry·Rx); "
        '"paper" rows: Table 2.',
        "",
    ]
    lines += _table(["method (angle)", "source", "Δmax (°)", "Δmean (°)", "Δstd (°)"], rows2)
    return "\n".join(lines)


# ----------------------------------------------------------------------------- CSV


def _nums(a) -> str:
    return "" if a is None else " ".join(f"{float(x):.6f}" for x in np.asarray(a).ravel())


def _csv_text(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _per_image_columns(result) -> tuple[str, ...]:
    return PER_IMAGE_COLUMNS + (ZOOM_COLUMNS if _crop_mode(result) != CROP_NONE else ())


def _per_image_rows(result, records=None) -> list[list]:
    rows = []
    for r in result.records if records is None else records:
        row = []
        for col in _per_image_columns(result):
            v = getattr(r, col)
            if col in ("R", "t", "box"):
                v = _nums(v)
            elif isinstance(v, float):
                v = "inf" if math.isinf(v) else f"{v:.6g}"
            row.append(v)
        rows.append(row)
    return rows


def bop_rows(result: EvalResult, method: str) -> list[list]:
    """BOP19 rows of ``method`` (default PnP variant, successful estimates only).

    ``time``: the method's seconds for the whole image (the sum over its
    instances, the same value on each of its rows, as BOP requires)."""
    recs = [r for r in result.records if r.method == method and r.pnp == result.default_pnp]
    per_image: dict[tuple[int, int], float] = {}
    for r in recs:
        per_image[(r.scene_id, r.im_id)] = per_image.get((r.scene_id, r.im_id), 0.0) + r.time_total_s
    rows = []
    for r in recs:
        if not r.success:
            continue
        rows.append(
            [
                r.scene_id,
                r.im_id,
                r.obj_id,
                f"{r.score:.6f}",
                _nums(r.R),
                _nums(r.t),
                f"{per_image[(r.scene_id, r.im_id)]:.6f}",
            ]
        )
    return rows


def _write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))
    return path


# ----------------------------------------------------------------------------- BOP19 file names
#
# bop_toolkit reads a result file's name as METHOD_DATASET-SPLIT[-SPLITTYPE][_anything].csv: the stem
# split at "_" gives the method (part 0) and DATASET-SPLIT (part 1), which split at "-" gives the
# dataset, the split and the optional split type (the split folder is SPLIT_SPLITTYPE, e.g. train_pbr).


def _bop_method(name: str) -> str:
    """A method name bop_toolkit keeps whole: letters, digits and ``-`` (no ``_``, no ``.``)."""
    out = "-".join(part for part in re.split(r"[^0-9A-Za-z]+", str(name)) if part)
    if not out:
        raise ValueError(f"method: {name!r} has no letter or digit for a BOP19 file name")
    return out


def _bop_word(name: str, what: str) -> str:
    """A dataset or split word with no separator: letters and digits only."""
    out = "".join(ch for ch in str(name) if ch.isascii() and ch.isalnum())
    if not out:
        raise ValueError(f"{what}: {name!r} has no letter or digit for a BOP19 file name")
    return out


def bop_result_name(method: str, dataset: str, split: str) -> str:
    """The BOP19 results file name ``METHOD_DATASET-SPLIT.csv`` (bop_toolkit's rule, above).

    method: any name (``_``, ``.`` and other separators become ``-``, which bop_toolkit keeps in
    the method).  dataset: the BOP dataset name (``lmo``, ``lm``, …; separators are dropped, as
    they would split it).  split: the split folder (``test``; ``train_pbr`` → ``train-pbr``, split
    ``train`` of type ``pbr``, as bop_toolkit writes it).  The name parses back
    (:func:`parse_bop_result_name`) into ``(method', dataset', split', type)``; ValueError naming the
    argument when a part has no letter or digit.
    """
    parts = [_bop_word(p, "split") for p in str(split).split("_")]
    if any(not p for p in parts):
        raise ValueError(f"split: {split!r} is not a BOP split folder name")
    name = f"{_bop_method(method)}_{_bop_word(dataset, 'dataset')}-{'-'.join(parts)}.csv"
    parse_bop_result_name(name)
    return name


def parse_bop_result_name(name: str) -> tuple[str, str, str, str | None]:
    """``(method, dataset, split, split_type | None)`` of a BOP19 results file name, read as bop_toolkit reads it."""
    stem = Path(str(name)).name
    stem = stem[: -len(Path(stem).suffix)] if Path(stem).suffix else stem
    fields = stem.split("_")
    if len(fields) < 2:
        raise ValueError(f"name: {name!r} is not METHOD_DATASET-SPLIT.csv (no '_')")
    dataset_split = fields[1].split("-")
    if len(dataset_split) < 2 or not all(dataset_split[:2]):
        raise ValueError(f"name: {name!r} is not METHOD_DATASET-SPLIT.csv (no DATASET-SPLIT after the '_')")
    split_type = "_".join(dataset_split[2:]) or None
    return fields[0], dataset_split[0], dataset_split[1], split_type


def bop_dataset_split(dataset: dict) -> tuple[str, str]:
    """The BOP ``(dataset, split)`` of eval_info.json's ``dataset`` entry: a BOP folder's name and split;
    for the LINEMOD layout ``lm`` and ``test`` (its object is not part of the name: the rows hold its obj_id)."""
    if dataset.get("type") == "LinemodReader":
        split = dataset.get("split")
        return "lm", "test" if split in (None, "test") else str(split)
    return str(dataset.get("name") or "dataset"), str(dataset.get("split") or "test")


def write_reports(result: EvalResult, out_dir) -> dict[str, Path]:
    """Write every report file of the module docstring into ``out_dir``; returns ``{name: path}``.

    Names: ``metrics_json``, ``metrics_md``, ``per_image_csv``, ``eval_info``,
    ``bop_csv_{method}``, ``error_cdfs``, ``fig16``, ``fig17`` (sequence only),
    ``overlay_{k}``; with a tracking pass ``per_image_tracking_csv`` and (sequence only)
    ``fig16_tracking``, ``fig17_tracking``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    paths["metrics_json"] = _write_text(
        out / "metrics.json", json.dumps(metrics_json(result), indent=2, allow_nan=False) + "\n"
    )
    paths["metrics_md"] = _write_text(out / "metrics.md", metrics_markdown(result))
    columns = _per_image_columns(result)
    paths["per_image_csv"] = _write_text(out / "per_image.csv", _csv_text(columns, _per_image_rows(result)))
    if result.tracking is not None:
        paths["per_image_tracking_csv"] = _write_text(
            out / "per_image_tracking.csv", _csv_text(columns, _per_image_rows(result, result.tracking.records))
        )
    dataset, split = bop_dataset_split(result.info.get("dataset", {}))
    for m in result.methods:
        name = bop_result_name(m, dataset, split)
        paths[f"bop_csv_{m}"] = _write_text(
            out / "bop19" / name,
            _csv_text(("scene_id", "im_id", "obj_id", "score", "R", "t", "time"), bop_rows(result, m)),
        )
    info = {
        "methods": result.methods,
        "pnp": result.pnp,
        "default_pnp": result.default_pnp,
        "objects": {
            oid: {"name": o.name, "diameter_mm": o.diameter_mm, "symmetric": o.symmetric}
            for oid, o in result.objects.items()
        },
        "skipped": result.skipped,
        **result.info,
    }
    paths["eval_info"] = _write_text(out / "eval_info.json", strict_json(info, indent=2, default=str) + "\n")
    paths["error_cdfs"] = plot_error_cdfs(result, out / "plots" / "error_cdfs.png")
    if result.sequence is not None:
        p16, p17 = plot_sequence_curves(
            result, out / "plots" / "fig16_position_error.png", out / "plots" / "fig17_angle_error.png"
        )
        paths["fig16"], paths["fig17"] = p16, p17
    if result.tracking is not None and result.tracking.sequence is not None:
        p16, p17 = plot_sequence_curves(
            result.tracking,
            out / "plots" / "fig16_position_error_tracking.png",
            out / "plots" / "fig17_angle_error_tracking.png",
        )
        paths["fig16_tracking"], paths["fig17_tracking"] = p16, p17
    for k, p in enumerate(write_overlays(result, out / "overlays")):
        paths[f"overlay_{k}"] = p
    return paths
