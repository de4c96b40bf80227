"""hvnet.voting.ransac_voting (PVNet RANSAC voting) on ideal and corrupted vector fields.

The fields come from :func:`hvnet.data.samples.dataset.batch_vector_field` (the training
targets), so the truth is the keypoints they were made from.
"""

from __future__ import annotations

import math

import pytest
import torch

from hvnet.data.samples.dataset import batch_vector_field
from hvnet.pose import RansacParams
from hvnet.voting import ransac_voting
from hvnet.voting.ransac import INVALID_VARIANCE_PX2

H, W = 96, 128

#: inside the object, slightly outside it, and outside the image (x > W − 0.5)
KP = torch.tensor(
    [
        [64.0, 48.0],
        [40.0, 40.0],
        [85.3, 57.6],
        [60.7, 28.2],
        [70.0, 66.0],
        [108.0, 50.0],
        [64.0, 82.0],
        [20.0, 30.0],
        [131.5, 48.0],
    ]
)


def ellipse(cx: float, cy: float, ax: float, ay: float) -> torch.Tensor:
    """(H, W) bool object mask."""
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    return ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 < 1


#: 3749 object pixels (more than the default max_pixels = 2048: the subsample is exercised)
BIG = ellipse(64, 48, 40, 30)


def field(
    mask: torch.Tensor, kp: torch.Tensor, outliers: float = 0.3, noise_deg: float = 0.0, seed: int = 0
) -> torch.Tensor:
    """Ideal unit-vector field (B, 2K, H, W) for mask (B, H, W), kp (B, K, 2), with
    i.i.d. N(0, noise_deg) angular noise and a fraction of pixels replaced by random directions."""
    g = torch.Generator().manual_seed(seed)
    B, K, _ = kp.shape
    v = batch_vector_field(mask, kp).view(B, K, 2, H, W)
    if noise_deg:
        a = torch.randn(B, K, H, W, generator=g) * math.radians(noise_deg)
        v = torch.stack([a.cos() * v[:, :, 0] - a.sin() * v[:, :, 1], a.sin() * v[:, :, 0] + a.cos() * v[:, :, 1]], 2)
    bad = torch.rand(B, K, H, W, generator=g) < outliers
    ang = torch.rand(B, K, H, W, generator=g) * (2 * math.pi)
    v = torch.where(bad[:, :, None], torch.stack([ang.cos(), ang.sin()], 2), v)
    return (v * mask[:, None, None]).reshape(B, 2 * K, H, W)


def errors(out: dict, kp: torch.Tensor) -> torch.Tensor:
    return (out["keypoints"].cpu() - kp).norm(dim=-1)


def trace(cov: torch.Tensor) -> torch.Tensor:
    return cov.diagonal(dim1=-2, dim2=-1).sum(-1)


def assert_invalid(out: dict, B: int, K: int) -> None:
    out = {name: value.cpu() for name, value in out.items()}
    assert out["keypoints"].shape == (B, K, 2) and out["covariance"].shape == (B, K, 2, 2)
    assert not out["valid"].any()
    for name in ("keypoints", "mean", "covariance", "inlier_ratio"):
        assert torch.isfinite(out[name]).all(), name
    assert torch.all(out["keypoints"] == 0) and torch.all(out["inlier_ratio"] == 0)
    assert torch.allclose(
        out["covariance"], INVALID_VARIANCE_PX2 * torch.eye(2, dtype=out["covariance"].dtype).expand(B, K, 2, 2)
    )


# ----------------------------------------------------------------------------- accuracy


def test_ideal_field_is_exact():
    mask = BIG[None]
    out = ransac_voting(mask, field(mask, KP[None], outliers=0.0))
    assert out["valid"].all()
    assert errors(out, KP[None]).max() < 1e-2
    # every pair of ideal lines meets at the keypoint: the weighted hypotheses collapse onto it
    assert (out["mean"] - KP[None]).norm(dim=-1).max() < 1e-2
    assert trace(out["covariance"]).max() < 1e-3
    # all voting pixels point at their keypoint (the pixel on keypoint 0 has a zero vector and does not vote)
    assert torch.allclose(out["inlier_ratio"], torch.ones(1, len(KP)))
    assert out["num_pixels"][0, 0] == int(BIG.sum()) - 1 and out["num_pixels"][0, 1] == int(BIG.sum()) - 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_thirty_percent_outliers_within_one_pixel(seed):
    mask = BIG[None]
    out = ransac_voting(mask, field(mask, KP[None], outliers=0.3, seed=seed), seed=seed)
    assert out["valid"].all()
    assert errors(out, KP[None]).max() <= 1.0
    # 70 % true votes plus the random directions that happen to fall in the inlier cone
    assert torch.all(out["inlier_ratio"] > 0.65) and torch.all(out["inlier_ratio"] < 0.8)
    c = out["covariance"]
    assert torch.allclose(c, c.transpose(-1, -2))
    assert torch.all(trace(c) >= 0) and torch.all(c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] ** 2 >= -1e-6)


def test_small_subsample_still_accurate():
    mask = BIG[None]
    out = ransac_voting(mask, field(mask, KP[None], outliers=0.3, seed=4), max_pixels=256, seed=4)
    assert out["valid"].all() and errors(out, KP[None]).max() <= 1.0


def test_covariance_grows_with_noise():
    mask = BIG[None]
    for seed in (0, 1):
        clean = ransac_voting(mask, field(mask, KP[None], outliers=0.3, seed=seed), seed=seed)
        noisy = ransac_voting(mask, field(mask, KP[None], outliers=0.3, noise_deg=5.0, seed=seed), seed=seed)
        tc, tn = trace(clean["covariance"])[0], trace(noisy["covariance"])[0]
        assert torch.all(tn > tc), (tc, tn)
        assert tn.median() > 5 * tc.median()
        assert torch.all(noisy["inlier_ratio"] < clean["inlier_ratio"])


def test_vector_length_does_not_matter():
    # scaling by powers of two is exact in floating point, so normalisation must give identical results
    mask = BIG[None]
    v = field(mask, KP[None], seed=5)
    g = torch.Generator().manual_seed(5)
    scale = 2.0 ** torch.randint(-4, 5, (1, len(KP), 1, H, W), generator=g).float()
    scaled = (v.view(1, len(KP), 2, H, W) * scale).view_as(v)
    a, b = ransac_voting(mask, v, seed=5), ransac_voting(mask, scaled, seed=5)
    for name in a:
        assert torch.equal(a[name], b[name]), name


def test_mask_forms_and_float64():
    mask = BIG[None]
    v = field(mask, KP[None], seed=6)
    ref = ransac_voting(mask, v, seed=6)
    prob = torch.where(mask, 0.9, 0.1)[:, None]  # (B, 1, H, W) probabilities
    assert torch.equal(ransac_voting(prob, v, seed=6)["keypoints"], ref["keypoints"])
    assert torch.equal(ransac_voting(mask.to(torch.uint8), v, seed=6)["keypoints"], ref["keypoints"])
    out64 = ransac_voting(mask, v.double(), seed=6)
    assert out64["keypoints"].dtype == torch.float64 and out64["covariance"].dtype == torch.float64
    assert errors(out64, KP[None]).max() <= 1.0


# ----------------------------------------------------------------------------- determinism and batching


def test_same_seed_identical_other_seed_accurate():
    mask = BIG[None]
    v = field(mask, KP[None], seed=7)
    a, b = ransac_voting(mask, v, seed=11), ransac_voting(mask, v, seed=11)
    for name in a:
        assert torch.equal(a[name], b[name]), name
    c = ransac_voting(mask, v, seed=12)
    assert errors(a, KP[None]).max() <= 1.0 and errors(c, KP[None]).max() <= 1.0


def test_batch_equals_items_alone():
    # a large object (subsampled), the same geometry at half the size, no object, another one
    half = (KP - torch.tensor([64.0, 48.0])) * 0.5 + torch.tensor([50.0, 40.0])
    masks = torch.stack([BIG, ellipse(50, 40, 20, 15), torch.zeros(H, W, dtype=torch.bool), ellipse(80, 50, 30, 25)])
    kp = torch.stack([KP, half, KP, KP.flip(0)])
    v = torch.cat([field(masks[i : i + 1], kp[i : i + 1], seed=20 + i) for i in range(4)])
    batch = ransac_voting(masks, v, seed=3)
    assert batch["valid"][[0, 1, 3]].all() and not batch["valid"][2].any()
    for i in range(4):
        alone = ransac_voting(masks[i : i + 1], v[i : i + 1], seed=3)
        assert torch.equal(alone["valid"], batch["valid"][i : i + 1])
        assert torch.equal(alone["rounds"], batch["rounds"][i : i + 1])
        assert torch.equal(alone["num_pixels"], batch["num_pixels"][i : i + 1])
        for name in ("keypoints", "mean", "covariance", "inlier_ratio"):
            assert torch.allclose(alone[name], batch[name][i : i + 1], rtol=1e-4, atol=1e-3), (i, name)
    for i in (0, 1, 3):
        assert errors({"keypoints": batch["keypoints"][i : i + 1]}, kp[i : i + 1]).max() <= 1.0


def test_rounds_follow_the_confidence_rule():
    mask = BIG[None]
    v = field(mask, KP[None], seed=8)
    # 128 hypotheses at w ≈ 0.7: 1 − (1 − 0.49)^128 ≈ 1, one round suffices
    assert torch.all(ransac_voting(mask, v)["rounds"] == 1)
    # 4 per round: 1 − 0.51^4 ≈ 0.93 < 0.99 after one round, so at least two
    few = ransac_voting(mask, v, num_hypotheses=4)
    assert torch.all(few["rounds"] >= 2) and torch.all(few["rounds"] <= 20)
    assert torch.all(ransac_voting(mask, v, num_hypotheses=4, max_rounds=1)["rounds"] == 1)
    forced = ransac_voting(mask, v, min_rounds=3, max_rounds=5)
    assert torch.all(forced["rounds"] == 3) and errors(forced, KP[None]).max() <= 1.0


# ----------------------------------------------------------------------------- degenerate input


def test_empty_and_all_background_masks():
    K = len(KP)
    v = field(BIG[None].expand(2, H, W), KP[None].expand(2, K, 2))
    assert_invalid(ransac_voting(torch.zeros(2, H, W, dtype=torch.bool), v), 2, K)
    # probabilities all below the threshold: all background
    assert_invalid(ransac_voting(torch.full((2, 1, H, W), 0.2), v), 2, K)
    # a few pixels (< min_pixels)
    tiny = torch.zeros(2, H, W, dtype=torch.bool)
    tiny[:, 10, 10:13] = True
    assert_invalid(ransac_voting(tiny, v), 2, K)
    # object pixels whose predicted vectors are all zero
    assert_invalid(ransac_voting(BIG[None].expand(2, H, W), torch.zeros(2, 2 * K, H, W)), 2, K)


def test_parallel_field_is_invalid_not_nan():
    # every vector points right: all line pairs are parallel, no hypothesis exists
    v = torch.zeros(1, 4, H, W)
    v[:, 0::2] = 1.0
    assert_invalid(ransac_voting(BIG[None], v), 1, 2)


def test_zero_vectors_for_one_keypoint_only():
    mask = BIG[None]
    v = field(mask, KP[None, :3], seed=9)
    v[:, 2:4] = 0.0  # keypoint 1 has no votes
    out = ransac_voting(mask, v)
    assert out["valid"].tolist() == [[True, False, True]]
    assert errors(out, KP[None, :3])[0, [0, 2]].max() <= 1.0
    assert torch.isfinite(out["covariance"]).all()


def test_non_finite_vectors_do_not_vote():
    mask = BIG[None]
    v = field(mask, KP[None], seed=10)
    g = torch.Generator().manual_seed(10)
    broken = torch.rand(1, 1, H, W, generator=g) < 0.05
    v = torch.where(broken, float("nan"), v)
    v[:, :, 40, 30:40] = float("inf")
    out = ransac_voting(mask, v)
    for name in ("keypoints", "mean", "covariance", "inlier_ratio"):
        assert torch.isfinite(out[name]).all(), name
    assert out["valid"].all() and errors(out, KP[None]).max() <= 1.0
    assert torch.all(out["num_pixels"] < int(BIG.sum()) - 10)


@pytest.mark.parametrize(
    "mask, vectors, kwargs, name",
    [
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(1, 3, H, W), {}, "vectors"),
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(2, H, W), {}, "vectors"),
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(1, 2, H, W, dtype=torch.int64), {}, "vectors"),
        (torch.ones(1, H, W + 1, dtype=torch.bool), torch.zeros(1, 2, H, W), {}, "mask"),
        (torch.ones(2, H, W, dtype=torch.bool), torch.zeros(1, 2, H, W), {}, "mask"),
        (torch.ones(1, 2, H, W), torch.zeros(1, 2, H, W), {}, "mask"),
        ([[True]], torch.zeros(1, 2, H, W), {}, "mask"),
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(1, 2, H, W), {"inlier_threshold": 1.5}, "inlier_threshold"),
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(1, 2, H, W), {"num_hypotheses": 0}, "num_hypotheses"),
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(1, 2, H, W), {"confidence": 1.0}, "confidence"),
        (torch.ones(1, H, W, dtype=torch.bool), torch.zeros(1, 2, H, W), {"min_rounds": 0}, "min_rounds"),
    ],
)
def test_bad_input_raises_naming_the_argument(mask, vectors, kwargs, name):
    with pytest.raises(ValueError, match=name):
        ransac_voting(mask, vectors, **kwargs)


def test_parameters_as_a_ransac_params_or_as_keywords_are_the_same_call():
    mask = BIG[None]
    v = field(mask, KP[None], seed=8)
    kw = ransac_voting(mask, v, num_hypotheses=64, seed=1, max_rounds=3)
    params = RansacParams(num_hypotheses=64, seed=1, max_rounds=3)
    for other in (
        ransac_voting(mask, v, params),
        ransac_voting(mask, v, RansacParams(seed=1), num_hypotheses=64, max_rounds=3),
    ):
        for name in kw:
            assert torch.equal(kw[name], other[name]), name
    with pytest.raises(ValueError, match="unknown"):
        ransac_voting(mask, v, num_hypothesis=64)
    with pytest.raises(ValueError, match="params"):
        ransac_voting(mask, v, {"num_hypotheses": 64})
    with pytest.raises(ValueError, match="num_hypotheses"):
        ransac_voting(mask, v, params, num_hypotheses=0)


# ----------------------------------------------------------------------------- devices

#: Every device this machine has: the CPU always, CUDA where there is a GPU (the same code path).
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
def test_device_accuracy_and_determinism(device):
    dev = torch.device(device)
    half = (KP - torch.tensor([64.0, 48.0])) * 0.5 + torch.tensor([50.0, 40.0])
    masks = torch.stack([BIG, ellipse(50, 40, 20, 15)])
    kp = torch.stack([KP, half])
    v = torch.cat([field(masks[i : i + 1], kp[i : i + 1], seed=30 + i) for i in range(2)])
    a = ransac_voting(masks.to(dev), v.to(dev), seed=1)
    b = ransac_voting(masks.to(dev), v.to(dev), seed=1)
    assert a["keypoints"].device.type == dev.type and a["covariance"].device.type == dev.type
    for name in a:
        assert torch.equal(a[name], b[name]), name
    assert a["valid"].all() and errors(a, kp).max() <= 1.0
    cpu = ransac_voting(masks, v, seed=1)
    assert errors(cpu, kp).max() <= 1.0
    assert_invalid(ransac_voting(torch.zeros(1, H, W, dtype=torch.bool, device=dev), v[:1].to(dev)), 1, len(KP))


def test_the_covariance_comes_from_a_separate_larger_set():
    """PVNet's estimate_voting_distribution_with_mean: 4096 hypotheses drawn once the keypoint is
    known.  The keypoints do not change; the spread is steadier than from the rounds' 128."""
    mask = BIG[None]
    v = field(mask, KP[None], outliers=0.3, noise_deg=2.0, seed=4)
    outs = {n: [ransac_voting(mask, v, seed=s, uncertainty_hypotheses=n) for s in range(5)] for n in (0, 4096)}
    assert int(outs[0][0]["rounds"].max()) == 1  # every keypoint stopped after one round of 128
    for new, old in zip(outs[4096], outs[0], strict=True):
        for key in ("keypoints", "valid", "inlier_ratio", "rounds", "num_pixels"):
            assert torch.equal(new[key], old[key]), key
    traces = {n: torch.stack([trace(o["covariance"][0]) for o in out]) for n, out in outs.items()}  # (seeds, K)
    cv = {n: (t.std(0) / t.mean(0)) for n, t in traces.items()}
    assert float(cv[4096].max()) < 0.12 and float(cv[4096].median()) < 0.6 * float(cv[0].median()), cv
