"""An object's symmetries (BOP ``models_info.json``) and the canonical pose among the equivalent ones.

A symmetry ``S`` maps the model onto itself: ``X ↦ R_s X + t_s`` (mm, model frame), so the poses
``(R, t)`` and ``(R R_s, R t_s + t)`` show the same image.  BOP lists them as
``symmetries_discrete`` (4 × 4 row-major transforms, 16 numbers, translation in mm; the identity is
implied) and ``symmetries_continuous`` (``{"axis": [x, y, z], "offset": [x, y, z] mm}``: every
rotation about the axis through the offset point).  The equivalent poses of a pose are the pose
composed with the continuous rotation after each discrete transform (identity included), the
combination of BOP toolkit's ``get_symmetry_transformations``.

Training targets need one of them per image: the keypoints of a symmetric object are otherwise
labelled differently on images that look the same.  :meth:`Symmetries.canonical` picks the pose
whose rotation is closest (Frobenius) to the camera frame's identity — a function of the image
alone, so one view always gets one label (the symmetry-aware labels of Pitteri, Ramamonjisoa,
Ilic, Lepetit, "On Object Symmetries and 6D Pose Estimation from Images", 3DV 2019).  About a
continuous axis the closest angle is solved in closed form, so the choice does not depend on a
discretisation step.  Units and frames: docs/ARCHITECTURE.md §1.  numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Symmetries"]

#: Largest ‖RᵀR − I‖ (max abs entry) accepted for a discrete symmetry's rotation (BOP files round to 1e-6).
ORTHONORMAL_TOL = 1e-3


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _axis_rotation(axis: np.ndarray, theta: float) -> np.ndarray:
    """Rodrigues: the rotation by ``theta`` rad about the unit ``axis``."""
    k = _skew(axis)
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def _discrete(value, where: str) -> np.ndarray:
    items = [] if value is None else list(value)
    out = np.zeros((len(items), 4, 4))
    for i, s in enumerate(items):
        try:
            arr = np.asarray(s, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}[{i}]: not numeric, got {s!r}") from None
        if arr.size != 16 or not np.all(np.isfinite(arr)):
            raise ValueError(
                f"{where}[{i}]: expected 16 finite numbers (a 4x4 row-major transform, mm), got {arr.size}"
            )
        T = arr.reshape(4, 4)
        R = T[:3, :3]
        if (
            np.abs(R.T @ R - np.eye(3)).max() > ORTHONORMAL_TOL
            or np.linalg.det(R) < 0
            or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9
        ):
            raise ValueError(
                f"{where}[{i}]: not a rigid transform (a rotation with det +1 and "
                "a last row 0 0 0 1); a mirror is no symmetry of a rigid object"
            )
        out[i] = T
    return out


def _continuous(value, where: str) -> np.ndarray:
    items = [] if value is None else list(value)
    out = np.zeros((len(items), 2, 3))
    for i, s in enumerate(items):
        if not hasattr(s, "get") or s.get("axis") is None:
            raise ValueError(f"{where}[{i}]: expected {{axis: [x, y, z], offset: [x, y, z]}}")
        for j, key in enumerate(("axis", "offset")):
            raw = s.get(key, [0.0, 0.0, 0.0])
            try:
                arr = np.asarray(raw, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                raise ValueError(f"{where}[{i}].{key}: not numeric, got {raw!r}") from None
            if arr.size != 3 or not np.all(np.isfinite(arr)):
                raise ValueError(f"{where}[{i}].{key}: expected 3 finite numbers, got {raw!r}")
            out[i, j] = arr
        n = np.linalg.norm(out[i, 0])
        if not n > 0:
            raise ValueError(f"{where}[{i}].axis: must be non-zero")
        out[i, 0] /= n
    return out


@dataclass(frozen=True, eq=False)
class Symmetries:
    """The symmetries of one object (module docstring).

    discrete: (N, 4, 4) float64 model-frame transforms (mm), the identity not listed.
    continuous: (M, 2, 3) float64: ``[unit axis, offset mm]`` per continuous symmetry.
    Build with :meth:`from_models_info` (BOP fields, validated, errors naming ``where``)."""

    discrete: np.ndarray
    continuous: np.ndarray

    @classmethod
    def none(cls) -> Symmetries:
        return cls(np.zeros((0, 4, 4)), np.zeros((0, 2, 3)))

    @classmethod
    def from_models_info(cls, entry, where: str = "object") -> Symmetries:
        """From a mapping with BOP's ``symmetries_discrete`` / ``symmetries_continuous`` (either
        may be missing or null; arrays as :func:`hvnet.data.io.mesh.load_models_info` gives them
        are accepted).  ``ValueError`` naming ``where.<key>[i]`` for a bad entry."""
        entry = {} if entry is None else entry
        return cls.from_lists(
            entry.get("symmetries_discrete"),
            entry.get("symmetries_continuous"),
            f"{where}.symmetries_discrete",
            f"{where}.symmetries_continuous",
        )

    @classmethod
    def from_lists(cls, discrete, continuous, where_discrete: str, where_continuous: str) -> Symmetries:
        """From the two BOP lists (None: empty); errors name ``where_discrete[i]`` / ``where_continuous[i]``."""
        return cls(_discrete(discrete, where_discrete), _continuous(continuous, where_continuous))

    @property
    def empty(self) -> bool:
        return len(self.discrete) == 0 and len(self.continuous) == 0

    def to_models_info(self) -> dict:
        """The BOP fields as plain lists (only the non-empty ones)."""
        out: dict = {}
        if len(self.discrete):
            out["symmetries_discrete"] = [[float(v) for v in T.reshape(16)] for T in self.discrete]
        if len(self.continuous):
            out["symmetries_continuous"] = [
                {"axis": [float(v) for v in a], "offset": [float(v) for v in o]} for a, o in self.continuous
            ]
        return out

    def _discrete_with_identity(self) -> np.ndarray:
        return np.concatenate([np.eye(4)[None], self.discrete], axis=0)

    def transformations(self, step_deg: float = 1.0) -> np.ndarray:
        """(J, 4, 4) every symmetry transform, identity first: each discrete one (identity included)
        followed by each continuous rotation, the circle sampled every ``step_deg`` degrees (or
        nearly: a whole number of steps per turn).  The finite set ADD-style truths and the
        MSSD of BOP's toolkit take the minimum over."""
        if not step_deg > 0:
            raise ValueError(f"step_deg: must be > 0, got {step_deg}")
        cont = [np.eye(4)]
        if len(self.continuous):
            cont = []
            n = max(1, round(360.0 / step_deg))
            for axis, offset in self.continuous:
                for k in range(n):
                    T = np.eye(4)
                    T[:3, :3] = _axis_rotation(axis, 2 * math.pi * k / n)
                    T[:3, 3] = offset - T[:3, :3] @ offset
                    cont.append(T)
        out = [C @ D for D in self._discrete_with_identity() for C in cont]
        # Identity first, duplicates of it (k = 0 of each axis) dropped.
        keep = [out[0]] + [T for T in out[1:] if np.abs(T - np.eye(4)).max() > 1e-12]
        return np.stack(keep)

    def canonical(self, R_m2c, t_m2c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(R', t', S)``: the equivalent pose ``(R S_R, R S_t + t)`` whose rotation is closest to the
        identity (largest trace; the first of equal ones, identity first), and the (4, 4) ``S`` chosen.

        R_m2c: (3, 3); t_m2c: (3,) mm.  No symmetries: the pose itself and the identity."""
        R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
        t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
        best, best_score = np.eye(4), -math.inf
        for D in self._discrete_with_identity():
            if not len(self.continuous):
                score = float(np.trace(R @ D[:3, :3]))
                S = D
                if score > best_score + 1e-12:
                    best, best_score = S, score
                continue
            M = D[:3, :3] @ R  # tr(R C D) = tr(D R C)
            for axis, offset in self.continuous:
                a_m_a = float(axis @ M @ axis)
                cos_part = float(np.trace(M)) - a_m_a
                sin_part = float(np.trace(M @ _skew(axis)))
                theta = math.atan2(sin_part, cos_part)
                score = a_m_a + math.hypot(cos_part, sin_part)
                C = np.eye(4)
                C[:3, :3] = _axis_rotation(axis, theta)
                C[:3, 3] = offset - C[:3, :3] @ offset
                if score > best_score + 1e-12:
                    best, best_score = C @ D, score
        return R @ best[:3, :3], R @ best[:3, 3] + t, best
