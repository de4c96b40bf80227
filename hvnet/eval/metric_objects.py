"""What the pose metrics measure with: each object's model points and diameter, and where they come from.

ADD(-S) and the 2D projection error average over the object's *model points*; the
ADD(-S) < 0.1 d recall divides by its *diameter* d.  Both follow bop_toolkit's
convention (Hodaň et al., "BOP: Benchmark for 6D Object Pose Estimation", ECCV 2018;
its ``eval_calc_errors`` loads the ``eval`` models):

* points: the vertices of ``models_eval/obj_NNNNNN.ply`` when the BOP dataset has that
  folder (meshes resampled for evaluation, roughly uniform on the surface), else the
  vertices of ``models/`` (a LINEMOD-layout folder: its object's mesh);
* diameters (``diameters="bop"``): the ``models_info.json`` beside those points (else the
  mesh's own diameter), the symmetry flags likewise;
* ``diameters="pvnet"``: clean-pvnet's LINEMOD diameters (:data:`PVNET_LINEMOD_DIAMETERS_MM`),
  for numbers comparable with PVNet's published tables (Peng et al., "PVNet: Pixel-wise
  Voting Network for 6DoF Pose Estimation", CVPR 2019).  On LM-O's objects they differ from
  BOP's by −6 … +7 % (glue 0.937×, eggbox 1.071×; LINEMOD's benchvise 1.16×); an object
  PVNet has no diameter for is refused.

:func:`metric_object` returns the :class:`~hvnet.pose.ObjectInfo` the evaluator measures
with and a :class:`MetricModel` saying which points and diameter it holds (recorded in
``metrics.json`` as ``model_points`` and ``diameters``).  Units: mm (docs/ARCHITECTURE.md §1).
No torch here.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hvnet.common.checks import check_int
from hvnet.data.io.linemod import LINEMOD_OBJ_IDS
from hvnet.data.io.mesh import load_mesh, load_models_info
from hvnet.data.io.sources import object_info
from hvnet.eval.metrics import is_symmetric
from hvnet.pose import ObjectInfo

__all__ = [
    "DIAMETER_SOURCES",
    "EVAL_MODELS_DIR",
    "PVNET_LINEMOD_DIAMETERS_MM",
    "PVNET_DIAMETER_TOLERANCE",
    "MetricModel",
    "metric_object",
    "caller_metric_model",
]

log = logging.getLogger(__name__)

#: ``diameters``' choices (``configs/eval.yaml`` ``eval.diameters``).
DIAMETER_SOURCES = ("bop", "pvnet")
#: bop_toolkit's folder of evaluation models under a BOP dataset root.
EVAL_MODELS_DIR = "models_eval"

#: clean-pvnet's LINEMOD object diameters (``lib/utils/linemod/linemod_config.py``, given there
#: in cm; here in mm), by LINEMOD object name ("cam" and "camera" are the same object).
PVNET_LINEMOD_DIAMETERS_MM = {
    "ape": 97.4298,
    "benchvise": 286.908,
    "bowl": 171.185,
    "cam": 171.593,
    "camera": 171.593,
    "can": 193.416,
    "cat": 152.633,
    "cup": 125.961,
    "driller": 259.425,
    "duck": 107.131,
    "eggbox": 176.364,
    "glue": 164.857,
    "holepuncher": 148.204,
    "iron": 303.153,
    "lamp": 285.155,
    "phone": 208.394,
}
#: ``diameters="pvnet"`` refuses an object whose dataset diameter differs from PVNet's by more than
#: this fraction (PVNet's differ from BOP's LINEMOD ones by −6 … +16 %; more means another object).
PVNET_DIAMETER_TOLERANCE = 0.2

#: Every model point when ``max_points`` is None.
_ALL_POINTS = 2**31 - 1


@dataclass(frozen=True)
class MetricModel:
    """Where one object's metric points and diameter come from.

    points_folder: ``"models_eval"`` | ``"models"`` (BOP) | the LINEMOD object folder's name |
    ``"caller"`` (an ObjectInfo given to the evaluator directly).  points_file: the PLY (None for
    ``"caller"``).  num_points: the points ADD(-S) averages over; num_vertices: the file's vertices
    (more when ``max_points`` subsampled them).  diameter_source: ``"models_eval/models_info.json"``,
    ``"models/models_info.json"``, ``"pvnet"`` (:data:`PVNET_LINEMOD_DIAMETERS_MM`), ``"mesh"`` (the
    points' own diameter) or ``"caller"``.  diameter_mm: the d of the 0.1 d recall; dataset_diameter_mm:
    the dataset's own (equal unless ``diameter_source == "pvnet"``).  note: why a fallback was taken.
    """

    obj_id: int
    points_folder: str
    points_file: str | None
    num_points: int
    num_vertices: int
    diameter_source: str
    diameter_mm: float
    dataset_diameter_mm: float
    note: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def caller_metric_model(obj: ObjectInfo) -> MetricModel:
    """The :class:`MetricModel` of an ObjectInfo whose points and diameter the caller chose."""
    n = 0 if obj.model_points is None else int(len(obj.model_points))
    return MetricModel(
        obj_id=obj.obj_id,
        points_folder="caller",
        points_file=None,
        num_points=n,
        num_vertices=n,
        diameter_source="caller",
        diameter_mm=float(obj.diameter_mm),
        dataset_diameter_mm=float(obj.diameter_mm),
    )


def _subsample(V: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of ``V``: a fixed random subset (seed 0), as
    :func:`hvnet.data.io.sources.object_info` takes it."""
    if len(V) <= max_points:
        return V
    return V[np.random.default_rng(0).choice(len(V), max_points, replace=False)]


def _eval_models_entry(root: Path, obj_id: int) -> tuple[Path | None, dict | None, str]:
    """``(models_eval PLY, its models_info entry, note)`` of ``obj_id``; ``(None, None, why)`` without one."""
    folder = root / EVAL_MODELS_DIR
    if not folder.is_dir():
        return None, None, ""
    ply = folder / f"obj_{obj_id:06d}.ply"
    if not ply.is_file():
        note = f"{folder} has no {ply.name}: the metrics use models/"
        log.warning("eval: %s", note)
        return None, None, note
    info_path = folder / "models_info.json"
    entry = load_models_info(info_path).get(obj_id) if info_path.is_file() else None
    return ply, entry, ""


def _bop_metric(source, base: ObjectInfo, max_points: int) -> tuple[ObjectInfo, MetricModel]:
    """A BOP reader's object measured on ``models_eval/`` when the dataset has it, else on ``models/``."""
    obj_id = base.obj_id
    ply, entry, note = _eval_models_entry(Path(source.root), obj_id)
    if ply is None:
        models_dir = Path(source.models_dir)
        has_info = (models_dir / "models_info.json").is_file() and obj_id in source.models_info
        n_vert = len(source.mesh(obj_id).vertices)
        d_source = f"{models_dir.name}/models_info.json" if has_info else "mesh"
        mm = MetricModel(
            obj_id=obj_id,
            points_folder=models_dir.name,
            points_file=str(models_dir / f"obj_{obj_id:06d}.ply"),
            num_points=len(base.model_points),
            num_vertices=n_vert,
            diameter_source=d_source,
            diameter_mm=base.diameter_mm,
            dataset_diameter_mm=base.diameter_mm,
            note=note,
        )
        return base, mm
    V = np.asarray(load_mesh(ply).vertices, dtype=np.float64)
    points = _subsample(V, max_points)
    if entry is not None:
        diameter, symmetric, d_source = (
            float(entry["diameter"]),
            is_symmetric(entry),
            f"{EVAL_MODELS_DIR}/models_info.json",
        )
    else:  # models_eval/ without its models_info.json: the training models' facts
        diameter, symmetric, d_source = base.diameter_mm, base.symmetric, "models/models_info.json"
    obj = dataclasses.replace(base, diameter_mm=diameter, symmetric=symmetric, model_points=points)
    mm = MetricModel(
        obj_id=obj_id,
        points_folder=EVAL_MODELS_DIR,
        points_file=str(ply),
        num_points=len(points),
        num_vertices=len(V),
        diameter_source=d_source,
        diameter_mm=diameter,
        dataset_diameter_mm=diameter,
    )
    return obj, mm


def _linemod_metric(source, base: ObjectInfo) -> tuple[ObjectInfo, MetricModel]:
    """A LINEMOD-layout object: its folder's mesh, the mesh's diameter."""
    n_vert = len(source.mesh().vertices)
    ply = Path(source.obj_dir) / f"{source.obj_name}.ply"
    mm = MetricModel(
        obj_id=base.obj_id,
        points_folder=Path(source.obj_dir).name,
        points_file=str(ply),
        num_points=len(base.model_points),
        num_vertices=n_vert,
        diameter_source="mesh",
        diameter_mm=base.diameter_mm,
        dataset_diameter_mm=base.diameter_mm,
    )
    return base, mm


def _linemod_name(source, obj_id: int) -> str | None:
    """The LINEMOD name of ``obj_id``: a LINEMOD reader's folder, else bop_toolkit's LM numbering."""
    name = getattr(source, "obj_name", None)
    if name:
        return str(name)
    return {v: k for k, v in LINEMOD_OBJ_IDS.items()}.get(obj_id)


def _pvnet_diameter(source, obj: ObjectInfo, mm: MetricModel) -> tuple[ObjectInfo, MetricModel]:
    """``obj`` with clean-pvnet's diameter (:data:`PVNET_LINEMOD_DIAMETERS_MM`); ValueError when PVNet has none."""
    name = _linemod_name(source, obj.obj_id)
    if name not in PVNET_LINEMOD_DIAMETERS_MM:
        raise ValueError(
            f"diameters (eval.diameters=pvnet): PVNet has no diameter for object {obj.obj_id}"
            f"{'' if name is None else f' ({name!r})'}; it has LINEMOD's "
            f"{sorted(PVNET_LINEMOD_DIAMETERS_MM)} (BOP LM obj_ids 1-15); use eval.diameters=bop"
        )
    d = PVNET_LINEMOD_DIAMETERS_MM[name]
    ratio = d / mm.dataset_diameter_mm
    if abs(ratio - 1.0) > PVNET_DIAMETER_TOLERANCE:
        raise ValueError(
            f"diameters (eval.diameters=pvnet): object {obj.obj_id} has diameter "
            f"{mm.dataset_diameter_mm:.1f} mm here ({mm.diameter_source}), PVNet's {name!r} "
            f"{d:.1f} mm ({ratio:.3f}x): not the LINEMOD object; use eval.diameters=bop"
        )
    return (dataclasses.replace(obj, diameter_mm=d), dataclasses.replace(mm, diameter_source="pvnet", diameter_mm=d))


def metric_object(
    source, obj_id: int, *, keypoints_3d=None, diameters: str = "bop", max_points: int | None = None
) -> tuple[ObjectInfo, MetricModel]:
    """The object ``obj_id`` of ``source`` as the metrics measure it (module docstring).

    source: a :class:`~hvnet.data.io.bop.BopReader` or :class:`~hvnet.data.io.linemod.LinemodReader`.
    keypoints_3d: (K, 3) mm (None: the source's).  diameters: ``"bop"`` | ``"pvnet"``.
    max_points: at most this many model points (a fixed random subset; None: all).
    Returns ``(ObjectInfo with model_points, MetricModel)``.
    """
    obj_id = check_int(obj_id, "obj_id")
    if diameters not in DIAMETER_SOURCES:
        raise ValueError(f"diameters (eval.diameters): expected one of {DIAMETER_SOURCES}, got {diameters!r}")
    max_points = _ALL_POINTS if max_points is None else check_int(max_points, "max_points", 1)
    base = object_info(source, obj_id, keypoints_3d, max_points=max_points)
    if hasattr(source, "models_info"):
        obj, mm = _bop_metric(source, base, max_points)
    else:
        obj, mm = _linemod_metric(source, base)
    if diameters == "pvnet":
        obj, mm = _pvnet_diameter(source, obj, mm)
    return obj, mm
