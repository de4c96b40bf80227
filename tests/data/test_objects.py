"""The two papers' objects (HVNet, Information 2022; L–V, Sensors 2021): dimensions from the papers,
keypoints on the geometry."""

import cv2
import numpy as np
import pytest

from hvnet.data.io.mesh import load_mesh, mesh_diameter, save_mesh
from hvnet.data.synth.objects import (
    BEACON_YELLOW,
    PLUG_BEACON_RADIUS_MM,
    box_mesh,
    builtin_object,
    load_object,
    merge_meshes,
    revolve_profile,
    shore_plug_beacon_corners,
)
from hvnet.geometry import rot_z
from hvnet.keypoints import DOCKING_RING_ANGLES, is_asymmetric


def _dist_to_polyline_ring(points, radius, segments):
    """Distance of points in the z = 0 plane to the regular `segments`-gon inscribed in the circle."""
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    a = np.stack([radius * np.cos(phi), radius * np.sin(phi)], 1)
    b = np.roll(a, -1, axis=0)
    out = []
    for p in points[:, :2]:
        ab = b - a
        s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
        out.append(np.min(np.linalg.norm(a + s[:, None] * ab - p, axis=1)))
    return np.array(out)


def test_docking_ring_dimensions_and_keypoints():
    obj = builtin_object("docking_ring")
    V = obj.mesh.vertices
    assert obj.mesh.faces is not None and obj.mesh.colors is not None
    # 469 mm outer diameter (the HVNet paper, Information 2022, §4), ring plane z = 0, axis +z.
    assert np.max(np.linalg.norm(V[:, :2], axis=1)) == pytest.approx(234.5, abs=1e-9)
    assert V[:, 2].min() == 0.0
    kp = obj.keypoints_3d
    assert kp.shape == (9, 3) and np.all(kp[-1] == 0) and np.all(kp[:, 2] == 0)
    np.testing.assert_allclose(np.degrees(np.arctan2(kp[:8, 1], kp[:8, 0])) % 360, DOCKING_RING_ANGLES, atol=1e-9)
    # The sparse points lie on the ring's outer bottom edge (a 192-gon: chord sag 0.03 mm).
    assert _dist_to_polyline_ring(kp[:8], 234.5, 192).max() < 0.05
    assert is_asymmetric(DOCKING_RING_ANGLES)
    assert obj.info["diameter"] == pytest.approx(mesh_diameter(V))
    assert "symmetries_continuous" not in obj.info


def test_ideal_ring_is_rotation_symmetric_and_feature_breaks_it():
    ideal = builtin_object("docking_ring_ideal")
    assert ideal.info["symmetries_continuous"][0]["axis"] == [0.0, 0.0, 1.0]
    Vi = ideal.mesh.vertices
    step = 360.0 / 192
    rotated = Vi @ rot_z(7 * step).T
    # Rotating by a multiple of the segment angle maps the vertex set onto itself.
    key = lambda X: np.unique(np.round(X, 6), axis=0)  # noqa: E731
    np.testing.assert_allclose(key(rotated), key(Vi), atol=1e-5)
    feat = builtin_object("docking_ring")
    Vf = feat.mesh.vertices
    assert len(key(Vf @ rot_z(7 * step).T)) == len(key(Vf))
    assert not np.allclose(key(Vf @ rot_z(180.0).T), key(Vf), atol=1e-3)  # the bracket sits at 0° only


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_ring_roll_feature_is_seen_from_the_approach_side(tilt_deg):
    """The camera of the approach corridor faces the flange's bottom (z = 0) face: the roll feature
    must change the silhouette there, at 0° of the ring (the old lug on the wall hid behind the flange)."""
    from hvnet.data.render import render
    from hvnet.geometry import rot_x

    K = np.array([[286.0, 0, 159.5], [0, 286.0, 127.5], [0, 0, 1]])
    R, t = rot_x(tilt_deg), np.array([0.0, 0.0, 900.0])
    assert (R @ [0.0, 0.0, 1.0])[2] > 0  # the ring axis points away: the z = 0 face is the one seen
    masks = {
        n: render(builtin_object(n).mesh, K, R, t, 320, 256, backend="numpy")["mask"]
        for n in ("docking_ring", "docking_ring_ideal")
    }
    diff = masks["docking_ring"] & ~masks["docking_ring_ideal"]
    # the tab's image: 60 × 80 mm at 900 mm and f = 286 px is ≈ 19 × 25 px, foreshortened by the tilt
    assert diff.sum() > 0.6 * (60 * 80 * 286**2 / 900**2) * np.cos(np.radians(tilt_deg))
    ys, xs = np.nonzero(diff)
    tab = np.array([234.5 - 30.0 - 30.0, 0.0, 5.0])  # the tab's middle, model frame
    u = K @ (R @ tab + t)
    assert abs(xs.mean() - u[0] / u[2]) < 5 and abs(ys.mean() - u[1] / u[2]) < 5


def test_shore_plug_dimensions_beacon_and_keypoints():
    obj = builtin_object("shore_plug")
    V = obj.mesh.vertices
    is_beacon = np.all(obj.mesh.colors == BEACON_YELLOW, axis=1)
    body = V[~is_beacon]
    # Near-cylinder 176 mm high (axis +y), 86 mm diameter (the L–V paper, Sensors 2021).
    assert body[:, 1].max() - body[:, 1].min() == pytest.approx(176.0)
    r = np.linalg.norm(body[:, [0, 2]], axis=1)
    assert r.max() == pytest.approx(43.0)
    kp = obj.keypoints_3d
    assert kp.shape == (9, 3)
    np.testing.assert_allclose(kp[:4], shore_plug_beacon_corners())
    # The corners are vertices of the beacon's outer face, at radius r from the axis line.
    beacon = V[is_beacon]
    for c in kp[:4]:
        assert np.min(np.linalg.norm(beacon - c, axis=1)) < 1e-9
    assert np.all(np.abs(kp[:4, 2]) == PLUG_BEACON_RADIUS_MM)
    # The beacon is yellow for HSV segmentation (OpenCV hue 0..180: yellow ≈ 20..35).
    hsv = cv2.cvtColor(obj.mesh.colors[is_beacon][None, :1].astype(np.uint8), cv2.COLOR_RGB2HSV)
    assert 20 <= hsv[0, 0, 0] <= 35 and hsv[0, 0, 1] > 200
    np.testing.assert_allclose(kp[-1], 0.5 * (V.min(0) + V.max(0)))


def test_builtin_objects_round_trip_through_ply(tmp_path):
    for name in ("docking_ring", "shore_plug"):
        obj = builtin_object(name)
        save_mesh(tmp_path / f"{name}.ply", obj.mesh)
        back = load_mesh(tmp_path / f"{name}.ply", require_faces=True)
        np.testing.assert_allclose(back.vertices, obj.mesh.vertices, atol=1e-4)  # float32 in the file
        np.testing.assert_array_equal(back.faces, obj.mesh.faces)
        np.testing.assert_array_equal(back.colors, obj.mesh.colors)


def test_load_object_from_ply_uses_fps_keypoints(tmp_path, lmo_root):
    obj = load_object(lmo_root / "models_eval" / "obj_000001.ply")
    assert obj.keypoints_3d.shape == (9, 3)
    V = obj.mesh.vertices
    np.testing.assert_allclose(obj.keypoints_3d[-1], 0.5 * (V.min(0) + V.max(0)))
    # FPS points are mesh vertices.
    for p in obj.keypoints_3d[:-1]:
        assert np.min(np.linalg.norm(V - p, axis=1)) == 0.0
    with pytest.raises(ValueError, match="unknown built-in|expected a built-in"):
        load_object("teapot")
    with pytest.raises(FileNotFoundError):
        load_object(tmp_path / "missing.ply")


def test_mesh_builders():
    box = box_mesh((0, 0, 0), (2, 4, 6))
    assert box.num_faces == 12
    np.testing.assert_allclose(box.vertices.max(0), [1, 2, 3])
    cyl = revolve_profile([(0, 0), (1, 0), (1, 2), (0, 2)], segments=16)
    # Closed solid: every edge is shared by exactly two triangles once duplicated vertices are merged.
    _, inv = np.unique(np.round(cyl.vertices, 9), axis=0, return_inverse=True)
    F = inv.reshape(-1)[cyl.faces]
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    m = merge_meshes([box, cyl])
    assert m.num_vertices == box.num_vertices + cyl.num_vertices and m.faces.max() == m.num_vertices - 1
    with pytest.raises(ValueError, match="profile_rz"):
        revolve_profile([(0, 0), (1, 0)])
