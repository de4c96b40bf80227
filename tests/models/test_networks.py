"""Vector-field stage and confidence net: shapes, strides, local weights, padding, ONNX."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
import torchvision

from hvnet.models import (
    CONFIDENCE_CHANNELS_LIGHT,
    ConfidenceNet,
    VectorFieldStage,
    mask_probability,
    pad_to_multiple,
    unit_vectors,
)

K = 9


@pytest.fixture(scope="module")
def stage() -> VectorFieldStage:
    torch.manual_seed(0)
    return VectorFieldStage(num_keypoints=K).eval()


@pytest.fixture(scope="module")
def conf() -> ConfidenceNet:
    torch.manual_seed(1)
    return ConfidenceNet(num_keypoints=K).eval()


# ----------------------------------------------------------------------------- vector-field stage


@pytest.mark.parametrize("b, h, w", [(1, 64, 64), (3, 60, 84), (1, 40, 24), (1, 33, 17)])
def test_stage_output_shapes(stage, b, h, w):
    with torch.inference_mode():
        out = stage(torch.randn(b, 3, h, w))
    assert set(out) == {"seg_logits", "mask_prob", "vectors", "features"}
    assert out["seg_logits"].shape == (b, 1, h, w)
    assert out["mask_prob"].shape == (b, 1, h, w)
    assert out["vectors"].shape == (b, 2 * K, h, w)
    assert out["features"].shape == (b, 32, h, w)
    for v in out.values():
        assert torch.isfinite(v).all()
    assert (out["mask_prob"] >= 0).all() and (out["mask_prob"] <= 1).all()
    torch.testing.assert_close(out["mask_prob"], torch.sigmoid(out["seg_logits"]))


def test_two_channel_segmentation_is_softmax():
    torch.manual_seed(0)
    s = VectorFieldStage(num_keypoints=2, seg_channels=2, decoder_channels=(16, 16, 8, 8), fc_dim=32).eval()
    with torch.inference_mode():
        out = s(torch.randn(2, 3, 32, 48))
    assert out["seg_logits"].shape == (2, 2, 32, 48) and out["vectors"].shape == (2, 4, 32, 48)
    torch.testing.assert_close(out["mask_prob"], torch.softmax(out["seg_logits"], 1)[:, 1:2])
    # two-logit softmax = sigmoid of the logit difference (independent formula)
    d = out["seg_logits"][:, 1:2] - out["seg_logits"][:, 0:1]
    torch.testing.assert_close(mask_probability(out["seg_logits"]), torch.sigmoid(d))


def test_output_stride_8_dilates_layer3_and_layer4(stage):
    for layer, d in ((stage.layer3, 2), (stage.layer4, 4)):
        for block in layer:
            for c in (block.conv1, block.conv2):
                assert c.stride == (1, 1) and c.dilation == (d, d) and c.padding == (d, d)
        assert layer[0].downsample[0].stride == (1, 1)
    assert stage.layer2[0].conv1.stride == (2, 2)  # stride 8 reached at layer2
    with torch.inference_mode():
        e = stage.encode(torch.randn(1, 3, 64, 96))
    assert e["s2"].shape[-2:] == (32, 48) and e["s4"].shape[-2:] == (16, 24)
    assert e["s8"].shape[-2:] == (8, 12) and e["fc"].shape == (1, 256, 8, 12)


def test_output_stride_16():
    torch.manual_seed(0)
    s = VectorFieldStage(num_keypoints=K, output_stride=16, decoder_channels=(32, 16, 16, 8), fc_dim=64).eval()
    assert s.layer3[0].conv1.stride == (2, 2) and s.layer3[0].downsample[0].stride == (2, 2)
    for block in s.layer4:
        assert block.conv1.stride == (1, 1) and block.conv2.dilation == (2, 2)
    assert s.layer4[0].downsample[0].stride == (1, 1)
    with torch.inference_mode():
        e = s.encode(torch.randn(1, 3, 64, 96))
        out = s(torch.randn(2, 3, 40, 56))  # multiples of 8, not of 16: padded to 48×64 inside
    assert e["fc"].shape == (1, 64, 4, 6)
    assert out["vectors"].shape == (2, 2 * K, 40, 56) and out["seg_logits"].shape == (2, 1, 40, 56)
    # the stride-16 stage costs fewer FLOPs than the stride-8 one (same encoder weights count)
    s8 = VectorFieldStage(num_keypoints=K, output_stride=8, decoder_channels=(32, 16, 16, 8), fc_dim=64).eval()
    assert sum(p.numel() for p in s.parameters()) == sum(p.numel() for p in s8.parameters())
    from torch.utils.flop_counter import FlopCounterMode

    flops = []
    for m in (s8, s):
        with FlopCounterMode(display=False) as fc, torch.inference_mode():
            m(torch.zeros(1, 3, 32, 32))
        flops.append(fc.get_total_flops())
    assert flops[1] < 0.6 * flops[0]


def test_local_backbone_weights(tmp_path):
    torch.manual_seed(123)
    ref = torchvision.models.resnet18(weights=None)
    for m in ref.modules():  # non-trivial BN statistics too
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-1, 1)
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)

    torch.manual_seed(0)
    s = VectorFieldStage(num_keypoints=K, backbone_weights=str(path))
    torch.manual_seed(0)
    s_random = VectorFieldStage(num_keypoints=K)
    assert torch.equal(s.conv1.weight, ref.conv1.weight)
    assert torch.equal(s.bn1.running_mean, ref.bn1.running_mean)
    assert torch.equal(s.layer4[1].conv2.weight, ref.layer4[1].conv2.weight)
    assert torch.equal(s.layer3[0].downsample[0].weight, ref.layer3[0].downsample[0].weight)
    assert not torch.equal(s_random.conv1.weight, ref.conv1.weight)
    # every encoder tensor of torchvision's state_dict is used (fc excepted)
    sd = s.state_dict()
    for k, v in ref.state_dict().items():
        if not k.startswith("fc."):
            assert torch.equal(sd[k], v), k
    # the same through a wrapped checkpoint with a DataParallel prefix
    wrapped = tmp_path / "wrapped.pth"
    torch.save({"state_dict": {"module." + k: v for k, v in ref.state_dict().items()}}, wrapped)
    assert torch.equal(VectorFieldStage(num_keypoints=K, backbone_weights=wrapped).conv1.weight, ref.conv1.weight)


def test_backbone_weights_errors(tmp_path):
    missing = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        VectorFieldStage(num_keypoints=K, backbone_weights=missing)
    bad = tmp_path / "bad.pth"
    torch.save({"conv1.weight": torch.zeros(3)}, bad)
    with pytest.raises(ValueError, match="backbone_weights"):
        VectorFieldStage(num_keypoints=K, backbone_weights=bad)


def test_pad_to_multiple_round_trip():
    x = torch.randn(2, 3, 60, 84)
    for mode in ("replicate", "zeros", "reflect"):
        y = pad_to_multiple(x, 8, mode)
        assert y.shape == (2, 3, 64, 88)
        assert torch.equal(y[..., :60, :84], x)
    assert torch.equal(pad_to_multiple(x, 8, "replicate")[..., 63, 87], x[..., 59, 83])
    assert torch.equal(pad_to_multiple(x, 8, "zeros")[..., 60:, :], torch.zeros(2, 3, 4, 88))
    x8 = torch.randn(1, 2, 64, 32)
    assert torch.equal(pad_to_multiple(x8, 8), x8)
    assert pad_to_multiple(x8, 16).shape == (1, 2, 64, 32)
    with pytest.raises(ValueError, match="pad_mode"):
        pad_to_multiple(x, 8, "wrap")


def test_stage_padding_equals_manual_padding(stage):
    """A 60×84 image gives exactly the 64×88 replicate-padded image's outputs, cropped."""
    x = torch.randn(1, 3, 60, 84)
    xp = torch.nn.functional.pad(x, (0, 4, 0, 4), mode="replicate")
    with torch.inference_mode():
        a = stage(x)
        b = stage(xp)
    for k in a:
        torch.testing.assert_close(a[k], b[k][..., :60, :84], rtol=0, atol=1e-5)


def test_normalized_vectors_and_input_scale():
    torch.manual_seed(0)
    s = VectorFieldStage(
        num_keypoints=3, normalize_vectors=True, input_scale=0.5, decoder_channels=(16, 16, 8, 8), fc_dim=32
    ).eval()
    with torch.inference_mode():
        out = s(torch.randn(2, 3, 64, 80))
    assert out["vectors"].shape == (2, 6, 64, 80) and out["features"].shape == (2, 8, 64, 80)
    # normalised at the low resolution, then bilinearly upsampled: lengths ≤ 1, most ≈ 1
    n = out["vectors"].view(2, 3, 2, 64, 80).norm(dim=2)
    assert (n <= 1 + 1e-5).all() and n.median() > 0.9
    s1 = VectorFieldStage(num_keypoints=3, normalize_vectors=True, decoder_channels=(16, 16, 8, 8), fc_dim=32).eval()
    with torch.inference_mode():
        n1 = s1(torch.randn(1, 3, 32, 32))["vectors"].view(1, 3, 2, 32, 32).norm(dim=2)
    torch.testing.assert_close(n1, torch.ones_like(n1))


def test_unit_vectors_zero_safe():
    v = torch.tensor([3.0, 4.0, 0.0, 0.0]).view(1, 4, 1, 1)
    u = unit_vectors(v).view(4)
    torch.testing.assert_close(u, torch.tensor([0.6, 0.8, 0.0, 0.0]))
    with pytest.raises(ValueError, match="vectors"):
        unit_vectors(torch.zeros(1, 3, 2, 2))


def test_stage_rejects_bad_input_and_knobs(stage):
    with pytest.raises(ValueError, match="image"):
        stage(torch.zeros(1, 4, 32, 32))
    with pytest.raises(ValueError, match="image"):
        stage(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))
    for kwargs, name in (
        ({"output_stride": 32}, "output_stride"),
        ({"seg_channels": 3}, "seg_channels"),
        ({"decoder_channels": (1, 2, 3)}, "decoder_channels"),
        ({"pad_mode": "x"}, "pad_mode"),
        ({"num_keypoints": 0}, "num_keypoints"),
        ({"input_scale": 0.0}, "input_scale"),
    ):
        with pytest.raises(ValueError, match=name):
            VectorFieldStage(**kwargs)


def test_stage_eval_determinism(stage):
    x = torch.randn(2, 3, 48, 56)
    with torch.inference_mode():
        a, b = stage(x), stage(x)
    for k in a:
        assert torch.equal(a[k], b[k])


# ----------------------------------------------------------------------------- confidence net


@pytest.mark.parametrize("b, h, w", [(1, 64, 64), (3, 60, 84), (2, 16, 24)])
def test_confidence_shapes(conf, b, h, w):
    with torch.inference_mode():
        out = conf(torch.randn(b, 2 * K + 1, h, w))
    assert out["heatmaps"].shape == (b, K, h, w) and out["heatmap_logits"].shape == (b, K, h, w)
    assert (out["heatmaps"] >= 0).all() and (out["heatmaps"] <= 1).all()
    torch.testing.assert_close(out["heatmaps"], torch.sigmoid(out["heatmap_logits"]))


def test_confidence_options():
    c = ConfidenceNet(num_keypoints=4, in_channels=2 * 4 + 1 + 32, channels=CONFIDENCE_CHANNELS_LIGHT, prior=0.01)
    assert c.in_channels == 41
    torch.testing.assert_close(c.head.bias, torch.full((4,), math.log(0.01 / 0.99)))
    full = ConfidenceNet(num_keypoints=4)
    assert full.in_channels == 9
    n_light = sum(p.numel() for p in c.parameters())
    n_full = sum(p.numel() for p in full.parameters())
    assert n_light < 0.3 * n_full
    with torch.inference_mode():
        assert c.eval()(torch.randn(1, 41, 24, 40))["heatmaps"].shape == (1, 4, 24, 40)
    with pytest.raises(ValueError, match="x"):
        full(torch.randn(1, 8, 16, 16))
    for kwargs, name in (
        ({"channels": (8, 8)}, "channels"),
        ({"prior": 1.0}, "prior"),
        ({"pad_mode": "x"}, "pad_mode"),
    ):
        with pytest.raises(ValueError, match=name):
            ConfidenceNet(**kwargs)


def test_confidence_structure_is_three_downsamplings(conf):
    """HVNet (Information 2022) §3.2: three downsamplings to 1/8, two residual blocks, three upsamplings."""
    feats = {}
    hooks = [
        getattr(conf, n).register_forward_hook(lambda m, i, o, n=n: feats.__setitem__(n, o.shape))
        for n in ("stem", "down1", "down2", "down3", "bottom", "up3", "up2", "up1")
    ]
    with torch.inference_mode():
        conf(torch.randn(1, 2 * K + 1, 64, 96))
    for h in hooks:
        h.remove()
    assert feats["stem"][-2:] == (64, 96) and feats["down1"][-2:] == (32, 48)
    assert feats["down2"][-2:] == (16, 24) and feats["down3"][-2:] == (8, 12) == feats["bottom"][-2:]
    assert feats["up3"][-2:] == (16, 24) and feats["up2"][-2:] == (32, 48) and feats["up1"][-2:] == (64, 96)
    assert len(conf.bottom) == 2


# ----------------------------------------------------------------------------- ONNX


class _StageAndConfidence(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.stage = VectorFieldStage(num_keypoints=2, decoder_channels=(16, 16, 8, 8), fc_dim=32)
        self.conf = ConfidenceNet(num_keypoints=2, channels=(4, 8, 8, 16))

    def forward(self, image):
        s = self.stage(image)
        h = self.conf(torch.cat([unit_vectors(s["vectors"]), s["mask_prob"]], 1))
        return s["seg_logits"], s["vectors"], h["heatmaps"]


def test_onnx_export_matches_torch(tmp_path):
    """TorchScript-based exporter (dynamo=False; dynamo=True also reproduces torch to 1e-6
    but is about ten times slower), opset 18, dynamic batch/height/width, example batch 2;
    non-multiple-of-8 sizes exercise the traced padding."""
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = _StageAndConfidence().eval()
    for m in model.modules():  # non-trivial BN statistics so eval-mode BN is really exercised
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    path = tmp_path / "stage.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (torch.randn(2, 3, 32, 40),),
            str(path),
            dynamo=False,
            opset_version=18,
            input_names=["image"],
            output_names=["seg_logits", "vectors", "heatmaps"],
            dynamic_axes={"image": {0: "B", 2: "H", 3: "W"}},
        )
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for shape in ((2, 3, 32, 40), (1, 3, 28, 52), (3, 3, 48, 64)):
        x = torch.randn(*shape)
        with torch.inference_mode():
            ref = model(x)
        got = sess.run(None, {"image": x.numpy()})
        for g, r in zip(got, ref, strict=True):
            assert g.shape == tuple(r.shape)
            np.testing.assert_allclose(g, r.numpy(), rtol=0, atol=1e-4)
