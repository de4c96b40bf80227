"""HVNet / PVNet assemblies: forward + backward, voting wiring, shared stage 1, freezing, Hydra configs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hvnet.models import HVNet, PVNet, VectorFieldStage
from hvnet.pose import RansacParams
from hvnet.voting import hough_voting, ransac_voting

K = 9

SMALL_STAGE = {"decoder_channels": [32, 16, 16, 8], "fc_dim": 64}
SMALL_CONF = {"channels": [8, 16, 16, 32]}


def _image(b=2, h=64, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 3, h, w, generator=g)


def _grad_check(model, out):
    loss = sum(v.sum() for v in out.values() if v.is_floating_point() and v.requires_grad)
    loss.backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert trainable
    for name, p in trainable:
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
    return loss


def _check_outputs(out, b, h, w, heatmaps: bool):
    assert out["seg_logits"].shape == (b, 1, h, w)
    assert out["mask"].shape == (b, 1, h, w)
    assert out["vectors"].shape == (b, 2 * K, h, w)
    if heatmaps:
        assert out["heatmaps"].shape == (b, K, h, w) and out["heatmap_logits"].shape == (b, K, h, w)
    else:
        assert "heatmaps" not in out
    assert out["keypoints"].shape == (b, K, 2)
    assert out["scores"].shape == (b, K) and out["confidence"].shape == (b, K)
    assert out["covariance"].shape == (b, K, 2, 2)
    assert out["valid"].shape == (b, K) and out["valid"].dtype == torch.bool
    for k, v in out.items():
        if v.is_floating_point():
            assert torch.isfinite(v).all(), k


@pytest.mark.parametrize("mode, small", [("hard", False), ("soft", True)])
def test_hvnet_forward_backward_cpu_64(mode, small):
    """The default architecture (hard voting) and a narrow one (soft voting)."""
    torch.manual_seed(0)
    kwargs = {"stage1": SMALL_STAGE, "confidence": SMALL_CONF} if small else {}
    model = HVNet(K, voting={"mode": mode}, **kwargs).train()
    out = model(_image())
    _check_outputs(out, 2, 64, 64, heatmaps=True)
    _grad_check(model, out)
    if mode == "soft":  # the soft keypoints are differentiable end to end
        assert out["keypoints"].requires_grad


def test_pvnet_forward_backward_cpu_64():
    torch.manual_seed(0)
    model = PVNet(K).train()
    out = model(_image())
    _check_outputs(out, 2, 64, 64, heatmaps=False)
    assert not out["keypoints"].requires_grad  # RANSAC voting: no gradient
    _grad_check(model, out)


def test_forward_train_skips_voting_and_odd_sizes():
    torch.manual_seed(0)
    model = HVNet(K, stage1=SMALL_STAGE, confidence=SMALL_CONF).eval()
    with torch.inference_mode():
        out = model.forward_train(_image(3, 60, 84))
        out1 = model(_image(1, 60, 84))
    assert set(out) == {"seg_logits", "mask", "vectors", "heatmaps", "heatmap_logits"}
    assert out["heatmaps"].shape == (3, K, 60, 84)
    _check_outputs(out1, 1, 60, 84, heatmaps=True)
    # keypoints are candidates on the pixel grid, hence inside the 60×84 image (border_margin = 0)
    kp = out1["keypoints"]
    assert (kp[..., 0] >= 0).all() and (kp[..., 0] <= 83).all() and (kp[..., 1] >= 0).all() and (kp[..., 1] <= 59).all()


def test_voting_wiring_equals_direct_calls():
    torch.manual_seed(0)
    hv = HVNet(K, stage1=SMALL_STAGE, confidence=SMALL_CONF, voting={"num_seeds": 6, "candidates": 32}).eval()
    pv = PVNet.from_stage1(hv, voting={"num_hypotheses": 64, "seed": 3, "max_rounds": 3})
    x = _image(2, 48, 56)
    with torch.inference_mode():
        a = hv(x)
        b = pv(x)
        h = hough_voting(a["mask"], a["vectors"], a["heatmaps"], num_seeds=6, candidates=32)
        r = ransac_voting(b["mask"], b["vectors"], num_hypotheses=64, seed=3, max_rounds=3)
    for key in ("keypoints", "scores", "confidence", "covariance", "valid"):
        assert torch.equal(a[key], h[key]), key
    for key in ("keypoints", "covariance", "valid"):
        assert torch.equal(b[key], r[key]), key
    assert torch.equal(b["scores"], r["inlier_ratio"])


def test_confidence_input_is_unit_vectors_and_mask():
    torch.manual_seed(0)
    hv = HVNet(2, stage1=SMALL_STAGE, confidence=SMALL_CONF, voting={"num_seeds": 4}).eval()
    s1 = {
        "vectors": torch.tensor([3.0, 4.0, 0.0, 0.0]).view(1, 4, 1, 1),
        "mask_prob": torch.full((1, 1, 1, 1), 0.25),
        "features": torch.zeros(1, 8, 1, 1),
    }
    x = hv.confidence_input(s1)
    torch.testing.assert_close(x.view(5), torch.tensor([0.6, 0.8, 0.0, 0.0, 0.25]))
    hf = HVNet(2, stage1=SMALL_STAGE, confidence=SMALL_CONF, confidence_features=True)
    assert hf.confidence.in_channels == 2 * 2 + 1 + 8
    assert hf.confidence_input(s1).shape == (1, 13, 1, 1)
    with torch.inference_mode():
        assert hf.eval()(_image(1, 32, 32))["heatmaps"].shape == (1, 2, 32, 32)


def test_eval_mode_is_deterministic():
    torch.manual_seed(0)
    hv = HVNet(K, stage1=SMALL_STAGE, confidence=SMALL_CONF, voting={"mode": "soft"}).eval()
    pv = PVNet.from_stage1(hv, voting={"max_rounds": 3})
    x = _image(2, 40, 48)
    for model in (hv, pv):
        with torch.inference_mode():
            a, b = model(x), model(x)
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), k


def test_shared_stage1_gives_identical_stage1_outputs():
    torch.manual_seed(0)
    hv = HVNet(K, stage1=SMALL_STAGE, confidence=SMALL_CONF, keypoints_3d=np.arange(27.0).reshape(9, 3)).eval()
    pv = PVNet.from_stage1(hv)
    assert pv.stage1 is hv.stage1
    torch.testing.assert_close(pv.keypoints_3d, hv.keypoints_3d)
    x = _image(2, 40, 56)
    with torch.inference_mode():
        a, b = hv(x, vote=False), pv(x, vote=False)
    for k in ("seg_logits", "mask", "vectors"):
        assert torch.equal(a[k], b[k]), k
    # a copy has equal outputs but its own parameters; HVNet.from_stage1 goes the other way
    pv_copy = PVNet.from_stage1(hv, copy=True)
    assert pv_copy.stage1 is not hv.stage1
    assert pv_copy.stage1.conv1.weight.data_ptr() != hv.stage1.conv1.weight.data_ptr()
    hv2 = HVNet.from_stage1(pv_copy.eval(), confidence=SMALL_CONF)
    assert hv2.stage1 is pv_copy.stage1
    with torch.inference_mode():
        c = hv2.eval()(x, vote=False)
    for k in ("seg_logits", "mask", "vectors"):
        assert torch.equal(a[k], c[k]), k
    # from a bare stage too; mismatched K is refused
    stage = VectorFieldStage(num_keypoints=K, **SMALL_STAGE)
    assert PVNet.from_stage1(stage).stage1 is stage
    with pytest.raises(ValueError, match="stage1"):
        PVNet(4, stage1=stage)
    with pytest.raises(ValueError, match="other"):
        PVNet.from_stage1(torch.nn.Conv2d(1, 1, 1))


def test_freeze_stage1_trains_only_the_confidence_net():
    torch.manual_seed(0)
    hv = HVNet(K, stage1=SMALL_STAGE, confidence=SMALL_CONF).freeze_stage1()
    hv.train()
    assert hv.stage1_frozen and not hv.stage1.training and hv.confidence.training
    bn = hv.stage1.bn1
    before = bn.running_mean.clone()
    out = hv(_image(2, 32, 32), vote=False)
    assert not out["vectors"].requires_grad and out["heatmaps"].requires_grad
    out["heatmaps"].sum().backward()
    assert all(p.grad is None for p in hv.stage1.parameters())
    assert all(p.grad is not None for p in hv.confidence.parameters())
    assert torch.equal(bn.running_mean, before)  # BN statistics untouched while frozen
    hv.unfreeze_stage1()
    assert hv.stage1.training and all(p.requires_grad for p in hv.stage1.parameters())


def test_what_a_training_loop_may_rely_on():
    assert HVNet.predicts_heatmaps is True and PVNet.predicts_heatmaps is False
    pv = PVNet(K, stage1=SMALL_STAGE, voting={"seed": 5, "max_rounds": 3})
    assert pv.voting == {"seed": 5, "max_rounds": 3} and pv.hparams["voting"] == {"seed": 5, "max_rounds": 3}
    assert pv.ransac_params == RansacParams(seed=5, max_rounds=3)  # defaults filled in, checked
    pv.voting = {"num_hypotheses": 32}
    assert pv.ransac_params == RansacParams(num_hypotheses=32) and pv.hparams["voting"] == {"num_hypotheses": 32}
    with pytest.raises(ValueError, match="unknown"):
        PVNet(K, stage1=SMALL_STAGE, voting={"num_seeds": 10})
    with pytest.raises(ValueError, match="inlier_threshold"):
        pv.voting = {"inlier_threshold": 1.5}


def test_hparams_rebuild_and_keypoints_buffer():
    kp3d = np.random.default_rng(0).normal(size=(K, 3)) * 50
    hv = HVNet(K, stage1=SMALL_STAGE, confidence=SMALL_CONF, keypoints_3d=kp3d, voting={"num_seeds": 7})
    assert "keypoints_3d" in hv.state_dict()
    rebuilt = HVNet(**hv.hparams, keypoints_3d=np.zeros((K, 3)))
    rebuilt.load_state_dict(hv.state_dict(), strict=True)
    torch.testing.assert_close(rebuilt.keypoints_3d, torch.as_tensor(kp3d, dtype=torch.float32))
    assert rebuilt.voting == {"num_seeds": 7}
    pv = PVNet(K, stage1=SMALL_STAGE, voting={"seed": 5})
    PVNet(**pv.hparams).load_state_dict(pv.state_dict(), strict=True)
    with pytest.raises(ValueError, match="keypoints_3d"):
        HVNet(K, keypoints_3d=np.zeros((8, 3)))
    with pytest.raises(ValueError, match="backbone"):
        PVNet(K, backbone={"weight": None})
    with pytest.raises(ValueError, match="image"):
        hv(torch.zeros(1, 1, 32, 32))


def test_backbone_block_reaches_stage1(tmp_path):
    import torchvision

    torch.manual_seed(7)
    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.pth"
    torch.save(ref.state_dict(), path)
    pv = PVNet(K, backbone={"weights": str(path), "output_stride": 16}, stage1=SMALL_STAGE)
    assert torch.equal(pv.stage1.conv1.weight, ref.conv1.weight)
    assert pv.stage1.output_stride == 16 and pv.hparams["stage1"]["output_stride"] == 16


@pytest.mark.parametrize("name, cls", [("hvnet", HVNet), ("pvnet", PVNet)])
def test_hydra_config_composes_and_instantiates(name, cls):
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
        cfg = compose(
            config_name=f"model/{name}",
            overrides=[f"model.stage1.decoder_channels={SMALL_STAGE['decoder_channels']}", "model.stage1.fc_dim=64"],
        )
    assert cfg.model._target_ == f"hvnet.models.{cls.__name__}"
    assert cfg.model.backbone.weights is None and cfg.model.num_keypoints == K
    torch.manual_seed(0)
    model = instantiate(cfg.model)
    assert type(model) is cls and model.stage1.fc[0].out_channels == 64
    if cls is HVNet:
        assert model.voting["num_seeds"] == 10 and model.voting["mode"] == "hard"
        assert model.confidence.config["channels"] == [32, 64, 128, 256]
    else:
        assert model.voting["num_hypotheses"] == 128 and model.voting["inlier_threshold"] == 0.99
    with torch.inference_mode():
        out = model.eval()(_image(1, 32, 40))
    _check_outputs(out, 1, 32, 40, heatmaps=cls is HVNet)


def test_backbone_block_conflicting_with_a_built_stage1_is_refused():
    stage = VectorFieldStage(num_keypoints=K, **SMALL_STAGE)
    with pytest.raises(ValueError, match="backbone"):
        PVNet(K, stage1=stage, backbone={"output_stride": 16})
    with pytest.raises(ValueError, match="backbone"):
        HVNet(K, stage1=stage, backbone={"weights": "/nonexistent.pth"})
    assert PVNet(K, stage1=stage, backbone={"weights": None, "output_stride": 8}).stage1 is stage


def test_localizer_travels_with_the_assembly():
    """The zoom-in localiser: built from its config, in hparams, shared by PVNet.from_stage1, rebuilt."""
    from hvnet.models.localizer import Localizer

    stage1 = {"fc_dim": 16, "decoder_channels": [8, 8, 8, 8]}
    conf = {"channels": [4, 4, 4, 4]}
    hv = HVNet(num_keypoints=3, stage1=stage1, confidence=conf, localizer={"input_size": [24, 32]})
    assert isinstance(hv.localizer, Localizer) and hv.hparams["localizer"]["input_size"] == [24, 32]
    out = hv(torch.zeros(2, 3, 32, 32), vote=False, localize=torch.zeros(2, 3, 24, 32))
    assert out["loc_logits"].shape == (2, 1, 24, 32)
    pv = PVNet.from_stage1(hv)
    assert pv.localizer is hv.localizer
    again = HVNet(**hv.hparams)
    again.load_state_dict(hv.state_dict())
    assert again.localizer.config == hv.localizer.config
    off = HVNet(num_keypoints=3, stage1=stage1, confidence={"channels": [4, 4, 4, 4]}, localizer={"enabled": False})
    assert off.localizer is None and off.hparams["localizer"] is None
    with pytest.raises(ValueError, match="no localizer"):
        off(torch.zeros(1, 3, 32, 32), vote=False, localize=torch.zeros(1, 3, 24, 32))
    with pytest.raises(ValueError, match="localizer.input_size"):
        Localizer(input_size=[4, 4])
