"""The model contract (hvnet.models.KeypointModel): what HVNet and PVNet declare, checkpoints that
store a model's import path, and a third keypoint network that lives only in tests/ (third_net.py)
and goes through training, checkpoints, export, the onboard runtime and `hvnet eval`."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from third_net import TinyKeypointNet

from hvnet.checkpoint import CheckpointError, build_model, load_checkpoint, model_target, save_checkpoint
from hvnet.common.config import load_config, override_value
from hvnet.models import HVNet, KeypointModel, PVNet
from hvnet.pose import KEYPOINTS, STATUSES, VECTOR_FIELD, VOTE_OUTPUTS, ObjectInfo, output_contract

TINY = dict(stage1={"decoder_channels": [16, 16, 8, 8], "fc_dim": 32}, confidence={"channels": [8, 8, 8, 8]})


def _kp3d(k=9, seed=0):
    return np.random.default_rng(seed).normal(size=(k, 3)) * 50


def _obj(kp3d):
    return ObjectInfo(obj_id=1, name="ring", diameter_mm=100.0, symmetric=False, keypoints_3d=kp3d)


def test_the_packaged_networks_declare_their_contract():
    hv = HVNet(num_keypoints=9, keypoints_3d=_kp3d(), **TINY).eval()
    pv = hv.as_vector_field_model()
    assert isinstance(hv, KeypointModel) and isinstance(pv, PVNet) and pv.stage1 is hv.stage1  # shared
    assert (hv.output_contract, pv.output_contract) == (KEYPOINTS, VECTOR_FIELD)
    assert hv.stages == ("joint", "stage1", "confidence") and pv.stages == ("joint", "stage1")
    assert (hv.method_name, pv.method_name, TinyKeypointNet.method_name) == ("hvnet", "pvnet", "tiny")
    assert hv.loss_terms("joint") == ("vector_field", "proxy_voting", "segmentation", "heatmap", "keypoint")
    assert hv.loss_terms("stage1") == ("vector_field", "proxy_voting", "segmentation")
    assert hv.loss_terms("confidence", freeze_stage1=True) == ("heatmap", "keypoint")
    assert pv.loss_terms("joint") == pv.loss_terms("stage1") == ("vector_field", "proxy_voting", "segmentation")
    assert pv.as_vector_field_model() is pv and hv.output_stride == pv.output_stride == 8
    with pytest.raises(ValueError, match="confidence net"):
        pv.loss_terms("confidence")
    with pytest.raises(ValueError, match="stage"):
        hv.configure_stage("warmup")
    # the exported network and its voting are the model's own forward
    x = torch.randn(2, 3, 48, 64)
    with torch.no_grad():
        ref = hv(x)
        fields = hv.forward_fields(x)
        votes = hv.vote(fields)
    assert set(fields) == set(hv.field_names) == {"mask", "vectors", "heatmaps"}
    for k in hv.field_names:
        assert torch.equal(fields[k], ref[k]), k
    for k in VOTE_OUTPUTS:
        assert torch.equal(votes[k], ref[k]), k


def test_output_contract_names_and_their_older_names():
    assert output_contract("keypoints") == output_contract("hvnet") == output_contract("HVNet") == KEYPOINTS
    assert output_contract("vector_field") == output_contract("pvnet") == VECTOR_FIELD
    with pytest.raises(ValueError, match="variant"):
        output_contract("yolo")


def test_a_checkpoint_stores_the_import_path_and_reads_the_older_class_entry(tmp_path):
    hv = HVNet(num_keypoints=9, keypoints_3d=_kp3d(), **TINY).eval()
    c = load_checkpoint(save_checkpoint(tmp_path / "a.pt", hv, obj=_obj(_kp3d()), input_size=(32, 32)))
    assert c["model"]["_target_"] == "hvnet.models.HVNet" and c["model"]["args"] == hv.hparams
    assert c["format_version"] == 2
    old = dict(c, format_version=1, model={"class": "HVNet", "hparams": c["model"]["args"]})  # format 1's entry
    assert model_target(old["model"]) == ("hvnet.models.HVNet", hv.hparams)
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        a, b = build_model(c)(x), build_model(old)(x)
    assert torch.equal(a["keypoints"], b["keypoints"]) and torch.equal(a["heatmaps"], b["heatmaps"])
    assert isinstance(build_model(old, "vector_field"), PVNet)
    for target, match in (("hvnet.models.Nope", "cannot be imported"), ("collections.OrderedDict", "KeypointModel")):
        with pytest.raises(CheckpointError, match=match):
            build_model(dict(c, model={"_target_": target, "args": {}}))


def _smoke_train_config(root, out):
    cfg = load_config(
        "train",
        [
            "debug=smoke",
            f"data.root={override_value(str(root))}",
            f"out_dir={override_value(str(out))}",
            "data.zoom.enabled=false",
            "trainer.epochs=1",
            "trainer.limit_val_batches=1",
            "trainer.progress=false",
            "logger.enabled=false",
        ],
    )
    # every pixel votes (an untrained mask is near 0.5 everywhere): keypoints to compare from step 2 on
    cfg.model = OmegaConf.create({"_target_": "third_net.TinyKeypointNet", "channels": 8, "mask_threshold": 0.0})
    return cfg


@pytest.mark.slow
def test_a_third_network_trains_exports_and_runs_onboard_and_in_eval(tmp_path):
    """TinyKeypointNet (tests/models/third_net.py) through `hvnet train`'s library call, its checkpoint,
    `hvnet export`, hvnet.runtime and `hvnet eval`, nothing in hvnet/ knowing it."""
    from hvnet.apps.eval import run_eval
    from hvnet.apps.train import train_from_config
    from hvnet.data.io.bop import BopReader
    from hvnet.data.samples.dataset import normalize_image
    from hvnet.data.synth.smoke import make_smoke_dataset
    from hvnet.export import GraphOptions, ParityOptions, export_onnx
    from hvnet.runtime import PoseEstimator, read_metadata

    root = make_smoke_dataset(tmp_path / "data", num_images=8, split="train")
    torch.manual_seed(0)
    summary = train_from_config(_smoke_train_config(root, tmp_path / "run"))
    assert summary["steps"] == 2 and summary["model"] == "TinyKeypointNet" and summary["val"]["voting"] == "tiny"
    assert np.isfinite(summary["history"][0]["train"]["total"])
    assert set(summary["history"][0]["train"]) >= {"vector_field", "segmentation"}
    path = tmp_path / "run" / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(path)
    assert ckpt["model"] == {
        "_target_": "third_net.TinyKeypointNet",
        "args": TinyKeypointNet(mask_threshold=0.0).hparams,
    }
    model = build_model(ckpt)
    assert isinstance(model, TinyKeypointNet) and model.output_contract == KEYPOINTS
    with pytest.raises(ValueError, match="no vector-field form"):
        build_model(ckpt, "vector_field")

    res = export_onnx(
        path,
        tmp_path / "tiny.onnx",
        graph=GraphOptions(dynamic=False),
        parity=ParityOptions(num_images=2),
        progress=False,
    )
    assert res.parity["passed"] and set(res.parity["max_abs"]) == {"mask", "vectors"}
    info = read_metadata(res.path)
    assert (info.variant, info.model_name) == (KEYPOINTS, "TinyKeypointNet")
    assert info.outputs == (*VOTE_OUTPUTS, "mask", "vectors") and info.voting == {"mask_threshold": 0.0}

    # the onboard runtime: its keypoints are the torch model's own voting on the same frame
    sample = BopReader(root, split="train").get_sample(0)
    est = PoseEstimator(res.path, threads=1)
    got = est.predict(sample.rgb)
    with torch.no_grad():
        ref = model(normalize_image(sample.rgb)[None])
    valid = ref["valid"][0].numpy()
    assert valid.all()
    np.testing.assert_array_equal(got["valid"], valid)
    np.testing.assert_allclose(got["keypoints"][valid], ref["keypoints"][0].numpy()[valid], atol=1e-2)
    r = est.estimate(sample.rgb)
    assert r.status in STATUSES and r.keypoints.shape == (9, 2)

    # hvnet eval: the checkpoint and its export as two methods, the same keypoints
    cfg = load_config(
        "eval",
        [
            f"ckpt={override_value(str(path))}",
            f"onnx=[{override_value(str(res.path))}]",
            f"data.root={override_value(str(root))}",
            "data.split=train",
            "data.max_images=2",
            f"out_dir={override_value(str(tmp_path / 'eval'))}",
            "progress=false",
            "num_overlays=0",
            "pnp=[epnp]",
        ],
    )
    metrics = run_eval(cfg)["metrics"]
    assert list(metrics) == ["tiny", "onnx_tiny"]
    assert metrics["tiny"]["num_images"] == metrics["onnx_tiny"]["num_images"] == 2
    a, b = metrics["tiny"]["kp_err_px_mean"], metrics["onnx_tiny"]["kp_err_px_mean"]
    assert np.isfinite(a) and abs(a - b) < 1e-2
