"""The ``"numpy"`` render backend: a vectorised z-buffer rasteriser in pure numpy.

Per-triangle bounding boxes of pixel centres, grouped by size, tested with edge
functions; a top-left fill rule for centres exactly on an edge (shared edges give no
cracks and no double coverage); depth from the exact plane of the triangle at the
pixel-centre ray (1/z is affine in the image); near-plane clipping; per-pixel shading
that mirrors the GL backend's fragment shader.  Always available (speed: see
docs/BENCHMARKS.md).  Per-mesh unit normals are cached per process by ``id(mesh)``
(:class:`~hvnet.data.render.base.MeshCache`).
"""

from __future__ import annotations

import os

import numpy as np

from hvnet.data.io.mesh import Mesh
from hvnet.data.render.base import Light, MeshCache, PosedMesh, RenderBackend, to_uint8, unit_normals

__all__ = ["NumpyBackend", "render_numpy"]

# Candidate pixels (triangles × bounding-box cells) the numpy rasteriser tests per chunk.
_CHUNK_CANDIDATES = 1 << 19
# Smallest positive double: ``F >= _TINY`` is ``F > 0`` (lets one comparison serve both tie rules).
_TINY = 5e-324
# Interpolated normals shorter than this fall back to the view direction.
_NORMAL_EPS = 1e-12

_NUMPY_MESHES: dict[int, MeshCache] = {}  # pid -> cache of per-mesh unit normals


def _numpy_mesh_data(mesh: Mesh) -> np.ndarray:
    pid = os.getpid()
    cache = _NUMPY_MESHES.get(pid)
    if cache is None:
        _NUMPY_MESHES.clear()
        cache = _NUMPY_MESHES[pid] = MeshCache(unit_normals)
    return cache.get(mesh)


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

        def cut(a, b, Q=Q, B=B):  # point on edge a (inside) -> b (outside) at z = znear, and its weights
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
    for s0, s1 in zip(starts, ends, strict=True):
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


def render_numpy(objects, K, width, height, light, znear, zfar):
    """objects: list of :class:`~hvnet.data.render.base.PosedMesh` (mesh, R, t, color01).
    Returns rgb uint8 (H, W, 3) (0 empty),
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
            rgb[sel] = to_uint8(c)
    return rgb.reshape(height, width, 3), depth.reshape(height, width), instance.reshape(height, width)


class NumpyBackend(RenderBackend):
    """The pure-numpy rasteriser (``backend="numpy"``): always available."""

    name = "numpy"

    @classmethod
    def available(cls) -> bool:
        return True

    def render(self, objects: list[PosedMesh], K, width, height, light, znear, zfar):
        return render_numpy(objects, K, width, height, light, znear, zfar)

    @classmethod
    def clear_cache(cls) -> None:
        cache = _NUMPY_MESHES.get(os.getpid())
        if cache is not None:
            cache.clear()
