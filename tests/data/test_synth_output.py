"""`hvnet synth out_dir=`: never overwrite a dataset silently, replace / append to its own
output, the default camera scaled to the image size, a fitting depth scale, an invisible
dataset is an error; `check-dataset` reports orphaned files."""

import json
import shutil

import cv2
import numpy as np
import pytest

from hvnet.data.io.bop import BopReader, depth_scale_for
from hvnet.data.io.check import check_dataset
from hvnet.data.synth.config import LINEMOD_SIZE, scale_camera, synth_config
from hvnet.data.synth.output import SYNTH_RECORD
from hvnet.data.synth.scenes import synthesize
from hvnet.geometry import LINEMOD_K

SCENE = "train/000000"


def cfg(out_dir, *extra, n=2):
    """A tiny synth run: 64×48, only the size given (the LINEMOD camera is scaled to it)."""
    return synth_config(
        [
            f"out_dir={out_dir}",
            "width=64",
            "height=48",
            f"num_images={n}",
            "progress=false",
            "workers=1",
            "distractors.count=[0,0]",
            "distractors.occluder_prob=0.0",
            *extra,
        ]
    )


def snapshot(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_users_dataset_is_refused_and_left_as_it_was(tmp_path):
    """The issue's scenario: models/obj_000001.ply, models_info.json and scene_gt.json were replaced, exit 0."""
    user = tmp_path / "user"
    synthesize(cfg(user, "object=shore_plug", n=3))
    (user / SYNTH_RECORD).unlink()  # a BOP dataset from elsewhere: no hvnet synth record
    (user / "preview.png").unlink()
    before = snapshot(user)
    with pytest.raises(ValueError, match=rf"out_dir: {user} is not empty and is not an hvnet synth dataset.*nothing"):
        synthesize(cfg(user))
    with pytest.raises(ValueError, match="not an hvnet synth dataset"):
        synthesize(cfg(user, "append=true"))
    assert snapshot(user) == before
    with pytest.raises(ValueError, match="is a file"):
        synthesize(cfg(user / "models" / "obj_000001.ply"))


def test_another_objects_dataset_is_refused_unless_appended_and_then_merged(tmp_path):
    out = tmp_path / "d"
    synthesize(cfg(out, "object=docking_ring", n=2))
    before = snapshot(out)
    with pytest.raises(ValueError, match=r"hvnet synth dataset of docking_ring \(1\), not of shore_plug.*append=true"):
        synthesize(cfg(out, "object=shore_plug"))
    assert snapshot(out) == before
    s = synthesize(cfg(out, "object=[shore_plug,docking_ring]", "append=true", "seed=5", n=2))
    assert s["mode"] == "append" and s["im_ids"] == (2, 3) and s["objects"] == {2: "shore_plug", 1: "docking_ring"}
    gt = json.loads((out / SCENE / "scene_gt.json").read_text())
    assert sorted(map(int, gt)) == [0, 1, 2, 3]
    old_gt = json.loads(before[f"{SCENE}/scene_gt.json"])
    assert gt["0"] == old_gt["0"] and gt["1"] == old_gt["1"]  # the existing entries as they were
    assert [e["obj_id"] for e in gt["2"]] == [2, 1]
    info = json.loads((out / "models/models_info.json").read_text())
    assert sorted(info) == ["1", "2"] and info["1"] == json.loads(before["models/models_info.json"])["1"]
    assert (out / "models/obj_000001.ply").read_bytes() == before["models/obj_000001.ply"]
    assert sorted(json.loads((out / "keypoints_3d.json").read_text())) == ["1", "2"]
    for name in ("scene_camera", "scene_gt_info"):
        assert sorted(map(int, json.loads((out / SCENE / f"{name}.json").read_text()))) == [0, 1, 2, 3]
    for rel, data in before.items():  # the images already there are untouched
        if rel.startswith(f"{SCENE}/rgb/"):
            assert (out / rel).read_bytes() == data
    assert len(BopReader(out, split="train")) == 2 + 4
    assert check_dataset(out) == []
    record = json.loads((out / SYNTH_RECORD).read_text())
    assert record["objects"] == {"1": "docking_ring", "2": "shore_plug"} and len(record["runs"]) == 2
    with pytest.raises(ValueError, match=r"append=true needs the dataset's camera.*image size 80x48"):
        synthesize(synth_config([f"out_dir={out}", "width=80", "height=48", "append=true", "progress=false"]))


def test_a_rerun_replaces_its_own_scene_without_orphans(tmp_path):
    out = tmp_path / "d"
    synthesize(cfg(out, n=4))
    s = synthesize(cfg(out, "seed=1", n=2))
    assert s["mode"] == "replace"
    assert sorted(p.name for p in (out / SCENE / "rgb").iterdir()) == ["000000.png", "000001.png"]
    assert sorted(map(int, json.loads((out / SCENE / "scene_gt.json").read_text()))) == [0, 1]
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]  # no staging folder, no temp file
    assert check_dataset(out) == []
    # another split of the same object and camera: the first scene stays
    synthesize(cfg(out, "split=test", "seed=2", n=1))
    assert len(BopReader(out, split="train")) == 2 and len(BopReader(out, split="test")) == 1
    with pytest.raises(ValueError, match="camera.json holds one camera for all its scenes"):
        synthesize(synth_config([f"out_dir={out}", "width=80", "height=48", "num_images=1", "progress=false"]))


def test_check_dataset_reports_orphaned_files(tmp_path):
    out = tmp_path / "d"
    synthesize(cfg(out, n=2))
    sdir = out / SCENE
    shutil.copy(sdir / "rgb/000001.png", sdir / "rgb/000007.png")
    shutil.copy(sdir / "rgb/000001.png", sdir / "rgb/000001.jpg")
    shutil.copy(sdir / "depth/000001.png", sdir / "depth/000009.png")
    shutil.copy(sdir / "mask_visib/000001_000000.png", sdir / "mask_visib/000001_000003.png")
    shutil.copy(sdir / "mask/000001_000000.png", sdir / "mask/000012_000000.png")
    got = sorted(str(p) for p in check_dataset(out))
    assert got == sorted(
        [
            f"{SCENE}/rgb/000007.png: file: orphaned: no scene_gt.json entry names image 7",
            f"{SCENE}/rgb/000001.jpg: file: orphaned: image 1's rgb is 000001.png",
            f"{SCENE}/depth/000009.png: file: orphaned: no scene_gt.json entry names image 9",
            f"{SCENE}/mask_visib/000001_000003.png: file: orphaned: image 1 has 1 instance(s) in scene_gt.json",
            f"{SCENE}/mask/000012_000000.png: file: orphaned: no scene_gt.json entry names image 12",
        ]
    )


def test_only_the_size_given_scales_the_default_camera(tmp_path):
    """`hvnet synth width=96 height=64`: LINEMOD's principal point (325, 242) was outside the image."""
    c = synth_config(["out_dir=x", "width=96", "height=64"])
    want = scale_camera(
        {"fx": LINEMOD_K[0, 0], "fy": LINEMOD_K[1, 1], "cx": LINEMOD_K[0, 2], "cy": LINEMOD_K[1, 2]}, 96, 64
    )
    assert vars(c.camera) == pytest.approx(want)
    assert c.camera.cx == pytest.approx((325.2611 + 0.5) * 96 / 640 - 0.5)
    np.testing.assert_array_equal(synth_config(["out_dir=x"]).camera.matrix(), LINEMOD_K)  # 640×480: as given
    assert LINEMOD_SIZE == (640, 480)
    given = synth_config(["out_dir=x", "width=96", "height=64", "camera.fx=90.0", "camera.cx=47.5", "camera.cy=31.5"])
    assert (given.camera.fx, given.camera.cx, given.camera.fy) == (90.0, 47.5, LINEMOD_K[1, 1])  # a given camera stays
    s = synthesize(
        synth_config([f"out_dir={tmp_path}", "width=96", "height=64", "num_images=2", "progress=false", "workers=1"])
    )
    assert s["visib_fract_mean"] > 0.5
    cam = json.loads((tmp_path / "camera.json").read_text())
    assert (cam["width"], cam["height"]) == (96, 64) and cam["cx"] == pytest.approx(want["cx"])
    with pytest.raises(ValueError, match=r"camera: the principal point \(325.261, 31.5\) lies outside the 96x64"):
        synthesize(
            synth_config([f"out_dir={tmp_path / 'e'}", "width=96", "height=64", "camera.fx=90.0", "camera.cy=31.5"])
        )


def test_depth_beyond_uint16_gets_a_larger_depth_scale(tmp_path):
    """At 7 m the default 0.1 mm/unit overflows uint16 (6.5535 m): the smallest round scale that fits is 0.2."""
    depths = (0.0, 6553.0, 6554.0, 20000.0, 40000.0)
    assert [depth_scale_for(np.array([d])) for d in depths] == [0.1, 0.1, 0.2, 0.5, 1.0]
    s = synthesize(cfg(tmp_path, "poses.distance_mm=[7000,7400]", "object=docking_ring", "noise.depth_dropout=0.0"))
    assert s["depth_scale"] == 0.2
    assert json.loads((tmp_path / "camera.json").read_text())["depth_scale"] == 0.2
    cams = json.loads((tmp_path / SCENE / "scene_camera.json").read_text())
    assert {c["depth_scale"] for c in cams.values()} == {0.2}
    r = BopReader(tmp_path, split="train", mask_source="files")
    smp = r.get_sample(0)
    z = smp.depth[smp.mask]
    assert z.size > 0 and 6500 < np.median(z) < 7600
    with pytest.raises(ValueError, match=r"exceeds uint16.*depth_scale=auto"):
        synthesize(cfg(tmp_path / "fixed", "poses.distance_mm=[7000,7400]", "depth_scale=0.1"))


def test_a_dataset_in_which_nothing_is_visible_is_an_error(tmp_path):
    poses = [{"R_m2c": np.eye(3).ravel().tolist(), "t_m2c": [9000.0, 0.0, 1000.0]}]  # far to the side
    (tmp_path / "poses.json").write_text(json.dumps(poses))
    out = tmp_path / "d"
    with pytest.raises(ValueError, match="no object is visible in any of the 1 images"):
        synthesize(cfg(out, f"poses.file={tmp_path / 'poses.json'}"))
    assert not [p for p in out.rglob("*") if p.is_file()]  # nothing kept
    synthesize(cfg(out))  # and the folder is still usable
    assert cv2.imread(str(out / SCENE / "rgb/000000.png")) is not None
