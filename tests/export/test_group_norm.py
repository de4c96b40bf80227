"""model.norm=group: every BatchNorm becomes a GroupNorm of the same width, the network's output for one
image no longer depends on the rest of its batch, a checkpoint rebuilds it, and the exported ONNX file
gives the torch outputs."""

from __future__ import annotations

import pytest
import torch
from tiny_export_model import K_TINY, SIZE, ring_object, tiny_hvnet, tiny_zoom_hvnet
from torch import nn

from hvnet.checkpoint import load_model, save_checkpoint
from hvnet.models import PVNet
from hvnet.models.norm import apply_norm, group_count, norm_of


def _tiny(norm, localizer=True):
    """The shared tiny export models (tests/export/tiny_export_model.py) with ``norm``, in training mode."""
    return (tiny_zoom_hvnet if localizer else tiny_hvnet)(norm=norm).train()


def test_group_counts_and_the_swap_keep_widths_and_affine_weights():
    assert [group_count(c) for c in (1, 3, 4, 8, 16, 32, 64, 512, 48)] == [1, 1, 2, 4, 8, 16, 32, 32, 16]
    seq = nn.Sequential(nn.Conv2d(3, 16, 3), nn.BatchNorm2d(16), nn.Sequential(nn.BatchNorm2d(64)))
    with torch.no_grad():
        seq[1].weight.uniform_(0.5, 2.0)
        seq[1].bias.uniform_(-1.0, 1.0)
    w, b = seq[1].weight.clone(), seq[1].bias.clone()
    apply_norm(seq, "group")
    assert isinstance(seq[1], nn.GroupNorm) and (seq[1].num_groups, seq[1].num_channels) == (8, 16)
    assert isinstance(seq[2][0], nn.GroupNorm) and seq[2][0].num_groups == 32
    assert torch.equal(seq[1].weight, w) and torch.equal(seq[1].bias, b)
    assert norm_of(seq) == "group" and norm_of(nn.BatchNorm2d(4)) == "batch"
    with pytest.raises(ValueError, match=r"norm: expected one of \['batch', 'group'\], got 'layer'"):
        apply_norm(seq, "layer")


def test_a_group_norm_model_has_no_batchnorm_and_its_output_ignores_the_batch():
    gn, bn = _tiny("group").train(), _tiny("batch").train()
    assert not any(isinstance(m, nn.BatchNorm2d) for m in gn.modules())
    assert sum(isinstance(m, nn.GroupNorm) for m in gn.modules()) == sum(
        isinstance(m, nn.BatchNorm2d) for m in bn.modules()
    )
    assert gn.hparams["norm"] == "group" and bn.hparams["norm"] == "batch"
    torch.manual_seed(1)
    x = torch.randn(4, 3, 64, 64)
    with torch.no_grad():
        alone = gn(x[:1], vote=False)["vectors"]
        together = gn(x, vote=False)["vectors"][:1]
        torch.testing.assert_close(alone, together, atol=1e-5, rtol=1e-4)  # GroupNorm: per sample
        b_alone = bn(x[:1].repeat(2, 1, 1, 1), vote=False)["vectors"][:1]
        b_together = bn(x, vote=False)["vectors"][:1]
        assert (b_alone - b_together).abs().max() > 1e-3  # BatchNorm in training: the batch matters
    # PVNet on the same stage 1 (the fair baseline) takes its normalisation from that stage
    assert PVNet.from_stage1(gn).hparams["norm"] == "group"


@pytest.mark.slow
def test_a_group_norm_checkpoint_rebuilds_and_exports_with_parity(tmp_path):
    from hvnet.export import GraphOptions, ParityOptions, export_onnx

    model = _tiny("group", localizer=False).eval()  # a whole-frame model: a static graph traces fast
    path = save_checkpoint(tmp_path / "gn.pt", model, obj=ring_object(), input_size=SIZE, camera_K=K_TINY)
    rebuilt = load_model(path)[0].eval()
    assert norm_of(rebuilt) == "group"
    x = torch.randn(2, 3, *SIZE)
    with torch.no_grad():
        a, b = model(x, vote=False), rebuilt(x, vote=False)
    for k in ("vectors", "mask"):
        torch.testing.assert_close(a[k], b[k])
    res = export_onnx(
        path,
        tmp_path / "gn.onnx",
        graph=GraphOptions(dynamic=False),
        parity=ParityOptions(num_images=2),
        progress=False,
    )
    rep = res.parity
    assert res.path.is_file() and rep["passed"] and rep["images"] == 2
    assert max(rep["max_abs"].values()) <= 1e-4  # onnxruntime's GroupNorm gives torch's outputs
