"""Render meshes with an OpenCV camera: RGB, metric depth, masks, instance maps.

Conventions: docs/ARCHITECTURE.md §1 (mm; ``X_cam = R_m2c @ X_model + t_m2c``; OpenCV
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

Backends (one module each, behind the interface :class:`~hvnet.data.render.base.RenderBackend`,
chosen by name with :func:`create_backend`, in the manner of bop_toolkit's renderer factory):

* ``"egl"`` — OpenGL 3.3 through moderngl on a headless EGL context
  (:mod:`hvnet.data.render.gl_backend`: the projection, the packages it needs —
  :data:`EGL_APT_PACKAGES` — and the per-process context and ``fork`` rules).
* ``"numpy"`` — a vectorised z-buffer rasteriser in pure numpy
  (:mod:`hvnet.data.render.numpy_backend`); always available.  Speed: docs/BENCHMARKS.md.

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

A process forked *after* its parent created an EGL context cannot use EGL
(``available_backends()`` is ``["numpy"]`` there; see :mod:`~hvnet.data.render.gl_backend`):
render only after forking, or use the ``spawn`` / ``forkserver`` start method.
(``available_backends()`` itself creates the context when it can.)  Per-mesh GPU
buffers (and the numpy backend's per-mesh normals) are cached by ``id(mesh)`` with a
weak reference, and freed (on the next render call) after the mesh is garbage
collected.  The cache notices a mesh whose arrays were *replaced*; after changing a
mesh's arrays *in place*, call :func:`clear_cache`.

Modules: :mod:`~hvnet.data.render.base` (records, checks, the backend interface),
:mod:`~hvnet.data.render.numpy_backend`, :mod:`~hvnet.data.render.gl_backend`,
:mod:`~hvnet.data.render.factory` (:func:`create_backend`), :mod:`~hvnet.data.render.api`
(:func:`render`, :func:`render_scene`, :func:`silhouette_stats`).

numpy (+ moderngl for EGL, imported lazily); no torch.
"""

from __future__ import annotations

from hvnet.data.render.api import render, render_scene, silhouette_stats
from hvnet.data.render.base import (
    DEFAULT_COLOR,
    Light,
    PosedMesh,
    RenderBackend,
    SceneObject,
    gl_projection_matrix,
    vertex_normals,
)
from hvnet.data.render.factory import BACKEND_NAMES, available_backends, clear_cache, create_backend
from hvnet.data.render.gl_backend import EGL_APT_PACKAGES, EglBackend
from hvnet.data.render.numpy_backend import NumpyBackend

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
    "BACKEND_NAMES",
    "RenderBackend",
    "PosedMesh",
    "NumpyBackend",
    "EglBackend",
    "create_backend",
]
