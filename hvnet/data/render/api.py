"""The render functions: :func:`render` (one mesh), :func:`render_scene` (several, with
mutual occlusion) and :func:`silhouette_stats` (BOP's whole-silhouette counts).

They check their arguments, pick a backend (:func:`~hvnet.data.render.factory.create_backend`)
and hand it :class:`~hvnet.data.render.base.PosedMesh` records.  Rules: :mod:`hvnet.data.render`.
"""

from __future__ import annotations

import numpy as np

from hvnet.common.checks import check_camera_matrix
from hvnet.data.io.mesh import Mesh
from hvnet.data.render.base import (
    PosedMesh,
    RenderBackend,
    SceneObject,
    as_light,
    check_clip,
    check_color,
    check_mesh,
    check_pose,
    check_size,
)
from hvnet.data.render.factory import create_backend
from hvnet.geometry.camera import project_cam

__all__ = ["render", "render_scene", "silhouette_stats"]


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
    backend: str | RenderBackend = "auto",
    znear: float = 10.0,
    zfar: float = 10000.0,
) -> dict:
    """Render one mesh (rules: :mod:`hvnet.data.render`).

    mesh: a :class:`~hvnet.data.io.mesh.Mesh` with faces, mm, model frame.
    K: (3, 3) OpenCV intrinsics for a ``width × height`` image.
    R_m2c: (3, 3), t_m2c: (3,) mm: ``X_cam = R_m2c @ X_model + t_m2c``.
    color: RGB 0..255 used when the mesh has no vertex colours (default mid grey).
    light: a :class:`Light`; None / True = ``Light()``; False = ``Light.none()``
      (flat colour).
    backend: "auto" | "egl" | "numpy", or a :class:`~hvnet.data.render.base.RenderBackend`.
    znear, zfar: clipping planes (mm, camera z).

    Returns {"rgb": (H, W, 3) uint8 (0 where empty), "depth": (H, W) float32
    mm (camera-frame z, 0 where empty), "mask": (H, W) bool}.
    Raises TypeError (not a Mesh), ValueError (no faces, bad K / R / t / size /
    colour / clip planes / backend name), RuntimeError (backend="egl" and no
    EGL context can be created: the message names the packages to install).
    """
    mesh = check_mesh(mesh)
    K = check_camera_matrix(K)
    R, t = check_pose(R_m2c, t_m2c)
    W, H = check_size(width, "width"), check_size(height, "height")
    color01 = check_color(color)
    light = as_light(light)
    znear, zfar = check_clip(znear, zfar)
    rgb, depth, instance = create_backend(backend).render([PosedMesh(mesh, R, t, color01)], K, W, H, light, znear, zfar)
    return {"rgb": rgb, "depth": depth, "mask": instance >= 0}


def _scene_objects(objects) -> list[PosedMesh]:
    """The ``objects`` of :func:`render_scene` checked, as :class:`PosedMesh` records."""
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
        mesh = check_mesh(mesh, f"objects[{i}].mesh")
        R, t = check_pose(R, t, f"objects[{i}].")
        out.append(PosedMesh(mesh, R, t, check_color(color, f"objects[{i}].color")))
    return out


def render_scene(
    objects,
    K,
    width: int = 640,
    height: int = 480,
    *,
    light=None,
    backend: str | RenderBackend = "auto",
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
    W, H = check_size(width, "width"), check_size(height, "height")
    light = as_light(light)
    znear, zfar = check_clip(znear, zfar)
    if background is not None:
        background = np.asarray(background)
        if background.shape != (H, W, 3) or background.dtype != np.uint8:
            raise ValueError(
                f"background: expected a ({H}, {W}, 3) uint8 image, got shape {background.shape} "
                f"dtype {background.dtype}"
            )
    rgb, depth, instance = create_backend(backend).render(objs, K, W, H, light, znear, zfar)
    mask = instance >= 0
    if background is not None:
        rgb[~mask] = background[~mask]
    return {"rgb": rgb, "depth": depth, "instance": instance.astype(np.int16), "mask": mask}


def silhouette_stats(
    mesh, K, R_m2c, t_m2c, width: int, height: int, *, backend: str | RenderBackend = "auto", return_mask: bool = False
):
    """``(px_count_all, bbox_obj)`` of the whole silhouette, also beyond the image border,
    as bop_toolkit's ``calc_gt_info`` counts it (on a canvas of at most 3W × 3H centred
    on the image).  Renders only the part of that canvas the projected vertices cover
    (the full 3× canvas when the model crosses the camera plane).  bbox_obj is
    ``[x, y, w, h]`` in image pixels (may be negative / beyond the image), None when
    nothing projects.  ``return_mask``: also the in-image silhouette (H, W) bool cut
    from the same render, so it is consistent with the counts to the pixel."""
    mesh = check_mesh(mesh)
    K = check_camera_matrix(K)
    R, t = check_pose(R_m2c, t_m2c)
    W, H = check_size(width, "width"), check_size(height, "height")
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
                mask[iy0:iy1, ix0:ix1] = crop[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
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
