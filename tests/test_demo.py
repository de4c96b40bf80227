"""`hvnet demo` at its smallest setting, end to end: every stage runs and writes its outputs."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

SMALLEST = [
    "data.train_images=10", "data.test_images=3", "data.width=128", "data.height=96", "data.focal_px=120",
    "data.workers=1", "train.epochs=1", "train.limit_train_batches=2", "train.input_size=[64,64]",
    "train.batch_size=2", "train.num_workers=0", "train.threads=2", "train.confidence_channels=[8,8,8,8]",
    "train.fc_dim=32", "train.decoder_channels=[16,16,8,8]", "eval.num_overlays=1",
    "export.parity_images=1", "export.dynamic=false", "onboard.num_images=3", "onboard.num_overlays=1", "progress=false",
]


@pytest.mark.slow
def test_demo_smallest_setting_end_to_end(tmp_path):
    out = tmp_path / "demo"
    res = subprocess.run(["hvnet", "demo", f"out_dir={out}", *SMALLEST, f"hydra.run.dir={tmp_path / 'hydra'}"],
                         capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    for f in ("report.md", "metrics.json", "metrics.md", "model.onnx", "timings.json", "onboard/onboard.json",
              "onboard/000.png", "train_hvnet/checkpoints/best.pt", "data/train/000000/scene_gt.json",
              "data/test/000000/scene_gt.json", "data/models/models_info.json"):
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
    assert list((out / "plots").glob("*.png")) and list((out / "overlays").glob("*.png"))
