"""Pictures of an evaluation: error CDFs, the HVNet paper's Fig. 16/17-style curves, overlay images.

matplotlib through its Agg canvas (no pyplot, no global backend change);
overlays with OpenCV.  Inputs are :class:`hvnet.eval.records.EvalResult` s.
The HVNet paper: Zhang, Xiao, Li, Information 2022, 13, 95 (:mod:`hvnet.eval.sequence`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hvnet.data.io.mesh import model_bbox_corners
from hvnet.eval.metrics import ADD_RECALL_FRACTION, PROJ2D_RECALL_PX
from hvnet.geometry import project

__all__ = ["METHOD_COLORS", "plot_error_cdfs", "plot_sequence_curves", "overlay_image", "write_overlays"]

#: RGB colours of the methods in plots and overlays (others cycle through _EXTRA_COLORS).
METHOD_COLORS = {
    "gt": (40, 220, 40),
    "hvnet": (255, 60, 60),
    "pvnet": (60, 140, 255),
    "pvnet_own": (200, 80, 255),
    "oracle": (255, 200, 0),
}
_EXTRA_COLORS = [(0, 200, 200), (255, 128, 0), (128, 128, 128), (120, 60, 0)]
_LINESTYLES = ["-", "--", ":", "-."]
_BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def _color(name: str, k: int) -> tuple[int, int, int]:
    return METHOD_COLORS.get(name, _EXTRA_COLORS[k % len(_EXTRA_COLORS)])


def _mpl(c) -> tuple[float, float, float]:
    return tuple(v / 255.0 for v in c)


def _figure(nrows: int, ncols: int, size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


# ----------------------------------------------------------------------------- CDFs


#: (record attribute, x label, threshold line, x axis limit).
_CDF_PANELS = (
    ("add_rel", "ADD(-S) / diameter", ADD_RECALL_FRACTION, 0.5),
    ("proj2d_err_px", "2D projection error (px)", PROJ2D_RECALL_PX, 40.0),
    ("rot_err_deg", "rotation error (°)", 5.0, 30.0),
    ("trans_err_mm", "translation error (mm)", 50.0, 250.0),
    ("kp_err_px", "keypoint error (px)", 5.0, 40.0),
)


def plot_error_cdfs(result, path) -> Path:
    """Cumulative fraction of instances under each error, one line per (method, PnP variant).

    y = fraction of *all* evaluated instances (failures never count), so the
    value at a threshold is the recall there.  Returns the PNG path."""
    fig, axes = _figure(2, 3, (13, 7.5))
    flat = axes.ravel()
    for p, (key, label, thr, xmax) in enumerate(_CDF_PANELS):
        ax = flat[p]
        for k, m in enumerate(result.methods):
            variants = result.pnp if key != "kp_err_px" else result.pnp[:1]
            for j, v in enumerate(variants):
                recs = [r for r in result.records if r.method == m and r.pnp == v]
                if not recs:
                    continue
                if key == "add_rel":
                    vals = np.array([r.add_s_err_mm / result.objects[r.obj_id].diameter_mm for r in recs])
                else:
                    vals = np.array([getattr(r, key) for r in recs], dtype=np.float64)
                finite = np.sort(vals[np.isfinite(vals)])
                if finite.size == 0:
                    continue
                y = np.arange(1, finite.size + 1) / len(vals)
                ax.step(
                    np.concatenate([[0.0], finite]),
                    np.concatenate([[0.0], y]),
                    where="post",
                    color=_mpl(_color(m, k)),
                    linestyle=_LINESTYLES[j % len(_LINESTYLES)],
                    label=m if key == "kp_err_px" else f"{m} / {v}",
                )
        ax.axvline(thr, color="0.5", linewidth=0.8, linestyle=":")
        ax.set_xlim(0, xmax)
        ax.set_ylim(0, 1.0)
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of instances")
        ax.grid(alpha=0.3)
        if p in (0, 4) and any(not line.get_label().startswith("_") for line in ax.lines):  # not the threshold's
            ax.legend(fontsize=7, loc="lower right")
    flat[5].axis("off")
    ds = result.info.get("dataset", {})
    flat[5].text(
        0.0,
        0.9,
        f"{ds.get('name')} / {ds.get('split')}\n{result.info.get('num_samples')} instances\n"
        f"methods: {', '.join(result.methods)}\nPnP: {', '.join(result.pnp)}\n"
        "dotted line: the recall threshold",
        va="top",
        fontsize=10,
    )
    return _save(fig, path)


# ----------------------------------------------------------------------------- the HVNet paper's figures


def plot_sequence_curves(result, path_fig16, path_fig17, variant: str | None = None) -> tuple[Path, Path]:
    """The HVNet paper's Fig. 16 (|position error| per axis, mm) and Fig. 17 (|angle change error|, °)
    against the position index, one line per method (``variant``: default PnP)."""
    seq = result.sequence
    v = variant or result.default_pnp
    out = []
    for path, table, keys, unit, title in (
        (path_fig16, "table1", ("x", "y", "z"), "mm", "position error (HVNet paper, Fig. 16)"),
        (path_fig17, "table2", ("pitch", "yaw", "roll"), "°", "angle error (HVNet paper, Fig. 17)"),
    ):
        fig, axes = _figure(1, 3, (14, 4))
        for a, key in enumerate(keys):
            ax = axes[0, a]
            for k, m in enumerate(result.methods):
                e = seq["methods"][m][v]
                if "error" in e:
                    continue
                ax.plot(
                    e["positions"][1:],
                    e[table][key]["delta"],
                    marker="o",
                    markersize=3,
                    color=_mpl(_color(m, k)),
                    label=m,
                )
            ax.set_title(f"({'abc'[a]}) {key}")
            ax.set_xlabel("position (camera step)")
            ax.set_ylabel(f"|error| ({unit})")
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(fontsize=8)
        mode = ", tracking" if result.info.get("mode") == "tracking" else ""
        fig.suptitle(f"{title}, PnP {v}{mode}")
        out.append(_save(fig, path))
    return out[0], out[1]


# ----------------------------------------------------------------------------- overlays


def _pt(p, s: float) -> tuple[int, int]:
    return int(round(float(p[0]) * s)), int(round(float(p[1]) * s))


def _draw_box(img, corners, color, s: float, thickness: int = 1) -> None:
    if not np.all(np.isfinite(corners)) or np.abs(corners).max() > 1e5:
        return
    for a, b in _BOX_EDGES:
        cv2.line(img, _pt(corners[a], s), _pt(corners[b], s), color, thickness, cv2.LINE_AA)


def overlay_image(rgb, K, R_gt, t_gt, model_points, methods: dict, min_side: int = 480) -> np.ndarray:
    """Ground truth (green box, filled dots at its keypoints) and each method (its colour: box from
    the estimated pose, crosses at its voted keypoints) over ``rgb``.

    methods: ``{name: {"keypoints" (K, 2) px, "keypoints_3d" (K, 3), "R", "t" (None: PnP failed)}}``
    and, in a zoom-in run, ``"box"`` (4,) px: the box its crop was cut from (a thin rectangle).
    Small images are enlarged (nearest pixel) so the shorter side is ≥ ``min_side``.
    Returns (H', W', 3) uint8 RGB."""
    h, w = rgb.shape[:2]
    s = max(1.0, float(min_side) / min(h, w))
    img = (
        cv2.resize(np.ascontiguousarray(rgb), (int(round(w * s)), int(round(h * s))), interpolation=cv2.INTER_NEAREST)
        if s > 1
        else np.ascontiguousarray(rgb).copy()
    )
    corners3d = model_bbox_corners(model_points)
    gt_color = METHOD_COLORS["gt"]
    _draw_box(img, project(corners3d, K, R_gt, t_gt), gt_color, s, 2)
    legend = [("ground truth", gt_color)]
    for k, (name, m) in enumerate(methods.items()):
        color = _color(name, k)
        if m.get("R") is not None:
            _draw_box(img, project(corners3d, K, m["R"], m["t"]), color, s, 1)
        for p in np.asarray(m["keypoints"], np.float64):
            if np.all(np.isfinite(p)) and np.abs(p).max() < 1e5:
                cv2.drawMarker(img, _pt(p, s), color, cv2.MARKER_CROSS, 10, 2)
        if m.get("box") is not None:  # the box pass 2 cropped (a zoom-in run)
            b = np.asarray(m["box"], np.float64)
            cv2.rectangle(img, _pt(b[:2], s), _pt(b[2:], s), color, 1, cv2.LINE_AA)
        legend.append((name if m.get("R") is not None else f"{name} (PnP failed)", color))
    kp_gt = project(next(iter(methods.values()))["keypoints_3d"], K, R_gt, t_gt) if methods else np.zeros((0, 2))
    for p in kp_gt:
        cv2.circle(img, _pt(p, s), 3, gt_color, -1, cv2.LINE_AA)
    for j, (text, color) in enumerate(legend):
        y = 18 + 18 * j
        cv2.putText(img, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, color, 1, cv2.LINE_AA)
    return img


def write_overlays(result, out_dir) -> list[Path]:
    """One PNG per :attr:`EvalResult.examples` entry in ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    paths = []
    for ex in result.examples:
        img = overlay_image(ex["rgb"], ex["K"], ex["R_gt"], ex["t_gt"], ex["model_points"], ex["methods"])
        out_dir.mkdir(parents=True, exist_ok=True)
        p = out_dir / f"scene{ex['scene_id']:06d}_im{ex['im_id']:06d}_obj{ex['obj_id']:02d}_{ex['index']:05d}.png"
        if not cv2.imwrite(str(p), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise OSError(f"cv2.imwrite failed for {p}")
        paths.append(p)
    return paths
