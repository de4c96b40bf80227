"""Aggregation, Markdown tables beside the paper's numbers, and plots for `hvnet beacon`.

Relative errors e = (estimate − true) / true · 100 and e_MAPE = mean |e|
(:func:`hvnet.eval.metrics.relative_error_percent`, :func:`~hvnet.eval.metrics.mape`),
as in the L–V paper §4.2; e is left out where the true angle is 0.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from hvnet.baselines.lv import paper
from hvnet.baselines.lv.config import BeaconConfig
from hvnet.common.io import atomic_write
from hvnet.common.jsonio import strict_json
from hvnet.common.machine import machine_info
from hvnet.common.tables import fmt_number, markdown_table
from hvnet.eval.metrics import relative_error_percent

__all__ = ["summarize", "markdown", "write", "machine", "METHOD_LABELS"]

METHOD_LABELS = {"L-V": "L–V (eqs.)", "L-V exact": "L–V exact", "C-H": "C–H", "C-IPPE": "C–IPPE", "C-EPnP": "C–EPnP"}
_METHODS = tuple(METHOD_LABELS)


def machine() -> dict:
    """CPU, cores, load and library versions (recorded beside the timing)."""
    info = machine_info()
    try:
        info["load_avg_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        pass
    return info


# --------------------------------------------------------------------------- aggregation


def _mean(v) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def _std(v) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.std()) if a.size else math.nan


def _rel(est: float, true: float) -> float | None:
    if true == 0 or not math.isfinite(est):
        return None
    return float(relative_error_percent(est, true))


def _mape(values) -> float | None:
    vals = [abs(v) for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _pct(num, den) -> float:
    """100 · num / den; NaN for den = 0 (no frame to count: a rate of nothing, not 0 %)."""
    return 100.0 * float(num) / float(den) if den else math.nan


def _summarize_table1(rows: list[dict], c: BeaconConfig) -> dict:
    """Per depth × light: η_L = N_L / N_P over the detected frames (the paper's rate), the
    detection rate N_P / N_view, the end-to-end rate N_L / N_view (a missed frame is a failure),
    the rate of frames with a box of any IoU and η_L over those, and, with a localiser, the
    mask box's η_L on the same frames."""
    t1 = c.table1
    out_rows = []
    for z in t1.depths_mm:
        for light in t1.lights:
            reps = [r for r in rows if r["depth_mm"] == float(z) and r["light"] == light]
            eta, found, n_p, n_l, n_view = [], [], 0, 0, 0
            ang, off, th_err, ious, gt_cor, n_box, n_box_l = [], [], [], [], 0, 0, 0
            for r in sorted(reps, key=lambda r: r["rep"]):
                inv = np.asarray(r["in_view"], bool)
                det = np.asarray(r.get("detected", r["in_view"]), bool) & inv
                cor = np.asarray(r["correct"], bool) & det
                n_view += int(inv.sum())
                n_p += int(det.sum())
                n_l += int(cor.sum())
                eta.append(_pct(cor.sum(), det.sum()))
                found.append(_pct((np.asarray(r["found"], bool) & det).sum(), det.sum()))
                ang += list(np.asarray(r["angle_err"])[cor])
                off += list(np.asarray(r["offset_err"])[cor])
                th_err += list(np.abs(np.asarray(r["lv_exact_theta"]) - np.asarray(r["theta"]))[cor])
                if "box_iou" in r:
                    iou = np.asarray(r["box_iou"], np.float64)
                    boxed = np.isfinite(iou) & inv  # a box of any IoU (the chain ran in it)
                    ious += list(iou[boxed])
                    n_box += int(boxed.sum())
                    n_box_l += int((np.asarray(r["correct"], bool) & boxed).sum())
                if "gt_correct" in r:
                    gt_cor += int((np.asarray(r["gt_correct"], bool) & inv).sum())
            pub = paper.TABLE1.get(int(z), {}).get(light)
            row = {
                "depth_mm": float(z),
                "light": light,
                "eta_L": _mean(eta),
                "eta_L_reps": eta,
                "found": _mean(found),
                "N_P": n_p,
                "N_L": n_l,
                "N_view": n_view,
                "detection_rate": _pct(n_p, n_view),
                "eta_end_to_end": _pct(n_l, n_view),
                "box_iou_median": float(np.median(ious)) if ious else math.nan,
                "box_rate": _pct(n_box, n_view),
                "eta_L_any_box": _pct(n_box_l, n_box),
                "angle_err_deg_median": float(np.median(ang)) if ang else math.nan,
                "offset_err_px_median": float(np.median(off)) if off else math.nan,
                "lv_exact_theta_err_deg_median": float(np.median(th_err)) if th_err else math.nan,
                "paper": pub,
            }
            if any("gt_correct" in r for r in reps):
                row["eta_L_mask_box_same_frames"] = _pct(gt_cor, n_view)
            out_rows.append(row)
    average = {light: _mean([r["eta_L"] for r in out_rows if r["light"] == light]) for light in t1.lights}
    # Fig. 7: the running success rate over frames (the middle depth, normal light when present).
    z7 = float(t1.depths_mm[len(t1.depths_mm) // 2])
    l7 = "normal" if "normal" in t1.lights else t1.lights[0]
    running = []
    for r in sorted((r for r in rows if r["depth_mm"] == z7 and r["light"] == l7), key=lambda r: r["rep"]):
        det = np.asarray(r.get("detected", r["in_view"]), bool) & np.asarray(r["in_view"], bool)
        cor = np.asarray(r["correct"], bool) & det
        running.append((100.0 * np.cumsum(cor) / np.maximum(np.cumsum(det), 1)).tolist())
    return {
        "detector": c.detector,
        "rows": out_rows,
        "average": average,
        "paper_average": paper.TABLE1_AVERAGE,
        "fig7": {"depth_mm": z7, "light": l7, "running": running},
    }


def _summarize_static(rows: list[dict]) -> dict:
    out_rows = []
    for r in sorted(rows, key=lambda r: r["row"]):
        true = r["true"]
        methods = {}
        for m in _METHODS:
            v = r["values"][m]
            th, ph, ps = _mean(v["theta"]), _mean(v["phi"]), _mean(v["psi"])
            methods[m] = {
                "theta": th,
                "theta_std": _std(v["theta"]),
                "phi": ph,
                "phi_std": _std(v["phi"]),
                "psi": ps,
                "psi_std": _std(v["psi"]),
                "e_theta": _rel(th, true["theta"]),
                "e_phi": _rel(ph, true["phi"]),
                "abs_err_theta": abs(th - true["theta"]) if math.isfinite(th) else None,
                "abs_err_phi": abs(ph - true["phi"]) if math.isfinite(ph) else None,
            }
        row = {
            "true": true,
            "t_mm": r["t_mm"],
            "frames_tried": r["frames_tried"],
            "valid": r["valid"],
            "failures": r["failures"],
            "methods": methods,
        }
        if "tilt" in r:
            row["tilt"] = {k: {"mean": _mean(v), "std": _std(v)} for k, v in r["tilt"].items()}
        out_rows.append(row)
    mape = {
        m: {a: _mape([row["methods"][m][f"e_{a}"] for row in out_rows]) for a in ("theta", "phi")} for m in _METHODS
    }
    return {"rows": out_rows, "mape": mape}


def summarize(raw: list[dict], c: BeaconConfig) -> dict:
    """Per-frame job results → the tables' numbers (plus spreads and failure counts)."""
    s: dict = {"config": c.summary()}
    t1 = [r for r in raw if r["kind"] == "table1"]
    if t1:
        s["table1"] = _summarize_table1(t1, c)
    for name in ("table2", "table3", "table4", "extension"):
        rows = [r for r in raw if r["kind"] == "static" and r["table"] == name]
        if rows:
            s[name] = _summarize_static(rows)
    return s


# --------------------------------------------------------------------------- Markdown


def _md_table1(t: dict) -> str:
    lights = list(t["average"])
    depths = sorted({r["depth_mm"] for r in t["rows"]})
    header_main = ["z_C"] + [f"{light}: ours (paper)" for light in lights]
    rows = []
    for z in depths:
        cells = [f"{z:.0f} mm"]
        for light in lights:
            r = next(r for r in t["rows"] if r["depth_mm"] == z and r["light"] == light)
            cells.append(f"{fmt_number(r['eta_L'], '.2f')} % ({fmt_number(r['paper'], '.2f')} %)")
        rows.append(cells)
    rows.append(
        ["average"]
        + [
            f"{fmt_number(t['average'][light], '.2f')} % ({fmt_number(t['paper_average'].get(light), '.2f')} %)"
            for light in lights
        ]
    )
    header = [
        "z_C",
        "light",
        "η_L %",
        "per repetition",
        "any line %",
        "N_P",
        "angle err ° (median)",
        "offset px (median)",
        "|θ err| L–V exact ° (median)",
    ]
    detail_rows = [
        [
            f"{r['depth_mm']:.0f}",
            r["light"],
            fmt_number(r["eta_L"], ".2f"),
            " / ".join(fmt_number(v, ".1f") for v in r["eta_L_reps"]),
            fmt_number(r["found"], ".2f"),
            str(r["N_P"]),
            fmt_number(r["angle_err_deg_median"], ".2f"),
            fmt_number(r["offset_err_px_median"], ".2f"),
            fmt_number(r["lv_exact_theta_err_deg_median"], ".2f"),
        ]
        for r in t["rows"]
    ]
    detector = t.get("detector", "gt")
    note = ""
    if detector != "gt":
        header += ["N_view", "detected %", "N_L / N_view %", "box IoU (median)", "mask box, same frames %"]
        for cells, r in zip(detail_rows, t["rows"], strict=True):
            cells += [
                str(r["N_view"]),
                fmt_number(r["detection_rate"], ".2f"),
                fmt_number(r["eta_end_to_end"], ".2f"),
                fmt_number(r["box_iou_median"], ".3f"),
                fmt_number(r.get("eta_L_mask_box_same_frames"), ".2f"),
            ]
        note = (
            f"\n\nDetector: {detector} (N_P: frames with a box of IoU ≥ 0.5 with the mask's box; "
            "a miss is a detection failure, out of N_P; N_L / N_view counts it as a failed frame; "
            "the last column: the mask box's chain on the same frames)."
        )
    detail = markdown_table(header, detail_rows)
    return (
        "### Table 1 — line-extraction success η_L = N_L / N_P\n\n"
        + markdown_table(header_main, rows)
        + "\n\nDetails (ours):\n\n"
        + detail
        + note
    )


def _pair(m: dict) -> str:
    return f"({fmt_number(m['theta'], '.3f')}, {fmt_number(m['phi'], '.3f')})"


def _md_table2(t: dict) -> str:
    header = ["θ_r °", "paper L–V", "paper e %", "paper C–H", "paper C–IPPE"]
    for m in _METHODS:
        header += [f"{METHOD_LABELS[m]}", "e %"]
    rows = []
    for r in t["rows"]:
        th = r["true"]["theta"]
        p = paper.TABLE2.get(int(round(th)))
        cells = [f"{th:g}"] + (
            [fmt_number(p[0], ".3f"), fmt_number(p[1], ".2f"), fmt_number(p[2], ".3f"), fmt_number(p[3], ".3f")]
            if p
            else ["–"] * 4
        )
        for m in _METHODS:
            cells += [fmt_number(r["methods"][m]["theta"], ".3f"), fmt_number(r["methods"][m]["e_theta"], ".2f")]
        rows.append(cells)
    rows.append(
        ["e_MAPE", "", fmt_number(paper.TABLE2_MAPE_LV, ".3f"), "", ""]
        + sum([["", fmt_number(t["mape"][m]["theta"], ".3f")] for m in _METHODS], [])
    )
    return "### Table 2 — θ about Y_C (mean of the valid frames)\n\n" + markdown_table(header, rows) + _md_frames(t)


def _md_table3(t: dict) -> str:
    header = ["φ_r °", "paper L–V", "e %", "paper C–H", "e %", "paper C–IPPE", "e %"]
    for m in _METHODS:
        header += [f"{METHOD_LABELS[m]}", "e %"]
    rows = []
    for r in t["rows"]:
        ph = r["true"]["phi"]
        p = paper.TABLE3.get(int(round(ph)))
        cells = [f"{ph:g}"] + (
            [
                fmt_number(p[0], ".3f"),
                fmt_number(p[1], ".2f"),
                fmt_number(p[2], ".3f"),
                fmt_number(p[3], ".2f"),
                fmt_number(p[4], ".3f"),
                fmt_number(p[5], ".2f"),
            ]
            if p
            else ["–"] * 6
        )
        for m in _METHODS:
            cells += [fmt_number(r["methods"][m]["phi"], ".3f"), fmt_number(r["methods"][m]["e_phi"], ".2f")]
        rows.append(cells)
    pm = [_mape([p[i] for p in paper.TABLE3.values()]) for i in (1, 3, 5)]
    rows.append(
        ["e_MAPE", "", fmt_number(pm[0], ".3f"), "", fmt_number(pm[1], ".3f"), "", fmt_number(pm[2], ".3f")]
        + sum([["", fmt_number(t["mape"][m]["phi"], ".3f")] for m in _METHODS], [])
    )
    return (
        "### Table 3 — φ about Z_C (mean of the valid frames; paper e_MAPE computed by us from its e column)\n\n"
        + markdown_table(header, rows)
        + _md_frames(t)
    )


def _md_table4(t: dict) -> str:
    header = ["#", "true (θ, φ)", "paper L–V", "paper C–H", "paper C–IPPE"] + [METHOD_LABELS[m] for m in _METHODS]
    rows = []
    for i, r in enumerate(t["rows"], 1):
        key = (int(round(r["true"]["theta"])), int(round(r["true"]["phi"])))
        p = paper.TABLE4.get(key)
        cells = [str(i), f"({key[0]}, {key[1]})"]
        cells += [f"({fmt_number(a, '.3f')}, {fmt_number(b, '.3f')})" for a, b in p] if p else ["–"] * 3
        cells += [_pair(r["methods"][m]) for m in _METHODS]
        rows.append(cells)
    return "### Table 4 — θ about Y_C, then φ about Z_C\n\n" + markdown_table(header, rows) + _md_frames(t)


def _md_table5(t: dict) -> str:
    header = ["#", "true (θ, φ)", "paper e L–V (θ)", "paper e L–V (φ)", "paper e C–H (φ)", "paper e C–IPPE (φ)"]
    for m in _METHODS:
        header += [f"{METHOD_LABELS[m]} (θ)", f"{METHOD_LABELS[m]} (φ)"]
    rows = []
    for i, r in enumerate(t["rows"], 1):
        key = (int(round(r["true"]["theta"])), int(round(r["true"]["phi"])))
        if key[0] == 0 and key[1] == 0:
            continue
        p = paper.TABLE5.get(key)
        cells = [str(i), f"({key[0]}, {key[1]})"] + ([fmt_number(v, ".2f") for v in p] if p else ["–"] * 4)
        for m in _METHODS:
            cells += [fmt_number(r["methods"][m]["e_theta"], ".2f"), fmt_number(r["methods"][m]["e_phi"], ".2f")]
        rows.append(cells)
    mape = [fmt_number(v, ".3f") for v in paper.TABLE5_MAPE]
    rows.append(
        ["e_MAPE", ""]
        + mape
        + sum(
            [[fmt_number(t["mape"][m]["theta"], ".3f"), fmt_number(t["mape"][m]["phi"], ".3f")] for m in _METHODS], []
        )
    )
    return (
        "### Table 5 — relative errors e (%) of Table 4 (the paper leaves out C–H's and C–IPPE's θ; we show all)\n\n"
        + markdown_table(header, rows)
    )


def _md_extension(t: dict) -> str:
    header = [
        "ψ_r °",
        "ψ from length (§6) °",
        "± std",
        "ψ from depth (ours) °",
        "± std",
        "beacon length px",
        "L–V exact θ err °",
        "L–V exact φ err °",
        "C–IPPE ψ °",
    ]
    rows = []
    for r in t["rows"]:
        tr, m = r["true"], r["methods"]
        tl = r.get("tilt", {})
        rows.append(
            [
                f"{tr['psi']:g}",
                fmt_number(tl.get("length", {}).get("mean"), ".2f"),
                fmt_number(tl.get("length", {}).get("std"), ".2f"),
                fmt_number(tl.get("depth", {}).get("mean"), ".2f"),
                fmt_number(tl.get("depth", {}).get("std"), ".2f"),
                fmt_number(tl.get("length_px", {}).get("mean"), ".1f"),
                fmt_number(m["L-V exact"]["theta"] - tr["theta"], ".2f"),
                fmt_number(m["L-V exact"]["phi"] - tr["phi"], ".2f"),
                fmt_number(m["C-IPPE"]["psi"], ".2f"),
            ]
        )
    e = t["rows"][0]["true"] if t["rows"] else {"theta": math.nan, "phi": math.nan}
    return (
        f"### Extension (ours, the L–V paper's §6) — rotation ψ about X_C at θ = {e['theta']:g}°, φ = {e['phi']:g}°\n\n"
        + markdown_table(header, rows)
    )


def _md_frames(t: dict) -> str:
    tried = sum(r["frames_tried"] for r in t["rows"])
    valid = {m: sum(r["valid"][m] for r in t["rows"]) for m in _METHODS}
    fails: dict[str, int] = {}
    for r in t["rows"]:
        for k, v in r["failures"].items():
            fails[k] = fails.get(k, 0) + v
    top = ", ".join(f"{k} × {v}" for k, v in sorted(fails.items(), key=lambda kv: -kv[1])[:4]) or "none"
    counts = ", ".join(f"{METHOD_LABELS[m]} {n}" for m, n in valid.items())
    return f"\n\nFrames rendered: {tried}; valid frames per method: {counts}; most frequent failures: {top}."


def markdown(summary: dict) -> str:
    """All tables of ``summary`` as Markdown (ours beside the paper's numbers)."""
    parts = []
    if "table1" in summary:
        parts.append(_md_table1(summary["table1"]))
    if "table2" in summary:
        parts.append(_md_table2(summary["table2"]))
    if "table3" in summary:
        parts.append(_md_table3(summary["table3"]))
    if "table4" in summary:
        parts.append(_md_table4(summary["table4"]))
        parts.append(_md_table5(summary["table4"]))
    if "extension" in summary:
        parts.append(_md_extension(summary["extension"]))
    return "\n\n".join(parts) + "\n"


# --------------------------------------------------------------------------- plots


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int = 120) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    _plt().close(fig)


_PAPER_LABELS = {"L-V": "L–V", "C-H": "C–H", "C-IPPE": "C–IPPE"}
_COLORS = {
    "L-V": "tab:blue",
    "L-V exact": "tab:green",
    "C-H": "tab:red",
    "C-IPPE": "tab:orange",
    "C-EPnP": "tab:purple",
}


def _plot_table1(t: dict, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    rows = t["rows"]
    x = np.arange(len(rows))
    ax.bar(
        x - 0.2,
        [r["eta_L"] for r in rows],
        0.4,
        label="ours",
        color="tab:blue",
        yerr=[_std(r["eta_L_reps"]) for r in rows],
        capsize=3,
    )
    ax.bar(
        x + 0.2, [r["paper"] if r["paper"] is not None else np.nan for r in rows], 0.4, label="paper", color="tab:gray"
    )
    ax.set_xticks(x, [f"{r['depth_mm']:.0f} mm\n{r['light']}" for r in rows], fontsize=8)
    ax.set_ylabel("η_L (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Table 1: beacon line-extraction success (error bar: std over repetitions)")
    ax.legend()
    _save(fig, path)


def _plot_fig7(t: dict, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, run in enumerate(t["fig7"]["running"]):
        ax.plot(np.arange(1, len(run) + 1), run, label=f"repetition {i + 1}")
    pub = paper.TABLE1.get(int(t["fig7"]["depth_mm"]), {}).get(t["fig7"]["light"])
    if pub is not None:
        ax.axhline(pub, color="gray", ls="--", label=f"paper η_L = {pub:.2f} %")
    ax.set_xlabel("frames")
    ax.set_ylabel("running η_L (%)")
    ax.set_title(f"Fig. 7: success rate vs frames, z_C = {t['fig7']['depth_mm']:.0f} mm, {t['fig7']['light']} light")
    ax.legend(fontsize=8)
    _save(fig, path)


def _plot_angle_table(t: dict, angle: str, paper_values: dict, title: str, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    true = np.array([r["true"][angle] for r in t["rows"]])
    order = np.argsort(true)
    table = getattr(paper, next(iter(paper_values))[0])
    lim = max(float(np.abs(true).max()), max(abs(k) for k in table)) * 1.2
    ax.plot([-lim, lim], [-lim, lim], color="k", lw=0.8, label="true")
    for m in _METHODS:
        est = np.array([r["methods"][m][angle] for r in t["rows"]])
        err = np.array([r["methods"][m][f"{angle}_std"] for r in t["rows"]])
        ax.errorbar(
            true[order],
            est[order],
            yerr=err[order],
            marker="o",
            ms=4,
            capsize=2,
            color=_COLORS[m],
            label=f"{METHOD_LABELS[m]} (ours)",
        )
    for name, (idx, marker) in paper_values.items():
        keys = sorted(table)
        ax.scatter(
            keys,
            [table[k][idx] for k in keys],
            marker=marker,
            facecolors="none",
            edgecolors=_COLORS[name[1]],
            s=50,
            label=f"{_PAPER_LABELS[name[1]]} (paper)",
        )
    ax.set_xlabel(f"true {'θ' if angle == 'theta' else 'φ'} (°)")
    ax.set_ylabel("estimate (°)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def _plot_table4(t: dict, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    rows = t["rows"]
    x = np.arange(1, len(rows) + 1)
    for ax, angle, idx in ((axes[0], "theta", 0), (axes[1], "phi", 1)):
        ax.plot(x, [r["true"][angle] for r in rows], "k_", ms=20, mew=2, label="true")
        for j, m in enumerate(_METHODS):
            ax.errorbar(
                x + (j - 2) * 0.08,
                [r["methods"][m][angle] for r in rows],
                yerr=[r["methods"][m][f"{angle}_std"] for r in rows],
                fmt="o",
                ms=4,
                capsize=2,
                color=_COLORS[m],
                label=f"{METHOD_LABELS[m]} (ours)",
            )
        keys = [(int(round(r["true"]["theta"])), int(round(r["true"]["phi"]))) for r in rows]
        for k, m in ((0, "L-V"), (1, "C-H"), (2, "C-IPPE")):
            vals = [paper.TABLE4[key][k][idx] if key in paper.TABLE4 else np.nan for key in keys]
            ax.scatter(
                x + 0.3,
                vals,
                marker="s",
                facecolors="none",
                edgecolors=_COLORS[m],
                s=40,
                label=f"{_PAPER_LABELS[m]} (paper)",
            )
        ax.set_xticks(x, [f"({k[0]},{k[1]})" for k in keys], fontsize=7)
        ax.set_title(f"Table 4: {'θ' if angle == 'theta' else 'φ'}")
        ax.set_ylabel("°")
    axes[1].legend(fontsize=6, ncol=2)
    _save(fig, path)


def _plot_fig9(row_raw: dict, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    v = row_raw["values"]
    tr = row_raw["true"]
    for m, angle, ls, label in (
        ("L-V", "theta", "-", "θ L–V (eqs.)"),
        ("L-V exact", "theta", "-", "θ L–V exact"),
        ("C-H", "phi", "-", "φ C–H"),
        ("C-H", "theta", ":", "θ C–H"),
    ):
        y = v[m][angle]
        ax.plot(np.arange(1, len(y) + 1), y, color=_COLORS[m], ls=ls, label=label)
    ax.axhline(tr["theta"], color="k", lw=0.8)
    ax.axhline(tr["phi"], color="k", lw=0.8)
    ax.set_xlabel("valid frame")
    ax.set_ylabel("°")
    ax.set_title(f"Fig. 9: per-frame values at θ = {tr['theta']:g}°, φ = {tr['phi']:g}°")
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def _plot_extension(t: dict, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    true = np.array([r["true"]["psi"] for r in t["rows"]])
    lim = max(abs(true).max() * 1.3, 10)
    ax.plot([-lim, lim], [-lim, lim], color="k", lw=0.8, label="true")
    for key, color, label in (
        ("length", "tab:blue", "from beacon length (§6), sign from depth"),
        ("depth", "tab:green", "from the depth image (ours)"),
    ):
        ax.errorbar(
            true,
            [r["tilt"][key]["mean"] for r in t["rows"]],
            yerr=[r["tilt"][key]["std"] for r in t["rows"]],
            fmt="o",
            capsize=3,
            color=color,
            label=label,
        )
    ax.set_xlabel("true ψ (°)")
    ax.set_ylabel("estimated ψ (°)")
    ax.set_title("Extension (ours): rotation about X_C")
    ax.legend(fontsize=7)
    _save(fig, path)


def draw_example(ex: dict, scale: int = 2) -> np.ndarray:
    """Fig. 6 / 8 style overlay of one frame (RGB): box blue, segments yellow, line L green,
    corners blue dots, centre red."""
    img = np.ascontiguousarray(ex["crop"])
    ox, oy = ex["origin"]
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def p(x, y):
        return int(round((x - ox + 0.5) * scale - 0.5)), int(round((y - oy + 0.5) * scale - 0.5))

    x0, y0, x1, y1 = ex["box"]
    cv2.rectangle(img, p(x0, y0), p(x1 - 1, y1 - 1), (40, 90, 255), 1)
    for s in ex["segments"]:
        cv2.line(img, p(s[0], s[1]), p(s[2], s[3]), (255, 230, 0), 1, cv2.LINE_AA)
    if ex["line"] is not None:
        (a, b) = ex["line"]
        cv2.line(img, p(*a), p(*b), (0, 255, 0), 2, cv2.LINE_AA)
    if ex["corners"] is not None:
        for cx, cy in ex["corners"]:
            cv2.circle(img, p(cx, cy), 3, (40, 90, 255), -1, cv2.LINE_AA)
    if all(math.isfinite(v) for v in ex["center"]):
        cv2.circle(img, p(*ex["center"]), 4, (255, 30, 30), -1, cv2.LINE_AA)
    return img


def _plot_examples(examples: list[tuple[str, dict]], path: Path) -> None:
    plt = _plt()
    n = len(examples)
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n, 4.2))
    axes = np.atleast_1d(axes)
    for ax, (title, ex) in zip(axes, examples, strict=True):
        ax.imshow(draw_example(ex))
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.suptitle(
        "Frames (Figs. 6 and 8): box blue, PPHT segments yellow, line L green, corners blue, centre red", fontsize=8
    )
    _save(fig, path, dpi=90)


def write_plots(summary: dict, raw: list[dict], out_dir: Path) -> list[Path]:
    """The beacon_*.png plots of whatever tables ran; returns their paths."""
    paths = []

    def save(name, fn, *args):
        path = out_dir / name
        fn(*args, path)
        paths.append(path)

    if "table1" in summary:
        save("beacon_table1.png", _plot_table1, summary["table1"])
        if summary["table1"]["fig7"]["running"]:
            save("beacon_fig7.png", _plot_fig7, summary["table1"])
    if "table2" in summary:
        save(
            "beacon_table2.png",
            _plot_angle_table,
            summary["table2"],
            "theta",
            {("TABLE2", "L-V"): (0, "s"), ("TABLE2", "C-H"): (2, "s"), ("TABLE2", "C-IPPE"): (3, "s")},
            "Table 2: rotation θ about Y_C",
        )
    if "table3" in summary:
        save(
            "beacon_table3.png",
            _plot_angle_table,
            summary["table3"],
            "phi",
            {("TABLE3", "L-V"): (0, "s"), ("TABLE3", "C-H"): (2, "s"), ("TABLE3", "C-IPPE"): (4, "s")},
            "Table 3: rotation φ about Z_C",
        )
    if "table4" in summary:
        save("beacon_table4.png", _plot_table4, summary["table4"])
        fig9 = [
            r
            for r in raw
            if r["kind"] == "static"
            and r["table"] == "table4"
            and (r["true"]["theta"], r["true"]["phi"]) == (20.0, -20.0)
            and r["valid"]["L-V"]
        ]
        if fig9:
            save("beacon_fig9.png", _plot_fig9, fig9[0])
    if "extension" in summary:
        save("beacon_extension.png", _plot_extension, summary["extension"])
    # Fig. 6: one frame per light at the middle depth; Fig. 8: the static examples.
    t1 = [r for r in raw if r["kind"] == "table1" and "example" in r]
    depths = sorted({r["depth_mm"] for r in t1})
    lights = ("weak", "normal", "strong")
    t1 = sorted(
        (r for r in t1 if r["depth_mm"] == depths[len(depths) // 2]),
        key=lambda r: lights.index(r["light"]) if r["light"] in lights else len(lights),
    )
    examples = [(f"z {r['depth_mm']:.0f} mm, {r['light']} light", r["example"]) for r in t1]
    examples += [
        (f"{r['table']}: θ {r['true']['theta']:g}°, φ {r['true']['phi']:g}°", r["example"])
        for r in raw
        if r["kind"] == "static" and "example" in r
    ]
    if examples:
        save("beacon_frames.png", _plot_examples, examples)
    return paths


# --------------------------------------------------------------------------- files


def write(summary: dict, tables: str, raw: list[dict], out_dir, plots: bool = True) -> dict:
    """results.json (summary + per-frame values), tables.md and the plots into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {"summary": summary, "raw": [{k: v for k, v in r.items() if k != "example"} for r in raw]}  # no image crops
    atomic_write(out_dir / "results.json", lambda f: f.write(strict_json(data, indent=1)), binary=False)
    atomic_write(out_dir / "tables.md", lambda f: f.write(tables), binary=False)
    paths = write_plots(summary, raw, out_dir) if plots else []
    return {"results": out_dir / "results.json", "tables": out_dir / "tables.md", "plots": paths}
