"""`hvnet synth out_dir=`: never overwrite a dataset silently, replace / append to its own
output, the default camera scaled to the image size, a fitting depth scale, an invisible
dataset is an error; `check-dataset` reports orphaned files."""

import json
import re
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from hvnet.data.io.bop import BopReader, depth_scale_for
from hvnet.data.io.check import check_dataset
from hvnet.data.synth.config import LINEMOD_SIZE, SynthConfig, scale_camera, synth_config
from hvnet.data.synth.output import SYNTH_LOCK, SYNTH_RECORD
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


def test_an_overwrite_replaces_its_own_scene_without_orphans(tmp_path):
    out = tmp_path / "d"
    synthesize(cfg(out, n=4))
    s = synthesize(cfg(out, "seed=1", "overwrite=true", n=2))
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


def test_a_rerun_that_would_change_a_dataset_is_refused_and_the_record_keeps_every_run(tmp_path):
    """`hvnet synth out_dir=DIR num_images=2 seed=5` on an 8-image dataset replaced its images, exit 0, and the
    record lost the first run's seed and config: refused now unless overwrite=true or append=true."""
    out = tmp_path / "d"
    synthesize(cfg(out, n=8))
    before = snapshot(out)
    with pytest.raises(
        ValueError,
        match=rf"out_dir: {re.escape(str(out))}: the scene {SCENE} already holds 8 images of the run\(s\) with seed 0 "
        r"in hvnet_synth.json, which this run would replace; nothing was written: overwrite=true .*append=true",
    ):
        synthesize(cfg(out, "seed=5", n=2))
    assert snapshot(out) == before
    s = synthesize(cfg(out, n=8))  # the identical rerun: nothing to do
    assert (s["mode"], s["num_images"], s["im_ids"]) == ("unchanged", 8, (0, 7)) and snapshot(out) == before
    with pytest.raises(ValueError, match="already holds 8 images"):  # the same seed, another count
        synthesize(cfg(out, n=7))
    assert synthesize(cfg(out, "seed=5", "overwrite=true", n=2))["mode"] == "replace"
    assert synthesize(cfg(out, "seed=6", "append=true", n=1))["im_ids"] == (2, 2)
    runs = json.loads((out / SYNTH_RECORD).read_text())["runs"]
    assert [(r["mode"], r["config"]["seed"], r["num_images"], r["first_im_id"]) for r in runs] == [
        ("new", 0, 8, 0),
        ("replace", 5, 2, 0),
        ("append", 6, 1, 2),
    ]
    # the replaced images can be rendered again from the record: byte for byte the first run's
    again = tmp_path / "again"
    synthesize(SynthConfig.from_mapping({**runs[0]["config"], "out_dir": str(again)}))
    for rel, data in before.items():
        if rel.startswith(f"{SCENE}/"):
            assert (again / rel).read_bytes() == data, rel
    with pytest.raises(ValueError, match="append, overwrite: give one of them"):
        cfg(out, "append=true", "overwrite=true")


def test_an_identical_rerun_with_another_poses_file_is_not_identical(tmp_path):
    poses = tmp_path / "poses.json"
    view = {"R_m2c": np.eye(3).ravel().tolist(), "t_m2c": [0.0, 0.0, 600.0]}
    poses.write_text(json.dumps([view, view]))
    out = tmp_path / "d"
    synthesize(cfg(out, f"poses.file={poses}"))
    assert synthesize(cfg(out, f"poses.file={poses}"))["mode"] == "unchanged"
    poses.write_text(json.dumps([view, {**view, "t_m2c": [0.0, 0.0, 700.0]}]))
    with pytest.raises(ValueError, match="already holds 2 images"):
        synthesize(cfg(out, f"poses.file={poses}"))
    run = json.loads((out / SYNTH_RECORD).read_text())["runs"][0]
    assert len(run["poses_file_sha256"]) == 64


_SLOW_WRITER = """
import pathlib, sys, time
from hvnet.data.synth import scenes
from hvnet.data.synth.config import synth_config

render = scenes._render_all

def wait_then_render(job, im_ids):
    print("rendering", flush=True)
    go = pathlib.Path(sys.argv[1])
    while not go.exists():
        time.sleep(0.05)
    return render(job, im_ids)

scenes._render_all = wait_then_render
print(scenes.synthesize(synth_config(sys.argv[2:]))["mode"], flush=True)
"""


def test_a_second_writer_of_a_folder_is_refused_while_the_first_renders(tmp_path):
    """Two `hvnet synth` runs on one folder both said "a new dataset" and the last one's files won: now the
    second (here: this process, while another process is rendering) is refused, naming the folder and the lock."""
    out, go = tmp_path / "d", tmp_path / "go"
    over = [
        f"out_dir={out}",
        "width=64",
        "height=48",
        "num_images=2",
        "progress=false",
        "workers=1",
        "distractors.count=[0,0]",
        "distractors.occluder_prob=0.0",
    ]
    first = subprocess.Popen(
        [sys.executable, "-c", _SLOW_WRITER, str(go), *over], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert first.stdout.readline().strip() == "rendering", first.stderr.read()
        lock = out / SYNTH_LOCK
        with pytest.raises(
            ValueError,
            match=rf"out_dir: {re.escape(str(out))} is being written by another hvnet synth run "
            rf"\(it holds the lock {re.escape(str(lock))}\); nothing was written",
        ):
            synthesize(cfg(out, "seed=3"))
        with pytest.raises(ValueError, match="holds the lock"):
            synthesize(cfg(out, "append=true"))
        go.touch()
        assert first.wait(timeout=300) == 0, first.stderr.read()
        assert first.stdout.read().strip() == "new"
    finally:
        go.touch()
        first.wait(timeout=300)
    assert not lock.exists() and check_dataset(out) == []
    gt = json.loads((out / SCENE / "scene_gt.json").read_text())
    assert sorted(map(int, gt)) == [0, 1]
    runs = json.loads((out / SYNTH_RECORD).read_text())["runs"]
    assert [(r["mode"], r["config"]["seed"]) for r in runs] == [("new", 0)]  # the first writer's, alone


def test_the_lock_of_a_killed_run_does_not_stop_the_next(tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    (out / SYNTH_LOCK).touch()  # a killed run's lock file: nobody holds it
    staging = out / "train" / ".000000.partial" / "rgb"
    staging.mkdir(parents=True)
    (staging / "000000.png").write_bytes(b"half")
    assert synthesize(cfg(out))["mode"] == "new"
    assert not (out / SYNTH_LOCK).exists() and not (out / "train" / ".000000.partial").exists()
    assert check_dataset(out) == []


def test_a_failed_run_removes_only_what_it_wrote(tmp_path):
    """A failed new run removed the whole scene folder (another writer's too): now only its own files go."""
    poses = [{"R_m2c": np.eye(3).ravel().tolist(), "t_m2c": [9000.0, 0.0, 1000.0]}]  # nothing visible: an error
    (tmp_path / "poses.json").write_text(json.dumps(poses))
    invisible = f"poses.file={tmp_path / 'poses.json'}"
    out = tmp_path / "d"
    (out / SCENE / "rgb").mkdir(parents=True)  # the scene folder is there already (empty: a new dataset)
    with pytest.raises(ValueError, match="no object is visible"):
        synthesize(cfg(out, invisible))
    assert (out / SCENE / "rgb").is_dir() and not [p for p in out.rglob("*") if p.is_file()]
    synthesize(cfg(out, n=2))
    before = snapshot(out)
    for extra in (["split=test"], ["append=true"], ["scene_id=3", "append=true"]):
        with pytest.raises(ValueError, match="no object is visible"):
            synthesize(cfg(out, invisible, *extra))
        assert snapshot(out) == before, extra
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["camera.json", "hvnet_synth.json", "keypoints_3d.json", "models", "preview.png", "train"]
    )
    assert sorted(p.name for p in (out / "train").iterdir()) == ["000000"]
    new = tmp_path / "new" / "deeper"
    with pytest.raises(ValueError, match="no object is visible"):
        synthesize(cfg(new, invisible))
    assert not (tmp_path / "new").exists()  # the folders it made


def test_a_read_only_out_dir_is_refused_before_any_work(tmp_path, read_only):
    """`hvnet synth out_dir=` on a read-only disk: an OSError traceback; now one ValueError naming the folder."""
    ro = read_only(tmp_path / "ro")
    target = ro / "d"
    with pytest.raises(
        ValueError, match=rf"out_dir: cannot write in {re.escape(str(target))} \(Read-only file system\)"
    ):
        synthesize(cfg(target))
    assert list(ro.iterdir()) == []
    ds = tmp_path / "ds"
    synthesize(cfg(ds))
    before = snapshot(ds)
    read_only(ds)
    for extra in (["append=true"], ["overwrite=true", "seed=2"], ["split=test"]):
        with pytest.raises(ValueError, match=rf"out_dir: cannot write in {re.escape(str(ds))} \(Read-only"):
            synthesize(cfg(ds, *extra))
    assert snapshot(ds) == before
