"""The HVNet paper's translation-sequence protocol (Information 2022, §4.2): Tables 1 and 2.

Zhang, Xiao, Li, "Satellite Pose Estimation via Only a Single Spatial Circle",
Information 2022, 13, 95.  When the evaluated samples come from one scene of a
``hvnet synth sequence=true`` dataset (``sequence.json`` beside its
``scene_gt.json``, :func:`find_sequence`), :func:`sequence_tables` computes Table 1
(Δmax / Δmean / Δstd per axis in mm, δ for z in %) and Table 2 (pitch / yaw / roll
change errors, degrees) for every method and PnP variant; the paper's published
values are :data:`PAPER_TABLE1` / :data:`PAPER_TABLE2`.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from hvnet.eval.metrics import euler_sequence_errors, translation_sequence_errors
from hvnet.eval.records import EvalResult

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "find_sequence", "sequence_tables"]

log = logging.getLogger(__name__)

#: The HVNet paper (Information 2022), Table 1 "Position error data": per method and axis
#: (Δmax, Δmean, Δstd) in mm and (δmax, δmean, δstd) in % (None: the paper's '-').
PAPER_TABLE1 = {
    "pvnet": {
        "x": (16.7, 8.9, 4.9, None, None, None),
        "y": (35.7, 16.3, 10.1, None, None, None),
        "z": (15.1, 8.1, 3.8, 46.0, 5.3, 7.2),
    },
    "hvnet": {
        "x": (16.5, 8.7, 4.8, None, None, None),
        "y": (34.6, 16.2, 9.9, None, None, None),
        "z": (10.3, 6.9, 2.5, 18.0, 4.2, 2.7),
    },
}
#: The HVNet paper (Information 2022), Table 2 "Angle error data": per method and angle
#: (Δmax, Δmean, Δstd) in degrees.
PAPER_TABLE2 = {
    "pvnet": {"pitch": (18.6, 6.6, 4.8), "yaw": (5.8, 2.4, 1.5), "roll": (17.9, 6.6, 4.7)},
    "hvnet": {"pitch": (3.4, 1.5, 0.8), "yaw": (5.2, 2.2, 1.6), "roll": (3.4, 1.3, 0.9)},
}


def find_sequence(source, indices: Sequence[int] | None = None) -> dict | None:
    """The ``sequence.json`` of a synthetic translation sequence the samples come from, or None.

    Needs a :class:`~hvnet.data.io.bop.BopReader` whose selected samples all lie in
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
    path = Path(next(iter(dirs))) / "sequence.json"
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
    return {
        "file": str(path),
        "scene_id": int(images[samples[next(iter(sel))][0]].scene_id),
        "step_mm": float(data.get("step_mm", math.nan)),
        "offsets_real_mm": offsets,
        "euler_deg": data.get("euler_deg"),
    }


def _variant_tables(result: EvalResult, method: str, variant: str, offsets: np.ndarray) -> dict:
    """Tables 1–2 of one (method, variant): the successful positions, the first one the reference."""
    recs = sorted((r for r in result.records if r.method == method and r.pnp == variant), key=lambda r: r.im_id)
    all_pos = sorted({r.im_id for r in recs})
    ok = [r for r in recs if r.success and 0 <= r.im_id < len(offsets)]
    entry = {"positions": [r.im_id for r in ok], "missing": sorted(set(all_pos) - {r.im_id for r in ok})}
    if len(ok) < 2:
        entry["error"] = f"only {len(ok)} successful position(s); the tables need 2"
    else:
        entry["table1"] = translation_sequence_errors(np.stack([r.t for r in ok]), offsets[[r.im_id for r in ok]])
        entry["table2"] = euler_sequence_errors(np.stack([r.R for r in ok]))
    return entry


def sequence_tables(result: EvalResult, seq: Mapping) -> dict:
    """The HVNet paper's Tables 1 and 2 for every method and PnP variant of ``result``.

    seq: :func:`find_sequence`'s dict.  Positions whose estimate failed are left out
    (listed under ``missing``); the first remaining position is the reference (the
    paper's position 0).  Returns ``{"file", "step_mm", "num_positions", "methods":
    {method: {variant: {"table1": translation_sequence_errors(...), "table2":
    euler_sequence_errors(...), "positions": [...], "missing": [...]} | {"error": why}}}}``.
    """
    offsets = np.asarray(seq["offsets_real_mm"], dtype=np.float64)
    out = {"file": seq.get("file"), "step_mm": seq.get("step_mm"), "num_positions": int(len(offsets)), "methods": {}}
    for m in result.methods:
        out["methods"][m] = {v: _variant_tables(result, m, v, offsets) for v in result.pnp}
    return out
