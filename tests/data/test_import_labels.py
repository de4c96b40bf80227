"""`hvnet import-labels` on real LM-O frames: the clicks are the projections of the driller's FPS
keypoints under the LM-O ground-truth pose plus 1 px Gaussian noise, so the imported poses and
masks are checked against LM-O's own annotations (scene_gt.json, scene_gt_info.json)."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from hvnet.cli import main
from hvnet.data.io.bop_reader import BopReader
from hvnet.data.io.check import main as check_main
from hvnet.data.io.mesh import bbox_center, load_mesh, mesh_diameter
from hvnet.data.labels import RECORD_NAME, read_points_file, solve_label_pose
from hvnet.data.samples.dataset import KeypointDataset
from hvnet.eval.metrics import rotation_error_deg
from hvnet.geometry.camera import project
from hvnet.geometry.zoom import box_iou
from hvnet.keypoints import farthest_point_sampling

OBJ_ID = 8  # the driller: large and hardly occluded in these frames
GOOD = (3, 8, 36, 107)  # LM-O test scene 2 frames where its visib_fract > 0.95
GARBAGE = 124
NEW = 38  # the frame the append run adds
#: The photos: one 256x192 window of every frame (one camera, K's principal point shifted exactly).
X0, Y0, W, H = 240, 116, 256, 192
#: Tolerances of a pose from 9 clicks with 1 px noise at about 1.1 m (f = 572 px).
ROT_TOL_DEG = 3.0
TRANS_TOL_MM = 30.0


@pytest.fixture(scope="module")
def lmo_labels(lmo_root, tmp_path_factory):
    """Photos, the points file's clicks, the mesh, the camera file and the LM-O truth of each photo."""
    d = tmp_path_factory.mktemp("labels")
    scene = lmo_root / "test/000002"
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    cams = json.loads((scene / "scene_camera.json").read_text())
    mesh_path = lmo_root / "models_eval" / f"obj_{OBJ_ID:06d}.ply"
    mesh = load_mesh(mesh_path)
    kp3d = np.vstack([farthest_point_sampling(mesh.vertices, 8), bbox_center(mesh.vertices)[None]])
    K = np.asarray(cams[str(GOOD[0])]["cam_K"], float).reshape(3, 3)
    K[0, 2] -= X0
    K[1, 2] -= Y0
    (d / "camera.json").write_text(json.dumps({"K": K.tolist()}))
    (d / "images").mkdir()
    rng = np.random.default_rng(0)
    truth, clicks = {}, {}
    for im in (*GOOD, GARBAGE, NEW):
        assert np.allclose(np.asarray(cams[str(im)]["cam_K"]).reshape(3, 3)[:2, :2], K[:2, :2])
        g = next(i for i, e in enumerate(gt[str(im)]) if e["obj_id"] == OBJ_ID)
        name = f"frame_{im}.png"
        rgb = cv2.imread(str(scene / "rgb" / f"{im:06d}.png"))[Y0 : Y0 + H, X0 : X0 + W]
        cv2.imwrite(str(d / "images" / name), rgb)
        R = np.asarray(gt[str(im)][g]["cam_R_m2c"]).reshape(3, 3)
        t = np.asarray(gt[str(im)][g]["cam_t_m2c"])
        x, y, w, h = info[str(im)][g]["bbox_obj"]
        truth[name] = {"R": R, "t": t, "box": [x - X0, y - Y0, x - X0 + w - 1, y - Y0 + h - 1]}
        truth[name]["px_count_all"] = info[str(im)][g]["px_count_all"]
        uv = project(kp3d, K, R, t) + rng.normal(0.0, 1.0, (len(kp3d), 2))
        if im == GARBAGE:
            uv = rng.uniform(0, min(W, H), (len(kp3d), 2))
        clicks[name] = [p.tolist() for p in uv]
    return {"dir": d, "mesh": mesh_path, "kp3d": kp3d, "K": K, "clicks": clicks, "truth": truth}


def _write_points(path: Path, kp3d, clicks: dict) -> Path:
    path.write_text(json.dumps({"keypoints_3d": np.asarray(kp3d).tolist(), "images": clicks}))
    return path


def _run(lab, out: Path, points: Path, tmp_path: Path, *more) -> int:
    d = lab["dir"]
    return main(
        [
            "import-labels",
            f"images={d / 'images'}",
            f"points={points}",
            f"mesh={lab['mesh']}",
            f"camera={d / 'camera.json'}",
            f"out_dir={out}",
            "render_backend=numpy",
            f"hydra.run.dir={tmp_path / 'run'}",
            *more,
        ]
    )


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def imported(lmo_labels, tmp_path_factory):
    """One run on the good frames and the garbage one: (out_dir, stdout, stderr, exit code)."""
    tmp = tmp_path_factory.mktemp("imported")
    names = [f"frame_{im}.png" for im in (*GOOD, GARBAGE)]
    points = _write_points(tmp / "points.json", lmo_labels["kp3d"], {n: lmo_labels["clicks"][n] for n in names})
    out = tmp / "out"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        rc = _run(lmo_labels, out, points, tmp)
    return out, so.getvalue(), se.getvalue(), rc


def _scene(out: Path) -> dict:
    scene = out / "train/000000"
    record = json.loads((out / RECORD_NAME).read_text())
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    return {"scene": scene, "record": record, "gt": gt, "info": info}


def test_imported_poses_are_the_lmo_ground_truth_within_tolerance(imported, lmo_labels):
    out, stdout, _, rc = imported
    assert rc == 0
    s = _scene(out)
    assert sorted(s["record"]["images"]) == sorted(f"frame_{im}.png" for im in GOOD)
    for name, entry in s["record"]["images"].items():
        g = s["gt"][str(entry["im_id"])][0]
        R = np.asarray(g["cam_R_m2c"]).reshape(3, 3)
        t = np.asarray(g["cam_t_m2c"])
        truth = lmo_labels["truth"][name]
        assert g["obj_id"] == 1
        assert rotation_error_deg(R, truth["R"]) < ROT_TOL_DEG, name
        assert np.linalg.norm(t - truth["t"]) < TRANS_TOL_MM, name
        assert entry["points"] == entry["inliers"] == 9
        assert 0.3 < entry["reprojection_px"] < 2.5  # 1 px noise per axis: about 1.25 px mean
        assert name in stdout  # the summary table names every image


def test_imported_masks_overlap_the_lmo_silhouettes(imported, lmo_labels):
    out, *_ = imported
    s = _scene(out)
    for name, entry in s["record"]["images"].items():
        im = entry["im_id"]
        mask = cv2.imread(str(s["scene"] / "mask_visib" / f"{im:06d}_000000.png"), cv2.IMREAD_GRAYSCALE) > 0
        full = cv2.imread(str(s["scene"] / "mask" / f"{im:06d}_000000.png"), cv2.IMREAD_GRAYSCALE) > 0
        assert np.array_equal(mask, full)
        ys, xs = np.nonzero(full)
        box = np.array([xs.min(), ys.min(), xs.max(), ys.max()], float)
        truth = lmo_labels["truth"][name]
        assert box_iou(box, np.asarray(truth["box"], float)) > 0.85, name
        # LM-O's px_count_all is the silhouette of models/ (the full mesh); models_eval's is a few % off
        assert abs(full.sum() / truth["px_count_all"] - 1.0) < 0.1, name
        assert s["info"][str(im)][0]["px_count_all"] == int(full.sum())
        assert (out / "overlays" / f"{im:06d}.png").is_file()
        rgb = cv2.imread(str(s["scene"] / "rgb" / f"{im:06d}.png"))
        photo = cv2.imread(str(lmo_labels["dir"] / "images" / name))
        assert np.array_equal(rgb, photo)  # the photo copied in as it is (no distortion given)


def test_a_frame_with_garbage_clicks_is_refused_naming_it(imported):
    out, stdout, _, rc = imported
    assert rc == 0
    refused = [line for line in stdout.splitlines() if "refused" in line]
    assert len(refused) == 1 and f"frame_{GARBAGE}.png" in refused[0]
    assert f"frame_{GARBAGE}.png" not in _scene(out)["record"]["images"]


def test_check_dataset_accepts_it_and_the_training_dataset_loads_it(imported, lmo_labels, capsys):
    out, *_ = imported
    assert check_main([str(out)]) == 0
    assert f"OK: {len(GOOD)} images" in capsys.readouterr().out
    reader = BopReader(out, split="train", obj_ids=[1])
    ds = KeypointDataset(reader, train=False, dense_targets=False)
    assert len(ds) == len(GOOD)
    item = ds[0]  # image 0: the first imported frame; its keypoints from the written keypoints_3d.json
    clicks = np.asarray(lmo_labels["clicks"][f"frame_{GOOD[0]}.png"])
    assert np.abs(item["keypoints_2d"].numpy() - clicks).max() < 5.0
    assert item["mask"].sum() > 1000


def test_an_append_run_adds_only_new_images_and_never_rewrites_old_ones(imported, lmo_labels, tmp_path, capsys):
    src, *_ = imported
    out = tmp_path / "out"
    shutil.copytree(src, out)
    before = _files(out)
    names = [f"frame_{im}.png" for im in (*GOOD, NEW)]
    points = _write_points(tmp_path / "more.json", lmo_labels["kp3d"], {n: lmo_labels["clicks"][n] for n in names})
    assert _run(lmo_labels, out, points, tmp_path) == 0
    text = capsys.readouterr().out
    for im in GOOD:
        assert f"frame_{im}.png: already imported" in text
    after = _files(out)
    rewritten = {k for k in before if after[k] != before[k]}
    assert rewritten <= {
        RECORD_NAME,
        "train/000000/scene_gt.json",
        "train/000000/scene_camera.json",
        "train/000000/scene_gt_info.json",
    }
    s = _scene(out)
    assert len(s["record"]["images"]) == len(GOOD) + 1
    assert s["record"]["images"][f"frame_{NEW}.png"]["im_id"] == len(GOOD)
    for key in json.loads(before["train/000000/scene_gt.json"]):
        assert s["gt"][key] == json.loads(before["train/000000/scene_gt.json"])[key]
    # a rerun of the same points changes nothing
    again = _files(out)
    assert _run(lmo_labels, out, points, tmp_path) == 0
    assert _files(out) == again


def test_a_folder_that_is_no_import_or_of_another_mesh_is_refused(imported, lmo_labels, tmp_path, capsys):
    src, *_ = imported
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    points = _write_points(
        tmp_path / "p.json", lmo_labels["kp3d"], {f"frame_{NEW}.png": lmo_labels["clicks"][f"frame_{NEW}.png"]}
    )
    assert _run(lmo_labels, other, points, tmp_path) == 2
    assert "not an hvnet import-labels dataset" in capsys.readouterr().err
    assert _files(other) == {"notes.txt": b"mine"}
    copy = tmp_path / "copy"
    shutil.copytree(src, copy)
    before = _files(copy)
    lab = {**lmo_labels, "mesh": lmo_labels["mesh"].with_name("obj_000009.ply")}
    assert _run(lab, copy, points, tmp_path) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was imported with another mesh" in err[0]
    assert _files(copy) == before


def _bad_inputs(lab, tmp_path: Path) -> dict:
    """name -> (points file, what the one error line must name)."""
    kp3d, clicks = lab["kp3d"], lab["clicks"]
    one = f"frame_{GOOD[0]}.png"
    (tmp_path / "not_an_image.png").write_text("hello")
    shutil.copy(lab["dir"] / "images" / one, tmp_path / one)
    images = tmp_path / "imgs"
    images.mkdir()
    shutil.copy(lab["dir"] / "images" / one, images / one)
    (images / "notes.png").write_text("not a photo")
    shape = tmp_path / "shape.json"
    shape.write_text(json.dumps({"keypoints_3d": kp3d.tolist(), "images": [clicks[one]]}))
    return {
        "missing image": (_write_points(tmp_path / "a.json", kp3d, {"nope.png": clicks[one]}), "nope.png"),
        "wrong shape": (shape, "'images' must be an object"),
        "count mismatch": (
            _write_points(tmp_path / "c.json", kp3d, {one: clicks[one][:7]}),
            "7 points, but keypoints_3d has 9",
        ),
        "non-image file": (
            _write_points(tmp_path / "d.json", kp3d, {one: clicks[one], "notes.png": clicks[one]}),
            "notes.png is not an image",
        ),
        "not json": (tmp_path / "not_an_image.png", "is not valid JSON"),
    }, images


@pytest.mark.parametrize("case", ["missing image", "wrong shape", "count mismatch", "non-image file", "not json"])
def test_bad_input_is_one_line_exit_2_and_nothing_written(lmo_labels, tmp_path, capsys, case):
    cases, images = _bad_inputs(lmo_labels, tmp_path)
    points, named = cases[case]
    out = tmp_path / "out"
    lab = {**lmo_labels, "dir": lmo_labels["dir"]}
    more = [f"images={images}"] if case == "non-image file" else []
    assert _run(lab, out, points, tmp_path, *more) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hvnet import-labels: ") and named in err[0], err
    assert not out.exists()


def test_labelme_and_cvat_exports_give_the_same_clicks(lmo_labels, tmp_path):
    names = [f"frame_{im}.png" for im in GOOD[:2]]
    kp_file = tmp_path / "kp.json"
    kp_file.write_text(json.dumps(lmo_labels["kp3d"].tolist()))
    hv = read_points_file(
        _write_points(tmp_path / "p.json", lmo_labels["kp3d"], {n: lmo_labels["clicks"][n] for n in names})
    )
    lm = tmp_path / "labelme"
    lm.mkdir()
    root = ET.Element("annotations")
    for n in names:
        shapes = [
            {"label": str(k), "points": [p], "shape_type": "point"}
            for k, p in enumerate(lmo_labels["clicks"][n])
            if k != 2
        ]
        (lm / f"{Path(n).stem}.json").write_text(json.dumps({"shapes": shapes, "imagePath": f"../images/{n}"}))
        el = ET.SubElement(root, "image", name=n, width=str(W), height=str(H))
        for k, p in enumerate(lmo_labels["clicks"][n]):
            if k != 2:
                ET.SubElement(el, "points", label=str(k), points=f"{p[0]:.6f},{p[1]:.6f}")
    ET.ElementTree(root).write(tmp_path / "cvat.xml")
    for other in (read_points_file(lm, kp_file), read_points_file(tmp_path / "cvat.xml", kp_file)):
        assert np.allclose(other.keypoints_3d, hv.keypoints_3d)
        assert sorted(other.images) == sorted(names)
        for n in names:
            assert np.all(np.isnan(other.images[n][2]))  # not clicked
            keep = np.arange(9) != 2
            assert np.allclose(other.images[n][keep], hv.images[n][keep], atol=1e-5)
    with pytest.raises(ValueError, match="keypoints_3d=FILE.json"):
        read_points_file(lm)


def test_clicks_on_a_distorted_photo_give_the_pose_through_dist(lmo_labels):
    name = f"frame_{GOOD[0]}.png"
    truth, K, kp3d = lmo_labels["truth"][name], lmo_labels["K"], lmo_labels["kp3d"]
    dist = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])
    rvec = cv2.Rodrigues(truth["R"])[0]
    uv = cv2.projectPoints(kp3d, rvec, truth["t"], K, dist)[0].reshape(-1, 2)
    pose = solve_label_pose(kp3d, uv, K, dist)
    assert pose.ok and pose.reprojection_px < 1e-3
    assert rotation_error_deg(pose.R, truth["R"]) < 1e-3
    assert np.linalg.norm(pose.t - truth["t"]) < 1e-2
    assert not np.allclose(solve_label_pose(kp3d, uv, K).t, truth["t"], atol=1.0)  # without dist: off


def test_fewer_than_four_clicks_are_refused():
    kp3d = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 100], [100, 100, 100]], float)
    uv = np.full((5, 2), np.nan)
    uv[:3] = [[10, 10], [50, 10], [10, 50]]
    pose = solve_label_pose(kp3d, uv, np.array([[500, 0, 100], [0, 500, 100], [0, 0, 1.0]]))
    assert pose.status == "too_few_points" and "3 clicked points" in pose.message


@pytest.mark.parametrize(
    ("setting", "named"),
    [("max_reproj_px=0.2", "> max_reproj_px 0.2"), ("distance_mm=[10,500]", "outside distance_mm [10, 500]")],
)
def test_an_implausible_pose_is_refused_naming_the_image_and_its_error(lmo_labels, tmp_path, capsys, setting, named):
    name = f"frame_{GOOD[0]}.png"
    points = _write_points(tmp_path / "p.json", lmo_labels["kp3d"], {name: lmo_labels["clicks"][name]})
    out = tmp_path / "out"
    assert _run(lmo_labels, out, points, tmp_path, setting) == 2
    captured = capsys.readouterr()
    refused = [line for line in captured.out.splitlines() if line.startswith(f"hvnet import-labels: {name}: refused")]
    assert len(refused) == 1 and named in refused[0] and " px" in refused[0]
    assert "nothing was written" in captured.err
    assert not out.exists()


def test_a_distorted_camera_file_and_a_mesh_in_metres_import_the_same_poses(lmo_labels, tmp_path, capsys):
    """The command end to end with a lens: the photos distorted with known coefficients (cv2.remap through the
    lens), the clicks where the lens puts the keypoints, the camera as a ROS camera_info YAML, the mesh as
    an OBJ in metres (units=m).  The poses are the ground truth within the same tolerance, and the written
    photos are the undistorted ones (pinhole, the dataset's camera)."""
    import trimesh

    from hvnet.geometry.camera_model import Camera

    lab = lmo_labels
    K, dist = lab["K"], np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])
    lens = Camera(K, dist, size=(H, W))
    src = lab["dir"] / "images"
    photos = tmp_path / "photos"
    photos.mkdir()
    names = [f"frame_{im}.png" for im in GOOD]
    clicks = {}
    for name in names:
        bgr = cv2.imread(str(src / name))
        cv2.imwrite(str(photos / name), lens.distort_image(bgr))
        truth = lab["truth"][name]
        rvec = cv2.Rodrigues(truth["R"])[0]
        uv = cv2.projectPoints(lab["kp3d"], rvec, truth["t"], K, dist)[0].reshape(-1, 2)
        clicks[name] = (uv + np.random.default_rng(1).normal(0.0, 1.0, uv.shape)).tolist()
    points = _write_points(tmp_path / "points.json", lab["kp3d"], clicks)
    cam = tmp_path / "camera_info.yaml"
    cam.write_text(
        f"image_width: {W}\nimage_height: {H}\ndistortion_model: plumb_bob\n"
        f"camera_matrix: {{rows: 3, cols: 3, data: {K.ravel().tolist()}}}\n"
        f"distortion_coefficients: {{rows: 1, cols: 5, data: {dist.tolist()}}}\n"
    )
    mesh = load_mesh(lab["mesh"])
    obj = tmp_path / "part.obj"
    trimesh.Trimesh(mesh.vertices / 1000.0, mesh.faces, process=False).export(obj)
    out = tmp_path / "out"
    rc = main(
        [
            "import-labels",
            f"images={photos}",
            f"points={points}",
            f"mesh={obj}",
            "units=m",
            f"camera={cam}",
            f"out_dir={out}",
            "render_backend=numpy",
            "overlays=false",
            f"hydra.run.dir={tmp_path / 'run'}",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    s = _scene(out)
    assert sorted(s["record"]["images"]) == sorted(names)
    for name, entry in s["record"]["images"].items():
        g = s["gt"][str(entry["im_id"])][0]
        truth = lab["truth"][name]
        assert rotation_error_deg(np.asarray(g["cam_R_m2c"]).reshape(3, 3), truth["R"]) < ROT_TOL_DEG, name
        assert np.linalg.norm(np.asarray(g["cam_t_m2c"]) - truth["t"]) < TRANS_TOL_MM, name
    written = load_mesh(out / "models" / "obj_000001.ply")
    np.testing.assert_allclose(written.vertices, mesh.vertices, atol=1e-3)  # stored in mm
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert abs(info["1"]["diameter"] - mesh_diameter(mesh.vertices)) < 0.5
    # a second import of the same folder with another unit is refused, nothing changed
    before = _files(out)
    rc = main(
        [
            "import-labels",
            f"images={photos}",
            f"points={points}",
            f"mesh={obj}",
            "units=mm",
            f"camera={cam}",
            f"out_dir={out}",
            "render_backend=numpy",
            f"hydra.run.dir={tmp_path / 'run2'}",
        ]
    )
    assert rc == 2 and "units" in capsys.readouterr().err
    assert _files(out) == before


@pytest.mark.slow
def test_hvnet_train_and_eval_read_the_imported_dataset(imported, tmp_path, capsys):
    """The imported folder is a dataset `hvnet train` trains on (one tiny epoch: its four photos split into
    training and validation) and `hvnet eval` scores (every photo; the one-step model finds no object)."""
    out = imported[0]
    run = tmp_path / "train"
    common = [f"data.root={out}", "data.split=train", "data.obj_id=1"]
    rc = main(
        [
            "train",
            "debug=smoke",
            *common,
            f"out_dir={run}",
            f"hydra.run.dir={tmp_path / 'hydra_train'}",
            "trainer.progress=false",
            "logger.enabled=false",
            "trainer.epochs=1",
            "trainer.limit_train_batches=1",
            "trainer.limit_val_batches=1",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    split = json.loads((run / "split.json").read_text())
    assert split["train_samples"] + split["val_samples"] == 4  # the four imported photos, nothing else
    ckpt = run / "checkpoints" / "last.pt"
    assert ckpt.is_file()
    ev = tmp_path / "eval"
    rc = main(["eval", f"ckpt={ckpt}", *common, f"out_dir={ev}", f"hydra.run.dir={tmp_path / 'hydra_eval'}"])
    assert rc == 0, capsys.readouterr().err
    metrics = json.loads((ev / "metrics.json").read_text())
    assert metrics["hvnet"]["num_images"] == metrics["hvnet"]["num_instances"] == 4  # every photo scored
