"""hvnet.data.io.mesh: PLY round trips, errors, exact diameters, models_info, real LM-O files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import plyfile
import pytest
from scipy.spatial.distance import cdist

import hvnet.data.io.mesh as mesh_mod
from hvnet.data.io.mesh import (
    Mesh,
    bbox_center,
    load_mesh,
    load_models_info,
    mesh_diameter,
    model_bbox_corners,
    save_mesh,
)
from hvnet.geometry import project

LMO_OBJ_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


def _cube_mesh(with_colors=True, with_normals=True, with_faces=True) -> Mesh:
    v = np.array([[x, y, z] for x in (-10.0, 10.0) for y in (-20.0, 20.0) for z in (-5.5, 5.5)])
    f = np.array(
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
    c = (np.arange(24).reshape(8, 3) * 10).astype(np.uint8)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    return Mesh(v, f if with_faces else None, c if with_colors else None, n if with_normals else None)


def _write_ply(path: Path, vertex_fields, vertices, faces=None, face_key="vertex_indices", text=False, extra=None):
    vdata = np.empty(len(vertices), dtype=vertex_fields)
    for i, name in enumerate(vdata.dtype.names):
        vdata[name] = [row[i] for row in vertices]
    elements = [plyfile.PlyElement.describe(vdata, "vertex")]
    if faces is not None:
        fdata = np.empty(len(faces), dtype=[(face_key, object)])
        fdata[face_key] = [np.asarray(f, dtype=np.int32) for f in faces]
        elements.append(
            plyfile.PlyElement.describe(fdata, "face", len_types={face_key: "u1"}, val_types={face_key: "i4"})
        )
    if extra is not None:
        elements.append(extra)
    plyfile.PlyData(elements, text=text).write(str(path))


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize(
    "with_colors, with_normals, with_faces",
    [(True, True, True), (False, False, False), (True, False, True), (False, True, False)],
)
def test_save_load_round_trip(tmp_path, binary, with_colors, with_normals, with_faces):
    m = _cube_mesh(with_colors, with_normals, with_faces)
    p = tmp_path / "m.ply"
    save_mesh(p, m, binary=binary)
    assert p.read_bytes().startswith(b"ply\nformat " + (b"binary_" if binary else b"ascii"))
    r = load_mesh(p)
    assert r.vertices.dtype == np.float64 and r.vertices.shape == (8, 3)
    np.testing.assert_allclose(r.vertices, m.vertices, rtol=1e-6)
    if with_faces:
        assert r.faces.dtype == np.int64
        np.testing.assert_array_equal(r.faces, m.faces)
    else:
        assert r.faces is None
    if with_colors:
        assert r.colors.dtype == np.uint8
        np.testing.assert_array_equal(r.colors, m.colors)
    else:
        assert r.colors is None
    if with_normals:
        np.testing.assert_allclose(r.normals, m.normals, rtol=1e-6)
    else:
        assert r.normals is None
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.ply"]  # no temp file left behind


def test_save_overwrites_atomically_and_needs_existing_dir(tmp_path):
    p = tmp_path / "m.ply"
    save_mesh(p, _cube_mesh())
    save_mesh(p, _cube_mesh(with_colors=False), binary=False)
    assert load_mesh(p).colors is None
    assert [x.name for x in tmp_path.iterdir()] == ["m.ply"]
    with pytest.raises(FileNotFoundError):
        save_mesh(tmp_path / "missing_dir" / "m.ply", _cube_mesh())
    with pytest.raises(TypeError):
        save_mesh(p, np.zeros((3, 3)))


@pytest.mark.parametrize("text", [False, True])
def test_polygons_triangulated_by_fan_in_file_order(tmp_path, text):
    verts = [(float(i), float(i * i % 7), float(i % 3)) for i in range(8)]
    faces = [[0, 1, 2, 3], [4, 5, 6], [0, 2, 4, 6, 7], [1, 3, 5]]  # quad, tri, pentagon, tri
    p = tmp_path / "poly.ply"
    _write_ply(p, [("x", "f4"), ("y", "f4"), ("z", "f4")], verts, faces, text=text)
    m = load_mesh(p, require_faces=True)
    expected = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [0, 2, 4], [0, 4, 6], [0, 6, 7], [1, 3, 5]]
    np.testing.assert_array_equal(m.faces, expected)


def test_vertex_index_name_float_colours_and_scale(tmp_path):
    verts = [(0.0, 0.0, 0.0, 0.0, 0.75, 1.0), (1.0, 0.0, 0.0, 1.0, 0.0, 0.2), (0.0, 1.0, 0.0, 0.25, 0.875, 0.0)]
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "f4"), ("green", "f4"), ("blue", "f4")]
    p = tmp_path / "m_metres.ply"
    _write_ply(p, fields, verts, [[0, 1, 2]], face_key="vertex_index")
    m = load_mesh(p, scale=1000.0)
    np.testing.assert_allclose(m.vertices, [[0, 0, 0], [1000, 0, 0], [0, 1000, 0]])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2]])
    np.testing.assert_array_equal(m.colors, [[0, 191, 255], [255, 0, 51], [64, 223, 0]])
    with pytest.raises(ValueError, match="scale"):
        load_mesh(p, scale=0.0)


# --------------------------------------------------------------------------- errors


def test_missing_file(tmp_path):
    p = tmp_path / "nope.ply"
    with pytest.raises(FileNotFoundError, match="nope.ply"):
        load_mesh(p)


def test_garbage_file(tmp_path):
    p = tmp_path / "garbage.ply"
    p.write_bytes(b"this is not a ply file\x00\x01\x02")
    with pytest.raises(ValueError, match="garbage.ply"):
        load_mesh(p)
    q = tmp_path / "truncated.ply"
    save_mesh(q, _cube_mesh())
    q.write_bytes(q.read_bytes()[:-20])
    with pytest.raises(ValueError, match="truncated.ply"):
        load_mesh(q)


def test_no_vertex_element(tmp_path):
    p = tmp_path / "points.ply"
    el = plyfile.PlyElement.describe(np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")]), "point")
    plyfile.PlyData([el]).write(str(p))
    with pytest.raises(ValueError, match=r"points\.ply.*vertex"):
        load_mesh(p)


def test_require_faces(tmp_path):
    p = tmp_path / "cloud.ply"
    save_mesh(p, _cube_mesh(with_faces=False))
    assert load_mesh(p).faces is None
    with pytest.raises(ValueError, match=r"cloud\.ply.*faces"):
        load_mesh(p, require_faces=True)


def test_face_index_out_of_range_names_file(tmp_path):
    p = tmp_path / "badidx.ply"
    _write_ply(p, [("x", "f4"), ("y", "f4"), ("z", "f4")], [(0.0, 0.0, 0.0)] * 3, [[0, 1, 3]])
    with pytest.raises(ValueError, match=r"badidx\.ply.*faces"):
        load_mesh(p)


def test_mesh_validation():
    v = np.zeros((4, 3))
    with pytest.raises(ValueError, match="vertices"):
        Mesh(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="vertices"):
        Mesh(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="faces"):
        Mesh(v, faces=[[0, 1, 4]])
    with pytest.raises(ValueError, match="faces"):
        Mesh(v, faces=[[0, 1, -1]])
    with pytest.raises(ValueError, match="faces"):
        Mesh(v, faces=[[0.0, 1.0, 2.0]])
    with pytest.raises(ValueError, match="colors"):
        Mesh(v, colors=np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match="colors"):
        Mesh(v, colors=np.full((4, 3), 300))
    with pytest.raises(ValueError, match="normals"):
        Mesh(v, normals=np.zeros((4, 2)))
    m = Mesh(v.tolist(), faces=np.array([[0, 1, 2]], np.int32), colors=np.full((4, 3), 7))
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64 and m.colors.dtype == np.uint8
    assert m.num_vertices == 4 and m.num_faces == 1


# --------------------------------------------------------------------------- diameter


def _brute_diameter(P):
    return float(cdist(P, P).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_diameter_exact_on_random_points(seed):
    P = np.random.default_rng(seed).normal(size=(700, 3)) * [30.0, 10.0, 5.0]
    assert mesh_diameter(P) == pytest.approx(_brute_diameter(P), rel=1e-12)


def test_diameter_chunked_search(monkeypatch):
    P = np.random.default_rng(3).uniform(-1, 1, size=(300, 3))
    monkeypatch.setattr(mesh_mod, "_PAIRWISE_CHUNK_BYTES", 24 * 300 * 7)  # 7 rows per chunk
    assert mesh_diameter(P) == pytest.approx(_brute_diameter(P), rel=1e-12)
    flat = np.c_[P[:, :2], np.zeros(300)]  # degenerate hull -> brute force, chunked
    assert mesh_diameter(flat) == pytest.approx(_brute_diameter(flat), rel=1e-12)


def test_diameter_analytic_shapes():
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    inner = np.random.default_rng(0).uniform(0.1, 0.9, size=(50, 3))
    assert mesh_diameter(np.vstack([inner, corners])) == pytest.approx(np.sqrt(3.0), rel=1e-12)

    r = 37.5
    d = np.random.default_rng(1).normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sphere = np.vstack([r * d, [[0.0, 0.0, r], [0.0, 0.0, -r]]])
    assert mesh_diameter(sphere) == pytest.approx(2 * r, rel=1e-12)


def test_diameter_degenerate_inputs():
    rng = np.random.default_rng(4)
    flat = np.c_[rng.uniform(-5, 5, size=(200, 2)), np.full(200, 3.0)]  # coplanar -> QhullError fallback
    assert mesh_diameter(flat) == pytest.approx(_brute_diameter(flat), rel=1e-12)
    line = np.outer(rng.uniform(-2, 7, size=50), [1.0, 2.0, 2.0])  # collinear
    assert mesh_diameter(line) == pytest.approx(_brute_diameter(line), rel=1e-12)
    assert mesh_diameter([[0, 0, 0], [3, 4, 0]]) == pytest.approx(5.0)
    assert mesh_diameter([[1, 1, 1]] * 5) == 0.0
    with pytest.raises(ValueError, match="vertices"):
        mesh_diameter([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="vertices"):
        mesh_diameter(np.zeros((5, 2)))


# --------------------------------------------------------------------------- bbox


def test_bbox_corners_and_center():
    V = np.array([[-1.0, -2.0, -3.0], [4.0, 5.0, 6.0], [0.0, 0.0, 0.0]])
    c = model_bbox_corners(V)
    assert c.shape == (8, 3)
    np.testing.assert_array_equal(c[0], [-1, -2, -3])
    np.testing.assert_array_equal(c[1], [-1, -2, 6])
    np.testing.assert_array_equal(c[2], [-1, 5, -3])
    np.testing.assert_array_equal(c[4], [4, -2, -3])
    np.testing.assert_array_equal(c[7], [4, 5, 6])
    assert len({tuple(x) for x in c}) == 8
    np.testing.assert_array_equal(bbox_center(V), [1.5, 1.5, 1.5])
    np.testing.assert_array_equal(c.mean(axis=0), bbox_center(V))


# --------------------------------------------------------------------------- models_info


def test_models_info_parsing(tmp_path):
    sym = np.eye(4)
    sym[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    sym[:3, 3] = [0.5, -0.25, 2.0]
    raw = {
        "1": {"diameter": 100, "min_x": -1, "min_y": -2, "min_z": -3, "size_x": 2, "size_y": 4, "size_z": 6},
        "7": {
            "diameter": 55.5,
            "symmetries_discrete": [sym.ravel().tolist()],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
            "note": "kept",
        },
    }
    p = tmp_path / "models_info.json"
    p.write_text(json.dumps(raw))
    info = load_models_info(p)
    assert set(info) == {1, 7}
    assert isinstance(info[1]["diameter"], float) and info[1]["size_z"] == 6.0
    assert "symmetries_discrete" not in info[1]
    (S,) = info[7]["symmetries_discrete"]
    assert S.shape == (4, 4) and S.dtype == np.float64
    np.testing.assert_array_equal(S, sym)
    (C,) = info[7]["symmetries_continuous"]
    np.testing.assert_array_equal(C["axis"], [0, 0, 1])
    np.testing.assert_array_equal(C["offset"], [0, 0, 0])
    assert info[7]["note"] == "kept"


@pytest.mark.parametrize(
    "entry, match",
    [
        ({"min_x": 0}, "diameter"),
        ({"diameter": 10, "symmetries_discrete": [[1, 0, 0, 0, 1]]}, "symmetries_discrete"),
        ({"diameter": 10, "symmetries_continuous": [{"axis": [0, 1], "offset": [0, 0, 0]}]}, "axis"),
        ({"diameter": 10, "symmetries_continuous": [{"axis": [0, 0, 1]}]}, "offset"),
        ({"diameter": "big"}, "diameter"),
    ],
)
def test_models_info_malformed(tmp_path, entry, match):
    p = tmp_path / "bad_info.json"
    p.write_text(json.dumps({"1": {"diameter": 5.0}, "42": entry}))
    with pytest.raises(ValueError, match=rf"bad_info\.json.*42.*{match}"):
        load_models_info(p)


def test_models_info_missing_and_invalid(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_models_info(tmp_path / "none.json")
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="broken.json"):
        load_models_info(p)
    p.write_text(json.dumps({"ape": {"diameter": 1.0}}))
    with pytest.raises(ValueError, match="ape"):
        load_models_info(p)


# --------------------------------------------------------------------------- real LM-O files


@pytest.mark.lmo
def test_lmo_models_eval_diameters_match_models_info(lmo_root):
    info = load_models_info(lmo_root / "models_eval" / "models_info.json")
    plys = sorted((lmo_root / "models_eval").glob("obj_*.ply"))
    assert [int(p.stem.split("_")[1]) for p in plys] == list(LMO_OBJ_IDS)
    for p in plys:
        obj_id = int(p.stem.split("_")[1])
        m = load_mesh(p, require_faces=True)
        assert m.num_faces > 0
        assert mesh_diameter(m.vertices) == pytest.approx(info[obj_id]["diameter"], rel=5e-3), p.name
        # models_info describes the full model; the decimated eval mesh has the same box to ~1 mm.
        lo = np.array([info[obj_id][k] for k in ("min_x", "min_y", "min_z")])
        size = np.array([info[obj_id][k] for k in ("size_x", "size_y", "size_z")])
        np.testing.assert_allclose(
            model_bbox_corners(m.vertices)[[0, 7]], [lo, lo + size], atol=0.01 * info[obj_id]["diameter"]
        )
    # LM's symmetric objects: eggbox (10) and glue (11), one discrete symmetry each.
    assert {k for k, v in info.items() if "symmetries_discrete" in v} == {10, 11}
    for k in (10, 11):
        (S,) = info[k]["symmetries_discrete"]
        np.testing.assert_allclose(S[3], [0, 0, 0, 1])
        np.testing.assert_allclose(S[:3, :3].T @ S[:3, :3], np.eye(3), atol=1e-4)


@pytest.mark.lmo
def test_lmo_full_model_has_colours_and_faces(lmo_root):
    m = load_mesh(lmo_root / "models" / "obj_000001.ply", require_faces=True)  # ascii, with normals + rgba
    assert m.colors is not None and m.colors.shape == (m.num_vertices, 3) and m.colors.dtype == np.uint8
    assert m.colors.max() > 0
    assert m.normals is not None
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-3)
    assert m.num_faces > 0 and m.faces.max() < m.num_vertices
    info = load_models_info(lmo_root / "models" / "models_info.json")
    assert mesh_diameter(m.vertices) == pytest.approx(info[1]["diameter"], rel=1e-5)


@pytest.mark.lmo
def test_lmo_projected_bbox_matches_bbox_obj(lmo_root):
    """Project the models_eval vertices with the GT poses and compare with scene_gt_info's bbox_obj.

    bop_toolkit (scripts/calc_gt_info.py) takes bbox_obj from the rendered silhouette's
    pixel indices on a 3x larger canvas (so truncated objects extend past the image)
    with misc.calc_2d_bbox: [x_min, y_min, x_max - x_min, y_max - y_min] (no +1), and its
    OpenGL renderer samples pixel (i, j) at the continuous OpenCV point (i + 0.5, j + 0.5).
    A projected extent [u_min, u_max] therefore covers the pixels
    ceil(u_min - 0.5) .. floor(u_max - 0.5).  The vertex extent differs from the rasterised
    silhouette by at most a pixel (an extreme vertex can lie past a pixel-centre column no
    pixel centre of which is inside the silhouette; models_eval is a decimated mesh), and
    bbox_obj is [-1, -1, -1, -1] when no pixel of the object is visible (px_count_visib == 0).

    LM-O's cam_R_m2c are not orthonormal to 1e-4 (max |R^T R - I| ~ 9e-3); they are
    used as stored (check_rotation's tolerance admits them), as BOP rendered with them.
    """
    scene = lmo_root / "test" / "000002"
    scene_gt = json.loads((scene / "scene_gt.json").read_text())
    scene_info = json.loads((scene / "scene_gt_info.json").read_text())
    scene_cam = json.loads((scene / "scene_camera.json").read_text())
    assert len(scene_gt) == 150

    rows = []  # (obj_id, cam_K tuple, R, t, bbox_obj, im_id)
    skipped = 0
    for im_id, gts in scene_gt.items():
        infos = scene_info[im_id]
        assert len(infos) == len(gts)
        K = tuple(scene_cam[im_id]["cam_K"])
        for gt, inf in zip(gts, infos, strict=True):
            if inf["bbox_obj"] == [-1, -1, -1, -1]:
                assert inf["px_count_visib"] == 0
                skipped += 1
                continue
            rows.append((gt["obj_id"], K, gt["cam_R_m2c"], gt["cam_t_m2c"], inf["bbox_obj"], im_id))
    assert len(rows) + skipped == sum(len(v) for v in scene_gt.values())
    assert skipped <= 5

    meshes = {o: load_mesh(lmo_root / "models_eval" / f"obj_{o:06d}.ply").vertices for o in LMO_OBJ_IDS}
    dev = np.empty((len(rows), 4))
    groups: dict[tuple, list[int]] = {}
    for i, (obj_id, K, *_rest) in enumerate(rows):
        groups.setdefault((obj_id, K), []).append(i)
    for (obj_id, K), idx in groups.items():
        R = np.array([rows[i][2] for i in idx], dtype=np.float64).reshape(-1, 3, 3)
        t = np.array([rows[i][3] for i in idx], dtype=np.float64)
        uv = project(meshes[obj_id], np.array(K).reshape(3, 3), R, t)  # (B, N, 2)
        lo = np.ceil(uv.min(axis=1) - 0.5)
        hi = np.floor(uv.max(axis=1) - 0.5)
        bbox = np.concatenate([lo, hi - lo], axis=1)
        dev[idx] = bbox - np.array([rows[i][4] for i in idx], dtype=np.float64)

    worst = int(np.argmax(np.abs(dev).max(axis=1)))
    assert np.abs(dev).max() <= 3, f"image {rows[worst][5]} object {rows[worst][0]}: deviation {dev[worst]}"
    assert np.mean(np.all(dev == 0, axis=1)) >= 0.9  # observed 0.93 with the stored rotations
    assert np.abs(dev.mean(axis=0)).max() < 0.1  # no systematic offset in the convention


# --------------------------------------------------------------------------- other formats and units


def _write_glb(path: Path, V, uv, F, texture, nodes=({},)) -> None:
    """A minimal glTF 2.0 binary written from the specification (not by trimesh): one mesh with
    POSITION, TEXCOORD_0 (glTF's convention: (0, 0) is the image's top-left corner) and a PNG
    base-colour texture sampled nearest, placed by each of ``nodes`` (glTF node dicts)."""
    import struct

    import cv2

    V, uv = np.asarray(V, np.float32), np.asarray(uv, np.float32)
    F = np.asarray(F, np.uint32)
    png = cv2.imencode(".png", cv2.cvtColor(np.asarray(texture, np.uint8), cv2.COLOR_RGB2BGR))[1].tobytes()
    blobs, views, offset = [V.tobytes(), uv.tobytes(), F.tobytes(), png], [], 0
    for b in blobs:
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b)})
        offset += len(b) + (-len(b)) % 4
    binary = b"".join(b + b"\0" * ((-len(b)) % 4) for b in blobs)
    gltf = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": list(range(len(nodes)))}],
        "nodes": [{"mesh": 0, **n} for n in nodes],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9728, "minFilter": 9728}],
        "images": [{"bufferView": 3, "mimeType": "image/png"}],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": views,
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(V), "type": "VEC3",
             "min": V.min(0).tolist(), "max": V.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(uv), "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": F.size, "type": "SCALAR"},
        ],
    }  # fmt: skip
    js = json.dumps(gltf).encode()
    js += b" " * ((-len(js)) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)


def _trimesh_of(mesh: Mesh, factor: float):
    import trimesh

    return trimesh.Trimesh(mesh.vertices * factor, mesh.faces, vertex_colors=mesh.colors, process=False)


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".glb", ".ply"])
def test_trimesh_written_formats_read_back_as_the_ply_path(tmp_path, suffix):
    """The cube in metres, written by trimesh in each format, reads back (units=m) as the mm cube
    saved and read by the PLY path: the same triangles, and the same vertices and colours where the
    format keeps them (STL stores a triangle soup without colours)."""
    ref_path = tmp_path / "ref.ply"
    save_mesh(ref_path, _cube_mesh(with_normals=False))
    ref = load_mesh(ref_path)
    p = tmp_path / f"cube{suffix}"
    _trimesh_of(ref, 1e-3).export(str(p))
    r = load_mesh(p, require_faces=True, units="m")
    np.testing.assert_allclose(r.vertices[r.faces], ref.vertices[ref.faces], atol=1e-4)
    if suffix != ".stl":
        np.testing.assert_allclose(r.vertices, ref.vertices, atol=1e-4)
        np.testing.assert_array_equal(r.colors, ref.colors)


def _texel_squares(v_up: bool):
    """A 2×2 texture of known colours (rows top → bottom) and four squares, each UV-mapped inside one texel:
    ``(texture, V, uv, F, expect)`` with ``expect`` the texel colour of every vertex; ``v_up``: OBJ's
    convention (v up the image), else glTF's (v down)."""
    texture = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 0]]], np.uint8)
    V, uv, F, expect = [], [], [], []
    for row in range(2):
        for col in range(2):
            b = len(V)
            for dx, dy in ((0, 0), (1, 0), (1, 1), (0, 1)):
                x, y = col + 0.2 + 0.6 * dx, row + 0.2 + 0.6 * dy
                V.append([x, y, 0.0])
                uv.append([x / 2, 1.0 - y / 2 if v_up else y / 2])
                expect.append(texture[row, col])
            F += [[b, b + 1, b + 2], [b, b + 2, b + 3]]
    return texture, V, uv, F, expect


def test_glb_texture_colours_reach_the_vertices_of_each_texel(tmp_path):
    """A 2×2 texture of known colours: the four sub-squares of a square, each UV-mapped inside one
    texel, get that texel's colour on every vertex; a second node (translated, scaled) places a copy."""
    texture, V, uv, F, expect = _texel_squares(v_up=False)
    p = tmp_path / "tex.glb"
    _write_glb(p, V, uv, F, texture, nodes=({}, {"translation": [5.0, 0.0, 0.0], "scale": [2.0, 2.0, 2.0]}))
    m = load_mesh(p, units="m")
    V = np.asarray(V) * 1000.0
    assert m.num_vertices == 32 and m.num_faces == 16
    np.testing.assert_allclose(m.vertices[:16], V, atol=1e-3)
    np.testing.assert_allclose(m.vertices[16:], 2.0 * V + [5000.0, 0.0, 0.0], atol=1e-3)
    np.testing.assert_array_equal(m.colors, np.concatenate([expect, expect]))


def test_obj_texture_written_by_trimesh_gives_the_texel_colours(tmp_path):
    """The same 2×2-texel squares as an OBJ + MTL + PNG written by trimesh (its UV convention: v up)."""
    import PIL.Image
    import trimesh

    texture, V, uv, F, expect = _texel_squares(v_up=True)
    visual = trimesh.visual.TextureVisuals(uv=uv, image=PIL.Image.fromarray(texture))
    p = tmp_path / "tex.obj"
    trimesh.Trimesh(V, F, visual=visual, process=False).export(str(p))
    m = load_mesh(p, units="inch")
    np.testing.assert_allclose(m.vertices, np.asarray(V) * 25.4, atol=1e-9)
    np.testing.assert_array_equal(m.colors, expect)


def test_large_textured_faces_are_split_until_the_vertices_carry_the_texture(tmp_path):
    """One square (2 triangles) over an 8×8 texture of distinct colours: its faces are split while an
    edge spans more than TEXEL_SPACING texels, and each vertex gets the texel under its UV (the UV is
    an affine map of the position, so the texel follows from the vertex alone)."""
    texture = (np.arange(64 * 3).reshape(8, 8, 3) * 5 % 256).astype(np.uint8)
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    uv = 0.03 + 0.9 * V[:, :2]
    p = tmp_path / "big.glb"
    _write_glb(p, V, uv, [[0, 1, 2], [0, 2, 3]], texture)
    m = load_mesh(p)
    span = 0.9 * 8 / 2 ** np.arange(5)  # texels per edge after 0, 1, … rounds
    rounds = int(np.argmax(span <= mesh_mod.TEXEL_SPACING))
    assert m.num_faces == 2 * 4**rounds and rounds >= 2
    t = (0.03 + 0.9 * m.vertices[:, :2]) * 8
    np.testing.assert_array_equal(m.colors, texture[np.floor(t[:, 1]).astype(int), np.floor(t[:, 0]).astype(int)])


def test_base_colour_without_texture_and_mixed_scenes(tmp_path):
    import trimesh

    red = trimesh.creation.box((1.0, 1.0, 1.0))
    red.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[200, 10, 20, 255])
    )
    plain = trimesh.creation.box((1.0, 1.0, 1.0))
    plain.apply_translation([3.0, 0.0, 0.0])
    p = tmp_path / "two.glb"
    trimesh.Scene([red, plain]).export(str(p))
    m = load_mesh(p, units="cm")
    assert m.num_vertices == 16 and np.ptp(m.vertices[:, 0]) == pytest.approx(40.0)
    colours = {tuple(c) for c in m.colors}
    assert colours == {(200, 10, 20), mesh_mod.DEFAULT_GREY}


@pytest.mark.parametrize("units, factor", [("mm", 1.0), ("cm", 10.0), ("m", 1000.0), ("inch", 25.4)])
def test_units_factors(tmp_path, units, factor):
    p = tmp_path / "m.ply"
    save_mesh(p, _cube_mesh())
    base = load_mesh(p).vertices
    np.testing.assert_allclose(load_mesh(p, units=units).vertices, base * factor)
    np.testing.assert_allclose(load_mesh(p, units=units, scale=0.5).vertices, base * factor * 0.5)
    assert mesh_mod.units_factor(units) == factor


def test_bad_units_suffix_and_unreadable_files(tmp_path):
    p = tmp_path / "m.ply"
    save_mesh(p, _cube_mesh())
    with pytest.raises(ValueError, match=r"units: unknown unit 'metre'; choose one of mm, cm, m, inch"):
        load_mesh(p, units="metre")
    odd = tmp_path / "m.3ds"
    odd.write_bytes(b"\0" * 16)
    with pytest.raises(
        ValueError, match=r"m\.3ds: unsupported mesh file suffix '\.3ds'; supported: \.ply, \.obj, \.stl"
    ):
        load_mesh(odd)
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"not a glb file")
    with pytest.raises(ValueError, match=r"broken\.glb: not a readable \.glb mesh .*supported: \.ply"):
        load_mesh(bad)
    with pytest.raises(FileNotFoundError):
        load_mesh(tmp_path / "missing.obj")


def test_lmo_mesh_converted_to_obj_by_trimesh_reads_back_as_the_ply(lmo_root, tmp_path):
    import trimesh

    ply = lmo_root / "models" / "obj_000001.ply"
    ref = load_mesh(ply, require_faces=True)
    p = tmp_path / "ape.obj"
    trimesh.load(str(ply), process=False).export(str(p))
    r = load_mesh(p, require_faces=True)
    np.testing.assert_allclose(r.vertices, ref.vertices, atol=1e-5)
    np.testing.assert_array_equal(r.faces, ref.faces)
    np.testing.assert_array_equal(r.colors, ref.colors)


def test_a_bop_textured_ply_gets_its_texels_on_the_vertices(tmp_path):
    """A PLY with per-vertex ``texture_u, texture_v`` and ``comment TextureFile`` (BOP's YCB-V layout): each
    vertex gets the texel at its UV (v up).  The texture is a 2×2 image of four known colours and each vertex's
    UV is the centre of one texel; a TextureFile that is missing is named."""
    import cv2

    rgb = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 0]]], np.uint8)  # rows top→bottom
    cv2.imwrite(str(tmp_path / "tex.png"), rgb[..., ::-1])
    # (u, v) of each texel centre, v up: the top row is v = 0.75
    uv = np.array([[0.25, 0.75], [0.75, 0.75], [0.25, 0.25], [0.75, 0.25]])
    expected = np.array([rgb[0, 0], rgb[0, 1], rgb[1, 0], rgb[1, 1]])
    v = np.zeros(4, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("texture_u", "f4"), ("texture_v", "f4")])
    v["x"], v["y"], v["z"] = [0, 10, 0, 10], [0, 0, 10, 10], [0, 0, 0, 5]
    v["texture_u"], v["texture_v"] = uv[:, 0], uv[:, 1]
    f = np.zeros(2, dtype=[("vertex_indices", "i4", (3,))])
    f["vertex_indices"] = [[0, 1, 2], [1, 3, 2]]
    els = [plyfile.PlyElement.describe(v, "vertex"), plyfile.PlyElement.describe(f, "face")]
    path = tmp_path / "obj.ply"
    plyfile.PlyData(els, comments=["TextureFile tex.png"]).write(str(path))
    m = load_mesh(path)
    np.testing.assert_array_equal(m.colors, expected)
    (tmp_path / "tex.png").unlink()
    with pytest.raises(ValueError, match=r"obj\.ply: its texture .*tex\.png"):
        load_mesh(path)
