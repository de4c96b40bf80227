"""`hvnet demo` at its smallest setting, end to end: every stage runs and writes its outputs."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

SMALLEST = [
    "data.train_images=10",
    "data.test_images=3",
    "data.width=128",
    "data.height=96",
    "data.focal_px=120",
    "data.workers=1",
    "train.epochs=1",
    "train.limit_train_batches=2",
    "train.input_size=[64,64]",
    "train.zoom_size=48",
    "train.localizer_size=[48,64]",
    "train.batch_size=2",
    "train.num_workers=0",
    "train.threads=2",
    "train.confidence_channels=[8,8,8,8]",
    "train.fc_dim=32",
    "train.decoder_channels=[16,16,8,8]",
    "eval.num_overlays=1",
    "export.parity_images=1",
    "onboard.num_images=3",
    "onboard.num_overlays=1",
    "progress=false",
]


def test_demo_knobs_reach_each_stage_config(tmp_path):
    """configs/demo.yaml's stages are plain overrides of the stage configs; the README's keys reach them."""
    from hvnet.apps.demo import demo_config, mapping_overrides, stage_config, synth_config
    from hvnet.common.config import load_config

    assert mapping_overrides({"trainer": {"epochs": 2, "devices": 1}, "sched": "cosine", "pnp": ["epnp"]}) == [
        "trainer.epochs=2",
        "trainer.devices=1",
        "sched=cosine",
        "pnp=[epnp]",
    ]
    c = demo_config(
        load_config(
            "demo",
            [
                f"out_dir={tmp_path}",
                "train.time_budget_min=30",
                "data.train_images=800",
                "+stages.train.optim.weight_decay=0.0001",
            ],
        )
    )
    hv = stage_config(c, "train", ["out_dir=x"], blocks=("train", "train_hvnet"), choices=["model=hvnet"])
    assert hv.trainer.time_budget_min == 30 and hv.optim.weight_decay == 0.0001 and hv.data.input_size == [256, 320]
    assert hv.data.zoom.enabled and hv.data.zoom.size == 80 and list(hv.model.localizer.input_size) == [64, 80]
    assert list(hv.model.confidence.channels) == [16, 32, 64, 128] and hv.model.backbone.output_stride == 16
    pv = stage_config(c, "train", ["out_dir=x"], choices=["model=pvnet"])
    assert pv.model._target_.endswith("PVNet") and "confidence" not in pv.model
    s = synth_config(c, tmp_path / "data", "train", c["data"]["train_images"], 0)
    assert s.num_images == 800 and (s.width, s.height) == (320, 256) and s.lighting == "halogen"
    assert (s.camera.fx, s.camera.cx, s.camera.cy) == (286.0, 159.5, 127.5) and s.poses.euler_deg.roll == (15.0, 45.0)
    awkward = tmp_path / "a,b=c [d] it's"
    assert synth_config(c, awkward, "test", 2, 1).out_dir == str(awkward)
    ex = stage_config(c, "export", ["ckpt=a.pt", "output=m.onnx"])
    assert ex.parity.num_images == 2 and ex.parity.split == "test" and ex.precision == "fp32"
    with pytest.raises(ValueError, match="stages: unknown"):
        demo_config({**c, "stages": {"nope": {}}})


@pytest.mark.slow
def test_demo_smallest_setting_end_to_end(tmp_path):
    out = tmp_path / "demo"
    res = subprocess.run(
        ["hvnet", "demo", f"out_dir={out}", *SMALLEST, f"hydra.run.dir={tmp_path / 'hydra'}"],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    for f in (
        "report.md",
        "metrics.json",
        "metrics.md",
        "model.onnx",
        "timings.json",
        "onboard/onboard.json",
        "onboard/000.png",
        "train_hvnet/checkpoints/best.pt",
        "data/train/000000/scene_gt.json",
        "data/test/000000/scene_gt.json",
        "data/models/models_info.json",
    ):
        assert (out / f).is_file(), f
    # The default approach corridor reached the renderer (configs/demo.yaml data.poses).
    from hvnet.geometry.rotations import matrix_to_euler

    gt = json.loads((out / "data/train/000000/scene_gt.json").read_text())
    rolls = [matrix_to_euler(np.reshape(e[0]["cam_R_m2c"], (3, 3)))[2] for e in gt.values()]
    assert len(rolls) == 10 and all(15.0 - 1e-6 <= r <= 45.0 + 1e-6 for r in rolls)
    metrics = json.loads((out / "metrics.json").read_text())
    for method in ("hvnet", "pvnet"):
        m = metrics[method]
        assert m["num_images"] == 3
        assert 0.0 <= m["add_s_recall"] <= 1.0 and 0.0 <= m["proj2d_recall"] <= 1.0
    onboard = json.loads((out / "onboard/onboard.json").read_text())
    assert onboard["images"] == 3 and len(onboard["rows"]) == 3
    assert all(r["status"] in ("ok", "no_object", "too_few_keypoints", "pnp_failed") for r in onboard["rows"])
    report = (out / "report.md").read_text()
    assert "## Evaluation" in report and "## Onboard runtime" in report and "| hvnet |" in report
    # The ring's keypoints are coplanar: the report counts the misses on the mirror pose wherever a pose was found.
    assert ("planar mirror pose" in report) == any(metrics[m].get("mirror_num") for m in ("hvnet", "pvnet"))
    assert list((out / "plots").glob("*.png")) and list((out / "overlays").glob("*.png"))


@pytest.mark.slow
def test_demo_on_an_obj_mesh_in_metres_gives_a_model_onnx_of_its_size_in_mm(tmp_path, capsys):
    """`hvnet demo object=PATH units=m`: a box mesh written as OBJ in metres → trained model →
    model.onnx, which the onboard runtime loads with the box's diameter in mm."""
    import trimesh

    from hvnet.apps.demo import demo
    from hvnet.common.config import load_config
    from hvnet.runtime import PoseEstimator

    mesh = tmp_path / "part.obj"
    trimesh.creation.box((0.12, 0.08, 0.05)).export(str(mesh))  # metres
    out = tmp_path / "demo"
    demo(load_config("demo", [f"out_dir={out}", f"object={mesh}", "units=m", *SMALLEST]))
    capsys.readouterr()
    est = PoseEstimator(out / "model.onnx")
    assert est.info.diameter_mm == pytest.approx(float(np.sqrt(120.0**2 + 80.0**2 + 50.0**2)), rel=1e-6)
    assert f"The mesh `{mesh}` (units=m" in (out / "report.md").read_text()


def test_demo_report_counts_the_misses_on_the_planar_mirror_pose():
    from hvnet.apps.demo import mirror_line

    metrics = {
        "hvnet": {"mirror_num": 40, "mirror_failures": 10, "num_instances": 40, "add_s_recall": 0.575},
        "pvnet": {"mirror_num": 38, "mirror_failures": 3, "num_instances": 40, "add_s_recall": 0.1},
        "pnp": "weighted",
    }
    (line, blank) = mirror_line(metrics)
    assert line.endswith("hvnet 10 of its 17, pvnet 3 of its 36.") and blank == ""
    assert mirror_line({"hvnet": {"num_instances": 40, "add_s_recall": 0.5}}) == []  # keypoints not coplanar


def test_the_demo_fits_the_mask_only_for_coplanar_keypoints(tmp_path):
    """The ring's nine coplanar keypoints keep weighted_mask (the demo's default); a mesh file's farthest-point
    keypoints, off one plane, get the same PnP without the mask fit in every place a stage reads one."""
    from hvnet.apps.demo import demo_config, keypoint_pnp
    from hvnet.common.config import load_config
    from hvnet.keypoints import docking_ring_keypoints

    c = demo_config(load_config("demo", [f"out_dir={tmp_path}"]))
    assert c["eval"]["pnp"][0] == "weighted_mask" and c["stages"]["train"]["pnp"] == "weighted_mask"
    assert keypoint_pnp(c, docking_ring_keypoints()) == c
    solid_kp = np.random.default_rng(0).uniform(-50, 50, (9, 3))
    solid = keypoint_pnp(c, solid_kp)
    assert solid["eval"]["pnp"] == solid["stages"]["eval"]["pnp"] == ["weighted", "epnp", "epnp_refine"]
    assert solid["stages"]["train"]["pnp"] == "weighted"
    assert c["eval"]["pnp"][0] == "weighted_mask"  # the given config is not changed
    # a two-sided mask fit runs on any keypoints: kept
    two = keypoint_pnp({**c, "eval": {**c["eval"], "pnp": ["ransac_weighted_mask", "weighted_mask"]}}, solid_kp)
    assert two["eval"]["pnp"] == ["ransac_weighted_mask", "weighted"]
