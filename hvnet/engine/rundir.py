"""A training run's folder: orphaned temporary files, the resume checkpoint, what a resume must
keep, and the strict ``metrics.json``.

* :func:`remove_orphaned_temp_files`: every file of a run is written atomically
  (:func:`hvnet.common.io.atomic_write`: a temp file ``.{name}.XXXXXXXX.tmp`` beside the
  target, then ``os.replace``), so a process killed mid-write (``kill -9``, out of memory,
  a lost node) leaves the old complete file and an orphaned temp file — as large as a
  checkpoint.  The next start of the run folder removes them, naming each in the log.
  The run folder belongs to one run at a time (a second live run writing into the same
  folder would lose its in-flight temp file).
* :func:`resume_checkpoint` / :func:`resume_conflicts`: ``checkpoints/last.pt`` of a run
  and the settings that differ between it and the configured run (a resume continues
  the same network: its architecture, its keypoints, the parameters that train, and what it
  sees — the zoom-in crop, the input size, the object).
* :func:`strict_metrics`: the run's summary as strict JSON (``json.dumps(...,
  allow_nan=False)`` succeeds): a number that is not finite becomes ``null`` and, unless the
  mapping holding it already says why in its ``"nulls"`` map, the top-level ``"nulls"`` map
  names it (``{path: why}``), as ``hvnet eval``'s metrics.json does.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hvnet.checkpoint import model_target
from hvnet.eval.report import json_ready

__all__ = [
    "RESUME_FREE_KEYS",
    "RESUME_KEYS",
    "RUN_FILES",
    "remove_orphaned_temp_files",
    "resume_checkpoint",
    "resume_conflicts",
    "refuse_resume_conflicts",
    "strict_metrics",
]

log = logging.getLogger(__name__)

#: The files a run writes in its folder (besides ``checkpoints/*.pt``), atomically.
RUN_FILES = ("metrics.json", "split.json")
#: ``atomic_write``'s temp name: ``.`` + target name + ``.`` + tempfile's 8 random characters + ``.tmp``.
_TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}\.tmp$")
#: Config keys a resume must keep: they decide the network's parameters and which of them train
#: (``trainer.freeze_stage1`` only for ``stage=confidence``; ``smoke.confidence_channels`` narrows a
#: debug=smoke confidence net).  The keypoints are compared as values (:func:`resume_conflicts`).
RESUME_KEYS = ("model", "stage", "trainer.freeze_stage1", "smoke.confidence_channels")
#: Keys under :data:`RESUME_KEYS` a resume may change: voting (no parameter), the initial backbone
#: weights (the checkpoint's weights replace them), and what the data sets (compared as the keypoints).
RESUME_FREE_KEYS = ("model.voting", "model.backbone.weights", "model.keypoints_3d", "model.num_keypoints")
#: The same for the model's hyper-parameters (``hparams`` of HVNet / PVNet): voting has no parameter.
_FREE_HPARAMS = ("voting",)


def remove_orphaned_temp_files(run_dir) -> list[Path]:
    """Delete the temp files interrupted atomic writes left in ``run_dir``; returns them.

    Removed: ``checkpoints/.{name}.pt.XXXXXXXX.tmp`` and ``.{f}.XXXXXXXX.tmp`` for each ``f`` of
    :data:`RUN_FILES` in ``run_dir``; every removal is logged (path and size).  Nothing else is
    touched (a complete ``last.pt`` stays as it is)."""
    run_dir = Path(run_dir)
    candidates = [(run_dir / "checkpoints", lambda t: t.endswith(".pt")), (run_dir, lambda t: t in RUN_FILES)]
    removed = []
    for folder, wanted in candidates:
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            m = _TEMP_NAME.match(path.name)
            if m is None or not wanted(m["target"]) or not path.is_file():
                continue
            size = path.stat().st_size
            path.unlink(missing_ok=True)
            removed.append(path)
            log.warning(
                "removed %s (%d bytes): the temporary file of an interrupted write of %s",
                path,
                size,
                folder / m["target"],
            )
    return removed


def resume_checkpoint(run_dir) -> Path:
    """``run_dir/checkpoints/last.pt``; ``FileNotFoundError`` naming ``trainer.resume`` when it is missing."""
    last = Path(run_dir) / "checkpoints" / "last.pt"
    if not last.is_file():
        raise FileNotFoundError(2, "trainer.resume=true: no checkpoint to resume from", str(last))
    return last


def _leaves(value, prefix: str) -> dict:
    """``{dotted.key: leaf}`` of a nested mapping (lists are leaves)."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            out |= _leaves(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return {prefix: value}


def _subtree(config: Mapping, dotted: str):
    node = config
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _free(key: str, free: tuple[str, ...]) -> bool:
    return any(key == f or key.startswith(f + ".") for f in free)


def _differences(old: dict, new: dict, free: tuple[str, ...], label: str = "") -> list[str]:
    absent = "<not set>"
    keys = sorted(k for k in set(old) | set(new) if not _free(k, free))
    return [
        f"{label}{k}: checkpoint {old.get(k, absent)!r}, now {new.get(k, absent)!r}"
        for k in keys
        if old.get(k, absent) != new.get(k, absent)
    ]


def _keypoint_difference(ckpt_kp, model_kp) -> list[str]:
    a, b = np.asarray(ckpt_kp, dtype=np.float64), np.asarray(model_kp, dtype=np.float64)
    if a.shape != b.shape:
        return [f"keypoints_3d: checkpoint {a.shape} mm, now {b.shape} mm (the data's keypoints)"]
    if not np.allclose(a, b, rtol=1e-5, atol=1e-3):
        return [
            f"keypoints_3d: the data's keypoints differ from the checkpoint's by up to "
            f"{float(np.abs(a - b).max()):.3g} mm"
        ]
    return []


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        return x.shape == y.shape and bool(np.allclose(x, y, rtol=0.0, atol=1e-6))
    return a == b


def _network_input_differences(ckpt: Mapping, facts: Mapping) -> list[str]:
    """What the network saw in training (the checkpoint's ``zoom``, ``input``, ``object``) against what
    the run would show it (``facts``: ``zoom`` entry or None, ``input_size`` (H, W), ``obj`` — an
    ObjectInfo — or ``obj_id``), each named by the config key that sets it."""
    out = []
    old_zoom, new_zoom = ckpt.get("zoom"), facts.get("zoom")
    if (old_zoom is None) != (new_zoom is None):
        word = {True: "true", False: "false"}
        out.append(f"data.zoom.enabled: checkpoint {word[old_zoom is not None]}, now {word[new_zoom is not None]}")
    elif new_zoom is not None:
        for key in ("size", "padding", "roll_axis"):
            a, b = old_zoom.get(key), new_zoom.get(key)
            if not _same(a, b):
                out.append(f"data.zoom.{key}: checkpoint {a!r}, now {b!r}")
    elif facts.get("input_size") is not None:
        inp = ckpt.get("input") or {}
        old_size = [inp.get("height"), inp.get("width")]
        new_size = [int(v) for v in facts["input_size"]]
        if old_size != new_size:
            out.append(f"data.input_size: checkpoint {old_size}, now {new_size}")
    old_obj = ckpt.get("object") or {}
    obj = facts.get("obj")
    obj_id = obj.obj_id if obj is not None else facts.get("obj_id")
    if obj_id is not None and old_obj.get("obj_id") is not None and int(obj_id) != int(old_obj["obj_id"]):
        out.append(f"data.obj_id: checkpoint {old_obj['obj_id']}, now {obj_id}")
    elif obj is not None and old_obj.get("diameter_mm"):
        a, b = float(old_obj["diameter_mm"]), float(obj.diameter_mm)
        if abs(a - b) > 0.01 * a:
            out.append(f"data.root: the checkpoint's object is {a:.1f} mm across, the data's {b:.1f} mm (another one)")
    return out


def refuse_resume_conflicts(last, conflicts) -> None:
    """The one refusal of a resume whose checkpoint ``last`` was trained with other settings (``conflicts``:
    :func:`resume_conflicts`' lines); nothing when there are none."""
    if conflicts:
        raise ValueError(
            f"trainer.resume: {last} was trained with other settings: "
            + "; ".join(conflicts)
            + ". Resume with the checkpoint's settings, or start a new run (another out_dir; "
            "init_ckpt= starts from its weights)"
        )


def resume_conflicts(
    ckpt: Mapping,
    description: Mapping,
    keypoints_3d=None,
    config: Mapping | None = None,
    facts: Mapping | None = None,
) -> list[str]:
    """The settings that differ between a checkpoint and the run that would resume from it.

    ckpt: a loaded checkpoint (:func:`hvnet.checkpoint.load_checkpoint`).  description: the
    configured model's ``{"_target_", "args"}`` (:func:`hvnet.checkpoint.model_description`; format 1's
    ``{"class", "hparams"}`` on either side is read too, :func:`hvnet.checkpoint.model_target`).
    keypoints_3d: its (K, 3) mm keypoints (None: not compared).  config: the run's plain config
    (None: only the model is compared).  Each entry names one setting, e.g.
    ``model.stage1.fc_dim: checkpoint 256, now 32``: the config keys of :data:`RESUME_KEYS`
    first (less :data:`RESUME_FREE_KEYS`), then — when those agree or a config is missing — the
    model's class and hyper-parameters (``model hyper-parameter confidence.channels: …``), then
    the keypoints, then — with ``facts``, what the run would show the network: ``zoom`` (the
    checkpoint's entry form or None), ``input_size`` (H, W), ``obj`` (an ObjectInfo) or ``obj_id`` —
    the crop, the input size and the object, named by their config keys (``data.zoom.size: checkpoint
    64, now 48``, ``data.zoom.enabled``, ``data.input_size`` of a whole-frame model, ``data.obj_id``).
    Empty: the resume continues the same network on the same input."""
    out: list[str] = []
    old_cfg = ckpt.get("config") or {}
    if config is not None and old_cfg:
        for key in RESUME_KEYS:
            if key == "trainer.freeze_stage1" and config.get("stage") != "confidence":
                continue
            old, new = _leaves(_subtree(old_cfg, key), key), _leaves(_subtree(config, key), key)
            old, new = {k: v for k, v in old.items() if v is not None}, {k: v for k, v in new.items() if v is not None}
            out += _differences(old, new, RESUME_FREE_KEYS)
    if not out:
        (old_target, old_args), (new_target, new_args) = (
            model_target(ckpt.get("model") or {}),
            model_target(description),
        )
        if old_target != new_target:
            a, b = (t.rpartition(".")[2] for t in (old_target, new_target))
            a, b = (old_target, new_target) if a == b else (a, b)
            out.append(f"model class: checkpoint {a!r}, now {b!r}")
        else:
            out += _differences(
                _leaves(old_args, ""), _leaves(new_args, ""), _FREE_HPARAMS, label="model hyper-parameter "
            )
    if keypoints_3d is not None and ckpt.get("keypoints_3d") is not None:
        out += _keypoint_difference(ckpt["keypoints_3d"], keypoints_3d)
    if facts is not None:
        out += _network_input_differences(ckpt, facts)
    return out


def strict_metrics(summary: Mapping) -> str:
    """``summary`` as strict JSON text (indent 1): non-finite numbers are ``null``, each explained
    (its mapping's ``"nulls"``, else the top-level ``"nulls"`` map: ``{path: why}``); values JSON
    does not know (paths, dtypes) are written as strings."""
    found: dict = {}
    plain = json_ready(json.loads(json.dumps(summary, default=str, allow_nan=True)), found)
    if found:
        plain["nulls"] = found | dict(plain.get("nulls") or {})
    return json.dumps(plain, indent=1, allow_nan=False)
