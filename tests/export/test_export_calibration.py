"""The per-keypoint calibration travels from the checkpoint (``metrics.val.kp_sigma_px``, written by training's
validation) to the model (both output contracts) and the exported file (metadata ``keypoint_sigma_px``); a file
that recommends a calibrated PnP needs one, and the export says so before any work."""

from __future__ import annotations

import pytest
from tiny_export_model import CONFIG, K_TINY, SIZE, ring_object, tiny_hvnet

from hvnet.checkpoint import CheckpointError, build_model, keypoint_calibration, load_checkpoint, save_checkpoint
from hvnet.export import GraphOptions, ParityOptions, export_onnx
from hvnet.runtime import PoseEstimator
from hvnet.runtime.metadata import read_metadata

SIGMA = [1.0 + 0.25 * k for k in range(9)]


def _tiny_checkpoint(tmp_path, sigma, name="c.pt"):
    return save_checkpoint(
        tmp_path / name,
        tiny_hvnet(),
        obj=ring_object(),
        input_size=SIZE,
        camera_K=K_TINY,
        config=dict(CONFIG, pnp="ransac_weighted"),
        metrics={} if sigma is None else {"val": {"kp_err_px": 3.0, "kp_sigma_px": sigma}},
    )


def test_the_checkpoint_carries_the_calibration_to_the_model_and_both_contracts(tmp_path):
    sigma = SIGMA
    ckpt = load_checkpoint(_tiny_checkpoint(tmp_path, sigma))
    assert keypoint_calibration(ckpt) == tuple(sigma)
    assert build_model(ckpt).keypoint_sigma_px == tuple(sigma)
    assert build_model(ckpt, "vector_field").keypoint_sigma_px == tuple(sigma)  # the same stage 1's keypoints
    assert keypoint_calibration({**ckpt, "metrics": {}}) is None  # an older checkpoint
    assert keypoint_calibration({**ckpt, "metrics": {"val": {"kp_sigma_px": [None] + sigma[1:]}}}) is None
    with pytest.raises(CheckpointError, match=r"metrics\.val\.kp_sigma_px: expected 9 finite numbers"):
        keypoint_calibration({**ckpt, "metrics": {"val": {"kp_sigma_px": sigma[:4]}}})


@pytest.mark.slow
def test_the_export_writes_the_calibration_and_the_runtime_runs_the_recommended_calibrated_pnp(tmp_path):
    common = dict(graph=GraphOptions(dynamic=False), parity=ParityOptions(num_images=1), progress=False)
    res = export_onnx(_tiny_checkpoint(tmp_path, SIGMA), tmp_path / "cal.onnx", **common)
    info = read_metadata(res.path)
    assert info.pnp == "ransac_weighted" and info.keypoint_sigma_px == tuple(SIGMA)
    est = PoseEstimator(res.path, threads=1)
    assert est.pnp_spec.calibrated
    old = _tiny_checkpoint(tmp_path, None, "old.pt")  # a checkpoint from before the calibration
    with pytest.raises(
        ValueError,
        match=r"^pnp: 'ransac_weighted' weighs keypoints by their calibration, "
        r"which this source \(the checkpoint's",
    ):
        export_onnx(old, tmp_path / "old.onnx", **common)
    plain = export_onnx(old, tmp_path / "plain.onnx", pnp="ransac", **common)
    assert read_metadata(plain.path).keypoint_sigma_px is None
    with pytest.raises(
        ValueError,
        match=r"^pnp: 'ransac_weighted' .*plain\.onnx "
        r"\(metadata keypoint_sigma_px\) lacks; choose another pnp",
    ):
        PoseEstimator(plain.path, threads=1, pnp="ransac_weighted")
    with pytest.raises(ValueError, match=r"^weighted: false \(--no-weights\), but pnp 'ransac_weighted' weighs"):
        PoseEstimator(res.path, threads=1, weighted=False)
