"""Render meshes with an OpenCV camera: RGB, metric depth, masks, instance maps.

Conventions: DESIGN.md §1 (mm; ``X_cam = R_m2c @ X_model + t_m2c``; OpenCV
pinhole, x right / y down / z forward; pixel ``(x, y)`` with the centre of the
top-left pixel at (0, 0)).

Pixel rule (both backends): pixel ``(i, j)`` covers ``[i − 0.5, i + 0.5] ×
[j − 0.5, j + 0.5]`` and belongs to a triangle's silhouette when its *centre*
``(x, y) = (i, j)`` lies inside the projected triangle.  No multisampling, no
anti-aliasing: masks are hard.  Backface culling is off (meshes may be open),
the depth test is on.  ``depth`` is the camera-frame ``z`` (mm, float32) of the
nearest surface at the pixel-centre ray, 0 where nothing is hit; geometry is
clipped to ``znear <= z <= zfar``.

Shading: the mesh's per-vertex colours when it has them, else one colour;
with a :class:`Light`, Lambert diffuse + Blinn–Phong specular, two-sided
(the normal is flipped to face the viewer), per pixel, with perspective-correct
interpolated vertex normals (the mesh's, else area-weighted normals from its
faces).  ``Light.none()`` (or ``light=False``) gives flat, unshaded colour.

Backends:

* ``"egl"`` — OpenGL 3.3 through moderngl on a headless EGL context (Mesa's
  llvmpipe on a CPU-only machine, a GPU driver where there is one).  The
  projection matrix is built from K so that GL's pixel-centre sampling falls
  exactly on the OpenCV pixel centres (GL window ``x_w = x + 0.5``,
  ``y_w = y + 0.5``: framebuffer row j is image row j, no flip), and depth is
  the interpolated camera-frame z written to a float32 colour attachment (not
  the non-linear depth buffer).  Needs ``pip install moderngl`` and, on
  Debian/Ubuntu, the EGL loader, the GL loader that glcontext opens, Mesa's
  EGL vendor library (``libEGL_mesa.so.0``) and Mesa's DRI drivers
  (``swrast_dri.so``, llvmpipe)::

      apt-get install -y libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri

* ``"numpy"`` — a vectorised z-buffer rasteriser (pure numpy): per-triangle
  bounding boxes of pixel centres, grouped by size, tested with edge
  functions; a top-left fill rule for centres exactly on an edge (shared edges
  give no cracks and no double coverage); depth from the exact plane of the
  triangle at the pixel-centre ray (1/z is affine in the image); near-plane
  clipping.  Always available; a 25k-face LM-O model at 640×480 renders in
  a few tens of milliseconds.

``backend="auto"`` uses EGL when a context can be created, numpy otherwise.
On 40 random poses of the 8 LM-O models (640×480) the two differ in 9 mask
pixels in all (IoU >= 0.9992: GL snaps vertices to 1/256 px), depth by a
median max of 1e-3 mm off depth edges, rgb by a mean 4e-4 levels.

BOP ground truth: the masks behind BOP's ``scene_gt_info.json``
(``px_count_all``, ``bbox_obj``) were rendered with pixel ``(i, j)`` sampling
K-coordinates ``(i + 0.5, j + 0.5)``, i.e. half a pixel off the OpenCV centre
convention used here: on LM-O scene 2 all 1162 ``bbox_obj`` are reproduced
exactly and ``px_count_all`` to <= 0.05 % when ``render`` is given K with
``cx − 0.5, cy − 0.5``; with K as stored, BOP's silhouettes sit half a pixel
up-left of these (counts still agree to ~1 %, boxes to 1 px).

The GL context is created lazily, once per process, and is guarded by a lock
(threads take turns).  The cache is keyed by ``os.getpid()``, so a context is
never shared across a ``fork``: a child forked *before* its parent touched EGL
(e.g. a DataLoader worker of a process that did not render) creates its own
on first use.  A child forked *after* its parent created a context cannot
use EGL at all (llvmpipe's rasteriser threads do not survive ``fork()``;
measured: rendering in such a child hangs in ``glReadPixels``): there
``available_backends()`` is ``["numpy"]``, ``"auto"`` falls back to numpy and
``"egl"`` raises RuntimeError — render only after forking, or use the
``spawn`` / ``forkserver`` start method.  (``available_backends()`` itself
creates the context when it can.)  Per-mesh GPU buffers (and the numpy backend's
per-mesh normals) are cached by ``id(mesh)`` with a weak reference, and
freed (on the next render call) after the mesh is garbage collected.  The cache notices a mesh whose
arrays were *replaced*; after changing a mesh's arrays *in place*, call
:func:`clear_cache`.

numpy (+ moderngl for EGL, imported lazily); no torch.
"""

from __future__ import annotations

import math
import os
import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from hvnet.common.checks import as_float_array, check_camera_matrix, check_finite, check_rotation, check_translation
from hvnet.data.mesh import Mesh
from hvnet.geometry.camera import project_cam

__all__ = [
    "Light",
    "SceneObject",
    "render",
    "render_scene",
    "available_backends",
    "silhouette_stats",
    "gl_projection_matrix",
    "vertex_normals",
    "clear_cache",
    "DEFAULT_COLOR",
    "EGL_APT_PACKAGES",
]

#: Default object colour (RGB 0..255): mid grey.
DEFAULT_COLOR = (128, 128, 128)

#: The Debian/Ubuntu packages the EGL backend needs (see the module docstring).
EGL_APT_PACKAGES = "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"

_BACKENDS = ("auto", "egl", "numpy")

# Candidate pixels (triangles × bounding-box cells) the numpy rasteriser tests per chunk.
_CHUNK_CANDIDATES = 1 << 19
# Smallest positive double: ``F >= _TINY`` is ``F > 0`` (lets one comparison serve both tie rules).
_TINY = 5e-324
# Interpolated normals shorter than this fall back to the view direction.
_NORMAL_EPS = 1e-12
# Framebuffer sizes kept alive in the GL cache.
_MAX_FBOS = 4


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


def _as_light(light) -> Light:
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

    mesh: a :class:`~hvnet.data.mesh.Mesh` with faces.  R_m2c: (3, 3).
    t_m2c: (3,) mm.  color: RGB 0..255 used when the mesh has no vertex
    colours (None: :data:`DEFAULT_COLOR`).
    """

    mesh: Mesh
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    color: tuple | None = field(default=None)


# --------------------------------------------------------------------------- input checks


def _check_mesh(mesh, name: str = "mesh") -> Mesh:
    if not isinstance(mesh, Mesh):
        raise TypeError(f"{name}: expected a hvnet.data.mesh.Mesh, got {type(mesh).__name__}")
    if mesh.faces is None or mesh.faces.shape[0] == 0:
        raise ValueError(f"{name}: has no faces (a point cloud cannot be rendered)")
    return mesh


def _check_size(value, name: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name}: must be > 0, got {value}")
    return int(value)


def _check_color(color, name: str = "color") -> np.ndarray:
    """RGB 0..255 -> (3,) float64 in 0..1."""
    if color is None:
        color = DEFAULT_COLOR
    arr = check_finite(as_float_array(color, name).reshape(-1), name)
    if arr.shape != (3,) or arr.min() < 0 or arr.max() > 255:
        raise ValueError(f"{name}: expected an RGB triple in 0..255, got {np.asarray(color).tolist()}")
    return arr / 255.0


def _check_clip(znear, zfar) -> tuple[float, float]:
    try:
        n, f = float(znear), float(zfar)
    except (TypeError, ValueError):
        raise ValueError(f"znear, zfar: expected numbers, got {znear!r}, {zfar!r}") from None
    if not (math.isfinite(n) and n > 0):
        raise ValueError(f"znear: must be a finite number > 0 (mm), got {znear!r}")
    if not (math.isfinite(f) and f > n):
        raise ValueError(f"zfar: must be finite and > znear = {n}, got {zfar!r}")
    return n, f


def _check_backend(backend) -> str:
    if backend not in _BACKENDS:
        raise ValueError(f"backend: expected one of {_BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "egl" if _gl_state(raise_error=False) is not None else "numpy"
    if backend == "egl":
        _gl_state(raise_error=True)
    return backend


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
    W, H = _check_size(width, "width"), _check_size(height, "height")
    n, f = _check_clip(znear, zfar)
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


def _unit_normals(mesh: Mesh) -> np.ndarray:
    if mesh.normals is not None:
        n = mesh.normals
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return vertex_normals(mesh.vertices, mesh.faces)


# --------------------------------------------------------------------------- per-mesh cache (both backends)


class _MeshCache:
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


_NUMPY_MESHES: dict[int, _MeshCache] = {}  # pid -> cache of per-mesh unit normals


def _numpy_mesh_data(mesh: Mesh) -> np.ndarray:
    pid = os.getpid()
    cache = _NUMPY_MESHES.get(pid)
    if cache is None:
        _NUMPY_MESHES.clear()
        cache = _NUMPY_MESHES[pid] = _MeshCache(_unit_normals)
    return cache.get(mesh)


# --------------------------------------------------------------------------- numpy rasteriser


def _clip_near(P: np.ndarray, znear: float):
    """Clip triangles (T, 3, 3) (camera frame) to ``z >= znear``.

    Returns (P_out (T', 3, 3), src (T',) index of the input triangle,
    M (T', 3, 3) or None): each output vertex is ``M[t, i] @ P[src[t]]``
    (None: no triangle was clipped, output = input)."""
    inside = P[:, :, 2] >= znear
    n_in = inside.sum(axis=1)
    if np.all(n_in == 3):
        return P, np.arange(P.shape[0]), None
    keep = np.flatnonzero(n_in == 3)
    outs_P, outs_src, outs_M = [P[keep]], [keep], [np.broadcast_to(np.eye(3), (keep.size, 3, 3))]
    eye = np.eye(3)
    for count in (1, 2):
        sel = np.flatnonzero(n_in == count)
        if sel.size == 0:
            continue
        # Roll each triangle so that (count 1) its inside vertex is first, or
        # (count 2) its outside vertex is last; a cyclic roll keeps the winding.
        flag = inside[sel] if count == 1 else ~inside[sel]
        first = np.argmax(flag, axis=1) if count == 1 else (np.argmax(flag, axis=1) + 1) % 3
        order = (first[:, None] + np.arange(3)[None, :]) % 3  # (m, 3)
        Q = np.take_along_axis(P[sel], order[:, :, None], axis=1)  # (m, 3, 3)
        B = eye[order]  # (m, 3, 3): vertex i of Q is B[i] @ P[sel]

        def cut(a, b):  # point on edge a (inside) -> b (outside) at z = znear, and its weights
            s = (znear - Q[:, a, 2]) / (Q[:, b, 2] - Q[:, a, 2])
            pt = Q[:, a] + (Q[:, b] - Q[:, a]) * s[:, None]
            pt[:, 2] = znear
            w = B[:, a] + (B[:, b] - B[:, a]) * s[:, None]
            return pt, w

        if count == 1:
            p01, w01 = cut(0, 1)
            p02, w02 = cut(0, 2)
            outs_P.append(np.stack([Q[:, 0], p01, p02], axis=1))
            outs_M.append(np.stack([B[:, 0], w01, w02], axis=1))
            outs_src.append(sel)
        else:
            p12, w12 = cut(1, 2)
            p02, w02 = cut(0, 2)
            outs_P += [np.stack([Q[:, 0], Q[:, 1], p12], axis=1), np.stack([Q[:, 0], p12, p02], axis=1)]
            outs_M += [np.stack([B[:, 0], B[:, 1], w12], axis=1), np.stack([B[:, 0], w12, w02], axis=1)]
            outs_src += [sel, sel]
    return np.concatenate(outs_P), np.concatenate(outs_src), np.concatenate(outs_M)


def _project_tris(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(T, 3, 3) camera-frame triangles -> (T, 3, 2) pixel coordinates."""
    z = P[..., 2]
    x, y = P[..., 0] / z, P[..., 1] / z
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)


def _edges(xy: np.ndarray):
    """Oriented edge functions of triangles (T, 3, 2).

    Edge k is opposite vertex k.  Returns a, b, px, py, thr: (T, 3) each, with
    ``F_k(x, y) = a_k (x − px_k) + b_k (y − py_k)`` positive inside, and
    ``thr_k`` = 0 (the edge is a top or left edge: a centre on it is inside) or
    the smallest positive double (it is not).  The edge's endpoints are put in
    lexicographic (x, y) order before (a, b, px, py) are computed and the sign
    is applied exactly afterwards, so two triangles sharing an edge get exactly
    opposite F there: no cracks, no double coverage.
    Also returns ``area2`` (T,): twice the signed area.
    """
    x, y = xy[..., 0], xy[..., 1]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    i1, i2 = np.array([1, 2, 0]), np.array([2, 0, 1])
    px, py, qx, qy = x[:, i1], y[:, i1], x[:, i2], y[:, i2]
    swap = (px > qx) | ((px == qx) & (py > qy))
    px, qx = np.where(swap, qx, px), np.where(swap, px, qx)
    py, qy = np.where(swap, qy, py), np.where(swap, py, qy)
    # E(x, y) = (q − p) × (x − p) = −(qy − py)(x − px) + (qx − px)(y − py); with the
    # original endpoint order E_k(v_k) = area2, so F_k = sign(area2) · E_k > 0 inside.
    sign = np.where(swap, -1.0, 1.0) * np.sign(area2)[:, None]
    a = sign * (py - qy)
    b = sign * (qx - px)
    thr = np.where((a > 0) | ((a == 0) & (b > 0)), 0.0, _TINY)
    return a, b, px, py, thr, area2


def _rasterize(xy: np.ndarray, z: np.ndarray, width: int, height: int, zfar: float):
    """Fragments of triangles: xy (T, 3, 2) px, z (T, 3) mm (all > 0).

    Returns (pix (M,) int64 = y·W + x, depth (M,) float64 mm, tri (M,) int64):
    every (pixel centre, triangle) pair with the centre inside the triangle and
    depth <= zfar.  Depth is the exact z of the triangle's plane on the
    pixel-centre ray: ``1/z`` interpolated linearly in the image.
    """
    empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64))
    if xy.shape[0] == 0:
        return empty
    with np.errstate(invalid="ignore", over="ignore"):
        a, b, px, py, thr, area2 = _edges(xy)
        x0 = np.maximum(np.ceil(xy[..., 0].min(axis=1)), 0.0)
        x1 = np.minimum(np.floor(xy[..., 0].max(axis=1)), width - 1.0)
        y0 = np.maximum(np.ceil(xy[..., 1].min(axis=1)), 0.0)
        y1 = np.minimum(np.floor(xy[..., 1].max(axis=1)), height - 1.0)
        ok = (area2 != 0) & np.isfinite(area2) & (x0 <= x1) & (y0 <= y1)
    tris = np.flatnonzero(ok)
    if tris.size == 0:
        return empty
    bw = (x1[tris] - x0[tris]).astype(np.int64) + 1
    bh = (y1[tris] - y0[tris]).astype(np.int64) + 1
    kx = np.frexp((bw - 1).astype(np.float64))[1]  # ceil(log2(bw)): grid widths 1, 2, 4, ...
    ky = np.frexp((bh - 1).astype(np.float64))[1]
    key = kx * 64 + ky
    order = np.argsort(key, kind="stable")
    tris, key = tris[order], key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], key.size]
    inv_z = 1.0 / z
    out_pix, out_z, out_tri = [], [], []
    for s0, s1 in zip(starts, ends):
        gw, gh = 1 << int(key[s0] // 64), 1 << int(key[s0] % 64)
        step = max(1, _CHUNK_CANDIDATES // (gw * gh))
        ar_w, ar_h = np.arange(gw, dtype=np.float64), np.arange(gh, dtype=np.float64)
        for c0 in range(s0, s1, step):
            t = tris[c0 : min(c0 + step, s1)]
            xs = x0[t][:, None] + ar_w  # (n, gw) pixel-centre x
            ys = y0[t][:, None] + ar_h  # (n, gh)
            inside = (ys <= y1[t][:, None])[:, :, None] & (xs <= x1[t][:, None])[:, None, :]
            Fs = []
            for k in range(3):
                ex = a[t, k][:, None] * (xs - px[t, k][:, None])
                ey = b[t, k][:, None] * (ys - py[t, k][:, None])
                F = ey[:, :, None] + ex[:, None, :]  # (n, gh, gw)
                inside &= F >= thr[t, k][:, None, None]
                Fs.append(F)
            ti, gy, gx = np.nonzero(inside)
            if ti.size == 0:
                continue
            f0, f1, f2 = (F[ti, gy, gx] for F in Fs)
            tt = t[ti]
            iz = inv_z[tt]
            depth = (f0 + f1 + f2) / (f0 * iz[:, 0] + f1 * iz[:, 1] + f2 * iz[:, 2])
            pix = (y0[tt].astype(np.int64) + gy) * width + (x0[tt].astype(np.int64) + gx)
            keep = depth <= zfar
            out_pix.append(pix[keep])
            out_z.append(depth[keep])
            out_tri.append(tt[keep])
    if not out_pix:
        return empty
    return np.concatenate(out_pix), np.concatenate(out_z), np.concatenate(out_tri)


def _resolve(pix: np.ndarray, depth: np.ndarray, num_pixels: int) -> np.ndarray:
    """Z-buffer: the index (into the fragment arrays) of the nearest fragment of each
    covered pixel; -1 elsewhere.  (num_pixels,) int64.  Ties: the earlier fragment."""
    winner = np.full(num_pixels, -1, dtype=np.int64)
    if pix.size == 0:
        return winner
    order = np.lexsort((depth, pix))
    ps = pix[order]
    first = np.r_[True, ps[1:] != ps[:-1]]
    winner[ps[first]] = order[first]
    return winner


def _shade(base: np.ndarray, N: np.ndarray, P: np.ndarray, light: Light) -> np.ndarray:
    """Colours (M, 3) in 0..1 (unclipped) at surface points P (M, 3) camera frame
    with interpolated normals N (M, 3) and base colours (M, 3) 0..1 (mirrors the GLSL)."""
    if not light.enabled:
        return base
    V = -P / np.linalg.norm(P, axis=1, keepdims=True)
    nl = np.linalg.norm(N, axis=1, keepdims=True)
    N = np.where(nl > _NORMAL_EPS, N / np.maximum(nl, _NORMAL_EPS), V)
    N = np.where(np.einsum("ij,ij->i", N, V)[:, None] < 0, -N, N)
    if light.position is not None:
        L = np.asarray(light.position)[None, :] - P
        L = L / np.maximum(np.linalg.norm(L, axis=1, keepdims=True), _NORMAL_EPS)
    else:
        L = np.broadcast_to(np.asarray(light.to_light), P.shape)
    ndl = np.maximum(np.einsum("ij,ij->i", N, L), 0.0)
    Hv = L + V
    H = Hv / np.maximum(np.linalg.norm(Hv, axis=1, keepdims=True), _NORMAL_EPS)
    spec = np.where(ndl > 0, np.maximum(np.einsum("ij,ij->i", N, H), 0.0) ** light.shininess, 0.0)
    lc = np.asarray(light.color)[None, :]
    return base * (light.ambient + light.diffuse * ndl)[:, None] * lc + (light.specular * spec)[:, None] * lc


class _NumpyObject:
    """One posed mesh prepared for the numpy rasteriser."""

    def __init__(self, mesh: Mesh, K, R_m2c, t_m2c, znear: float, color01: np.ndarray):
        self.mesh, self.R, self.color01 = mesh, R_m2c, color01
        self.Pv = mesh.vertices @ R_m2c.T + t_m2c  # (N, 3) camera frame
        P, self.src, self.M = _clip_near(self.Pv[mesh.faces], znear)
        self.P = P
        self.xy = _project_tris(P, K) if P.shape[0] else np.zeros((0, 3, 2))

    def shade(self, tri: np.ndarray, px: np.ndarray, py: np.ndarray, light: Light) -> np.ndarray:
        """Colours (M, 3) 0..1 of pixels (px, py) won by raster triangles ``tri``."""
        xy, z = self.xy[tri], self.P[tri, :, 2]
        # Screen-space barycentrics at the pixel centre, then perspective-correct ones.
        x, y = xy[..., 0], xy[..., 1]
        i1, i2 = [1, 2, 0], [2, 0, 1]
        E = (x[:, i2] - x[:, i1]) * (py[:, None] - y[:, i1]) - (y[:, i2] - y[:, i1]) * (px[:, None] - x[:, i1])
        w = E / z
        w /= w.sum(axis=1, keepdims=True)  # (M, 3) weights of the raster triangle's vertices
        faces = self.mesh.faces[self.src[tri]]  # (M, 3)
        if self.M is not None:
            w = np.einsum("mi,mij->mj", w, self.M[tri])  # weights of the source face's vertices
        P = np.einsum("mi,mij->mj", w, self.Pv[faces])
        if self.mesh.colors is not None:
            base = np.einsum("mi,mij->mj", w, self.mesh.colors[faces].astype(np.float64) / 255.0)
        else:
            base = np.broadcast_to(self.color01, P.shape)
        if not light.enabled:
            return np.array(base)
        normals = _numpy_mesh_data(self.mesh)
        N = np.einsum("mi,mij->mj", w, normals[faces]) @ self.R.T
        return _shade(base, N, P, light)


def _render_numpy(objects, K, width, height, light, znear, zfar):
    """objects: list of (mesh, R, t, color01).  Returns rgb uint8 (H, W, 3) (0 empty),
    depth float32 (H, W) mm (0 empty), instance int64 (H, W) (-1 empty)."""
    prepared = [_NumpyObject(m, K, R, t, znear, c) for m, R, t, c in objects]
    pix, dep, tri, inst = [], [], [], []
    for i, ob in enumerate(prepared):
        p, d, tr = _rasterize(ob.xy, ob.P[..., 2], width, height, zfar)
        pix.append(p)
        dep.append(d)
        tri.append(tr)
        inst.append(np.full(p.size, i, dtype=np.int64))
    pix, dep, tri, inst = (np.concatenate(a) for a in (pix, dep, tri, inst))
    n = width * height
    winner = _resolve(pix, dep, n)
    covered = np.flatnonzero(winner >= 0)
    w = winner[covered]
    depth = np.zeros(n, dtype=np.float32)
    depth[covered] = dep[w]
    instance = np.full(n, -1, dtype=np.int64)
    instance[covered] = inst[w]
    rgb = np.zeros((n, 3), dtype=np.uint8)
    for i, ob in enumerate(prepared):
        sel = covered[inst[w] == i]
        if sel.size:
            c = ob.shade(tri[winner[sel]], (sel % width).astype(np.float64), (sel // width).astype(np.float64), light)
            rgb[sel] = _to_uint8(c)
    return rgb.reshape(height, width, 3), depth.reshape(height, width), instance.reshape(height, width)


# --------------------------------------------------------------------------- EGL / OpenGL backend

_VERTEX_SHADER = """
#version 330
uniform mat3 R;
uniform vec3 t;
uniform mat4 proj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
void main() {
    vec3 p = R * in_pos + t;
    v_pos = p;
    v_normal = R * in_normal;
    v_color = in_color;
    gl_Position = proj * vec4(p, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 base_color;
uniform int use_vertex_color;
uniform int shading;
uniform int point_light;
uniform vec3 light_vec;
uniform vec3 light_color;
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform float shininess;
uniform float instance_id;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
layout(location = 0) out vec4 out_rgb;
layout(location = 1) out float out_z;
layout(location = 2) out float out_id;
void main() {
    vec3 c = use_vertex_color == 1 ? v_color : base_color;
    if (shading == 1) {
        vec3 V = normalize(-v_pos);
        float nl = length(v_normal);
        vec3 N = nl > 1e-12 ? v_normal / nl : V;
        if (dot(N, V) < 0.0) N = -N;
        vec3 L = light_vec;
        if (point_light == 1) L = normalize(light_vec - v_pos);
        float ndl = max(dot(N, L), 0.0);
        vec3 Hv = L + V;
        vec3 H = Hv / max(length(Hv), 1e-12);
        float spec = ndl > 0.0 ? pow(max(dot(N, H), 0.0), shininess) : 0.0;
        c = c * (ambient + diffuse * ndl) * light_color + specular * spec * light_color;
    }
    out_rgb = vec4(clamp(c, 0.0, 1.0), 1.0);
    out_z = v_pos.z;
    out_id = instance_id;
}
"""


class _GLState:
    """One process's GL context, program, per-mesh buffers and framebuffers."""

    def __init__(self):
        import moderngl  # lazy: the numpy backend and `import hvnet.data.render` never need it

        self.mgl = moderngl
        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        self.lock = threading.RLock()
        self.prog = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self.fbos: OrderedDict = OrderedDict()
        self.meshes = _MeshCache(self._upload, on_drop=self._release_mesh)
        self.max_size = int(self.ctx.info.get("GL_MAX_RENDERBUFFER_SIZE", 4096))
        self.renderer = str(self.ctx.info.get("GL_RENDERER", "?"))

    def _upload(self, mesh: Mesh):
        center = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
        normals = _unit_normals(mesh)
        colors = np.zeros_like(normals) if mesh.colors is None else mesh.colors / 255.0
        data = np.hstack([mesh.vertices - center, normals, colors]).astype("f4")
        vbo = self.ctx.buffer(data.tobytes())
        ibo = self.ctx.buffer(mesh.faces.astype("i4").tobytes())
        vao = self.ctx.vertex_array(
            self.prog, [(vbo, "3f 3f 3f", "in_pos", "in_normal", "in_color")], index_buffer=ibo, index_element_size=4
        )
        return vao, vbo, ibo, center

    @staticmethod
    def _release_mesh(value) -> None:
        for obj in value[:3]:
            obj.release()

    def framebuffer(self, width: int, height: int):
        key = (width, height)
        if key in self.fbos:
            self.fbos.move_to_end(key)
            return self.fbos[key]
        if width > self.max_size or height > self.max_size:
            raise ValueError(f"width, height: {width}×{height} exceeds the GL limit {self.max_size} px")
        ctx = self.ctx
        # Colour as RGBA8 (GL rounds to nearest, as the numpy backend does), camera z and
        # instance id as float32; a depth buffer only for the depth test.
        rgb = ctx.renderbuffer((width, height), 4, dtype="f1")
        z = ctx.renderbuffer((width, height), 1, dtype="f4")
        ident = ctx.renderbuffer((width, height), 1, dtype="f4")
        depth = ctx.depth_renderbuffer((width, height))
        fbo = ctx.framebuffer(color_attachments=[rgb, z, ident], depth_attachment=depth)
        self.fbos[key] = (fbo, rgb, z, ident, depth)
        while len(self.fbos) > _MAX_FBOS:
            _, old = self.fbos.popitem(last=False)
            for obj in old:
                obj.release()
        return self.fbos[key]


_GL: dict[int, _GLState | str] = {}  # pid -> state, or the reason it could not be created
_GL_LOCK = threading.Lock()
# Set in a process forked (directly or not) from one that had created an EGL context.
_FORKED_AFTER_GL = False
_FORK_REASON = (
    "this process was forked from one that had already created an EGL context; the driver's state "
    "(llvmpipe's rasteriser threads) does not survive fork() and rendering would hang. Render only "
    "after forking, or start workers with the 'spawn' / 'forkserver' multiprocessing method"
)


def _load_llvm_users_first() -> None:
    """Import triton (when installed, as with CUDA builds of torch) before Mesa loads
    its LLVM: the other order — an EGL/llvmpipe context first, then ``import triton``
    (which ``torch._dynamo``, ``torch.compile`` and the ONNX exporter do) — crashes
    the process with a segmentation fault (reproduced with Mesa 22.3 + triton 3.8).
    Costs one import, once per process, only where triton exists."""
    import importlib.util

    try:
        if importlib.util.find_spec("triton") is not None:
            import triton  # noqa: F401
    except Exception:  # a broken triton must not take the renderer down with it
        pass


def _gl_state(raise_error: bool) -> _GLState | None:
    global _FORKED_AFTER_GL
    pid = os.getpid()
    with _GL_LOCK:
        state = _GL.get(pid)
        if state is None:
            # Entries of a parent process (before a fork) must never be used here.
            if any(isinstance(s, _GLState) for s in _GL.values()):
                _FORKED_AFTER_GL = True
            _GL.clear()
            if _FORKED_AFTER_GL:
                state = _FORK_REASON
            else:
                _load_llvm_users_first()
                try:
                    state = _GLState()
                except Exception as exc:  # ImportError, moderngl.Error, OSError from dlopen, ...
                    state = f"{type(exc).__name__}: {exc}"
            _GL[pid] = state
    if isinstance(state, str):
        if raise_error:
            if state is _FORK_REASON:
                raise RuntimeError(f"the 'egl' render backend is unavailable here: {state}; or use backend='numpy'.")
            raise RuntimeError(
                f"the 'egl' render backend is unavailable ({state}). It needs moderngl "
                f"(pip install moderngl) and a headless EGL driver; on Debian/Ubuntu: "
                f"apt-get install -y {EGL_APT_PACKAGES} . Or use backend='numpy'."
            )
        return None
    return state


def _render_gl(objects, K, width, height, light, znear, zfar):
    """Same contract as :func:`_render_numpy`."""
    state = _gl_state(raise_error=True)
    proj = gl_projection_matrix(K, width, height, znear, zfar)
    with state.lock, state.ctx as ctx:
        fbo = state.framebuffer(width, height)[0]
        fbo.use()
        ctx.disable(state.mgl.CULL_FACE | state.mgl.BLEND)
        ctx.enable(state.mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        prog = state.prog
        prog["proj"].write(proj.T.astype("f4").tobytes())
        prog["shading"].value = int(light.enabled)
        if light.enabled:
            prog["point_light"].value = int(light.position is not None)
            prog["light_vec"].value = light.position if light.position is not None else light.to_light
            prog["light_color"].value = light.color
            for name in ("ambient", "diffuse", "specular", "shininess"):
                prog[name].value = getattr(light, name)
        for i, (mesh, R, t, color01) in enumerate(objects):
            vao, _, _, center = state.meshes.get(mesh)
            prog["R"].write(R.T.astype("f4").tobytes())  # GLSL matrices are column-major
            prog["t"].value = tuple(float(v) for v in R @ center + t)
            prog["use_vertex_color"].value = int(mesh.colors is not None)
            prog["base_color"].value = tuple(float(v) for v in color01)
            prog["instance_id"].value = float(i + 1)
            vao.render(state.mgl.TRIANGLES)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        fbo.read_into(rgb, components=3, attachment=0, dtype="f1")
        depth = np.empty((height, width), dtype=np.float32)
        fbo.read_into(depth, components=1, attachment=1, dtype="f4")
        if len(objects) == 1:  # every covered pixel has z >= znear > 0 (cleared to 0)
            instance = np.where(depth > 0, 0, -1)
        else:
            ident = np.empty((height, width), dtype=np.float32)
            fbo.read_into(ident, components=1, attachment=2, dtype="f4")
            instance = np.rint(ident).astype(np.int64) - 1
    return rgb, depth, instance


# --------------------------------------------------------------------------- public API


def available_backends() -> list[str]:
    """Backends usable in this process: ``["egl", "numpy"]`` or ``["numpy"]``."""
    return (["egl"] if _gl_state(raise_error=False) is not None else []) + ["numpy"]


def clear_cache() -> None:
    """Forget the cached per-mesh GPU buffers and normals (after changing a mesh in place)."""
    state = _GL.get(os.getpid())
    if isinstance(state, _GLState):
        with state.lock, state.ctx:
            state.meshes.clear()
    cache = _NUMPY_MESHES.get(os.getpid())
    if cache is not None:
        cache.clear()


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


def _pose(R_m2c, t_m2c, name: str = "") -> tuple[np.ndarray, np.ndarray]:
    return check_rotation(R_m2c, f"{name}R_m2c"), check_translation(t_m2c, f"{name}t_m2c")


def _run(objects, K, width, height, light, backend, znear, zfar):
    if backend == "egl":
        return _render_gl(objects, K, width, height, light, znear, zfar)
    return _render_numpy(objects, K, width, height, light, znear, zfar)


def render(
    mesh: Mesh,
    K,
    R_m2c,
    t_m2c,
    width: int = 640,
    height: int = 480,
    *,
    color=None,
    light=None,
    backend: str = "auto",
    znear: float = 10.0,
    zfar: float = 10000.0,
) -> dict:
    """Render one mesh (rules: module docstring).

    mesh: a :class:`~hvnet.data.mesh.Mesh` with faces, mm, model frame.
    K: (3, 3) OpenCV intrinsics for a ``width × height`` image.
    R_m2c: (3, 3), t_m2c: (3,) mm: ``X_cam = R_m2c @ X_model + t_m2c``.
    color: RGB 0..255 used when the mesh has no vertex colours (default mid grey).
    light: a :class:`Light`; None / True = ``Light()``; False = ``Light.none()``
      (flat colour).
    backend: "auto" | "egl" | "numpy".  znear, zfar: clipping planes (mm, camera z).

    Returns {"rgb": (H, W, 3) uint8 (0 where empty), "depth": (H, W) float32
    mm (camera-frame z, 0 where empty), "mask": (H, W) bool}.
    Raises TypeError (not a Mesh), ValueError (no faces, bad K / R / t / size /
    colour / clip planes / backend name), RuntimeError (backend="egl" and no
    EGL context can be created: the message names the packages to install).
    """
    mesh = _check_mesh(mesh)
    K = check_camera_matrix(K)
    R, t = _pose(R_m2c, t_m2c)
    W, H = _check_size(width, "width"), _check_size(height, "height")
    color01 = _check_color(color)
    light = _as_light(light)
    znear, zfar = _check_clip(znear, zfar)
    backend = _check_backend(backend)
    rgb, depth, instance = _run([(mesh, R, t, color01)], K, W, H, light, backend, znear, zfar)
    return {"rgb": rgb, "depth": depth, "mask": instance >= 0}


def _scene_objects(objects) -> list:
    if isinstance(objects, (SceneObject, Mesh)) or not hasattr(objects, "__len__"):
        raise ValueError("objects: expected a list of (mesh, R_m2c, t_m2c) tuples or SceneObject")
    if len(objects) == 0:
        raise ValueError("objects: empty list (nothing to render)")
    if len(objects) > 32000:
        raise ValueError(f"objects: at most 32000 objects (int16 instance ids), got {len(objects)}")
    out = []
    for i, ob in enumerate(objects):
        if isinstance(ob, SceneObject):
            mesh, R, t, color = ob.mesh, ob.R_m2c, ob.t_m2c, ob.color
        elif isinstance(ob, (tuple, list)) and len(ob) in (3, 4):
            mesh, R, t = ob[:3]
            color = ob[3] if len(ob) == 4 else None
        else:
            raise ValueError(f"objects[{i}]: expected (mesh, R_m2c, t_m2c) or a SceneObject, got {type(ob).__name__}")
        mesh = _check_mesh(mesh, f"objects[{i}].mesh")
        R, t = _pose(R, t, f"objects[{i}].")
        out.append((mesh, R, t, _check_color(color, f"objects[{i}].color")))
    return out


def render_scene(
    objects,
    K,
    width: int = 640,
    height: int = 480,
    *,
    light=None,
    backend: str = "auto",
    background=None,
    znear: float = 10.0,
    zfar: float = 10000.0,
) -> dict:
    """Render several posed meshes together, with mutual occlusion.

    objects: list of ``(mesh, R_m2c, t_m2c)`` (optionally ``(..., color)``) or
      :class:`SceneObject`; each mesh needs faces; colours as in :func:`render`.
    K: (3, 3).  background: optional (H, W, 3) uint8 image shown where no
    object is (else black).  light, backend, znear, zfar: as in :func:`render`.

    Returns {"rgb": (H, W, 3) uint8, "depth": (H, W) float32 mm (0 where
    empty), "instance": (H, W) int16 index into ``objects`` of the visible
    object (-1: background), "mask": (H, W) bool ``instance >= 0``}.
    The visible mask of object i is ``instance == i``; its full silhouette is
    ``render(mesh_i, ...)["mask"]``.
    """
    objs = _scene_objects(objects)
    K = check_camera_matrix(K)
    W, H = _check_size(width, "width"), _check_size(height, "height")
    light = _as_light(light)
    znear, zfar = _check_clip(znear, zfar)
    if background is not None:
        background = np.asarray(background)
        if background.shape != (H, W, 3) or background.dtype != np.uint8:
            raise ValueError(
                f"background: expected a ({H}, {W}, 3) uint8 image, got shape {background.shape} dtype {background.dtype}"
            )
    backend = _check_backend(backend)
    rgb, depth, instance = _run(objs, K, W, H, light, backend, znear, zfar)
    mask = instance >= 0
    if background is not None:
        rgb[~mask] = background[~mask]
    return {"rgb": rgb, "depth": depth, "instance": instance.astype(np.int16), "mask": mask}


def silhouette_stats(mesh, K, R_m2c, t_m2c, width: int, height: int, *, backend: str = "auto",
                     return_mask: bool = False):
    """``(px_count_all, bbox_obj)`` of the whole silhouette, also beyond the image border,
    as bop_toolkit's ``calc_gt_info`` counts it (on a canvas of at most 3W × 3H centred
    on the image).  Renders only the part of that canvas the projected vertices cover
    (the full 3× canvas when the model crosses the camera plane).  bbox_obj is
    ``[x, y, w, h]`` in image pixels (may be negative / beyond the image), None when
    nothing projects.  ``return_mask``: also the in-image silhouette (H, W) bool cut
    from the same render, so it is consistent with the counts to the pixel."""
    mesh = _check_mesh(mesh)
    K = check_camera_matrix(K)
    R, t = _pose(R_m2c, t_m2c)
    W, H = _check_size(width, "width"), _check_size(height, "height")
    empty = np.zeros((H, W), dtype=bool)

    def result(count, bbox, crop=None, x0=0, y0=0):
        if not return_mask:
            return count, bbox
        mask = empty
        if crop is not None:  # the image's window inside the crop
            mask = empty.copy()
            ix0, iy0 = max(0, x0), max(0, y0)
            ix1, iy1 = min(W, x0 + crop.shape[1]), min(H, y0 + crop.shape[0])
            if ix1 > ix0 and iy1 > iy0:
                mask[iy0:iy1, ix0:ix1] = crop[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        return count, bbox, mask

    X = mesh.vertices @ R.T + t
    front = X[:, 2] > 1e-6
    if not np.any(front):
        return result(0, None)
    if np.all(front):
        uv = project_cam(X, K)
        lo = np.floor(uv.min(axis=0)).astype(int) - 1
        hi = np.ceil(uv.max(axis=0)).astype(int) + 2
        x0, y0 = max(int(lo[0]), -W), max(int(lo[1]), -H)
        x1, y1 = min(int(hi[0]), 2 * W), min(int(hi[1]), 2 * H)
        if x1 <= x0 or y1 <= y0:
            return result(0, None)
    else:  # crosses the camera plane: BOP's whole 3× canvas
        x0, y0, x1, y1 = -W, -H, 2 * W, 2 * H
    K_crop = K.copy()
    K_crop[0, 2] -= x0
    K_crop[1, 2] -= y0
    crop = render(mesh, K_crop, R, t, x1 - x0, y1 - y0, light=False, backend=backend)["mask"]
    ys, xs = np.nonzero(crop)
    if len(xs) == 0:
        return result(0, None)
    bbox = [int(xs.min() + x0), int(ys.min() + y0), int(xs.max() - xs.min()), int(ys.max() - ys.min())]
    return result(int(crop.sum()), bbox, crop, x0, y0)
