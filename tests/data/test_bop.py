"""hvnet.data.io.bop: the reader on the real LM-O files, writer -> reader round trips, errors."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from hvnet.data.io.bop import (
    BopFormatError,
    BopReader,
    BopWriter,
    bbox_from_mask,
    gt_entries_for_image,
    gt_info_entry,
    read_scene_gt,
    read_split_file,
    write_camera_json,
    write_image_files,
    write_models,
    write_scene_json,
)
from hvnet.data.io.mesh import Mesh, bbox_center, load_mesh, load_models_info, mesh_diameter
from hvnet.data.synth.objects import box_mesh
from hvnet.geometry import LINEMOD_K, euler_to_matrix, project

LMO_SCENE = "test/000002"


def _render_backend() -> str:
    """EGL when this machine has it (much faster on the LM-O meshes), else numpy;
    HVNET_REQUIRE_EGL=1 makes a missing EGL an error instead of a fallback."""
    from hvnet.data.render import available_backends

    if "egl" in available_backends():
        return "egl"
    if os.environ.get("HVNET_REQUIRE_EGL") == "1":
        pytest.fail("HVNET_REQUIRE_EGL=1 but the EGL render backend is unavailable")
    return "numpy"


@pytest.fixture(scope="module")
def lmo(lmo_root):
    return BopReader(lmo_root, split="test", render_backend=_render_backend())


@pytest.fixture(scope="module")
def lmo_raw(lmo_root):
    d = lmo_root / LMO_SCENE
    return {
        name: json.loads((d / f"{name}.json").read_text()) for name in ("scene_gt", "scene_camera", "scene_gt_info")
    }


# --------------------------------------------------------------------------- real LM-O


def test_lmo_all_images_with_k_and_size(lmo, lmo_raw, lmo_root):
    assert len(lmo.images) == 150
    assert len(lmo) == sum(len(v) for v in lmo_raw["scene_gt"].values()) == 1162
    assert [im.im_id for im in lmo.images] == sorted(int(k) for k in lmo_raw["scene_gt"])
    cam = json.loads((lmo_root / "camera.json").read_text())
    for im in lmo.images:
        np.testing.assert_array_equal(im.K, np.array(lmo_raw["scene_camera"][str(im.im_id)]["cam_K"]).reshape(3, 3))
        np.testing.assert_allclose(im.K, LINEMOD_K)
        assert (im.width, im.height) == (cam["width"], cam["height"]) == (640, 480)
        assert im.depth_path is None and im.depth_scale == 1.0
        assert im.rgb_path == lmo_root / LMO_SCENE / "rgb" / f"{im.im_id:06d}.png"
        rgb = lmo.load_rgb(im)
        assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    # RGB order: the file's BGR channels reversed
    bgr = cv2.imread(str(lmo.images[0].rgb_path))
    np.testing.assert_array_equal(lmo.load_rgb(lmo.images[0]), bgr[:, :, ::-1])
    # poses as in the JSON, t in mm
    im = lmo.images[7]
    for ann, raw in zip(im.annotations, lmo_raw["scene_gt"][str(im.im_id)], strict=True):
        np.testing.assert_array_equal(ann.R_m2c, np.reshape(raw["cam_R_m2c"], (3, 3)))
        np.testing.assert_array_equal(ann.t_m2c, raw["cam_t_m2c"])
        assert ann.obj_id == raw["obj_id"]


def test_lmo_object_and_visibility_filters(lmo_root, lmo_raw):
    raw_gt, raw_info = lmo_raw["scene_gt"], lmo_raw["scene_gt_info"]
    r = BopReader(lmo_root, obj_ids=[1, 9], min_visib_fract=0.3)
    want = [
        (int(k), g)
        for k in raw_gt
        for g, (gt, inf) in enumerate(zip(raw_gt[k], raw_info[k], strict=True))
        if gt["obj_id"] in (1, 9) and inf["visib_fract"] >= 0.3
    ]
    got = [(r.images[i].im_id, r.images[i].annotations[a].gt_index) for i, a in r.samples]
    assert sorted(got) == sorted(want) and 0 < len(got) < 300
    assert r.object_ids == [1, 9]
    # image ids and a split file select images
    r2 = BopReader(lmo_root, image_ids=[3, (2, 8), 99999])
    assert [im.im_id for im in r2.images] == [3, 8]
    targets = json.loads((lmo_root / "test_targets_bop19.json").read_text())
    r3 = BopReader(lmo_root, split_file=lmo_root / "test_targets_bop19.json")
    assert len(r3) == sum(t["inst_count"] for t in targets)  # one instance per object in LM-O
    with pytest.raises(FileNotFoundError, match="scene"):
        BopReader(lmo_root, scenes=[7])


def test_lmo_sample_and_keypoints(lmo):
    s = lmo.get_sample(0)
    assert s.rgb.shape == (480, 640, 3) and s.mask.dtype == bool and s.mask_full.dtype == bool
    assert s.depth is None and s.obj_id == 1 and s.meta["im_id"] == 3 and s.meta["gt_index"] == 0
    assert s.mask.sum() > 0 and not np.any(s.mask & ~s.mask_full)
    kp = lmo.keypoints_3d(1)
    assert kp.shape == (9, 3)
    np.testing.assert_allclose(kp[-1], bbox_center(lmo.mesh(1).vertices))
    info = lmo.models_info
    assert sorted(info) == [1, 5, 6, 8, 9, 10, 11, 12] and info[10]["symmetries_discrete"]


def test_lmo_rendered_visible_masks_vs_bop_gt_info(lmo):
    """Rendered masks (no depth files in this data, so no depth test: see
    test_rendered_visible_mask_is_depth_tested_against_the_depth_image) against BOP's
    depth-tested gt_info.

    Measured on all 1162 instances (EGL): rendered visible count − px_count_visib
    is +5.5 % (median), |difference| < 25 % for 77 %, rendered >= 0.7 · BOP for
    99.6 %, and the rendered visible box covers 98.6 % (median) of bbox_visib.
    The visible mask knows only the annotated objects, so it is larger where the
    un-annotated benchvise or clutter occludes (eggbox 10 and glue 11: +19 % / +10 %
    median), smaller where BOP's depth test (15 mm tolerance, missing depth = visible)
    counts pixels of a touching occluder as visible.  Here: every 10th image (every
    15th with the slower numpy renderer).
    """
    rel, cover, n = [], [], 0
    step = 10 if lmo.render_backend == "egl" else 15
    for i in range(0, len(lmo.images), step):
        im = lmo.images[i]
        for ann in im.annotations:
            full, vis = lmo.masks(im, ann)
            n += 1
            assert not np.any(vis & ~full), "visible mask outside the full silhouette"
            assert vis.sum() <= full.sum()
            if ann.px_count_visib == 0:
                continue
            rel.append((vis.sum() - ann.px_count_visib) / ann.px_count_visib)
            bx, by, bw, bh = ann.bbox_visib
            box = np.zeros_like(vis)
            box[by : by + bh + 1, bx : bx + bw + 1] = True
            rx, ry, rw, rh = bbox_from_mask(vis)
            rbox = np.zeros_like(vis)
            if rx >= 0:
                rbox[ry : ry + rh + 1, rx : rx + rw + 1] = True
            cover.append((box & rbox).sum() / box.sum())
    rel, cover = np.array(rel), np.array(cover)
    print(
        f"\n{n} instances: visible px vs px_count_visib: median {np.median(rel):+.3f}, "
        f"median |.| {np.median(np.abs(rel)):.3f}, min {rel.min():+.3f}, max {rel.max():+.3f}; "
        f"bbox_visib coverage median {np.median(cover):.3f}, min {cover.min():.3f}"
    )
    assert n > 70
    assert np.median(np.abs(rel)) < 0.15
    assert np.mean(np.abs(rel) < 0.25) > 0.7
    assert np.mean(rel > -0.3) > 0.97
    assert np.median(cover) > 0.9 and np.mean(cover > 0.8) > 0.9


# --------------------------------------------------------------------------- writer round trip


def _box_mesh(sx, sy, sz) -> Mesh:
    """A box of half sizes (sx, sy, sz) mm about the origin."""
    return box_mesh((0.0, 0.0, 0.0), (2 * sx, 2 * sy, 2 * sz))


def _rect(shape, x0, y0, x1, y1):
    m = np.zeros(shape, bool)
    m[y0 : y1 + 1, x0 : x1 + 1] = True
    return m


def test_bbox_and_gt_info_by_hand():
    shape = (40, 60)
    full = _rect(shape, 5, 10, 14, 19)  # 10 x 10 = 100 px
    visib = _rect(shape, 5, 10, 14, 14)  # top half, 50 px
    assert bbox_from_mask(full) == [5, 10, 9, 9]  # BOP: w = x_max - x_min
    assert bbox_from_mask(np.zeros(shape)) == [-1, -1, -1, -1]
    depth = np.full(shape, 800.0)
    depth[10:12, 5:15] = 0.0  # 20 silhouette pixels without a measurement
    e = gt_info_entry(full, visib, depth)
    assert e == {
        "bbox_obj": [5, 10, 9, 9],
        "bbox_visib": [5, 10, 9, 4],
        "px_count_all": 100,
        "px_count_valid": 80,
        "px_count_visib": 50,
        "visib_fract": 0.5,
    }
    # nothing visible: BOP writes no bbox_obj either
    e = gt_info_entry(full, np.zeros(shape, bool))
    assert e["bbox_obj"] == [-1, -1, -1, -1] and e["visib_fract"] == 0.0 and e["px_count_valid"] == 100
    # truncated object: the whole-silhouette count and box given from a larger render
    e = gt_info_entry(full, visib, px_count_all=400, bbox_obj=[-10, 10, 24, 9])
    assert e["visib_fract"] == 50 / 400 and e["bbox_obj"] == [-10, 10, 24, 9]
    assert gt_info_entry(np.zeros(shape), np.zeros(shape))["visib_fract"] == 0.0
    with pytest.raises(ValueError, match="outside mask_full"):
        gt_info_entry(visib, full)


def _write_dataset(root: Path, with_depth=True):
    """2 images x 2 boxes with hand-made masks and depth; returns what was written."""
    K = np.array([[500.0, 0.0, 40.5], [0.0, 510.0, 30.25], [0.0, 0.0, 1.0]])
    shape = (60, 80)
    rng = np.random.default_rng(3)
    meshes = {3: _box_mesh(20, 10, 5), 7: _box_mesh(8, 8, 30)}
    written = {}
    with BopWriter(root, split="train_pbr", scene_id=4) as w:
        for im_id in (0, 5):
            objects = []
            for k, obj_id in enumerate((3, 7)):
                R = euler_to_matrix(rng.uniform(-180, 180, 3))
                t = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(500, 900)])
                full = _rect(shape, 10 + 30 * k, 5 + im_id, 30 + 30 * k, 40)
                visib = full & ~_rect(shape, 0, 0, 79, 12 + im_id)
                objects.append({"obj_id": obj_id, "R_m2c": R, "t_m2c": t, "mask_full": full, "mask_visib": visib})
            depth = np.round(rng.uniform(0, 3000, shape) / 0.1) * 0.1 if with_depth else None
            rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
            w.write_image(im_id, rgb, K, objects, depth=depth, depth_scale=0.1)
            written[im_id] = (rgb, depth, objects)
    write_models(
        root,
        meshes,
        keypoints={3: np.arange(12.0).reshape(4, 3)},
        symmetries={7: {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}},
    )
    write_camera_json(root, K, shape[1], shape[0], depth_scale=0.1)
    return K, meshes, written


def test_writer_reader_round_trip(tmp_path):
    K, meshes, written = _write_dataset(tmp_path)
    sdir = tmp_path / "train_pbr" / "000004"
    assert {p.name for p in sdir.iterdir()} == {
        "rgb",
        "depth",
        "mask",
        "mask_visib",
        "scene_camera.json",
        "scene_gt.json",
        "scene_gt_info.json",
    }
    assert not [p for p in tmp_path.rglob("*.tmp")] and not [p for p in tmp_path.rglob(".*")]
    d16 = cv2.imread(str(sdir / "depth" / "000005.png"), cv2.IMREAD_UNCHANGED)
    assert d16.dtype == np.uint16
    np.testing.assert_array_equal(d16, np.round(written[5][1] / 0.1).astype(np.uint16))

    r = BopReader(tmp_path, split="train_pbr")
    assert len(r.images) == 2 and len(r) == 4
    for im in r.images:
        rgb, depth, objects = written[im.im_id]
        np.testing.assert_array_equal(im.K, K)
        assert (im.width, im.height, im.scene_id, im.depth_scale) == (80, 60, 4, 0.1)
        np.testing.assert_array_equal(r.load_rgb(im), rgb)
        np.testing.assert_allclose(r.load_depth(im), depth, atol=1e-3)
        for ann, o in zip(im.annotations, objects, strict=True):
            assert ann.obj_id == o["obj_id"]
            np.testing.assert_array_equal(ann.R_m2c, o["R_m2c"])  # JSON floats round-trip exactly
            np.testing.assert_array_equal(ann.t_m2c, o["t_m2c"])
            full, vis = r.masks(im, ann)
            np.testing.assert_array_equal(full, o["mask_full"])
            np.testing.assert_array_equal(vis, o["mask_visib"])
            n_all, n_vis = o["mask_full"].sum(), o["mask_visib"].sum()
            assert (ann.px_count_all, ann.px_count_visib) == (n_all, n_vis)
            assert ann.visib_fract == pytest.approx(n_vis / n_all)
            assert ann.px_count_valid == np.count_nonzero(o["mask_full"] & (depth > 0))
            assert list(ann.bbox_obj) == bbox_from_mask(o["mask_full"])
            assert list(ann.bbox_visib) == bbox_from_mask(o["mask_visib"])
    s = r.get_sample(3)
    assert s.meta["im_id"] == 5 and s.meta["gt_index"] == 1 and s.obj_id == 7 and s.depth.dtype == np.float32
    # models, models_info, keypoints
    info = load_models_info(tmp_path / "models" / "models_info.json")
    for obj_id, m in meshes.items():
        assert info[obj_id]["diameter"] == pytest.approx(mesh_diameter(m.vertices))
        assert info[obj_id]["min_x"] == m.vertices[:, 0].min() and info[obj_id]["size_z"] == np.ptp(m.vertices[:, 2])
        np.testing.assert_allclose(load_mesh(tmp_path / "models" / f"obj_{obj_id:06d}.ply").vertices, m.vertices)
    np.testing.assert_allclose(info[7]["symmetries_continuous"][0]["axis"], [0, 0, 1])
    np.testing.assert_array_equal(r.keypoints_3d(3), np.arange(12.0).reshape(4, 3))  # keypoints_3d.json
    fps = r.keypoints_3d(7)  # not in the file: FPS 8 + centre
    assert fps.shape == (9, 3) and np.allclose(fps[-1], 0.0)
    r2 = BopReader(tmp_path, split="train_pbr", keypoints={3: np.ones((5, 3))})
    np.testing.assert_array_equal(r2.keypoints_3d(3), np.ones((5, 3)))
    # visibility filter from scene_gt_info.json
    fr = [o["mask_visib"].sum() / o["mask_full"].sum() for im in (0, 5) for o in written[im][2]]
    thr = float(np.median(fr))
    r3 = BopReader(tmp_path, split="train_pbr", min_visib_fract=thr)
    assert len(r3) == sum(f >= thr for f in fr)


def test_worker_functions_match_writer(tmp_path):
    """Workers write image files and return JSON entries; the parent writes the JSON."""
    _write_dataset(tmp_path / "a", with_depth=False)
    rng = np.random.default_rng(3)  # replay the same draws as _write_dataset
    K = np.array([[500.0, 0.0, 40.5], [0.0, 510.0, 30.25], [0.0, 0.0, 1.0]])
    shape = (60, 80)
    cams, gts, infos = {}, {}, {}
    sdir = tmp_path / "b" / "train_pbr" / "000004"
    for im_id in (0, 5):
        objects = []
        for k, obj_id in enumerate((3, 7)):
            R = euler_to_matrix(rng.uniform(-180, 180, 3))
            t = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(500, 900)])
            full = _rect(shape, 10 + 30 * k, 5 + im_id, 30 + 30 * k, 40)
            objects.append(
                {
                    "obj_id": obj_id,
                    "R_m2c": R,
                    "t_m2c": t,
                    "mask_full": full,
                    "mask_visib": full & ~_rect(shape, 0, 0, 79, 12 + im_id),
                }
            )
        rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
        write_image_files(sdir, im_id, rgb, objects)
        cams[im_id], gts[im_id], infos[im_id] = gt_entries_for_image(K, objects, depth_scale=0.1)
    write_scene_json(sdir, cams, gts, infos)
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        a = (tmp_path / "a" / "train_pbr" / "000004" / name).read_text()
        assert (sdir / name).read_text() == a
    with pytest.raises(ValueError, match="same image ids"):
        write_scene_json(sdir, cams, gts, {0: infos[0]})


# --------------------------------------------------------------------------- rendered masks, errors


def test_rendered_masks_and_visib_without_gt_info(tmp_path):
    """A scene without mask files and scene_gt_info.json: masks and visib_fract are rendered."""
    from hvnet.data.render import render, render_scene

    K = np.array([[400.0, 0.0, 47.5], [0.0, 400.0, 35.5], [0.0, 0.0, 1.0]])
    W, H = 96, 72
    meshes = {1: _box_mesh(15, 15, 15), 2: _box_mesh(10, 25, 10)}
    poses = [
        (1, euler_to_matrix([20, 30, 10]), np.array([0.0, 0.0, 500.0])),
        (2, euler_to_matrix([0, 0, 15]), np.array([10.0, 5.0, 400.0])),  # in front of object 1
        (1, euler_to_matrix([5, 5, 5]), np.array([-60.0, 0.0, 500.0])),
    ]  # half out of view
    objs = [(meshes[o], R, t) for o, R, t in poses]
    inst = render_scene(objs, K, W, H, backend="numpy")["instance"]
    objects = [
        {
            "obj_id": o,
            "R_m2c": R,
            "t_m2c": t,
            "mask_full": render(meshes[o], K, R, t, W, H, backend="numpy")["mask"],
            "mask_visib": inst == k,
        }
        for k, (o, R, t) in enumerate(poses)
    ]
    with BopWriter(tmp_path, split="test", scene_id=1) as w:
        w.write_image(3, np.zeros((H, W, 3), np.uint8), K, objects)
    write_models(tmp_path, meshes)
    sdir = tmp_path / "test" / "000001"
    written_info = json.loads((sdir / "scene_gt_info.json").read_text())["3"]
    for sub in ("mask", "mask_visib"):
        for p in (sdir / sub).iterdir():
            p.unlink()
    (sdir / "scene_gt_info.json").unlink()

    r = BopReader(tmp_path, render_backend="numpy")
    im = r.images[0]
    assert r.scene_has_gt_info == {1: False}
    for ann, o in zip(im.annotations, objects, strict=True):
        full, vis = r.masks(im, ann)
        np.testing.assert_array_equal(full, o["mask_full"])
        np.testing.assert_array_equal(vis, o["mask_visib"])
    with pytest.raises(FileNotFoundError):
        BopReader(tmp_path, mask_source="files").get_sample(0)
    info = r.rendered_gt_info(0)
    for got, want, _obj in zip(info, written_info, objects, strict=True):
        assert got["px_count_visib"] == want["px_count_visib"]
        assert got["bbox_visib"] == want["bbox_visib"]
    # in-view objects: the uncropped count equals the in-image count
    assert info[0]["px_count_all"] == written_info[0]["px_count_all"]
    assert info[0]["bbox_obj"] == written_info[0]["bbox_obj"]
    # the truncated one counts its whole silhouette, beyond the image: the box is convex, so
    # its silhouette is the convex hull of its projected corners; count pixel centres inside
    _, R2, t2 = poses[2]
    hull = cv2.convexHull(project(meshes[1].vertices, K, R2, t2).astype(np.float32))
    xs, ys = np.meshgrid(np.arange(-100, W + 100), np.arange(-100, H + 100))
    inside = np.array(
        [
            cv2.pointPolygonTest(hull, (float(x), float(y)), False) > 0
            for x, y in zip(xs.ravel(), ys.ravel(), strict=True)
        ]
    ).reshape(xs.shape)
    assert info[2]["px_count_all"] > 1.5 * written_info[2]["px_count_all"]
    assert abs(info[2]["px_count_all"] - inside.sum()) <= 3
    want_box = [int(xs[inside].min()), int(ys[inside].min()), int(np.ptp(xs[inside])), int(np.ptp(ys[inside]))]
    assert want_box[0] < 0
    np.testing.assert_allclose(info[2]["bbox_obj"], want_box, atol=1)
    # min_visib_fract without gt_info: visib_fract from rendered masks
    fr = [x["visib_fract"] for x in info]
    r2 = BopReader(tmp_path, min_visib_fract=0.5, render_backend="numpy")
    assert [a for _, a in r2.samples] == [k for k, f in enumerate(fr) if f >= 0.5]
    assert 0 < len(r2) < 3


def test_format_errors_name_file_and_field(tmp_path):
    _write_dataset(tmp_path, with_depth=False)
    sdir = tmp_path / "train_pbr" / "000004"
    gt = json.loads((sdir / "scene_gt.json").read_text())
    gt["5"][1]["cam_R_m2c"] = gt["5"][1]["cam_R_m2c"][:8]
    (sdir / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(BopFormatError, match=r"scene_gt\.json: image 5, gt 1, cam_R_m2c: must have 9 numbers, got 8"):
        BopReader(tmp_path, split="train_pbr")
    gt["5"][1]["cam_R_m2c"] = (np.eye(3) * 1.1).reshape(-1).tolist()
    (sdir / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(BopFormatError, match=r"image 5, gt 1, cam_R_m2c: not a rotation matrix"):
        read_scene_gt(sdir / "scene_gt.json")
    gt["5"][1]["cam_R_m2c"] = np.eye(3).reshape(-1).tolist()
    gt["5"][1]["cam_t_m2c"] = [1.0, float("nan"), 3.0]
    (sdir / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(BopFormatError, match=r"image 5, gt 1, cam_t_m2c: must be finite"):
        read_scene_gt(sdir / "scene_gt.json")
    (sdir / "scene_gt.json").write_text("{")
    with pytest.raises(BopFormatError, match="not valid JSON"):
        read_scene_gt(sdir / "scene_gt.json")
    with pytest.raises(ValueError, match="mask_source"):
        BopReader(tmp_path, split="train_pbr", mask_source="maybe")
    with pytest.raises(FileNotFoundError):
        BopReader(tmp_path, split="val")


def test_split_files(tmp_path):
    txt = tmp_path / "split.txt"
    txt.write_text("2/3\n# comment\n\n000008\n2/3\nrgb/000017.png\n")
    assert read_split_file(txt) == ([(2, 3), (None, 8), (None, 17)], None)
    js = tmp_path / "targets.json"
    js.write_text(
        json.dumps(
            [
                {"scene_id": 2, "im_id": 3, "obj_id": 1, "inst_count": 1},
                {"scene_id": 2, "im_id": 3, "obj_id": 5, "inst_count": 1},
            ]
        )
    )
    assert read_split_file(js) == ([(2, 3)], {(2, 3): {1, 5}})
    bad = tmp_path / "bad.txt"
    bad.write_text("3\nthree\n")
    with pytest.raises(BopFormatError, match="line 2"):
        read_split_file(bad)


# --------------------------------------------------------------------------- the scene's image size


def _three_image_scene(root: Path, camera_json: bool) -> Path:
    """3 images (ids 0, 1, 2) of one box at 80 × 60 with mask files; returns the scene folder."""
    K = np.array([[300.0, 0.0, 39.5], [0.0, 300.0, 29.5], [0.0, 0.0, 1.0]])
    shape = (60, 80)
    rng = np.random.default_rng(5)
    with BopWriter(root, split="test", scene_id=1) as w:
        for im_id in range(3):
            full = _rect(shape, 20 + im_id, 15, 55, 45)
            obj = {
                "obj_id": 1,
                "R_m2c": np.eye(3),
                "t_m2c": np.array([0.0, 0.0, 600.0]),
                "mask_full": full,
                "mask_visib": full,
            }
            w.write_image(im_id, rng.integers(0, 256, (*shape, 3), dtype=np.uint8), K, [obj])
    write_models(root, {1: _box_mesh(30, 30, 30)})
    if camera_json:
        write_camera_json(root, K, shape[1], shape[0])
    return root / "test" / "000001"


@pytest.mark.parametrize("camera_json", [True, False])
def test_an_odd_size_first_image_is_the_bad_sample_not_the_scene_size(tmp_path, camera_json):
    """The scene's size came from the first wanted image: a wrong-size first image made every
    correct image fail and the wrong one load.  Now camera.json's size, or most images' size."""
    from hvnet.data.samples.dataset import KeypointDataset

    sdir = _three_image_scene(tmp_path, camera_json)
    cv2.imwrite(str(sdir / "rgb" / "000000.png"), np.zeros((30, 40, 3), np.uint8))
    r = BopReader(tmp_path, split="test", render_backend="numpy")
    assert {(im.width, im.height) for im in r.images} == {(80, 60)}
    with pytest.raises(ValueError, match=r"000000\.png: image size 40x30 != scene size 80x60"):
        r.get_sample(0)
    assert r.get_sample(1).rgb.shape == r.get_sample(2).rgb.shape == (60, 80, 3)
    ds = KeypointDataset(r, on_error="skip", train=False, dense_targets=False)
    assert int(ds[0]["index"]) == 1 and ds.skipped == 1
    assert int(ds[2]["index"]) == 2 and ds.skipped == 1
    problems = [str(p) for p in check_dataset_of(tmp_path)]
    assert "test/000001/rgb/000000.png: size: 40x30 != " in problems[0]  # the odd one, not the others
    assert all("/000000" in q for q in problems)


@pytest.mark.parametrize("camera_json", [True, False])
def test_a_zero_byte_first_image_does_not_stop_reading(tmp_path, camera_json):
    from hvnet.data.samples.dataset import KeypointDataset

    sdir = _three_image_scene(tmp_path, camera_json)
    (sdir / "rgb" / "000000.png").write_bytes(b"")
    r = BopReader(tmp_path, split="test", render_backend="numpy")
    assert len(r) == 3 and {(im.width, im.height) for im in r.images} == {(80, 60)}
    with pytest.raises(ValueError, match=r"000000\.png: not a readable image"):
        r.get_sample(0)
    ds = KeypointDataset(r, on_error="skip", train=False, dense_targets=False)
    assert int(ds[0]["index"]) == 1 and ds.skipped == 1
    # every image unreadable and no camera.json: an error naming the folder
    if not camera_json:
        for p in (sdir / "rgb").iterdir():
            p.write_bytes(b"")
        with pytest.raises(ValueError, match=r"rgb: no readable rgb image"):
            BopReader(tmp_path, split="test")


def check_dataset_of(root):
    from hvnet.data.io.check import check_dataset

    return check_dataset(root)


def test_image_size_reads_png_and_jpeg_headers(tmp_path):
    from hvnet.data.io.bop import consensus_size, image_size

    img = np.random.default_rng(0).integers(0, 255, (37, 53, 3), np.uint8)
    for ext in (".png", ".jpg", ".tif"):
        cv2.imwrite(str(tmp_path / f"a{ext}"), img)
        assert image_size(tmp_path / f"a{ext}") == (53, 37)
    cv2.imwrite(str(tmp_path / "p.jpg"), img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert image_size(tmp_path / "p.jpg") == (53, 37)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ValueError, match="empty file"):
        image_size(tmp_path / "empty.png")
    cv2.imwrite(str(tmp_path / "b.png"), img[:10])
    paths = [tmp_path / n for n in ("b.png", "empty.png", "a.png", "a.jpg")]
    assert consensus_size(paths) == (53, 37) and consensus_size([tmp_path / "empty.png"]) is None


# --------------------------------------------------------------------------- depth test of rendered visible masks


def _occluded_scene(root: Path):
    """One annotated box behind an un-annotated one, the depth image rendering both; no mask
    files, no scene_gt_info.json: the reader renders the masks.  Returns (K, full silhouette,
    true visible mask, where depth was measured)."""
    from hvnet.data.render import render, render_scene

    K = np.array([[400.0, 0.0, 47.5], [0.0, 400.0, 35.5], [0.0, 0.0, 1.0]])
    W, H = 96, 72
    obj, occluder = _box_mesh(40, 30, 20), _box_mesh(15, 40, 5)
    pose = (euler_to_matrix([10, 20, 5]), np.array([0.0, 0.0, 600.0]))
    occ_pose = (np.eye(3), np.array([-20.0, 0.0, 350.0]))
    both = render_scene([(obj, *pose), (occluder, *occ_pose)], K, W, H, backend="numpy")
    truth = both["instance"] == 0
    full = render(obj, K, *pose, W, H, backend="numpy")["mask"]
    depth = both["depth"].astype(np.float64)
    depth[5, :] = 0.0  # a row without measurements: visible where the object is (BOP)
    with BopWriter(root, split="test", scene_id=0) as w:
        w.write_image(
            0,
            np.zeros((H, W, 3), np.uint8),
            K,
            [{"obj_id": 1, "R_m2c": pose[0], "t_m2c": pose[1], "mask_full": full, "mask_visib": truth}],
            depth=depth,
            depth_scale=0.1,
        )
    write_models(root, {1: obj})
    sdir = root / "test" / "000000"
    for p in [*(sdir / "mask").iterdir(), *(sdir / "mask_visib").iterdir(), sdir / "scene_gt_info.json"]:
        p.unlink()
    return K, full, truth, (depth > 0)


def test_rendered_visible_mask_is_depth_tested_against_the_depth_image(tmp_path):
    """An un-annotated occluder is in the depth image only: without the depth test the whole
    silhouette counts as visible, with it (BOP's 15 mm rule) the occluded part does not."""
    from hvnet.data.io.bop import VISIB_DELTA_MM, depth_visible

    K, full, truth, measured = _occluded_scene(tmp_path)
    want = truth | (full & ~measured)  # no measurement: visible
    assert 0.3 * full.sum() < (full & ~truth).sum()  # the occluder hides much of the object
    plain = BopReader(tmp_path, render_backend="numpy", visib_delta_mm=None)
    tested = BopReader(tmp_path, render_backend="numpy")
    assert tested.visib_delta_mm == VISIB_DELTA_MM == 15.0
    im = tested.images[0]
    vis_plain = plain.masks(plain.images[0], plain.images[0].annotations[0])[1]
    full_t, vis = tested.masks(im, im.annotations[0])
    np.testing.assert_array_equal(full_t, full)
    np.testing.assert_array_equal(vis_plain, full)  # no depth test: the occluder is unknown
    assert np.count_nonzero(vis ^ want) <= 2  # depth quantised to 0.1 mm: a pixel at an edge may flip
    info = tested.rendered_gt_info(0)[0]
    assert abs(info["px_count_visib"] - int(want.sum())) <= 2
    assert info["px_count_valid"] == int((full & measured).sum())
    assert "px_count_valid" not in plain.rendered_gt_info(0)[0]
    r = BopReader(tmp_path, render_backend="numpy", min_visib_fract=0.9)  # visib_fract from the depth test too
    assert (
        len(r) == 0 and len(BopReader(tmp_path, render_backend="numpy", visib_delta_mm=None, min_visib_fract=0.9)) == 1
    )
    # the rule itself: within the tolerance behind, in front, or unmeasured -> visible
    dm = np.array([[500.0, 500.0, 500.0, 500.0, 0.0]])
    dt = np.array([[486.0, 484.0, 900.0, 0.0, 300.0]])
    K1 = np.array([[1e6, 0.0, 0.0], [0.0, 1e6, 0.0], [0.0, 0.0, 1.0]])  # rays ≈ the optical axis
    np.testing.assert_array_equal(depth_visible(dm, dt, K1), [[True, False, True, True, False]])
    np.testing.assert_array_equal(depth_visible(dm, dt, K1, delta_mm=20.0), [[True, True, True, True, False]])
    with pytest.raises(ValueError, match="visib_delta_mm"):
        BopReader(tmp_path, visib_delta_mm=-1.0)
