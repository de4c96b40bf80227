"""hvnet.data.io.linemod: the PVNet LINEMOD layout (model and poses in metres) on a generated fixture."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from hvnet.data.io.linemod import LinemodReader, guess_model_scale, read_id_list, read_pose_npy
from hvnet.data.io.mesh import Mesh, save_mesh
from hvnet.data.synth.objects import box_mesh
from hvnet.geometry import LINEMOD_K, euler_to_matrix, project

# An asymmetric box (metres), 12 triangles: a wrong axis or unit shows in the mask.
HALF_M = np.array([0.045, 0.03, 0.02])
OFFSET_M = np.array([0.004, -0.006, 0.01])  # model origin not at the bbox centre
W, H = 640, 480


def _box_m() -> Mesh:
    """The fixture's box in metres (LINEMOD's unit): half size HALF_M about OFFSET_M."""
    return box_mesh(OFFSET_M, 2 * HALF_M)


def _fill_mask(vertices, faces, K, R, t) -> np.ndarray:
    """Projected triangles filled with cv2.fillPoly (the fixture's mask, no renderer)."""
    uv = project(vertices, K, R, t)
    m = np.zeros((H, W), np.uint8)
    shift = 4  # 1/16 px fixed point
    for tri in faces:
        pts = np.round(uv[tri] * (1 << shift)).astype(np.int32)
        cv2.fillPoly(m, [pts], 255, lineType=cv2.LINE_8, shift=shift)
    return m > 0


def _make_linemod(root: Path, name="cat", n=5, K=None, camera_txt=False):
    """PVNet's layout: model and t in metres, 3-channel 4-digit masks, 6-digit jpgs."""
    rng = np.random.default_rng(0)
    d = root / name
    for sub in ("JPEGImages", "mask", "pose"):
        (d / sub).mkdir(parents=True)
    mesh = _box_m()
    save_mesh(d / f"{name}.ply", mesh)
    K = LINEMOD_K if K is None else K
    if camera_txt:
        np.savetxt(d / "camera.txt", K)
    truth = {}
    for i in range(n):
        R = euler_to_matrix(rng.uniform(-60, 60, 3))
        t = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.6, 1.0)])  # metres
        mask = _fill_mask(mesh.vertices, mesh.faces, K, R, t)  # units cancel in the projection
        img = rng.integers(0, 60, (H, W, 3), dtype=np.uint8)
        img[mask] = (200, 180, 40)
        cv2.imwrite(str(d / "JPEGImages" / f"{i:06d}.jpg"), img)
        cv2.imwrite(str(d / "mask" / f"{i:04d}.png"), np.repeat(mask[:, :, None].astype(np.uint8) * 255, 3, axis=2))
        np.save(d / "pose" / f"pose{i}.npy", np.hstack([R, t[:, None]]))
        truth[i] = (R, t, mask)
    (d / "train.txt").write_text("".join(f"data/linemod/{name}/JPEGImages/{i:06d}.jpg\n" for i in (0, 2, 3)))
    (d / "test.txt").write_text("1\n4\n")
    return d, mesh, truth


def test_poses_and_model_converted_to_mm(tmp_path):
    d, mesh_m, truth = _make_linemod(tmp_path)
    r = LinemodReader(tmp_path, "cat", split="train")
    assert len(r) == 3 and r.image_ids == [0, 2, 3] and r.obj_id == 6  # LINEMOD cat = BOP object 6
    assert r.model_scale == 1000.0
    np.testing.assert_allclose(r.mesh().vertices, mesh_m.vertices * 1000.0, rtol=1e-6)  # float32 PLY
    np.testing.assert_array_equal(r.K, LINEMOD_K)
    for k, im_id in enumerate(r.image_ids):
        R, t, mask = truth[im_id]
        s = r.get_sample(k)
        np.testing.assert_array_equal(s.R_m2c, R)
        np.testing.assert_allclose(s.t_m2c, t * 1000.0)
        assert 600 <= s.t_m2c[2] <= 1000  # mm
        np.testing.assert_array_equal(s.mask, mask)
        assert s.rgb.shape == (H, W, 3) and s.mask_full is None and s.depth is None and s.obj_id == 6
        # the converted (mm) model at the converted pose lands on the mask
        uv = project(r.mesh().vertices, s.K, s.R_m2c, s.t_m2c)
        px = np.round(uv).astype(int)
        assert np.all(s.mask[np.clip(px[:, 1], 0, H - 1), np.clip(px[:, 0], 0, W - 1)] | _near_edge(s.mask, px))
        redrawn = _fill_mask(r.mesh().vertices, r.mesh().faces, s.K, s.R_m2c, s.t_m2c)
        assert (redrawn & s.mask).sum() / (redrawn | s.mask).sum() > 0.99
        # the image's object colour is where the mask says (RGB order)
        assert np.all(np.abs(s.rgb[s.mask].mean(axis=0) - (40, 180, 200)) < 15)
    test = LinemodReader(tmp_path / "cat", "cat", split="test")  # the object folder itself
    assert test.image_ids == [1, 4]
    assert LinemodReader(tmp_path, "cat", split=None).image_ids == [0, 1, 2, 3, 4]


def _near_edge(mask, px):
    """Vertices project onto the silhouette boundary: accept a pixel next to the mask."""
    dil = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return dil[np.clip(px[:, 1], 0, H - 1), np.clip(px[:, 0], 0, W - 1)]


def test_rendered_mask_agrees(tmp_path):
    """hvnet's renderer at the converted pose reproduces the fixture's fillPoly masks."""
    from hvnet.data.render import render

    _make_linemod(tmp_path, n=2)
    r = LinemodReader(tmp_path, "cat", split=None)
    for k in range(len(r)):
        s = r.get_sample(k)
        m = render(r.mesh(), s.K, s.R_m2c, s.t_m2c, W, H, backend="numpy")["mask"]
        # fillPoly also fills pixels its edges pass through: a superset by at most one pixel
        assert not np.any(m & ~s.mask)
        assert not np.any(s.mask & ~(cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0))
        assert (m & s.mask).sum() / (m | s.mask).sum() > 0.9


def test_camera_txt_keypoints_and_units(tmp_path):
    K = np.array([[600.0, 0.0, 330.0], [0.0, 601.0, 250.0], [0.0, 0.0, 1.0]])
    d, mesh_m, truth = _make_linemod(tmp_path, name="widget", n=2, K=K, camera_txt=True)
    with pytest.raises(ValueError, match="obj_id"):
        LinemodReader(tmp_path, "widget")
    r = LinemodReader(tmp_path, "widget", obj_id=42)
    np.testing.assert_allclose(r.K, K)
    assert r.get_sample(0).obj_id == 42
    np.testing.assert_array_equal(r.get_sample(0).mask, truth[0][2])  # masks were drawn with this K
    kp = r.keypoints_3d()
    assert kp.shape == (9, 3)
    np.testing.assert_allclose(kp[-1], OFFSET_M * 1000.0, atol=1e-6)  # bbox centre in mm, last
    # PVNet's farthest.txt (metres) is used when present
    far = np.arange(24, dtype=np.float64).reshape(8, 3) * 1e-3
    np.savetxt(d / "farthest.txt", far)
    r2 = LinemodReader(tmp_path, "widget", obj_id=42, camera=LINEMOD_K)
    np.testing.assert_allclose(r2.keypoints_3d(42)[:8], far * 1000.0)
    np.testing.assert_array_equal(r2.K, LINEMOD_K)
    # a model already in mm is left alone; an explicit scale wins
    assert guess_model_scale(mesh_m.vertices * 1000.0) == 1.0
    r3 = LinemodReader(tmp_path, "widget", obj_id=42, model_scale=10.0)
    np.testing.assert_allclose(r3.mesh().vertices, mesh_m.vertices * 10.0, rtol=1e-6)


def test_bad_files(tmp_path):
    d, _, _ = _make_linemod(tmp_path, n=2)
    np.save(d / "pose" / "pose1.npy", np.eye(3))
    with pytest.raises(ValueError, match=r"pose1\.npy: expected a \(3, 4\)"):
        read_pose_npy(d / "pose" / "pose1.npy")
    P = np.hstack([np.eye(3) * 1.2, np.ones((3, 1))])
    np.save(d / "pose" / "pose1.npy", P)
    with pytest.raises(ValueError, match="not a rotation"):
        LinemodReader(tmp_path, "cat", split=None).get_sample(1)
    (d / "mask" / "0000.png").unlink()
    with pytest.raises(FileNotFoundError):
        LinemodReader(tmp_path, "cat", split=None).get_sample(0)
    (d / "bad.txt").write_text("000001.jpg\nxyz\n")
    with pytest.raises(ValueError, match="line 2"):
        read_id_list(d / "bad.txt")
    with pytest.raises(FileNotFoundError):
        LinemodReader(tmp_path, "duck")
    with pytest.raises(IndexError):
        LinemodReader(tmp_path, "cat", split="test").get_sample(5)
