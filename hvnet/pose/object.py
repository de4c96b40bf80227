"""The one object type: what every stage needs to know about the object whose pose it estimates.

:class:`ObjectInfo` is built from a dataset (:func:`hvnet.data.io.sources.object_info`),
written into a checkpoint (``ckpt["object"]`` + ``ckpt["keypoints_3d"]``,
:meth:`ObjectInfo.to_dict`), into an exported ONNX file's metadata
(``obj_id``, ``object_name``, ``diameter_mm``, ``symmetric``, ``keypoints_3d``,
``bbox_3d``; the symmetry set itself stays in the checkpoint: the runtime needs only the bool)
and read back from both (:meth:`ObjectInfo.from_dict`,
:attr:`hvnet.runtime.metadata.ModelInfo.object`).  Units and frames:
docs/ARCHITECTURE.md §1 (mm, model frame).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from hvnet.keypoints import farthest_point_sampling
from hvnet.pose.symmetry import Symmetries

__all__ = ["ObjectInfo", "TRACK_POINTS", "default_object_name", "track_points_3d"]

#: Model points of the tracking box (a zoom-in file's ``track_points_3d``): farthest-point samples of the
#: mesh's vertices (their projected box is within a fraction of a pixel of the silhouette's).
TRACK_POINTS = 256


def default_object_name(obj_id: int) -> str:
    """BOP's file stem for an object id: ``obj_000008``."""
    return f"obj_{int(obj_id):06d}"


def track_points_3d(vertices) -> np.ndarray:
    """(N, 3) mm: the model points whose projected box is the next frame's box while tracking —
    :data:`TRACK_POINTS` farthest-point samples of the object's vertices (all of them when fewer).  The
    one rule of ``hvnet export`` (the file's ``track_points_3d``) and of ``hvnet eval``'s torch methods."""
    v = _points(vertices, "vertices", 1)
    distinct = len(np.unique(v, axis=0))
    return farthest_point_sampling(v, min(TRACK_POINTS, distinct), seed=0)


def _points(value, name: str, min_count: int) -> np.ndarray:
    pts = np.asarray(value, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < min_count or not np.all(np.isfinite(pts)):
        raise ValueError(f"{name}: expected finite (N, 3) mm with N ≥ {min_count}, got shape {pts.shape}")
    return pts


@dataclass(frozen=True, eq=False)
class ObjectInfo:
    """One object (module docstring).

    obj_id: BOP object id.  name: a readable name (BOP: ``obj_000008``).
    diameter_mm: the largest distance between two model points (ADD(-S) threshold 0.1 d).
    symmetric: ADD-S instead of ADD; derived: true when ``symmetries`` lists any (an older
        checkpoint may say true without listing them).
    keypoints_3d: (K, 3) mm, model frame, centre last.
    model_points: (N, 3) mm the metrics use (None where they are not carried, e.g. in
        a checkpoint or an ONNX file: :meth:`with_model_points` adds them back).
    bbox_3d: (2, 3) ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` mm for overlays, or None.
    symmetries: the declared symmetry set (:class:`~hvnet.pose.symmetry.Symmetries`, BOP's
        ``models_info.json`` fields; a mapping of those fields is accepted), None: none declared.
    """

    obj_id: int
    name: str
    diameter_mm: float
    symmetric: bool
    keypoints_3d: np.ndarray
    model_points: np.ndarray | None = None
    bbox_3d: np.ndarray | None = None
    symmetries: Symmetries | None = None

    def __post_init__(self):
        if isinstance(self.obj_id, bool) or int(self.obj_id) != self.obj_id:
            raise ValueError(f"obj_id: expected an integer, got {self.obj_id!r}")
        object.__setattr__(self, "obj_id", int(self.obj_id))
        object.__setattr__(self, "name", str(self.name or default_object_name(self.obj_id)))
        d = float(self.diameter_mm)
        if not (math.isfinite(d) and d > 0):
            raise ValueError(f"diameter_mm: expected a positive number, got {self.diameter_mm!r} (obj {self.obj_id})")
        object.__setattr__(self, "diameter_mm", d)
        sym = self.symmetries
        if sym is None:
            sym = Symmetries.none()
        elif not isinstance(sym, Symmetries):
            sym = Symmetries.from_models_info(sym, f"object {self.obj_id}")
        object.__setattr__(self, "symmetries", sym)
        object.__setattr__(self, "symmetric", bool(self.symmetric) or not sym.empty)
        object.__setattr__(self, "keypoints_3d", _points(self.keypoints_3d, "keypoints_3d", 1))
        if self.model_points is not None:
            object.__setattr__(self, "model_points", _points(self.model_points, "model_points", 1))
        if self.bbox_3d is not None:
            box = np.asarray(self.bbox_3d, dtype=np.float64)
            if box.shape != (2, 3) or not np.all(np.isfinite(box)):
                raise ValueError(f"bbox_3d: expected finite (2, 3) [min, max] mm, got shape {box.shape}")
            object.__setattr__(self, "bbox_3d", box)

    @property
    def num_keypoints(self) -> int:
        return int(len(self.keypoints_3d))

    def with_model_points(self, model_points) -> ObjectInfo:
        """A copy that carries ``model_points`` (N, 3) mm."""
        return replace(self, model_points=model_points)

    def with_keypoints(self, keypoints_3d) -> ObjectInfo:
        """A copy with another keypoint set (K, 3) mm."""
        return replace(self, keypoints_3d=keypoints_3d)

    def to_dict(self) -> dict:
        """Plain values (checkpoint / JSON): ``obj_id``, ``name``, ``diameter_mm``, ``symmetric``,
        ``keypoints_3d`` (lists), ``bbox_3d`` (lists or None) and, where declared, BOP's
        ``symmetries_discrete`` / ``symmetries_continuous``.  Model points are not included."""
        return {
            "obj_id": self.obj_id,
            "name": self.name,
            "diameter_mm": self.diameter_mm,
            "symmetric": self.symmetric,
            "keypoints_3d": self.keypoints_3d.tolist(),
            "bbox_3d": None if self.bbox_3d is None else self.bbox_3d.tolist(),
            **self.symmetries.to_models_info(),
        }

    @classmethod
    def from_dict(cls, d: Mapping, keypoints_3d=None, model_points=None) -> ObjectInfo:
        """The inverse of :meth:`to_dict`.  keypoints_3d: where the mapping does not hold them
        (a checkpoint keeps them beside ``object``).  Missing keys raise ``ValueError`` naming them;
        a mapping without the symmetry fields (an older checkpoint) declares none."""
        if not isinstance(d, Mapping):
            raise ValueError(f"object: expected a mapping, got {type(d).__name__}")
        kp = d.get("keypoints_3d") if keypoints_3d is None else keypoints_3d
        missing = [
            k
            for k, v in (("obj_id", d.get("obj_id")), ("diameter_mm", d.get("diameter_mm")), ("keypoints_3d", kp))
            if v is None
        ]
        if missing:
            raise ValueError(f"object: missing {missing} (got keys {sorted(d)})")
        return cls(
            obj_id=d["obj_id"],
            name=d.get("name") or default_object_name(d["obj_id"]),
            diameter_mm=d["diameter_mm"],
            symmetric=bool(d.get("symmetric", False)),
            keypoints_3d=kp,
            model_points=model_points,
            bbox_3d=d.get("bbox_3d"),
            symmetries=Symmetries.from_models_info(d, f"object {d['obj_id']}"),
        )
