"""`hvnet export` (Hydra, ``configs/export.yaml``): the config → :func:`hvnet.export.export_onnx`'s typed options.

:func:`export_options` reads the config's keys (top level: the graph; ``parity:``; ``int8:``)
into :class:`~hvnet.export.GraphOptions`, :class:`~hvnet.export.ParityOptions` and
:class:`~hvnet.export.Int8Options`; :func:`run_export` runs the export (a progress bar; the
ONNX exporter's INFO logging held back) and prints the result: one summary line, where the
parity images came from (and the int8 deviation).  ``hvnet demo`` calls :func:`export_from_config` with
the same config.  A zoom-in checkpoint (its ``zoom`` set) needs nothing more: the file gets both
passes (:mod:`hvnet.export.onnx`), and the summary says so.
"""

from __future__ import annotations

from collections.abc import Mapping

from hvnet.common.plain import to_plain
from hvnet.export import ExportResult, GraphOptions, Int8Options, ParityOptions, export_onnx

__all__ = ["export_options", "export_from_config", "export_summary", "run_export"]


def _config_dict(cfg) -> dict:
    """A composed config (interpolations resolved) or a mapping → a plain dict."""
    if not isinstance(cfg, Mapping):
        raise ValueError(f"cfg: expected a config mapping (configs/export.yaml), got {type(cfg).__name__}")
    return to_plain(cfg, "cfg")


def export_options(c: Mapping) -> tuple[GraphOptions, ParityOptions, Int8Options]:
    """The three option sets of a plain ``configs/export.yaml`` dict (every key is read; the YAML holds
    the defaults, a missing key is a ``KeyError`` naming it)."""
    p, q = c["parity"], c["int8"]
    graph = GraphOptions(
        variant=c["variant"],
        precision=str(c["precision"]),
        input_format=str(c["input_format"]),
        opset=c["opset"],
        include_voting=bool(c["include_voting"]),
        dynamic=bool(c["dynamic"]),
        example_batch=c["example_batch"],
    )
    image_size = p["image_size"]
    parity = ParityOptions(
        enabled=bool(p["enabled"]),
        dataset=p["dataset"],
        split=p["split"],
        num_images=p["num_images"],
        image_size=None if image_size is None else tuple(image_size),
        atol_fields=p["atol_fields"],
        atol_px=p["atol_px"],
        max_near_tie_fraction=p["max_near_tie_fraction"],
        seed=c["seed"],
        threads=c["threads"],
    )
    int8 = Int8Options(num_calibration=q["num_calibration"], exclude=q["exclude"])
    return graph, parity, int8


def export_from_config(cfg) -> ExportResult:
    """:func:`~hvnet.export.export_onnx` of ``cfg`` (``configs/export.yaml``, composed or plain)."""
    c = _config_dict(cfg)
    if c["ckpt"] in (None, ""):
        raise ValueError(
            "ckpt: required, e.g. `hvnet export ckpt=outputs/train/…/checkpoints/best.pt output=model.onnx`"
        )
    if c["output"] in (None, ""):
        raise ValueError("output: required, a .onnx file name")
    graph, parity, int8 = export_options(c)
    return export_onnx(
        c["ckpt"],
        c["output"],
        graph=graph,
        parity=parity,
        int8=int8,
        mesh=c["mesh"],
        progress=bool(c["progress"]),
        pnp=c["pnp"],
    )


def export_summary(res: ExportResult) -> tuple[dict, list[str]]:
    """(summary dict, printed lines) of an export."""
    size_mb = res.path.stat().st_size / 2**20
    summary = {
        "output": str(res.path),
        "precision": res.precision,
        "size_mb": round(size_mb, 2),
        "variant": res.metadata["variant"],
        "parity": res.parity,
        "int8_vs_fp32": res.int8,
        "fp32_path": None if res.fp32_path is None else str(res.fp32_path),
        "seconds": res.seconds,
    }
    par = res.parity
    zoom = res.metadata.get("zoom")
    if zoom is not None:
        loc = res.metadata["localizer"]["input_size"]
        summary["zoom"] = dict(zoom, localizer_input_size=list(loc))
    what = "" if zoom is None else f", zoom-in: {zoom['size']}x{zoom['size']} crops + localiser {loc[0]}x{loc[1]}"
    frames = "" if "frame_size" not in par else f" (+ frames {par['frame_size'][0]}x{par['frame_size'][1]})"
    line = (
        f"hvnet export: {res.path} ({size_mb:.1f} MB, {res.metadata['variant']}, {res.precision}{what}); parity on "
        f"{par['images']} images {par['size'][0]}x{par['size'][1]}{frames}: "
        + ", ".join(f"{k} max|Δ| {v:.2g}" for k, v in par["max_abs"].items())
    )
    if "keypoints_max_px" in par:
        line += f", keypoints max {par['keypoints_max_px']:.3g} px ({par.get('near_ties', 0)} near ties)"
    lines = [
        line + (" — passed" if par["passed"] else " — FAILED (parity.enabled=false)"),
        f"parity images: {par.get('images_from', 'given')}",
    ]
    if res.int8 is not None:
        lines.append("int8 vs fp32: " + ", ".join(f"{k} {v:.3g}" for k, v in res.int8.items() if isinstance(v, float)))
    return summary, lines


def run_export(cfg) -> dict:
    """`hvnet export` (Hydra, ``configs/export.yaml``): prints and returns a summary dict."""
    summary, lines = export_summary(export_from_config(cfg))
    for line in lines:
        print(line)
    return summary
