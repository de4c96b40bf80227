"""hvnet.data.io.check: one broken copy of a tiny generated dataset per problem it claims to catch."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from hvnet.data.io.bop import BopWriter, write_camera_json, write_models
from hvnet.data.io.check import Problem, check_dataset, main, run_checks
from hvnet.data.io.mesh import Mesh, save_mesh
from hvnet.data.synth.objects import box_mesh
from hvnet.geometry import euler_to_matrix, project

W, H = 64, 48
K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
SCENE = "train/000001"


def _box(sx, sy, sz) -> Mesh:
    """A box of half sizes (sx, sy, sz) about the origin."""
    return box_mesh((0.0, 0.0, 0.0), (2 * sx, 2 * sy, 2 * sz))


@pytest.fixture(scope="module")
def clean_bop(tmp_path_factory) -> Path:
    """2 images x 2 objects, rendered masks and depth, models, camera.json."""
    from hvnet.data.render import render, render_scene

    root = tmp_path_factory.mktemp("bop") / "ds"
    meshes = {1: _box(20, 15, 10), 2: _box(10, 10, 25)}
    with BopWriter(root, split="train", scene_id=1) as w:
        for im_id, angle in ((0, 10.0), (1, 40.0)):
            poses = [
                (1, euler_to_matrix([angle, 20, 5]), np.array([-25.0, 0.0, 400.0])),
                (2, euler_to_matrix([5, angle, 30]), np.array([20.0, 5.0, 350.0])),
            ]
            sc = render_scene([(meshes[o], R, t) for o, R, t in poses], K, W, H, backend="numpy")
            objects = [
                {
                    "obj_id": o,
                    "R_m2c": R,
                    "t_m2c": t,
                    "mask_full": render(meshes[o], K, R, t, W, H, backend="numpy")["mask"],
                    "mask_visib": sc["instance"] == k,
                }
                for k, (o, R, t) in enumerate(poses)
            ]
            w.write_image(im_id, sc["rgb"], K, objects, depth=sc["depth"], depth_scale=0.1)
    write_models(root, meshes)
    write_camera_json(root, K, W, H, depth_scale=0.1)
    return root


@pytest.fixture
def bop_copy(clean_bop, tmp_path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(clean_bop, dst)
    return dst


def _edit_json(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def _set(data, im, g, key, value):
    data[im][g][key] = value


def _find(problems: list[Problem], file: str, field: str) -> Problem:
    hits = [p for p in problems if p.file == file and field in p.field]
    assert hits, f"no problem with file {file!r} and field containing {field!r}; got {[str(p) for p in problems]}"
    return hits[0]


def test_clean_dataset_passes(clean_bop, capsys):
    assert check_dataset(clean_bop) == []
    assert main([str(clean_bop)]) == 0
    assert capsys.readouterr().out.strip() == "OK: 2 images, 4 instances checked"
    # a split folder and a single scene folder are recognised too
    assert check_dataset(clean_bop / "train") == []
    rep = run_checks(clean_bop / SCENE)
    assert rep.problems == [] and rep.layout == "bop" and rep.num_instances == 4


def _rot_scaled(data):
    data["0"][1]["cam_R_m2c"] = (np.array(data["0"][1]["cam_R_m2c"]) * 1.1).tolist()


def _rot_reflect(data):
    data["1"][0]["cam_R_m2c"] = (np.array(data["1"][0]["cam_R_m2c"]) * -1.0).tolist()


def _corrupt(path: Path) -> None:
    path.write_bytes(b"\x89PNG\r\n\x1a\nthis is not an image")


# (what to break, expected file, expected field substring, expected message substring)
BREAKS = {
    "missing rgb": (
        lambda r: (r / SCENE / "rgb" / "000001.png").unlink(),
        f"{SCENE}/rgb/000001.png",
        "file",
        "missing",
    ),
    "missing depth": (
        lambda r: (r / SCENE / "depth" / "000000.png").unlink(),
        f"{SCENE}/depth/000000.png",
        "file",
        "missing",
    ),
    "missing mask": (
        lambda r: (r / SCENE / "mask_visib" / "000001_000001.png").unlink(),
        f"{SCENE}/mask_visib/000001_000001.png",
        "file",
        "missing",
    ),
    "missing models_info": (
        lambda r: (r / "models" / "models_info.json").unlink(),
        "models/models_info.json",
        "file",
        "missing",
    ),
    "missing model ply": (
        lambda r: (r / "models" / "obj_000002.ply").unlink(),
        "models/obj_000002.ply",
        "file",
        "missing",
    ),
    "missing models folder": (lambda r: shutil.rmtree(r / "models"), "models", "folder", "missing"),
    "missing scene_camera": (
        lambda r: (r / SCENE / "scene_camera.json").unlink(),
        f"{SCENE}/scene_camera.json",
        "file",
        "missing",
    ),
    "corrupt rgb": (
        lambda r: _corrupt(r / SCENE / "rgb" / "000000.png"),
        f"{SCENE}/rgb/000000.png",
        "image",
        "not a readable",
    ),
    "corrupt depth": (
        lambda r: _corrupt(r / SCENE / "depth" / "000001.png"),
        f"{SCENE}/depth/000001.png",
        "image",
        "not a readable",
    ),
    "corrupt mask": (
        lambda r: _corrupt(r / SCENE / "mask" / "000000_000000.png"),
        f"{SCENE}/mask/000000_000000.png",
        "image",
        "not a readable",
    ),
    "corrupt ply": (
        lambda r: (r / "models" / "obj_000001.ply").write_text("hello\n"),
        "models/obj_000001.ply",
        "ply",
        "not a PLY",
    ),
    "scaled rotation": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", _rot_scaled),
        f"{SCENE}/scene_gt.json",
        "image 0, gt 1, cam_R_m2c",
        "not a rotation",
    ),
    "reflection": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", _rot_reflect),
        f"{SCENE}/scene_gt.json",
        "image 1, gt 0, cam_R_m2c",
        "not a rotation",
    ),
    "behind camera": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", lambda d: _set(d, "1", 1, "cam_t_m2c", [0.0, 0.0, -300.0])),
        f"{SCENE}/scene_gt.json",
        "image 1, gt 1, cam_t_m2c",
        "behind the camera",
    ),
    "outside image": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", lambda d: _set(d, "0", 0, "cam_t_m2c", [900.0, 0.0, 400.0])),
        f"{SCENE}/scene_gt.json",
        "image 0, gt 0, pose",
        "entirely outside",
    ),
    "unknown object": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", lambda d: _set(d, "1", 0, "obj_id", 99)),
        f"{SCENE}/scene_gt.json",
        "image 1, gt 0, obj_id",
        "no model",
    ),
    "short translation": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", lambda d: _set(d, "0", 1, "cam_t_m2c", [1.0, 2.0])),
        f"{SCENE}/scene_gt.json",
        "image 0, gt 1, cam_t_m2c",
        "must have 3 numbers, got 2",
    ),
    "missing field": (
        lambda r: _edit_json(r / SCENE / "scene_gt.json", lambda d: d["0"][0].pop("obj_id")),
        f"{SCENE}/scene_gt.json",
        "image 0, gt 0, obj_id",
        "missing",
    ),
    "nan in K": (
        lambda r: _edit_json(r / SCENE / "scene_camera.json", lambda d: d["1"]["cam_K"].__setitem__(4, float("nan"))),
        f"{SCENE}/scene_camera.json",
        "image 1, cam_K",
        "finite",
    ),
    "nan in bbox": (
        lambda r: _edit_json(
            r / SCENE / "scene_gt_info.json", lambda d: _set(d, "0", 0, "bbox_visib", [1, float("nan"), 3, 4])
        ),
        f"{SCENE}/scene_gt_info.json",
        "image 0, gt 0, bbox_visib",
        "finite",
    ),
    "malformed json": (
        lambda r: (r / SCENE / "scene_gt.json").write_text('{"0": [{"obj_id": 1,'),
        f"{SCENE}/scene_gt.json",
        "json",
        "not valid JSON",
    ),
    "malformed models_info": (
        lambda r: (r / "models" / "models_info.json").write_text("[1, 2"),
        "models/models_info.json",
        "json",
        "not valid JSON",
    ),
    "models_info without diameter": (
        lambda r: _edit_json(r / "models" / "models_info.json", lambda d: d["2"].pop("diameter")),
        "models/models_info.json",
        "object 2",
        "diameter",
    ),
    "gt_info count": (
        lambda r: _edit_json(r / SCENE / "scene_gt_info.json", lambda d: d["1"].pop()),
        f"{SCENE}/scene_gt_info.json",
        "image 1",
        "1 entries, scene_gt.json has 2",
    ),
    "image missing from scene_camera": (
        lambda r: _edit_json(r / SCENE / "scene_camera.json", lambda d: d.pop("0")),
        f"{SCENE}/scene_camera.json",
        "image 0",
        "missing",
    ),
    "rgb size vs camera.json": (
        lambda r: _edit_json(r / "camera.json", lambda d: d.__setitem__("width", 80)),
        f"{SCENE}/rgb/000000.png",
        "size",
        "64x48 != camera.json width x height 80x48",
    ),
    "principal point outside": (
        lambda r: _edit_json(r / SCENE / "scene_camera.json", lambda d: d["0"]["cam_K"].__setitem__(2, 70.0)),
        f"{SCENE}/scene_camera.json",
        "image 0, cam_K",
        "principal point",
    ),
    "depth size": (
        lambda r: cv2.imwrite(str(r / SCENE / "depth" / "000001.png"), np.zeros((10, 10), np.uint16)),
        f"{SCENE}/depth/000001.png",
        "size",
        "10x10 != rgb 64x48",
    ),
    "mask size": (
        lambda r: cv2.imwrite(str(r / SCENE / "mask" / "000001_000000.png"), np.zeros((48, 32), np.uint8)),
        f"{SCENE}/mask/000001_000000.png",
        "size",
        "32x48",
    ),
}


@pytest.mark.parametrize("case", list(BREAKS))
def test_each_break_is_reported(bop_copy, case, capsys):
    breaker, file, fld, msg = BREAKS[case]
    breaker(bop_copy)
    problems = check_dataset(bop_copy)
    p = _find(problems, file, fld)
    assert msg in p.message, str(p)
    assert str(p) == f"{p.file}: {p.field}: {p.message}" and "\n" not in str(p)
    assert main([str(bop_copy)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert str(p) in out and not any(line.startswith("OK") for line in out)


def test_small_rotation_deviation_passes(bop_copy):
    """LM-O's real rotations deviate from orthonormal by up to 9.4e-3: accepted."""

    def perturb(d):
        R = np.array(d["0"][0]["cam_R_m2c"]).reshape(3, 3) @ np.diag([1.009, 1.0, 0.995])
        d["0"][0]["cam_R_m2c"] = R.reshape(-1).tolist()

    _edit_json(bop_copy / SCENE / "scene_gt.json", perturb)
    assert check_dataset(bop_copy) == []


def test_invisible_object_out_of_view_is_accepted(bop_copy):
    """BOP annotates out-of-view objects (LM-O image 97): fine if gt_info says px_count_visib = 0."""
    _edit_json(bop_copy / SCENE / "scene_gt.json", lambda d: _set(d, "0", 0, "cam_t_m2c", [900.0, 0.0, 400.0]))
    _edit_json(bop_copy / SCENE / "scene_gt_info.json", lambda d: _set(d, "0", 0, "px_count_visib", 0))
    assert check_dataset(bop_copy) == []


def test_not_a_dataset(tmp_path):
    (missing,) = check_dataset(tmp_path / "nope")
    assert (missing.file, missing.field) == (str(tmp_path / "nope"), "path")  # the path in full, not "."
    (tmp_path / "empty").mkdir()
    assert [p.field for p in check_dataset(tmp_path / "empty")] == ["layout"]
    assert main([str(tmp_path / "empty")]) == 1


def test_real_lmo_has_no_problems(lmo_root, capsys):
    assert check_dataset(lmo_root) == []
    assert main([str(lmo_root)]) == 0
    assert capsys.readouterr().out.strip() == "OK: 150 images, 1162 instances checked"


# --------------------------------------------------------------------------- LINEMOD layout


@pytest.fixture
def linemod_obj(tmp_path) -> Path:
    """PVNet layout: model and poses in metres, 3 images."""
    d = tmp_path / "cat"
    for sub in ("JPEGImages", "mask", "pose"):
        (d / sub).mkdir(parents=True)
    mesh_m = _box(0.02, 0.015, 0.01)
    save_mesh(d / "cat.ply", mesh_m)
    np.savetxt(d / "camera.txt", K)
    for i in range(3):
        R, t = euler_to_matrix([10 * i, 20, 0]), np.array([0.0, 0.01, 0.4])
        uv = project(mesh_m.vertices, K, R, t)
        m = np.zeros((H, W), np.uint8)
        cv2.fillConvexPoly(m, cv2.convexHull(np.round(uv).astype(np.int32)), 255)
        cv2.imwrite(str(d / "JPEGImages" / f"{i:06d}.jpg"), np.dstack([m, m, m]))
        cv2.imwrite(str(d / "mask" / f"{i:04d}.png"), np.dstack([m, m, m]))
        np.save(d / "pose" / f"pose{i}.npy", np.hstack([R, t[:, None]]))
    (d / "train.txt").write_text("JPEGImages/000000.jpg\nJPEGImages/000002.jpg\n")
    (d / "test.txt").write_text("1\n")
    return d


def test_linemod_clean_and_broken(linemod_obj, capsys):
    d = linemod_obj
    assert check_dataset(d) == []
    assert check_dataset(d.parent) == []  # a folder of object folders
    assert main([str(d)]) == 0 and "OK: 3 images, 3 instances" in capsys.readouterr().out
    (d / "mask" / "0001.png").unlink()
    np.save(d / "pose" / "pose0.npy", np.hstack([np.eye(3), [[0.0], [0.0], [-0.5]]]))
    np.save(d / "pose" / "pose2.npy", np.eye(4))
    (d / "JPEGImages" / "000001.jpg").write_bytes(b"not a jpeg")
    (d / "test.txt").write_text("1\n7\n")
    problems = check_dataset(d)
    _find(problems, "mask/0001.png", "file")
    assert "behind the camera" in _find(problems, "pose/pose0.npy", "t").message
    assert "(3, 4)" in _find(problems, "pose/pose2.npy", "pose").message
    _find(problems, "JPEGImages/000001.jpg", "image")
    _find(problems, "test.txt", "image 7")
    assert main([str(d)]) == 1
    (d / "cat.ply").unlink()
    _find(check_dataset(d), "cat.ply", "file")
