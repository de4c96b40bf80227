"""The renderer's shared parts: the light and scene records, argument checks, the GL
projection matrix, vertex normals, the per-mesh cache, and :class:`RenderBackend`, the
interface every backend implements (:mod:`hvnet.data.render.numpy_backend`,
:mod:`hvnet.data.render.gl_backend`; chosen by :func:`hvnet.data.render.create_backend`).

Conventions and the pixel rule: :mod:`hvnet.data.render`.  numpy only.
"""

from __future__ import annotations

import math
import threading
import weakref
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np

from hvnet.common.checks import as_float_array, check_camera_matrix, check_finite, check_rotation, check_translation
from hvnet.data.io.mesh import Mesh

__all__ = [
    "DEFAULT_COLOR",
    "Light",
    "SceneObject",
    "PosedMesh",
    "RenderBackend",
    "as_light",
    "check_mesh",
    "check_size",
    "check_color",
    "check_clip",
    "check_pose",
    "gl_projection_matrix",
    "vertex_normals",
    "unit_normals",
    "MeshCache",
    "to_uint8",
]

#: Default object colour (RGB 0..255): mid grey.
DEFAULT_COLOR = (128, 128, 128)


# --------------------------------------------------------------------------- light and scene records


def _vec3(value, name: str, allow_zero: bool = True) -> tuple[float, float, float]:
    arr = check_finite(as_float_array(value, name).reshape(-1), name)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected 3 numbers, got shape {arr.shape}")
    if not allow_zero and not np.linalg.norm(arr) > 0:
        raise ValueError(f"{name}: must be non-zero, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


def _nonneg(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    return v


@dataclass(frozen=True)
class Light:
    """One light for Lambert diffuse + Blinn–Phong specular shading (camera frame).

    direction: (3,) the direction the light *travels* (camera frame, any length
      > 0); the default (0, 0.3, 1) is a headlight tilted to come from slightly
      above the camera (y is down).  Ignored when ``position`` is set.
    position: (3,) mm, camera frame, a point light; None for a directional light.
    ambient, diffuse: weights (>= 0) of the ambient term and of ``max(N·L, 0)``;
      the defaults sum to 1 so a surface facing the light shows its own colour.
    specular: weight (>= 0) of the highlight ``max(N·H, 0) ** shininess``
      (H = normalised L + V; zero where N·L <= 0), added in light colour.
    shininess: Blinn–Phong exponent, > 0.
    color: (3,) RGB multipliers of the light (1, 1, 1 = white).
    enabled: False renders flat, unshaded colour (see :meth:`none`).

    Per pixel: ``c = base · (ambient + diffuse · max(N·L, 0)) · color
    + specular · spec · color``, clipped to 0..255; N is flipped towards the
    viewer (two-sided lighting).
    """

    direction: tuple = (0.0, 0.3, 1.0)
    position: tuple | None = None
    ambient: float = 0.35
    diffuse: float = 0.65
    specular: float = 0.25
    shininess: float = 32.0
    color: tuple = (1.0, 1.0, 1.0)
    enabled: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", _vec3(self.direction, "light.direction", allow_zero=False))
        if self.position is not None:
            object.__setattr__(self, "position", _vec3(self.position, "light.position"))
        for name in ("ambient", "diffuse", "specular"):
            object.__setattr__(self, name, _nonneg(getattr(self, name), f"light.{name}"))
        shininess = _nonneg(self.shininess, "light.shininess")
        if shininess <= 0:
            raise ValueError(f"light.shininess: must be > 0, got {self.shininess!r}")
        object.__setattr__(self, "shininess", shininess)
        color = _vec3(self.color, "light.color")
        if min(color) < 0:
            raise ValueError(f"light.color: must be >= 0, got {color}")
        object.__setattr__(self, "color", color)
        if not isinstance(self.enabled, (bool, np.bool_)):
            raise ValueError(f"light.enabled: expected a bool, got {self.enabled!r}")
        object.__setattr__(self, "enabled", bool(self.enabled))

    @classmethod
    def none(cls) -> Light:
        """No lighting: flat colour (exact vertex / object colours)."""
        return cls(enabled=False)

    @property
    def to_light(self) -> tuple[float, float, float]:
        """Unit vector from a surface towards a *directional* light (camera frame)."""
        d = np.asarray(self.direction)
        return tuple(float(v) for v in -d / np.linalg.norm(d))


def as_light(light) -> Light:
    """The ``light=`` argument as a :class:`Light`: None / True = ``Light()``, False = ``Light.none()``."""
    if light is None or light is True:
        return Light()
    if light is False:
        return Light.none()
    if isinstance(light, Light):
        return light
    raise ValueError(f"light: expected a Light, None, True or False, got {type(light).__name__}")


@dataclass
class SceneObject:
    """One object of :func:`render_scene`: a mesh, its pose and an optional colour.

    mesh: a :class:`~hvnet.data.io.mesh.Mesh` with faces.  R_m2c: (3, 3).
    t_m2c: (3,) mm.  color: RGB 0..255 used when the mesh has no vertex
    colours (None: :data:`DEFAULT_COLOR`).
    """

    mesh: Mesh
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    color: tuple | None = field(default=None)


class PosedMesh(NamedTuple):
    """One object as a backend receives it, checked: mesh (with faces), R_m2c (3, 3),
    t_m2c (3,) mm, color01 (3,) RGB in 0..1 (used when the mesh has no vertex colours)."""

    mesh: Mesh
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    color01: np.ndarray


# --------------------------------------------------------------------------- input checks


def check_mesh(mesh, name: str = "mesh") -> Mesh:
    """A :class:`~hvnet.data.io.mesh.Mesh` with faces (TypeError / ValueError naming ``name``)."""
    if not isinstance(mesh, Mesh):
        raise TypeError(f"{name}: expected a hvnet.data.io.mesh.Mesh, got {type(mesh).__name__}")
    if mesh.faces is None or mesh.faces.shape[0] == 0:
        raise ValueError(f"{name}: has no faces (a point cloud cannot be rendered)")
    return mesh


def check_size(value, name: str) -> int:
    """An image size in px: a positive integer (not a bool)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name}: must be > 0, got {value}")
    return int(value)


def check_color(color, name: str = "color") -> np.ndarray:
    """RGB 0..255 -> (3,) float64 in 0..1."""
    if color is None:
        color = DEFAULT_COLOR
    arr = check_finite(as_float_array(color, name).reshape(-1), name)
    if arr.shape != (3,) or arr.min() < 0 or arr.max() > 255:
        raise ValueError(f"{name}: expected an RGB triple in 0..255, got {np.asarray(color).tolist()}")
    return arr / 255.0


def check_clip(znear, zfar) -> tuple[float, float]:
    """Clipping planes (mm, camera z): finite, ``0 < znear < zfar``."""
    try:
        n, f = float(znear), float(zfar)
    except (TypeError, ValueError):
        raise ValueError(f"znear, zfar: expected numbers, got {znear!r}, {zfar!r}") from None
    if not (math.isfinite(n) and n > 0):
        raise ValueError(f"znear: must be a finite number > 0 (mm), got {znear!r}")
    if not (math.isfinite(f) and f > n):
        raise ValueError(f"zfar: must be finite and > znear = {n}, got {zfar!r}")
    return n, f


def check_pose(R_m2c, t_m2c, name: str = "") -> tuple[np.ndarray, np.ndarray]:
    """``(R_m2c (3, 3), t_m2c (3,) mm)`` checked; ``name`` prefixes the argument names (``objects[2].``)."""
    return check_rotation(R_m2c, f"{name}R_m2c"), check_translation(t_m2c, f"{name}t_m2c")


# --------------------------------------------------------------------------- geometry helpers


def gl_projection_matrix(K, width: int, height: int, znear: float = 10.0, zfar: float = 10000.0) -> np.ndarray:
    """OpenGL projection (4, 4) (row-major, acting on camera-frame column vectors)
    from an OpenCV K, for a framebuffer whose row j is image row j.

    NDC ``x = 2 (u + 0.5) / W − 1`` and ``y = 2 (v + 0.5) / H − 1`` where
    ``(u, v)`` is the OpenCV projection, so GL's sample at window
    ``(i + 0.5, j + 0.5)`` is OpenCV pixel centre ``(i, j)``; ``z`` in
    ``[znear, zfar]`` maps to NDC ``[−1, 1]``; ``w_clip = z``.  (The y axis is
    not flipped: the image comes out of ``glReadPixels`` top row first.)
    """
    K = check_camera_matrix(K)
    W, H = check_size(width, "width"), check_size(height, "height")
    n, f = check_clip(znear, zfar)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    return np.array(
        [
            [2.0 * fx / W, 2.0 * s / W, 2.0 * (cx + 0.5) / W - 1.0, 0.0],
            [0.0, 2.0 * fy / H, 2.0 * (cy + 0.5) / H - 1.0, 0.0],
            [0.0, 0.0, (f + n) / (f - n), -2.0 * f * n / (f - n)],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )


def vertex_normals(vertices, faces) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3) of a triangle mesh.

    vertices: (N, 3) mm.  faces: (F, 3) indices.  Each vertex gets the sum of
    ``(b − a) × (c − a)`` (twice the area times the unit normal) of its faces,
    normalised; vertices without (non-degenerate) faces get (0, 0, 0).
    """
    V = as_float_array(vertices, "vertices")
    F = np.asarray(faces, dtype=np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    fn = np.cross(b - a, c - a)
    n = V.shape[0]
    idx = F.reshape(-1)
    out = np.empty((n, 3))
    for k in range(3):
        out[:, k] = np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def _fingerprint(mesh: Mesh) -> tuple:
    arrs = (mesh.vertices, mesh.faces, mesh.colors, mesh.normals)
    return tuple((id(a), None if a is None else a.shape) for a in arrs)


def unit_normals(mesh: Mesh) -> np.ndarray:
    """(N, 3) unit vertex normals: the mesh's own (normalised), else :func:`vertex_normals`."""
    if mesh.normals is not None:
        n = mesh.normals
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return vertex_normals(mesh.vertices, mesh.faces)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Colours in 0..1 (any shape) -> uint8 0..255, clipped and rounded to nearest."""
    return np.rint(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------- per-mesh cache (both backends)


class MeshCache:
    """{id(mesh): (weakref, fingerprint, value)}; entries of dead meshes are dropped
    (and their values handed to ``on_drop``) on the next access."""

    def __init__(self, make, on_drop=None):
        self._make, self._on_drop = make, on_drop
        self._entries: dict[int, tuple] = {}
        self._dead: list[int] = []
        self._lock = threading.Lock()

    def _mark_dead(self, key: int) -> None:  # weakref callback: may run in any thread, does no GL
        self._dead.append(key)

    def _drop(self, key: int) -> None:
        entry = self._entries.pop(key, None)
        if entry is not None and self._on_drop is not None:
            self._on_drop(entry[2])

    def get(self, mesh: Mesh):
        with self._lock:
            while self._dead:
                key = self._dead.pop()
                entry = self._entries.get(key)
                if entry is not None and entry[0]() is None:
                    self._drop(key)
            key, fp = id(mesh), _fingerprint(mesh)
            entry = self._entries.get(key)
            if entry is not None and entry[0]() is mesh and entry[1] == fp:
                return entry[2]
            if entry is not None:
                self._drop(key)
            value = self._make(mesh)
            self._entries[key] = (weakref.ref(mesh, lambda _r, k=key: self._mark_dead(k)), fp, value)
            return value

    def clear(self) -> None:
        with self._lock:
            for key in list(self._entries):
                self._drop(key)
            self._dead.clear()


_NUMPY_MESHES: dict[int, MeshCache] = {}  # pid -> cache of per-mesh unit normals


# --------------------------------------------------------------------------- the backend interface


class RenderBackend(ABC):
    """A rasteriser of posed meshes with the rules of :mod:`hvnet.data.render` (pixel-centre
    coverage, depth test, camera-frame z as depth, two-sided Blinn–Phong shading).

    Subclasses set :attr:`name` (the ``backend=`` string) and implement :meth:`available`,
    :meth:`render` and :meth:`clear_cache`; constructing one where it cannot run raises
    RuntimeError saying what is missing.  Arguments reach :meth:`render` already checked.
    """

    name: ClassVar[str]

    @classmethod
    @abstractmethod
    def available(cls) -> bool:
        """Whether this backend can render in this process (may create its context)."""

    @abstractmethod
    def render(
        self, objects: list[PosedMesh], K: np.ndarray, width: int, height: int, light: Light, znear: float, zfar: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render ``objects`` together.

        K: (3, 3).  width, height: px.  light: a :class:`Light`.  znear, zfar: clipping
        planes (mm, camera z).  Returns ``(rgb (H, W, 3) uint8, 0 where empty; depth (H, W)
        float32 mm camera-frame z, 0 where empty; instance (H, W) int64 index into
        objects, -1 where empty)``.
        """

    @classmethod
    @abstractmethod
    def clear_cache(cls) -> None:
        """Forget this process's per-mesh data (after a mesh changed in place); creates nothing."""
