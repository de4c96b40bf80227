"""`hvnet synth`: a complete, readable, deterministic BOP dataset; the HVNet paper's sequence."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from hvnet.data.io.bop import BopReader
from hvnet.data.io.check import check_dataset
from hvnet.data.render import available_backends
from hvnet.data.synth.backgrounds import PROCEDURAL_KINDS, FolderBackgrounds, add_depth_noise, procedural_background
from hvnet.data.synth.config import SynthConfig, synth_config
from hvnet.data.synth.scenes import (
    LIGHTING_PRESETS,
    jitter_poses,
    look_at_pose,
    sample_euler_pose,
    sample_view_pose,
    sequence_poses,
    synthesize,
)
from hvnet.geometry import LINEMOD_K, project


def small_cfg(out_dir, **overrides):
    """configs/synth.yaml at 160×120 (LINEMOD K scaled by 1/4)."""
    ov = [
        f"out_dir={out_dir}",
        "width=160",
        "height=120",
        "camera.fx=143.1",
        "camera.fy=143.4",
        "camera.cx=81.3",
        "camera.cy=60.5",
        "progress=false",
        "workers=1",
    ]
    ov += [f"{k}={v}" for k, v in overrides.items()]
    return synth_config(ov)


@pytest.fixture(scope="module")
def ring_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ring")
    summary = synthesize(small_cfg(out, num_images=6, seed=3, **{"distractors.occluder_prob": 1.0}))
    return out, summary


def test_synth_writes_a_bop_dataset_the_reader_reads_back(ring_dataset):
    out, summary = ring_dataset
    assert summary["num_images"] == 6
    for rel in (
        "models/models_info.json",
        "models/obj_000001.ply",
        "keypoints_3d.json",
        "camera.json",
        "preview.png",
        "train/000000/scene_gt.json",
        "train/000000/scene_camera.json",
        "train/000000/scene_gt_info.json",
    ):
        assert (out / rel).is_file(), rel
    reader = BopReader(out, split="train", mask_source="files")
    assert len(reader) == 6
    gt = json.loads((out / "train/000000/scene_gt.json").read_text())
    kp = json.loads((out / "keypoints_3d.json").read_text())
    assert np.asarray(kp["1"]).shape == (9, 3)
    for i in range(6):
        s = reader.get_sample(i)
        assert s.rgb.shape == (120, 160, 3) and s.depth is not None
        np.testing.assert_allclose(s.R_m2c, np.reshape(gt[str(i)][0]["cam_R_m2c"], (3, 3)))
        assert s.mask.sum() > 0 and not np.any(s.mask & ~s.mask_full)
        # Depth on the visible mask is the object's (noise: σ ≈ 1 mm at 1 m, grows with z²).
        z = project(np.zeros((1, 3)), s.K, s.R_m2c, s.t_m2c)  # noqa: F841 (just checks the pose projects)
        d = s.depth[s.mask & (s.depth > 0)]
        assert np.all(np.abs(d - np.median(d)) < reader.models_info[1]["diameter"])
    assert check_dataset(out) == []


def test_gt_info_is_consistent_with_the_masks(ring_dataset):
    out, _ = ring_dataset
    info = json.loads((out / "train/000000/scene_gt_info.json").read_text())
    for im, entries in info.items():
        e = entries[0]
        visib = cv2.imread(str(out / f"train/000000/mask_visib/{int(im):06d}_000000.png"), cv2.IMREAD_GRAYSCALE) > 0
        assert e["px_count_visib"] == int(visib.sum())
        assert 0 < e["visib_fract"] <= 1
        assert e["px_count_all"] >= e["px_count_visib"]
        ys, xs = np.nonzero(visib)
        assert e["bbox_visib"] == [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]
    # An occluder in front of the object in every image: some images lose part of the object.
    assert min(e[0]["visib_fract"] for e in info.values()) < 0.98


def test_synth_is_deterministic_and_independent_of_workers(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    synthesize(small_cfg(a, num_images=3, seed=11, object="shore_plug", lighting="halogen"))
    synthesize(small_cfg(b, num_images=3, seed=11, object="shore_plug", lighting="halogen", workers=2))
    for i in range(3):
        for sub, ext in (("rgb", "png"), ("depth", "png"), ("mask_visib", "png")):
            name = f"{i:06d}.{ext}" if sub != "mask_visib" else f"{i:06d}_000000.png"
            ia = cv2.imread(str(a / "train/000000" / sub / name), cv2.IMREAD_UNCHANGED)
            ib = cv2.imread(str(b / "train/000000" / sub / name), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(ia, ib)
    assert (a / "train/000000/scene_gt.json").read_text() == (b / "train/000000/scene_gt.json").read_text()


def test_sequence_mode_is_the_hvnet_paper_translation_sequence(tmp_path):
    synthesize(
        small_cfg(
            tmp_path,
            sequence=True,
            object="docking_ring",
            **{"distractors.count": "[0,0]", "distractors.occluder_prob": 0.0},
        )
    )
    gt = json.loads((tmp_path / "train/000000/scene_gt.json").read_text())
    seq = json.loads((tmp_path / "train/000000/sequence.json").read_text())
    assert len(gt) == 40 and seq["step_mm"] == 10.0
    t = np.array([gt[str(i)][0]["cam_t_m2c"] for i in range(40)])
    R = np.array([gt[str(i)][0]["cam_R_m2c"] for i in range(40)])
    np.testing.assert_allclose(np.diff(t, axis=0), [[0, 0, -10.0]] * 39, atol=1e-9)  # camera moves +10 mm along Z
    np.testing.assert_allclose(R, np.broadcast_to(R[0], R.shape))
    np.testing.assert_allclose(np.array(seq["offsets_real_mm"]), t - t[0], atol=1e-9)


def test_sequence_poses_refuses_to_pass_the_object():
    with pytest.raises(ValueError, match="too close"):
        sequence_poses(np.eye(3), [0, 0, 300.0], steps=40, step_mm=10.0)


def test_view_pose_looks_at_the_object_from_the_requested_elevation():
    rng = np.random.default_rng(0)
    center = np.array([1.0, 2.0, 3.0])
    for _ in range(20):
        R, t = sample_view_pose(
            rng, LINEMOD_K, 640, 480, center, [0, 0, 1], (500, 900), elevation_deg=(60, 60), center_jitter=0.0
        )
        cam = -R.T @ t  # camera centre in the model frame
        d = cam - center
        assert 500 - 1e-6 <= np.linalg.norm(d) <= 900 + 1e-6
        assert np.degrees(np.arcsin(d[2] / np.linalg.norm(d))) == pytest.approx(60.0, abs=1e-6)
        np.testing.assert_allclose(project(center[None], LINEMOD_K, R, t)[0], LINEMOD_K[:2, 2], atol=1e-6)
    R, t = look_at_pose([0, 0, -1000.0], [0, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(R @ [0, 0, 0] + t, [0, 0, 1000.0])
    np.testing.assert_allclose(np.linalg.det(R), 1.0)


def test_euler_pose_stays_in_the_corridor_and_centres_the_object():
    from hvnet.geometry.rotations import matrix_to_euler

    rng = np.random.default_rng(3)
    center = np.array([0.0, 0.0, 20.0])
    for _ in range(50):
        R, t = sample_euler_pose(
            rng, LINEMOD_K, 640, 480, center, (800, 1200), (-20, 10), (5, 25), (20, 40), center_jitter=0.0
        )
        pitch, yaw, roll = matrix_to_euler(R)  # the inverse, tested in tests/geometry
        assert -20 - 1e-9 <= pitch <= 10 + 1e-9 and 5 - 1e-9 <= yaw <= 25 + 1e-9 and 20 - 1e-9 <= roll <= 40 + 1e-9
        c = R @ center + t
        assert c[:2] == pytest.approx([0.0, 0.0], abs=1e-9) and 800 <= c[2] <= 1200
        np.testing.assert_allclose(project(center[None], LINEMOD_K, R, t)[0], LINEMOD_K[:2, 2], atol=1e-6)


def test_jittered_poses_stay_within_the_angle_and_keep_the_image_position():
    from hvnet.geometry.rotations import rot_x, rot_y

    base = [(rot_x(20.0) @ rot_y(-30.0), np.array([40.0, -25.0, 900.0])), (np.eye(3), np.array([0.0, 0.0, 600.0]))]
    out = jitter_poses(base, variants=20, rot_deg=15.0, dist_frac=0.1, seed=1)
    assert len(out) == 40
    angles = []
    for k, (R, t) in enumerate(out):
        R0, t0 = base[k // 20]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        angles.append(np.degrees(np.arccos(np.clip((np.trace(R @ R0.T) - 1) / 2, -1, 1))))
        np.testing.assert_allclose(t / np.linalg.norm(t), t0 / np.linalg.norm(t0), atol=1e-12)  # same ray
        assert 0.9 - 1e-12 <= np.linalg.norm(t) / np.linalg.norm(t0) <= 1.1 + 1e-12
    assert max(angles) <= 15.0 + 1e-9 and max(angles) > 10.0  # bounded, and the bound is used
    assert jitter_poses(base, 2, seed=3)[1][0] == pytest.approx(jitter_poses(base, 2, seed=3)[1][0])
    for bad in ({"variants": 0}, {"rot_deg": 200.0}, {"dist_frac": 1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            jitter_poses(base, **bad)


def test_euler_mode_renders_and_checks_its_ranges(tmp_path):
    synthesize(small_cfg(tmp_path, num_images=2, **{"poses.mode": "euler", "poses.euler_deg.roll": "[28.0,32.0]"}))
    gt = json.loads((tmp_path / "train/000000/scene_gt.json").read_text())
    from hvnet.geometry.rotations import matrix_to_euler

    for entry in gt.values():
        R = np.asarray(entry[0]["cam_R_m2c"], float).reshape(3, 3)
        assert 28.0 - 1e-6 <= matrix_to_euler(R)[2] <= 32.0 + 1e-6
    with pytest.raises(ValueError, match="poses.euler_deg.roll"):
        synthesize(small_cfg(tmp_path, num_images=2, **{"poses.mode": "euler", "poses.euler_deg.roll": "[40.0,30.0]"}))
    with pytest.raises(ValueError, match="poses.mode"):
        synthesize(small_cfg(tmp_path, num_images=2, **{"poses.mode": "cone", "poses.euler_deg.roll": "[28.0,32.0]"}))


def test_config_from_mapping_names_unknown_and_missing_keys(tmp_path):
    from dataclasses import MISSING, asdict, fields

    plain = asdict(small_cfg(tmp_path))
    assert SynthConfig.from_mapping(plain) == small_cfg(tmp_path)
    with pytest.raises(ValueError, match=r"synth: unknown keys \['poses\.azimuth'\]"):
        SynthConfig.from_mapping({**plain, "poses": {**plain["poses"], "azimuth": [0, 1]}})
    with pytest.raises(ValueError, match=r"synth: unknown keys \['worker'\]"):
        SynthConfig.from_mapping({**plain, "worker": 1})
    with pytest.raises(ValueError, match=r"synth: missing keys \['noise\.shot'\]"):
        SynthConfig.from_mapping({**plain, "noise": {k: v for k, v in plain["noise"].items() if k != "shot"}})
    with pytest.raises(ValueError, match="lighting"):
        small_cfg(tmp_path, lighting="dim")
    with pytest.raises(ValueError, match="background.mode"):
        small_cfg(tmp_path, **{"background.mode": "sky"})
    with pytest.raises(TypeError, match="SynthConfig"):
        synthesize(plain)

    from hvnet.data.synth import config as sc

    for cls in (
        sc.SynthConfig,
        sc.PoseConfig,
        sc.EulerRanges,
        sc.SequenceConfig,
        sc.BackgroundConfig,
        sc.DistractorConfig,
        sc.NoiseConfig,
        sc.CameraConfig,
    ):  # the YAML is the one place for defaults
        for f in fields(cls):
            assert f.default is MISSING and f.default_factory is MISSING, f"{cls.__name__}.{f.name}"


@pytest.mark.parametrize("preset", sorted(LIGHTING_PRESETS))
def test_every_lighting_preset_renders(tmp_path, preset):
    synthesize(small_cfg(tmp_path, num_images=1, lighting=preset, object="shore_plug"))
    rgb = cv2.imread(str(tmp_path / "train/000000/rgb/000000.png"))
    assert rgb is not None and rgb.std() > 1.0


def test_backgrounds(tmp_path):
    for kind in PROCEDURAL_KINDS:
        a = procedural_background(60, 80, np.random.default_rng(1), [kind])
        b = procedural_background(60, 80, np.random.default_rng(1), [kind])
        assert a.shape == (60, 80, 3) and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="unknown background kind"):
        procedural_background(10, 10, np.random.default_rng(0), ["marble"])
    with pytest.raises(FileNotFoundError):
        FolderBackgrounds(tmp_path / "nope")
    (tmp_path / "bg").mkdir()
    with pytest.raises(ValueError, match="no images"):
        FolderBackgrounds(tmp_path / "bg")
    cv2.imwrite(str(tmp_path / "bg" / "x.png"), np.full((50, 70, 3), 77, np.uint8))
    img = FolderBackgrounds(tmp_path / "bg").sample(120, 160, np.random.default_rng(0))
    assert img.shape == (120, 160, 3) and np.all(img == 77)
    d = np.full((10, 10), 2000.0, np.float32)
    d[0, 0] = 0
    n = add_depth_noise(d, np.random.default_rng(0), sigma_at_1m=1.0)
    assert n[0, 0] == 0 and 1.0 < np.std(n[n > 0]) < 8.0  # σ = 1 mm × (2 m)² = 4 mm


def test_synth_from_folder_backgrounds_and_a_ply(tmp_path, lmo_root):
    (tmp_path / "bg").mkdir()
    cv2.imwrite(str(tmp_path / "bg" / "a.jpg"), np.random.default_rng(0).integers(0, 255, (100, 100, 3), np.uint8))
    synthesize(
        small_cfg(
            tmp_path / "out",
            num_images=2,
            object=str(lmo_root / "models" / "obj_000005.ply"),
            **{"background.mode": "folder", "background.folder": str(tmp_path / "bg")},
        )
    )
    info = json.loads((tmp_path / "out/models/models_info.json").read_text())
    assert info["1"]["diameter"] == pytest.approx(201.404, rel=5e-3)  # LM-O's can, as in its models_info


def test_hvnet_synth_command(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "hvnet",
            "synth",
            "num_images=2",
            "width=160",
            "height=120",
            "camera.fx=143.1",
            "camera.fy=143.4",
            "camera.cx=81.3",
            "camera.cy=60.5",
            "workers=1",
            f"hydra.run.dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "dataset" / "train" / "000000" / "scene_gt.json").is_file()
    assert "hvnet synth: 2 images" in res.stdout


@pytest.mark.parametrize("backend", available_backends())
def test_full_silhouette_crop_equals_bop_canvas(backend):
    """px_count_all / bbox_obj beyond the image border: the bbox crop gives what BOP's
    3W × 3H canvas gives — exactly with the numpy rasteriser; llvmpipe snaps vertices
    to 1/256 px relative to the viewport, so an edge pixel may flip there."""
    from hvnet.data.render import Light, render, silhouette_stats
    from hvnet.data.synth.objects import builtin_object
    from hvnet.geometry import euler_to_matrix

    obj = builtin_object("docking_ring")
    for t in ([250.0, 0.0, 900.0], [-200.0, 180.0, 800.0], [0.0, 0.0, 1500.0]):
        R = euler_to_matrix([20.0, 10.0, 5.0])
        n, bbox = silhouette_stats(obj.mesh, LINEMOD_K, R, np.array(t), 640, 480, backend=backend)
        K = LINEMOD_K.copy()
        K[0, 2] += 640
        K[1, 2] += 480
        big = render(obj.mesh, K, R, np.array(t), 1920, 1440, light=Light.none(), backend=backend)["mask"]
        ys, xs = np.nonzero(big)
        ref_box = [int(xs.min() - 640), int(ys.min() - 480), int(xs.max() - xs.min()), int(ys.max() - ys.min())]
        if backend == "numpy":
            assert (n, bbox) == (int(big.sum()), ref_box)
        else:
            assert abs(n - int(big.sum())) <= 1e-3 * big.sum()
            assert np.abs(np.subtract(bbox, ref_box)).max() <= 1


def test_synth_from_a_list_of_poses(tmp_path):
    poses = [
        {"R_m2c": np.eye(3).ravel().tolist(), "t_m2c": [0.0, 0.0, 1500.0]},
        {"R_m2c": np.diag([1.0, -1.0, -1.0]).ravel().tolist(), "t_m2c": [30.0, -20.0, 1200.0]},
    ]
    (tmp_path / "poses.json").write_text(json.dumps(poses))
    synthesize(small_cfg(tmp_path / "out", **{"poses.file": str(tmp_path / "poses.json")}))
    gt = json.loads((tmp_path / "out/train/000000/scene_gt.json").read_text())
    assert len(gt) == 2
    for i, p in enumerate(poses):
        np.testing.assert_allclose(gt[str(i)][0]["cam_R_m2c"], p["R_m2c"])
        np.testing.assert_allclose(gt[str(i)][0]["cam_t_m2c"], p["t_m2c"])


@pytest.mark.parametrize("backend", available_backends())
def test_silhouette_stats_mask_is_the_image_window_of_the_silhouette(backend):
    from hvnet.data.render import render, silhouette_stats
    from hvnet.data.synth.objects import builtin_object
    from hvnet.geometry import euler_to_matrix

    obj = builtin_object("shore_plug")
    R = euler_to_matrix([30.0, -20.0, 10.0])
    for t in (
        [0.0, 0.0, 600.0],
        [250.0, 150.0, 700.0],
        [0.0, 0.0, 5.0],
    ):  # inside, crossing the border, around the camera
        n, bbox, mask = silhouette_stats(
            obj.mesh, LINEMOD_K, R, np.array(t), 640, 480, backend=backend, return_mask=True
        )
        direct = render(obj.mesh, LINEMOD_K, R, np.array(t), 640, 480, light=False, backend=backend)["mask"]
        assert mask.shape == (480, 640) and n >= mask.sum()
        assert np.count_nonzero(mask ^ direct) <= (0 if backend == "numpy" else 2e-3 * max(direct.sum(), 1))


#: Directory names Hydra's override grammar would split (``,``), reject (``=``, ``[``, ``'``) or
#: reinterpret (``${``) if a path were pasted into ``out_dir=`` unquoted.
AWKWARD_DIRS = ["a,b", "k=v", "x[1]", "with space", "it's", 'dq"', "${x}"]


def test_smoke_dataset_and_synth_config_take_awkward_paths(tmp_path):
    """Paths reach Hydra through override_value: out_dir, data and object paths with any characters."""
    import shutil

    from hvnet.common.config import override_value
    from hvnet.data.synth.smoke import make_smoke_dataset

    for name in AWKWARD_DIRS:
        out = tmp_path / name
        assert synth_config([f"out_dir={override_value(out)}"]).out_dir == str(out)
    out = tmp_path / "".join(AWKWARD_DIRS)
    assert make_smoke_dataset(out, num_images=1, width=32, height=24) == out
    assert len(BopReader(out, split="test")) == 1
    ply = tmp_path / "mesh, it's [v=1].ply"
    shutil.copy(next((out / "models").glob("*.ply")), ply)
    make_smoke_dataset(tmp_path / "from ply", object=str(ply), num_images=1, width=32, height=24)
    assert len(BopReader(tmp_path / "from ply", split="test")) == 1


def test_distractor_meshes_render_at_their_own_size_and_stay_unannotated(tmp_path):
    """distractors.meshes: a 60 mm pure-red cube (stored 1 m off its origin) is drawn instead of the
    primitives, centred, at its own size: its pixels lie outside the object's masks and cover no more than
    two such cubes can at the nearest distractor depth (0.8 × the object's)."""
    from hvnet.data.io.bop_writer import write_models
    from hvnet.data.synth.objects import box_mesh
    from hvnet.data.synth.scenes import load_distractor_meshes

    write_models(tmp_path / "cube", {1: box_mesh((1000.0, 0.0, 0.0), (60.0, 60.0, 60.0), color=(255, 0, 0))})
    cube = str(tmp_path / "cube/models/obj_000001.ply")
    quiet = {"background.mode": "none", "noise.scale": 0.0, "noise.blur_prob": 0.0, "lighting": "normal"}
    over = {"distractors.count": "[2,2]", "distractors.occluder_prob": 0.0, **quiet}
    cfg = small_cfg(tmp_path / "out", num_images=4, seed=5, **over, **{"distractors.meshes": f"[{cube}]"})
    (mesh,) = load_distractor_meshes(cfg)
    np.testing.assert_allclose(0.5 * (mesh.vertices.min(0) + mesh.vertices.max(0)), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.ptp(mesh.vertices, 0), 60.0)
    synthesize(cfg)
    reader = BopReader(tmp_path / "out", "train")
    fx = reader.images[0].K[0, 0]
    red_total = 0
    for k, image in enumerate(reader.images):
        rgb = reader.load_rgb(image).astype(int)
        red = (rgb[..., 0] > 40) & (rgb[..., 0] > 3 * rgb[..., 1]) & (rgb[..., 0] > 3 * rgb[..., 2])
        (ann,) = image.annotations
        full, _ = reader.masks(image, ann)
        assert not np.any(red & full)  # never annotated as the object
        side_px = fx * 60.0 / (0.8 * ann.t_m2c[2])
        assert red.sum() <= 2 * np.sqrt(3) * side_px**2 * 1.1, k  # at most two cubes, corner-on, at the nearest depth
        red_total += int(red.sum())
    assert red_total > 0
    with pytest.raises(FileNotFoundError, match=r"distractors\.meshes\[0\]"):
        synthesize(small_cfg(tmp_path / "o2", num_images=1, **{"distractors.meshes": f"[{tmp_path}/none.ply]"}))
    with pytest.raises(ValueError, match=r"distractors\.meshes\[0\]: expected a mesh file"):
        synthesize(small_cfg(tmp_path / "o3", num_images=1, **{"distractors.meshes": f"[{tmp_path}/cube.txt]"}))
    with pytest.raises(ValueError, match=r"distractors\.meshes: expected a list"):
        small_cfg(tmp_path / "o4", **{"distractors.meshes": "a.ply"})
