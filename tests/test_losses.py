"""hvnet.losses: hand-computed values on tiny tensors, guards, gradients, the weighted sum."""

from __future__ import annotations

import math

import pytest
import torch

from hvnet.losses import (
    heatmap_loss,
    keypoint_loss,
    proxy_voting_loss,
    segmentation_loss,
    total_loss,
    vector_field_loss,
)


def _smooth_l1(x: float, beta: float = 1.0) -> float:
    x = abs(x)
    return 0.5 * x * x / beta if x < beta else x - 0.5 * beta


# ----------------------------------------------------------------------------- vector field


def test_vector_field_loss_hand_computed_2x2():
    # K = 1: channels x, y on a 2×2 image; 3 object pixels (the bottom-right is background).
    pred = torch.tensor([[[[0.5, 2.0], [0.0, 9.0]], [[1.0, -1.0], [0.2, 9.0]]]])
    target = torch.tensor([[[[0.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 0.0]]]])
    mask = torch.tensor([[[True, True], [True, False]]])
    # residuals on the object: x: 0.5, 2.0, -1.0; y: 1.0, -2.0, 0.2
    by_hand = sum(_smooth_l1(r) for r in (0.5, 2.0, -1.0, 1.0, -2.0, 0.2)) / (3 * 2)
    assert by_hand == pytest.approx((0.125 + 1.5 + 0.5 + 0.5 + 1.5 + 0.02) / 6)
    got = vector_field_loss(pred, target, mask)
    assert got.ndim == 0
    assert float(got) == pytest.approx(by_hand, rel=1e-6)
    # (B, 1, H, W) masks and float masks mean the same
    assert float(vector_field_loss(pred, target, mask[:, None].float())) == pytest.approx(by_hand, rel=1e-6)
    # beta: 0 is plain L1, 0.5 moves the transition
    l1 = sum(abs(r) for r in (0.5, 2.0, -1.0, 1.0, -2.0, 0.2)) / 6
    assert float(vector_field_loss(pred, target, mask, beta=0.0)) == pytest.approx(l1, rel=1e-6)
    half = sum(_smooth_l1(r, 0.5) for r in (0.5, 2.0, -1.0, 1.0, -2.0, 0.2)) / 6
    assert float(vector_field_loss(pred, target, mask, beta=0.5)) == pytest.approx(half, rel=1e-6)


def test_vector_field_loss_normalises_by_batch_pixels_and_channels():
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(2, 6, 5, 7, generator=g)
    target = torch.randn(2, 6, 5, 7, generator=g)
    mask = torch.rand(2, 5, 7, generator=g) > 0.5
    d = (pred - target).abs()
    per = torch.where(d < 1, 0.5 * d * d, d - 0.5)
    expected = (per * mask[:, None]).sum() / (mask.sum() * 6)
    assert torch.allclose(vector_field_loss(pred, target, mask), expected, rtol=1e-6)


def test_vector_field_loss_empty_mask_is_zero_and_differentiable():
    pred = torch.randn(2, 4, 3, 3, requires_grad=True)
    target = torch.randn(2, 4, 3, 3)
    loss = vector_field_loss(pred, target, torch.zeros(2, 3, 3, dtype=torch.bool))
    assert loss.item() == 0.0 and torch.isfinite(loss)
    loss.backward()
    assert pred.grad is not None and torch.all(pred.grad == 0)


def test_vector_field_loss_gradient_only_on_object_pixels():
    pred = torch.zeros(1, 2, 2, 2, requires_grad=True)
    target = torch.full((1, 2, 2, 2), 0.25)
    mask = torch.tensor([[[True, False], [False, False]]])
    vector_field_loss(pred, target, mask).backward()
    # d/dpred of 0.5·(pred − t)² / (1 pixel · 2 channels) = (pred − t) / 2 = −0.125 on the object pixel
    expected = torch.zeros(1, 2, 2, 2)
    expected[0, :, 0, 0] = -0.125
    assert torch.allclose(pred.grad, expected)


@pytest.mark.parametrize(
    "pred, target, mask, name",
    [
        (torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4), torch.ones(1, 4, 4), "pred"),
        (torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 5), torch.ones(1, 4, 4), "target"),
        (torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4), torch.ones(1, 4, 5), "mask"),
        (torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4), torch.ones(2, 4, 4), "mask"),
    ],
)
def test_vector_field_loss_bad_shapes(pred, target, mask, name):
    with pytest.raises(ValueError, match=name):
        vector_field_loss(pred, target, mask)


def test_vector_field_loss_bad_beta():
    with pytest.raises(ValueError, match="beta"):
        vector_field_loss(torch.zeros(1, 2, 2, 2), torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2), beta=-1.0)


# ----------------------------------------------------------------------------- segmentation


def test_segmentation_bce_hand_computed():
    logits = torch.tensor([[[[0.0, 2.0], [-1.0, 3.0]]]])
    target = torch.tensor([[[True, False], [False, True]]])

    def bce(z, y):
        p = 1 / (1 + math.exp(-z))
        return -(y * math.log(p) + (1 - y) * math.log(1 - p))

    by_hand = (bce(0.0, 1) + bce(2.0, 0) + bce(-1.0, 0) + bce(3.0, 1)) / 4
    assert float(segmentation_loss(logits, target)) == pytest.approx(by_hand, rel=1e-6)
    assert float(segmentation_loss(logits, target[:, None].float())) == pytest.approx(by_hand, rel=1e-6)


def test_segmentation_two_class_ce_matches_binary_form():
    # softmax over (background, object) logits (0, z) is sigmoid(z): the same loss
    g = torch.Generator().manual_seed(1)
    z = torch.randn(2, 1, 3, 4, generator=g)
    target = torch.rand(2, 3, 4, generator=g) > 0.5
    two = torch.cat([torch.zeros_like(z), z], dim=1)
    assert torch.allclose(segmentation_loss(two, target), segmentation_loss(z, target), rtol=1e-5)
    assert torch.allclose(segmentation_loss(two, target.long()), segmentation_loss(z, target), rtol=1e-5)
    # and by hand for one pixel
    logit = torch.tensor([[[[1.0]], [[-0.5]]]])
    by_hand = -math.log(math.exp(-0.5) / (math.exp(1.0) + math.exp(-0.5)))
    assert float(segmentation_loss(logit, torch.ones(1, 1, 1, dtype=torch.bool))) == pytest.approx(by_hand, rel=1e-6)


def test_segmentation_gradients_and_bad_input():
    logits = torch.zeros(1, 1, 2, 2, requires_grad=True)
    segmentation_loss(logits, torch.ones(1, 2, 2)).backward()
    # d/dz of −log σ(z) at 0, averaged over 4 pixels: −0.5 / 4
    assert torch.allclose(logits.grad, torch.full((1, 1, 2, 2), -0.125))
    with pytest.raises(ValueError, match="logits"):
        segmentation_loss(torch.zeros(1, 3, 2, 2), torch.ones(1, 2, 2))
    with pytest.raises(ValueError, match="target"):
        segmentation_loss(torch.zeros(1, 1, 2, 2), torch.ones(1, 2, 3))
    with pytest.raises(ValueError, match="target"):
        segmentation_loss(torch.zeros(1, 2, 2, 2), torch.full((1, 2, 2), 2))


# ----------------------------------------------------------------------------- heatmaps


def test_heatmap_loss_hand_computed_with_visibility():
    # B = 1, K = 2, 1×2 maps; keypoint 1 invisible (λ = 0): only keypoint 0 counts
    pred = torch.tensor([[[[0.5, 1.0]], [[7.0, 7.0]]]])
    target = torch.tensor([[[[1.0, 0.0]], [[0.0, 0.0]]]])
    vis = torch.tensor([[True, False]])
    sq = 0.25 + 1.0
    assert float(heatmap_loss(pred, target, vis, reduction="sum")) == pytest.approx(sq)
    assert float(heatmap_loss(pred, target, vis, reduction="per_keypoint")) == pytest.approx(sq)
    assert float(heatmap_loss(pred, target, vis, reduction="mean")) == pytest.approx(sq / 2)
    # all visible (None) includes keypoint 1's 49 + 49
    assert float(heatmap_loss(pred, target, None, reduction="sum")) == pytest.approx(sq + 98)
    assert float(heatmap_loss(pred, target, None, reduction="mean")) == pytest.approx((sq + 98) / 4)
    assert float(heatmap_loss(pred, target, None, reduction="per_keypoint")) == pytest.approx((sq + 98) / 2)
    # float weights λ_k
    lam = torch.tensor([[2.0, 0.5]])
    assert float(heatmap_loss(pred, target, lam, reduction="sum")) == pytest.approx(2 * sq + 0.5 * 98)
    assert float(heatmap_loss(pred, target, lam, reduction="mean")) == pytest.approx((2 * sq + 49) / (2.5 * 2))


def test_heatmap_loss_no_visible_keypoint_and_gradients():
    pred = torch.rand(2, 3, 4, 4, requires_grad=True)
    target = torch.rand(2, 3, 4, 4)
    none = torch.zeros(2, 3, dtype=torch.bool)
    for red in ("mean", "per_keypoint", "sum"):
        loss = heatmap_loss(pred, target, none, reduction=red)
        assert loss.item() == 0.0
    loss.backward()
    assert torch.all(pred.grad == 0)
    pred.grad = None
    vis = torch.tensor([[True, False, True], [False, False, True]])
    heatmap_loss(pred, target, vis).backward()
    expected = 2 * (pred.detach() - target) * vis[:, :, None, None] / (3 * 16)
    assert torch.allclose(pred.grad, expected, atol=1e-7)


def test_heatmap_loss_bad_input():
    with pytest.raises(ValueError, match="target"):
        heatmap_loss(torch.zeros(1, 2, 3, 3), torch.zeros(1, 3, 3, 3))
    with pytest.raises(ValueError, match="visibility"):
        heatmap_loss(torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 3, 3), torch.ones(2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="reduction"):
        heatmap_loss(torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 3, 3), reduction="max")
    with pytest.raises(ValueError, match="pred"):
        heatmap_loss(torch.zeros(2, 3, 3), torch.zeros(2, 3, 3))


# ----------------------------------------------------------------------------- keypoints


def test_keypoint_loss_hand_computed():
    pred = torch.tensor([[[1.0, 2.0], [10.0, 10.0], [0.0, 0.0]]], requires_grad=True)
    target = torch.tensor([[[0.0, 4.0], [0.0, 0.0], [0.5, -0.5]]])
    vis = torch.tensor([[True, False, True]])
    # visible: |1| + |−2| + |−0.5| + |0.5| = 4 over 2 keypoints · 2 coordinates
    loss = keypoint_loss(pred, target, vis)
    assert loss.item() == pytest.approx(1.0)
    loss.backward()
    expected = torch.tensor([[[1.0, -1.0], [0.0, 0.0], [-1.0, 1.0]]]) / 4
    assert torch.allclose(pred.grad, expected)
    assert keypoint_loss(pred, target).item() == pytest.approx((4 + 20) / 6)
    assert keypoint_loss(pred, target, torch.zeros(1, 3, dtype=torch.bool)).item() == 0.0
    with pytest.raises(ValueError, match="pred_kp"):
        keypoint_loss(torch.zeros(1, 3, 3), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="target_kp"):
        keypoint_loss(torch.zeros(1, 3, 2), torch.zeros(1, 2, 2))


# ----------------------------------------------------------------------------- proxy voting (DPVL)


def _rotated_field(kp: torch.Tensor, H: int, W: int, angle: float, scale: float = 1.0) -> torch.Tensor:
    """(1, 2K, H, W): at every pixel the unit vector to each keypoint, turned by ``angle``, times ``scale``."""
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    c, s = math.cos(angle), math.sin(angle)
    chans = []
    for x, y in kp.tolist():
        dx, dy = x - xs, y - ys
        n = torch.sqrt(dx * dx + dy * dy).clamp_min(1e-12)
        ux, uy = dx / n, dy / n
        chans += [scale * (c * ux - s * uy), scale * (s * ux + c * uy)]
    return torch.stack(chans)[None]


def test_proxy_voting_loss_is_r_sin_alpha_for_a_turned_field():
    # every pixel's vector turned by α from the true direction: its line misses the keypoint by r·|sin α|
    # (r the pixel's distance to the keypoint), checked against the point-to-line distance by projection
    H, W = 9, 11
    kp = torch.tensor([[4.3, 3.7], [20.0, -6.0]], dtype=torch.float64)  # the second lies outside the image
    mask = torch.zeros(1, H, W, dtype=torch.bool)
    mask[0, 2:8, 1:9] = True
    alpha = math.radians(7.0)
    pred = _rotated_field(kp, H, W, alpha, scale=2.5)  # the length does not count, only the direction
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    want = []
    for k, (x, y) in enumerate(kp.tolist()):
        v = pred[0, 2 * k : 2 * k + 2]
        u = v / v.norm(dim=0, keepdim=True)
        rel = torch.stack([x - xs, y - ys])
        perp = rel - (rel * u).sum(0, keepdim=True) * u  # the part of (x_k − p) off the line
        d = perp.norm(dim=0)[mask[0]]
        r = rel.norm(dim=0)[mask[0]]
        assert torch.allclose(d, r * math.sin(alpha), atol=1e-9)
        want += [_smooth_l1(float(t)) for t in d]
    expected = sum(want) / (int(mask.sum()) * 2)
    assert float(proxy_voting_loss(pred, kp[None], mask)) == pytest.approx(expected, rel=1e-9)
    # the exact field gives 0, so does the opposite direction (a line has no sign: the vector-field loss keeps it)
    assert float(proxy_voting_loss(_rotated_field(kp, H, W, 0.0), kp[None], mask)) == pytest.approx(0.0, abs=1e-9)
    assert float(proxy_voting_loss(_rotated_field(kp, H, W, math.pi), kp[None], mask)) == pytest.approx(0.0, abs=1e-9)
    # beta = 0 is the mean distance itself
    ds = []
    for x, y in kp.tolist():
        r = torch.sqrt((x - xs) ** 2 + (y - ys) ** 2)[mask[0]]
        ds.append(r * math.sin(alpha))
    mean_d = float(torch.cat(ds).mean())
    assert float(proxy_voting_loss(pred, kp[None], mask, beta=0.0)) == pytest.approx(mean_d, rel=1e-9)


def test_proxy_voting_loss_weighs_far_pixels_more_than_the_vector_field_loss():
    # the same 10° error at a pixel 2 px and one 40 px from the keypoint: equal vector-field losses,
    # proxy-voting losses in the ratio of the distances (both beyond beta: the L1 branch)
    H, W = 1, 64
    kp = torch.tensor([[[0.0, 0.0]]])
    alpha = math.radians(10.0)
    pred = _rotated_field(kp[0], H, W, alpha).float()
    target = _rotated_field(kp[0], H, W, 0.0).float()
    near = torch.zeros(1, H, W, dtype=torch.bool)
    far = torch.zeros(1, H, W, dtype=torch.bool)
    near[0, 0, 8], far[0, 0, 40] = True, True
    assert float(vector_field_loss(pred, target, near)) == pytest.approx(float(vector_field_loss(pred, target, far)))
    d_near, d_far = 8 * math.sin(alpha), 40 * math.sin(alpha)
    assert float(proxy_voting_loss(pred, kp, near)) == pytest.approx(_smooth_l1(d_near), rel=1e-5)
    assert float(proxy_voting_loss(pred, kp, far)) == pytest.approx(_smooth_l1(d_far), rel=1e-5)


def test_proxy_voting_loss_gradients_turn_the_vectors_to_the_keypoint():
    g = torch.Generator().manual_seed(0)
    H, W = 12, 12
    kp = torch.tensor([[[5.5, 6.2], [1.0, 10.0]]])
    mask = torch.rand(1, H, W, generator=g) > 0.4
    pred = _rotated_field(kp[0].double(), H, W, 0.0).float() + 0.4 * torch.randn(1, 4, H, W, generator=g)
    pred.requires_grad_(True)
    loss = proxy_voting_loss(pred, kp, mask)
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    assert pred.grad[:, :, ~mask[0]].abs().max() == 0  # no gradient off the object
    with torch.no_grad():  # a small step down the gradient lowers the loss
        stepped = pred - 0.05 * pred.grad / pred.grad.abs().max()
    assert float(proxy_voting_loss(stepped, kp, mask)) < float(loss)
    # an empty mask: 0, attached; a zero vector: distance 0, finite gradient
    empty = proxy_voting_loss(pred, kp, torch.zeros(1, H, W, dtype=torch.bool))
    assert float(empty) == 0.0 and empty.requires_grad
    z = torch.zeros(1, 4, H, W, requires_grad=True)
    proxy_voting_loss(z, kp, mask).backward()
    assert torch.isfinite(z.grad).all()


@pytest.mark.parametrize(
    "pred, kp, mask, name",
    [
        (torch.zeros(1, 3, 4, 4), torch.zeros(1, 1, 2), torch.ones(1, 4, 4), "pred"),
        (torch.zeros(1, 4, 4, 4), torch.zeros(1, 1, 2), torch.ones(1, 4, 4), "keypoints"),
        (torch.zeros(1, 4, 4, 4), torch.zeros(1, 2, 2), torch.ones(1, 3, 4), "mask"),
    ],
)
def test_proxy_voting_loss_bad_shapes(pred, kp, mask, name):
    with pytest.raises(ValueError, match=name):
        proxy_voting_loss(pred, kp, mask)
    with pytest.raises(ValueError, match="beta"):
        proxy_voting_loss(torch.zeros(1, 2, 4, 4), torch.zeros(1, 1, 2), torch.ones(1, 4, 4), beta=-1.0)


# ----------------------------------------------------------------------------- total


def test_total_loss_weights_and_log():
    a = torch.tensor(2.0, requires_grad=True)
    b = torch.tensor(3.0, requires_grad=True)
    terms = {"vector_field": a * 1.0, "segmentation": b * 1.0, "heatmap": torch.tensor(0.5)}
    total, log = total_loss(terms, {"vector_field": 1.0, "segmentation": 0.5, "heatmap": 2.0, "keypoint": 9.0})
    assert total.item() == pytest.approx(2.0 + 1.5 + 1.0)
    assert log == pytest.approx({"vector_field": 2.0, "segmentation": 3.0, "heatmap": 0.5, "total": 4.5})
    assert all(type(v) is float for v in log.values())
    total.backward()
    assert float(a.grad) == 1.0 and float(b.grad) == 0.5


def test_total_loss_hvnet_paper_recipe_from_real_terms():
    # L_total = L_vf + L_sg + L_hm (HVNet, Information 2022, §3.2) on real loss terms, gradients reach every input
    g = torch.Generator().manual_seed(3)
    vec = torch.randn(1, 4, 6, 6, generator=g, requires_grad=True)
    seg = torch.randn(1, 1, 6, 6, generator=g, requires_grad=True)
    hm = torch.rand(1, 2, 6, 6, generator=g, requires_grad=True)
    mask = torch.rand(1, 6, 6, generator=g) > 0.3
    terms = {
        "vector_field": vector_field_loss(vec, torch.zeros(1, 4, 6, 6), mask),
        "segmentation": segmentation_loss(seg, mask),
        "heatmap": heatmap_loss(hm, torch.zeros(1, 2, 6, 6), torch.tensor([[True, True]])),
    }
    total, log = total_loss(terms, {"vector_field": 1.0, "segmentation": 1.0, "heatmap": 1.0})
    assert log["total"] == pytest.approx(sum(t.item() for t in terms.values()), rel=1e-6)
    total.backward()
    for x in (vec, seg, hm):
        assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_total_loss_errors_and_non_finite_terms():
    with pytest.raises(ValueError, match="heatmap"):
        total_loss({"vector_field": torch.tensor(1.0), "heatmap": torch.tensor(1.0)}, {"vector_field": 1.0})
    with pytest.raises(ValueError, match="segmentation"):
        total_loss({"segmentation": torch.tensor(1.0)}, {"segmentation": -1.0})
    with pytest.raises(ValueError, match="vector_field"):
        total_loss({"vector_field": torch.ones(3)}, {"vector_field": 1.0})
    with pytest.raises(ValueError, match="terms"):
        total_loss({}, {})
    # a non-finite term is kept, not dropped: the training loop sees it
    total, log = total_loss({"a": torch.tensor(float("nan")), "b": torch.tensor(1.0)}, {"a": 1.0, "b": 1.0})
    assert math.isnan(float(total)) and math.isnan(log["a"]) and math.isnan(log["total"])
