"""Renderer tests: analytic shapes, OpenCV projections, numpy vs EGL parity, occlusion,
bad input, and the real LM-O ground truth (scene_gt_info.json).

The EGL cases skip only when EGL is unavailable *and* HVNET_REQUIRE_EGL is not "1"
(CI sets it and fails instead).
"""

from __future__ import annotations

import gc
import json
import multiprocessing as mp
import os
import threading
import weakref

import cv2
import numpy as np
import pytest

import hvnet.data.render.gl_backend as gl_backend
import hvnet.data.render.numpy_backend as numpy_backend
from hvnet.benchmarks.render import bench_pose, bench_render, torus_mesh
from hvnet.data.io.mesh import Mesh, load_mesh
from hvnet.data.render import (
    Light,
    SceneObject,
    available_backends,
    gl_projection_matrix,
    render,
    render_scene,
    vertex_normals,
)
from hvnet.geometry import LINEMOD_K, camera_matrix, euler_to_matrix, project

LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


def _require_egl() -> None:
    if "egl" in available_backends():
        return
    msg = f"EGL backend unavailable: {gl_backend.egl_unavailable_reason()}"
    if os.environ.get("HVNET_REQUIRE_EGL") == "1":
        pytest.fail(msg + " (HVNET_REQUIRE_EGL=1)")
    pytest.skip(msg)


@pytest.fixture(params=["numpy", "egl"])
def backend(request) -> str:
    if request.param == "egl":
        _require_egl()
    return request.param


@pytest.fixture
def egl() -> str:
    _require_egl()
    return "egl"


# --------------------------------------------------------------------------- test meshes


def icosphere(radius: float, level: int) -> Mesh:
    """Icosahedron subdivided ``level`` times, vertices on the sphere (20·4^level faces)."""
    p = (1 + 5**0.5) / 2
    V = np.array(
        [
            (-1, p, 0),
            (1, p, 0),
            (-1, -p, 0),
            (1, -p, 0),
            (0, -1, p),
            (0, 1, p),
            (0, -1, -p),
            (0, 1, -p),
            (p, 0, -1),
            (p, 0, 1),
            (-p, 0, -1),
            (-p, 0, 1),
        ],
        dtype=float,
    )
    F = np.array(
        [
            (0, 11, 5),
            (0, 5, 1),
            (0, 1, 7),
            (0, 7, 10),
            (0, 10, 11),
            (1, 5, 9),
            (5, 11, 4),
            (11, 10, 2),
            (10, 7, 6),
            (7, 1, 8),
            (3, 9, 4),
            (3, 4, 2),
            (3, 2, 6),
            (3, 6, 8),
            (3, 8, 9),
            (4, 9, 5),
            (2, 4, 11),
            (6, 2, 10),
            (8, 6, 7),
            (9, 8, 1),
        ]
    )
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(level):
        e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = V[uniq[:, 0]] + V[uniq[:, 1]]
        m = len(V) + inv.reshape(3, -1)  # midpoint index of edges 01, 12, 20 of each face
        V = np.vstack([V, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        a, b, c = F.T
        F = np.concatenate(
            [np.stack(x, 1) for x in ((a, m[0], m[2]), (b, m[1], m[0]), (c, m[2], m[1]), (m[0], m[1], m[2]))]
        )
    return Mesh(vertices=V * radius, faces=F)


def box_mesh(half_sizes, colors=None) -> Mesh:
    """Closed axis-aligned box centred at the origin (12 triangles)."""
    hx, hy, hz = half_sizes
    V = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)], dtype=float)
    F = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return Mesh(vertices=V, faces=F, colors=colors)


def plane_mesh(half: float) -> Mesh:
    """A square in the model z = 0 plane (2 triangles)."""
    V = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], dtype=float)
    return Mesh(vertices=V, faces=np.array([[0, 1, 2], [0, 2, 3]]))


def pixel_rays(K, width, height):
    """Unnormalised rays (H, W, 3) [x, y, 1] through every pixel centre."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def mask_bbox(mask):
    ys, xs = np.nonzero(mask)
    return xs.min(), ys.min(), xs.max(), ys.max()


# --------------------------------------------------------------------------- projection matrix


def test_gl_projection_maps_pixel_centres():
    K = np.array([[600.0, 1.5, 321.3], [0.0, 590.0, 239.6], [0.0, 0.0, 1.0]])
    W, H, n, f = 640, 480, 10.0, 5000.0
    P = gl_projection_matrix(K, W, H, n, f)
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-300, 300, 20), rng.uniform(-200, 200, 20), rng.uniform(n, f, 20)])
    clip = np.column_stack([X, np.ones(20)]) @ P.T
    ndc = clip[:, :3] / clip[:, 3:]
    x = X @ K.T  # (cv2.projectPoints ignores the skew K[0, 1])
    uv = x[:, :2] / x[:, 2:]
    # GL window coordinate = (ndc + 1) / 2 · size; its pixel centres are at k + 0.5.
    np.testing.assert_allclose((ndc[:, 0] + 1) / 2 * W - 0.5, uv[:, 0], atol=1e-9)
    np.testing.assert_allclose((ndc[:, 1] + 1) / 2 * H - 0.5, uv[:, 1], atol=1e-9)
    zn = np.array([[0, 0, n, 1.0], [0, 0, f, 1.0]]) @ P.T
    np.testing.assert_allclose(zn[:, 2] / zn[:, 3], [-1.0, 1.0], atol=1e-12)


def test_vertex_normals_of_sphere_point_outwards():
    mesh = icosphere(50.0, 2)
    n = vertex_normals(mesh.vertices, mesh.faces)
    radial = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", n, radial) > 0.995)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)


# --------------------------------------------------------------------------- analytic shapes


@pytest.fixture(scope="module")
def sphere() -> Mesh:
    return icosphere(50.0, 4)  # 5120 faces


def _face_plane_min_distance(mesh: Mesh) -> float:
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    return float(np.min(np.abs(np.einsum("ij,ij->i", n, a)) / np.linalg.norm(n, axis=1)))


@pytest.mark.parametrize("center", [(0.0, 0.0, 500.0), (70.0, -45.0, 650.0)])
def test_sphere_silhouette_and_depth(backend, sphere, center):
    K = camera_matrix(600.0, 600.0, 320.0, 240.0)
    W, H = 640, 480
    C = np.array(center)
    r = 50.0
    r_in = _face_plane_min_distance(sphere)  # the polyhedron lies between the spheres r_in and r
    assert 49.9 < r_in < r
    out = render(sphere, K, euler_to_matrix([10, 20, 30]), C, W, H, light=False, backend=backend)
    mask, depth = out["mask"], out["depth"]
    assert out["rgb"].dtype == np.uint8 and depth.dtype == np.float32 and mask.dtype == bool
    d = pixel_rays(K, W, H)
    # Distance from the sphere centre to each pixel-centre ray.
    t = (d @ C) / np.einsum("ijk,ijk->ij", d, d)
    dist = np.linalg.norm(C - t[..., None] * d, axis=-1)
    assert np.all(dist[mask] <= r + 1e-9)  # inside the sphere's silhouette
    assert np.all(mask[dist < r_in - 1e-9])  # covers the inscribed ball's silhouette
    assert np.all(depth[~mask] == 0)
    # Every back-projected pixel lies on the polyhedron: between the two spheres.
    P = depth[mask][:, None] * d[mask]
    rad = np.linalg.norm(P - C, axis=1)
    assert rad.min() > r_in - 0.01 and rad.max() < r + 0.01
    if center[:2] == (0.0, 0.0):
        # Analytic projected area: a circle of radius f · tan(asin(r / d)) px.
        tan_a = r / np.sqrt(C[2] ** 2 - r**2)
        area = np.pi * K[0, 0] * K[1, 1] * tan_a**2
        assert abs(mask.sum() - area) / area < 0.01
        assert abs(depth[240, 320] - 450.0) < 0.1


@pytest.mark.parametrize("roll_deg", [0.0, 90.0])
def test_box_facing_camera_exact_pixel_rectangle(backend, roll_deg):
    """A box centred on the optical axis: its silhouette is the front face (the back
    face projects inside it), whose pixel centres are known exactly."""
    K = LINEMOD_K
    hx, hy, hz, tz = 31.0, 17.5, 25.0, 600.0
    mesh = box_mesh((hx, hy, hz))
    R = euler_to_matrix([0.0, 0.0, roll_deg])  # in-plane roll swaps the half sizes
    ex, ey = (hx, hy) if roll_deg == 0 else (hy, hx)
    z0 = tz - hz
    u0, u1 = K[0, 2] - K[0, 0] * ex / z0, K[0, 2] + K[0, 0] * ex / z0
    v0, v1 = K[1, 2] - K[1, 1] * ey / z0, K[1, 2] + K[1, 1] * ey / z0
    for b in (u0, u1, v0, v1):
        assert abs(b - round(b)) > 1e-3  # no pixel centre on an edge
    expected = np.zeros((480, 640), bool)
    expected[int(np.ceil(v0)) : int(np.floor(v1)) + 1, int(np.ceil(u0)) : int(np.floor(u1)) + 1] = True
    out = render(mesh, K, R, [0.0, 0.0, tz], light=Light.none(), color=(10, 200, 30), backend=backend)
    np.testing.assert_array_equal(out["mask"], expected)
    np.testing.assert_allclose(out["depth"][expected], z0, atol=1e-3)
    assert np.all(out["rgb"][expected] == [10, 200, 30]) and np.all(out["rgb"][~expected] == 0)


@pytest.mark.parametrize(
    "light",
    [Light(), Light(position=(80.0, -60.0, 0.0), specular=0.6, shininess=12.0, color=(1.0, 0.9, 0.8))],
    ids=["directional", "point"],
)
def test_plane_shading_matches_formula(backend, light):
    """Lambert + Blinn–Phong on a plane facing the camera, against the formula per pixel."""
    K = LINEMOD_K
    tz = 400.0
    R = euler_to_matrix([180.0, 0.0, 0.0])  # plane normal +z (model) -> -z (camera): facing the camera
    out = render(plane_mesh(60.0), K, R, [0.0, 0.0, tz], color=(200, 120, 40), light=light, backend=backend)
    mask = out["mask"]
    P = out["depth"][mask][:, None] * pixel_rays(K, 640, 480)[mask]
    np.testing.assert_allclose(P[:, 2], tz, atol=1e-3)
    N = np.array([0.0, 0.0, -1.0])
    V = -P / np.linalg.norm(P, axis=1, keepdims=True)
    if light.position is None:
        L = -np.asarray(light.direction) / np.linalg.norm(light.direction)
        L = np.broadcast_to(L, P.shape)
    else:
        L = np.asarray(light.position) - P
        L /= np.linalg.norm(L, axis=1, keepdims=True)
    ndl = np.clip(L @ N, 0, None)
    Hh = (L + V) / np.linalg.norm(L + V, axis=1, keepdims=True)
    spec = np.where(ndl > 0, np.clip(Hh @ N, 0, None) ** light.shininess, 0)
    lc = np.asarray(light.color)
    c = np.array([200, 120, 40]) / 255.0 * (light.ambient + light.diffuse * ndl)[:, None] * lc
    c += (light.specular * spec)[:, None] * lc
    expected = np.rint(np.clip(c, 0, 1) * 255)
    assert np.abs(out["rgb"][mask].astype(float) - expected).max() <= 1.0
    assert np.ptp(expected, axis=0).max() > 5  # the shading really varies over the plane


# --------------------------------------------------------------------------- real meshes


@pytest.fixture(scope="module")
def lmo_eval_mesh(lmo_root) -> Mesh:
    return load_mesh(lmo_root / "models_eval" / "obj_000001.ply")


@pytest.fixture(scope="module")
def lmo_meshes(lmo_root) -> dict[int, Mesh]:
    """The full LM-O models/ meshes (vertex colours + normals; ASCII PLY: a few s to read)."""
    return {i: load_mesh(lmo_root / "models" / f"obj_{i:06d}.ply") for i in LMO_IDS}


def test_silhouette_bbox_matches_projected_vertices(backend, lmo_eval_mesh):
    rng = np.random.default_rng(1)
    K = LINEMOD_K
    for _ in range(4):
        R = euler_to_matrix(rng.uniform(-180, 180, 3))
        t = np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(500, 1100)])
        rvec, _ = cv2.Rodrigues(R)
        uv, _ = cv2.projectPoints(lmo_eval_mesh.vertices, rvec, t, K, None)
        uv = uv.reshape(-1, 2)
        x0, y0, x1, y1 = mask_bbox(render(lmo_eval_mesh, K, R, t, light=False, backend=backend)["mask"])
        np.testing.assert_allclose([x0, y0], uv.min(axis=0), atol=1.0)
        np.testing.assert_allclose([x1, y1], uv.max(axis=0), atol=1.0)


def _compare_backends(a: dict, b: dict):
    """IoU of the masks; max depth difference on common pixels off depth edges (the
    1-px band along the silhouette, and pixels whose 3 × 3 neighbourhood spans
    more than 5 mm of depth: self-occlusion edges, where a nearer edge passing
    within GL's sub-pixel vertex snapping of a centre flips which surface it
    sees); the fraction of all common pixels whose depth differs by more than
    0.1 mm; the rgb mean abs difference on common pixels."""
    common = a["mask"] & b["mask"]
    iou = common.sum() / (a["mask"] | b["mask"]).sum()
    k = np.ones((3, 3), np.uint8)
    interior = cv2.erode(common.astype(np.uint8), k, borderValue=0).astype(bool)
    big = np.float32(1e9)
    local_range = cv2.dilate(a["depth"], k) - cv2.erode(np.where(a["mask"], a["depth"], big), k)
    interior &= local_range <= 5.0
    ddiff = np.abs(a["depth"] - b["depth"])
    rgb = np.abs(a["rgb"].astype(int) - b["rgb"].astype(int))[common]
    return iou, ddiff[interior].max(), np.mean(ddiff[common] > 0.1), rgb.mean()


def test_numpy_matches_egl_on_lmo_meshes(egl, lmo_meshes, lmo_eval_mesh):
    rng = np.random.default_rng(2)
    cases = [(lmo_meshes[i], None) for i in (1, 5, 8, 10)] + [
        (lmo_eval_mesh, (180, 90, 60))
    ]  # colours+normals / neither
    for mesh, color in cases:
        for _ in range(2):
            R = euler_to_matrix(rng.uniform(-180, 180, 3))
            t = np.array([rng.uniform(-100, 100), rng.uniform(-80, 80), rng.uniform(450, 1200)])
            a = render(mesh, LINEMOD_K, R, t, color=color, backend="numpy")
            b = render(mesh, LINEMOD_K, R, t, color=color, backend="egl")
            iou, dmax, dfrac, rgb_mad = _compare_backends(a, b)
            assert iou > 0.999, iou
            assert dmax < 0.1, dmax
            assert dfrac < 1e-3, dfrac
            assert rgb_mad < 0.5, rgb_mad


def test_near_plane_clipping_numpy_matches_egl(egl):
    """A torus crossing z = znear: both backends clip it the same way."""
    mesh = torus_mesh(120.0, 25.0, 40, 16)
    R = euler_to_matrix([70.0, 10.0, 0.0])
    t = np.array([10.0, 30.0, 150.0])
    z = (mesh.vertices @ R.T + t)[:, 2]
    znear = 120.0
    assert z.min() < znear < z.max()
    a = render(mesh, LINEMOD_K, R, t, znear=znear, backend="numpy")
    b = render(mesh, LINEMOD_K, R, t, znear=znear, backend="egl")
    iou, dmax, dfrac, rgb_mad = _compare_backends(a, b)
    assert iou > 0.999 and dmax < 0.1 and dfrac < 1e-3 and rgb_mad < 0.5, (iou, dmax, dfrac, rgb_mad)
    for out in (a, b):
        assert out["depth"][out["mask"]].min() >= znear - 1e-3
    full = render(mesh, LINEMOD_K, R, t, znear=1.0, backend="numpy")["mask"]
    assert a["mask"].sum() < full.sum() and not np.any(a["mask"] & ~full)


def test_far_plane_discards(backend, sphere):
    out = render(sphere, LINEMOD_K, np.eye(3), [0.0, 0.0, 500.0], zfar=480.0, light=False, backend=backend)
    assert out["mask"].any()
    assert out["depth"][out["mask"]].max() <= 480.0 + 1e-3
    full = render(sphere, LINEMOD_K, np.eye(3), [0.0, 0.0, 500.0], light=False, backend=backend)["mask"]
    assert out["mask"].sum() < full.sum()


# --------------------------------------------------------------------------- scenes


def test_render_scene_occlusion(backend, sphere):
    K = LINEMOD_K
    colors = np.tile(np.array([[20, 60, 220]], np.uint8), (8, 1))
    far_box = box_mesh((60.0, 40.0, 30.0), colors=colors)
    R_box = euler_to_matrix([20.0, 30.0, 0.0])
    t_box, t_sph = np.array([40.0, 10.0, 900.0]), np.array([0.0, 0.0, 600.0])
    objects = [(far_box, R_box, t_box), SceneObject(sphere, np.eye(3), t_sph, color=(250, 10, 10))]
    bg = np.random.default_rng(3).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    out = render_scene(objects, K, light=False, backend=backend, background=bg)
    inst = out["instance"]
    assert inst.dtype == np.int16 and out["depth"].dtype == np.float32
    full_box = render(far_box, K, R_box, t_box, light=False, backend=backend)
    full_sph = render(sphere, K, np.eye(3), t_sph, color=(250, 10, 10), light=False, backend=backend)
    both = full_box["mask"] & full_sph["mask"]
    assert both.sum() > 500 and (full_box["mask"] & ~full_sph["mask"]).sum() > 500  # real overlap and real rest
    assert np.all(inst[both] == 1)  # the nearer sphere hides the farther box, whatever the list order
    np.testing.assert_array_equal(inst == 0, full_box["mask"] & ~full_sph["mask"])
    np.testing.assert_array_equal(inst == 1, full_sph["mask"])
    np.testing.assert_array_equal(inst == -1, ~(full_box["mask"] | full_sph["mask"]))
    np.testing.assert_array_equal(out["mask"], inst >= 0)
    expected_depth = np.where(full_sph["mask"], full_sph["depth"], full_box["depth"])
    np.testing.assert_allclose(out["depth"], expected_depth, atol=1e-3)
    assert np.all(out["rgb"][inst == 0] == [20, 60, 220]) and np.all(out["rgb"][inst == 1] == [250, 10, 10])
    np.testing.assert_array_equal(out["rgb"][inst == -1], bg[inst == -1])
    shaded = render_scene(objects, K, backend=backend)  # default light: same geometry
    np.testing.assert_array_equal(shaded["instance"], inst)
    assert np.all(shaded["rgb"][inst == -1] == 0)


def test_render_scene_equals_render_for_one_object(backend, lmo_eval_mesh):
    R, t = euler_to_matrix([40, 10, -70]), np.array([20.0, -30.0, 700.0])
    a = render(lmo_eval_mesh, LINEMOD_K, R, t, backend=backend)
    b = render_scene([(lmo_eval_mesh, R, t)], LINEMOD_K, backend=backend)
    np.testing.assert_array_equal(a["mask"], b["instance"] == 0)
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    np.testing.assert_allclose(a["depth"], b["depth"], atol=1e-4)


# --------------------------------------------------------------------------- bad input


def test_bad_input():
    mesh = box_mesh((10.0, 10.0, 10.0))
    K, R, t = LINEMOD_K, np.eye(3), np.array([0.0, 0.0, 500.0])
    with pytest.raises(ValueError, match="mesh"):
        render(Mesh(vertices=mesh.vertices), K, R, t)
    with pytest.raises(ValueError, match="mesh"):
        render(Mesh(vertices=mesh.vertices, faces=np.zeros((0, 3), int)), K, R, t)
    with pytest.raises(TypeError, match="mesh"):
        render(mesh.vertices, K, R, t)
    with pytest.raises(ValueError, match="K"):
        render(mesh, np.eye(3)[:2], R, t)
    with pytest.raises(ValueError, match="K"):
        render(mesh, np.diag([-500.0, 500.0, 1.0]), R, t)
    with pytest.raises(ValueError, match="R_m2c"):
        render(mesh, K, np.diag([1.0, 1.0, -1.0]), t)  # a reflection
    with pytest.raises(ValueError, match="R_m2c"):
        render(mesh, K, 1.1 * np.eye(3), t)
    with pytest.raises(ValueError, match="t_m2c"):
        render(mesh, K, R, [0.0, 500.0])
    for w in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="width"):
            render(mesh, K, R, t, width=w)
    with pytest.raises(ValueError, match="height"):
        render(mesh, K, R, t, height=0)
    with pytest.raises(ValueError, match="backend"):
        render(mesh, K, R, t, backend="opengl")
    with pytest.raises(ValueError, match="color"):
        render(mesh, K, R, t, color=(300, 0, 0))
    with pytest.raises(ValueError, match="znear"):
        render(mesh, K, R, t, znear=0.0)
    with pytest.raises(ValueError, match="zfar"):
        render(mesh, K, R, t, znear=100.0, zfar=50.0)
    with pytest.raises(ValueError, match="light"):
        render(mesh, K, R, t, light="bright")
    with pytest.raises(ValueError, match="shininess"):
        Light(shininess=0.0)
    with pytest.raises(ValueError, match="direction"):
        Light(direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="objects"):
        render_scene([], K)
    with pytest.raises(ValueError, match=r"objects\[1\]"):
        render_scene([(mesh, R, t), (mesh, R)], K)
    with pytest.raises(ValueError, match=r"objects\[0\].R_m2c"):
        render_scene([(mesh, 2 * R, t)], K)
    with pytest.raises(ValueError, match="background"):
        render_scene([(mesh, R, t)], K, 64, 48, background=np.zeros((48, 64), np.uint8))


def test_egl_unavailable_is_explained(monkeypatch):
    monkeypatch.setattr(gl_backend, "_GL", {os.getpid(): "OSError: libEGL.so.1: cannot open shared object file"})
    assert available_backends() == ["numpy"]
    mesh = box_mesh((10.0, 10.0, 10.0))
    with pytest.raises(RuntimeError, match="apt-get install -y libegl1 .*libgl1-mesa-dri"):
        render(mesh, LINEMOD_K, np.eye(3), [0, 0, 300.0], backend="egl")
    out = render(mesh, LINEMOD_K, np.eye(3), [0, 0, 300.0], backend="auto")  # falls back to numpy
    assert out["mask"].sum() > 100


# --------------------------------------------------------------------------- caches, threads, fork


@pytest.mark.parametrize("which", ["numpy", "egl"])
def test_mesh_cache_follows_replaced_arrays_and_dies_with_mesh(which):
    if which == "egl":
        _require_egl()
    K, R, t = LINEMOD_K, euler_to_matrix([20, 30, 0]), np.array([0.0, 0.0, 500.0])
    mesh = box_mesh((20.0, 20.0, 20.0))
    first = render(mesh, K, R, t, backend=which)
    again = render(mesh, K, R, t, backend=which)
    np.testing.assert_array_equal(first["rgb"], again["rgb"])
    mesh.vertices = mesh.vertices * 1.5  # a replaced array is noticed
    bigger = render(mesh, K, R, t, backend=which)
    assert bigger["mask"].sum() > 1.8 * first["mask"].sum()
    cache = gl_backend._GL[os.getpid()].meshes if which == "egl" else numpy_backend._NUMPY_MESHES[os.getpid()]
    assert cache._entries[id(mesh)][0]() is mesh
    alive = weakref.ref(mesh)
    del mesh
    gc.collect()
    assert alive() is None
    other = box_mesh((5.0, 5.0, 5.0))
    render(other, K, R, t, backend=which)  # the next call drops dead entries
    assert all(entry[0]() is not None for entry in cache._entries.values())


def test_threads_share_the_context(egl, lmo_eval_mesh):
    R, t = euler_to_matrix([10, 50, 20]), np.array([0.0, 0.0, 800.0])
    ref = render(lmo_eval_mesh, LINEMOD_K, R, t, backend="egl")
    results = []

    def work():
        for _ in range(3):
            out = render(lmo_eval_mesh, LINEMOD_K, R, t, backend="egl")
            results.append(np.array_equal(out["rgb"], ref["rgb"]) and np.array_equal(out["depth"], ref["depth"]))

    threads = [threading.Thread(target=work) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=60)
    assert results == [True] * 9


def _child_render(queue, mesh, R, t):
    queue.put((available_backends(), render(mesh, LINEMOD_K, R, t, backend="auto")["mask"]))


def test_forked_child_does_not_reuse_the_parent_context(egl, lmo_eval_mesh):
    """After the parent created an EGL context, a forked child falls back to numpy
    (llvmpipe's threads do not survive fork: rendering there would hang)."""
    R, t = euler_to_matrix([10, 50, 20]), np.array([0.0, 0.0, 800.0])
    ref = render(lmo_eval_mesh, LINEMOD_K, R, t, backend="egl")["mask"]
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child_render, args=(queue, lmo_eval_mesh, R, t))
    proc.start()
    try:
        backends, mask = queue.get(timeout=60)
    finally:
        proc.join(timeout=10)
        if proc.is_alive():
            proc.kill()
    assert backends == ["numpy"]
    assert (mask & ref).sum() / (mask | ref).sum() > 0.999


# --------------------------------------------------------------------------- benchmark helper


def test_torus_and_bench_render():
    mesh = torus_mesh()
    assert mesh.num_faces == 2000
    edges = np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # closed, manifold
    R, t = bench_pose(mesh)
    assert render(mesh, LINEMOD_K, R, t, backend="numpy")["mask"].sum() > 1000
    rows = bench_render({"torus": mesh}, width=64, height=48, frames=2, backends=["numpy"])
    assert len(rows) == 1
    row = rows[0]
    assert row["mesh"] == "torus" and row["faces"] == 2000 and row["backend"] == "numpy"
    assert row["ms_per_frame"] > 0 and np.isclose(row["fps"], 1000.0 / row["ms_per_frame"])


# --------------------------------------------------------------------------- real LM-O ground truth


def _lmo_scene(lmo_root):
    scene = lmo_root / "test" / "000002"
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    cam = json.loads((scene / "scene_camera.json").read_text())
    return gt, info, cam


def _full_silhouettes(lmo_root, meshes, backend, image_step, shift=0.0):
    """For every instance of every ``image_step``-th image of scene 2: the full
    silhouette on BOP's 3W × 3H canvas (K shifted by (W, H)), rendered on a
    fixed-size window of that canvas around the projected model.

    Yields (info, pixel count, bbox [x, y, w, h] in image coordinates).
    ``shift`` is subtracted from cx, cy (0.5 = BOP's sampling at pixel corners).
    """
    gt, info, cam = _lmo_scene(lmo_root)
    W, H = 640, 480
    images = sorted(gt, key=int)[::image_step]
    jobs = []
    for im in images:
        K = np.array(cam[im]["cam_K"], dtype=float).reshape(3, 3)
        for g, inf in zip(gt[im], info[im], strict=True):
            R = np.array(g["cam_R_m2c"], dtype=float).reshape(3, 3)
            t = np.array(g["cam_t_m2c"], dtype=float)
            uv = project(meshes[g["obj_id"]].vertices, K, R, t)
            jobs.append(
                (g["obj_id"], K, R, t, inf, np.floor(uv.min(axis=0)).astype(int), np.ceil(uv.max(axis=0)).astype(int))
            )
    size = int(np.ceil((max(int((hi - lo).max()) for *_, lo, hi in jobs) + 6) / 64.0)) * 64
    for obj_id, K, R, t, inf, lo, _hi in jobs:
        # Window origin on the big canvas, kept inside it (BOP clips at the big canvas).
        ox = int(np.clip(lo[0] - 3 + W, 0, 3 * W - size))
        oy = int(np.clip(lo[1] - 3 + H, 0, 3 * H - size))
        Kw = K.copy()
        Kw[0, 2] += W - ox - shift
        Kw[1, 2] += H - oy - shift
        mask = render(meshes[obj_id], Kw, R, t, size, size, light=False, backend=backend)["mask"]
        if mask.any():
            x0, y0, x1, y1 = mask_bbox(mask)
            bbox = [x0 + ox - W, y0 + oy - H, x1 - x0, y1 - y0]
        else:
            bbox = [-1, -1, -1, -1]
        yield inf, int(mask.sum()), bbox


@pytest.mark.parametrize("which", ["egl", "numpy"])
def test_lmo_full_silhouettes_match_bop_gt_info(which, lmo_root, lmo_meshes):
    """px_count_all within 2 % and bbox_obj within 2 px for every instance (egl: all
    150 images, 1162 instances; numpy: every 10th image).  With K as stored
    (OpenCV pixel centres), BOP's masks sit half a pixel up-left of ours."""
    if which == "egl":
        _require_egl()
    step = 1 if which == "egl" else 10
    errors, box_errors, n = [], [], 0
    for inf, count, bbox in _full_silhouettes(lmo_root, lmo_meshes, which, step):
        n += 1
        errors.append(abs(count - inf["px_count_all"]) / inf["px_count_all"])
        if inf["bbox_obj"] != [-1, -1, -1, -1]:
            box_errors.append(np.abs(np.subtract(bbox, inf["bbox_obj"])).max())
    assert n == (1162 if step == 1 else 115)
    assert max(errors) < 0.02, max(errors)
    assert np.median(errors) < 0.005
    assert max(box_errors) <= 2


@pytest.mark.parametrize("which", ["egl", "numpy"])
def test_lmo_bop_pixel_convention_reproduced_exactly(which, lmo_root, lmo_meshes):
    """BOP rendered pixel (i, j) at K-coordinates (i + 0.5, j + 0.5): with cx, cy
    lowered by 0.5 px our masks reproduce every bbox_obj exactly and
    px_count_all to 0.2 % (egl: every 5th image; numpy: every 15th)."""
    if which == "egl":
        _require_egl()
    step = 5 if which == "egl" else 15
    errors, n = [], 0
    for inf, count, bbox in _full_silhouettes(lmo_root, lmo_meshes, which, step, shift=0.5):
        n += 1
        errors.append(abs(count - inf["px_count_all"]) / inf["px_count_all"])
        if inf["bbox_obj"] != [-1, -1, -1, -1]:
            assert bbox == inf["bbox_obj"]
    assert n > 70
    assert max(errors) < 0.002, max(errors)


def test_lmo_window_equals_big_canvas(lmo_root, lmo_meshes, backend):
    """The fixed window used above is an exact crop of BOP's 3W × 3H canvas."""
    gt, _, cam = _lmo_scene(lmo_root)
    g = gt["3"][1]
    K = np.array(cam["3"]["cam_K"], dtype=float).reshape(3, 3)
    R, t = np.array(g["cam_R_m2c"], dtype=float).reshape(3, 3), np.array(g["cam_t_m2c"], dtype=float)
    Kb = K.copy()
    Kb[0, 2] += 640
    Kb[1, 2] += 480
    big = render(lmo_meshes[g["obj_id"]], Kb, R, t, 1920, 1440, light=False, backend=backend)["mask"]
    ox, oy = 700, 500
    Kw = Kb.copy()
    Kw[0, 2] -= ox
    Kw[1, 2] -= oy
    win = render(lmo_meshes[g["obj_id"]], Kw, R, t, 384, 384, light=False, backend=backend)["mask"]
    assert big.sum() > 1000 and win.sum() == big.sum()
    np.testing.assert_array_equal(win, big[oy : oy + 384, ox : ox + 384])


def test_gl_context_then_torch_dynamo_does_not_crash():
    """Regression: Mesa's llvmpipe loaded before triton made `import torch._dynamo`
    (torch.compile, the ONNX exporter, torchvision.models) segfault."""
    import subprocess
    import sys

    code = (
        "from hvnet.data.render import available_backends, render\n"
        "from hvnet.data.synth.objects import box_mesh\n"
        "import numpy as np\n"
        "from hvnet.geometry import LINEMOD_K\n"
        "print(available_backends())\n"
        "render(box_mesh((0, 0, 0), (50, 50, 50)), LINEMOD_K, np.eye(3), [0, 0, 500.0], 64, 48)\n"
        "import torch._dynamo\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"exit {res.returncode}: {res.stderr[-2000:]}"
    assert res.stdout.strip().endswith("ok")


def test_backend_factory_names_and_instances():
    from hvnet.data.render import BACKEND_NAMES, NumpyBackend, RenderBackend, create_backend

    assert BACKEND_NAMES == ("auto", "egl", "numpy")
    assert isinstance(create_backend("numpy"), NumpyBackend)
    assert create_backend("auto").name == available_backends()[0]
    with pytest.raises(ValueError, match="backend: expected one of"):
        create_backend("vulkan")
    mesh = box_mesh((20.0, 15.0, 10.0))
    R, t = euler_to_matrix([20, 30, 10]), np.array([5.0, -3.0, 400.0])
    by_name = render(mesh, LINEMOD_K, R, t, backend="numpy")
    backend = NumpyBackend()
    assert isinstance(backend, RenderBackend) and create_backend(backend) is backend
    by_instance = render(mesh, LINEMOD_K, R, t, backend=backend)
    for key in ("rgb", "depth", "mask"):
        np.testing.assert_array_equal(by_name[key], by_instance[key])
    assert by_name["mask"].sum() > 100
