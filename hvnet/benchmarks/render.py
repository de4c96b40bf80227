"""Renderer throughput: milliseconds per frame of :func:`hvnet.data.render.render`.

Returns plain dict rows (a table) for `hvnet bench`, scripts and tests.
Timings are wall-clock on whatever machine runs them (the EGL backend on a
CPU-only machine is Mesa's llvmpipe); compare numbers from one run.
"""

from __future__ import annotations

import time

import numpy as np

from hvnet.data.io.mesh import Mesh, mesh_diameter
from hvnet.data.render import available_backends, render
from hvnet.geometry import LINEMOD_K, camera_matrix, euler_to_matrix

__all__ = ["torus_mesh", "bench_render", "bench_pose"]


def torus_mesh(major_radius: float = 234.5, minor_radius: float = 20.0, n_major: int = 50, n_minor: int = 20) -> Mesh:
    """A closed torus about the model z axis (a docking-ring stand-in), mm.

    major_radius: ring radius to the tube centre (default: the docking ring's
    469 mm diameter / 2).  minor_radius: tube radius.  n_major × n_minor
    quads, i.e. ``2 · n_major · n_minor`` triangles (default 2000); no
    normals stored (the renderer computes area-weighted ones).
    """
    if not (major_radius > minor_radius > 0):
        raise ValueError(f"major_radius, minor_radius: need major > minor > 0, got {major_radius}, {minor_radius}")
    if n_major < 3 or n_minor < 3:
        raise ValueError(f"n_major, n_minor: need >= 3 each, got {n_major}, {n_minor}")
    u = np.arange(n_major) * (2 * np.pi / n_major)
    v = np.arange(n_minor) * (2 * np.pi / n_minor)
    uu, vv = np.meshgrid(u, v, indexing="ij")  # (n_major, n_minor)
    r = major_radius + minor_radius * np.cos(vv)
    verts = np.stack([r * np.cos(uu), r * np.sin(uu), minor_radius * np.sin(vv)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return Mesh(vertices=verts, faces=faces)


def bench_pose(mesh: Mesh, K=LINEMOD_K, height: int = 480, fill: float = 0.5):
    """A fixed, tilted pose (R_m2c (3, 3), t_m2c (3,) mm) placing the mesh's
    bounding-box centre on the optical axis at a distance where its diameter
    spans about ``fill`` of the image height."""
    V = mesh.vertices
    center = 0.5 * (V.min(axis=0) + V.max(axis=0))
    diameter = mesh_diameter(V)
    z = float(K[1, 1]) * diameter / (fill * height)
    R = euler_to_matrix([35.0, -25.0, 15.0])
    return R, np.array([0.0, 0.0, z]) - R @ center


def bench_render(
    meshes: dict[str, Mesh], width: int = 640, height: int = 480, frames: int = 50, backends=None
) -> list[dict]:
    """Time ``frames`` renders of each mesh with each backend (default light; the
    LINEMOD focal lengths with the principal point at the image centre).

    meshes: {name: Mesh with faces}.  backends: list of names (default:
    :func:`available_backends`).  One untimed warm-up render per (mesh,
    backend) builds the caches (GL context, buffers).
    Returns rows {"mesh", "faces", "backend", "width", "height", "frames",
    "ms_per_frame", "fps"}.
    """
    if frames < 1:
        raise ValueError(f"frames: must be >= 1, got {frames}")
    backends = available_backends() if backends is None else list(backends)
    K = camera_matrix(LINEMOD_K[0, 0], LINEMOD_K[1, 1], (width - 1) / 2.0, (height - 1) / 2.0)
    rows = []
    for name, mesh in meshes.items():
        R, t = bench_pose(mesh, K, height=height)
        for backend in backends:
            render(mesh, K, R, t, width, height, backend=backend)
            t0 = time.perf_counter()
            for _ in range(frames):
                render(mesh, K, R, t, width, height, backend=backend)
            ms = (time.perf_counter() - t0) * 1000.0 / frames
            rows.append(
                {
                    "mesh": name,
                    "faces": mesh.num_faces,
                    "backend": backend,
                    "width": width,
                    "height": height,
                    "frames": frames,
                    "ms_per_frame": ms,
                    "fps": 1000.0 / ms if ms > 0 else float("inf"),
                }
            )
    return rows
