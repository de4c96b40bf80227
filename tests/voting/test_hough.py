"""The HVNet paper's (Information 2022) Hough voting layer (hvnet.voting.hough_voting).

Ideal inputs come from the numpy targets (hvnet.data.samples.targets.vector_field /
heatmaps); the seeds are checked against hvnet.keypoints.farthest_point_sampling
and the candidate restriction against a brute-force numpy evaluation written
here; the export against ONNX Runtime.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hvnet.data.samples.targets import heatmaps as np_heatmaps
from hvnet.data.samples.targets import vector_field as np_vector_field
from hvnet.keypoints import farthest_point_sampling
from hvnet.pose import DEGENERATE_VARIANCE_PX2, INVALID_VARIANCE_PX2, pnp_covariances
from hvnet.voting import hough_voting


def disc(h: int, w: int, cx: float, cy: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def ideal_inputs(masks, kps, sigma: float = 1.0):
    """masks (B, H, W) bool, kps (B, K, 2) px → mask_prob (B, 1, H, W), vectors, heatmaps (torch float32)."""
    masks = np.asarray(masks)
    kps = np.asarray(kps, dtype=np.float64)
    _, h, w = masks.shape
    vec = np.stack([np_vector_field(m, kp) for m, kp in zip(masks, kps, strict=True)])
    hm = np.stack([np_heatmaps(kp, h, w, sigma_px=sigma) for kp in kps])
    return (torch.from_numpy(masks.astype(np.float32))[:, None], torch.from_numpy(vec), torch.from_numpy(hm))


def kp_error(out, kps) -> np.ndarray:
    return np.linalg.norm(out["keypoints"].detach().numpy() - np.asarray(kps), axis=-1)


def with_random_directions(vectors, masks, fraction: float, seed: int):
    """Replace the vectors of a random ``fraction`` of the object pixels by random unit directions."""
    rng = np.random.default_rng(seed)
    v = vectors.numpy().copy()
    B, K2, h, w = v.shape
    hit = (rng.random((B, h, w)) < fraction) & np.asarray(masks)
    ang = rng.uniform(-np.pi, np.pi, size=(B, K2 // 2, h, w))
    rand = np.stack([np.cos(ang), np.sin(ang)], axis=2).reshape(B, K2, h, w)
    v = np.where(hit[:, None], rand, v).astype(np.float32)
    return torch.from_numpy(v), hit


def brute_force(seeds, seed_w, vectors, heatmaps, margin: int = 0):
    """Full-grid evaluation of score_k(p) = H_k(p) · Σ_i w_i cos(p − s_i, v_k(s_i)) / Σ_i w_i.

    One item: seeds (n, 2), seed_w (n,), vectors (2K, H, W), heatmaps (K, H, W);
    grid extended by ``margin`` px with the nearest in-image heatmap value.
    Returns the arg-max positions (K, 2) (first in raster order) and scores (K,).
    """
    v = np.asarray(vectors, dtype=np.float64)
    hm = np.asarray(heatmaps, dtype=np.float64)
    s = np.asarray(seeds, dtype=np.float64)
    wts = np.asarray(seed_w, dtype=np.float64)
    K, h, w = hm.shape
    ys, xs = np.mgrid[-margin : h + margin, -margin : w + margin]
    proxy = hm[:, np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)]  # (K, H', W')
    sx, sy = s[:, 0].astype(int), s[:, 1].astype(int)
    best_pos, best_score = [], []
    for k in range(K):
        vote = np.zeros(xs.shape)
        for i in range(len(s)):
            d = v[2 * k : 2 * k + 2, sy[i], sx[i]]
            nd = np.hypot(*d)
            ux, uy = xs - s[i, 0], ys - s[i, 1]
            nu = np.hypot(ux, uy)
            ok = (nu > 1e-6) & (nd > 1e-6)
            cos = np.where(ok, (ux * d[0] + uy * d[1]) / np.where(ok, nu * nd, 1.0), 0.0)
            vote += wts[i] * cos
        score = proxy[k] * vote / max(wts.sum(), 1.0)
        j = int(np.argmax(score))
        best_pos.append([xs.flat[j], ys.flat[j]])
        best_score.append(score.flat[j])
    return np.array(best_pos, dtype=np.float64), np.array(best_score)


def random_problem(B: int, K: int, h: int, w: int, seed: int):
    """Blob masks (probabilities), vectors = the field toward random keypoints +
    Gaussian noise, heatmaps = a blob at each keypoint + a distractor blob +
    uniform noise (continuous values: no ties)."""
    rng = np.random.default_rng(seed)
    masks = np.stack(
        [disc(h, w, rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h, 0.3 * min(h, w)) for _ in range(B)]
    )
    prob = np.where(masks, rng.uniform(0.6, 1.0, masks.shape), rng.uniform(0.0, 0.4, masks.shape))
    kps = rng.uniform([0, 0], [w - 1, h - 1], size=(B, K, 2))
    vec = np.stack([np_vector_field(np.ones((h, w), bool), kp) for kp in kps]) + rng.normal(0, 0.4, (B, 2 * K, h, w))
    hm = np.zeros((B, K, h, w))
    for b in range(B):
        hm[b] += rng.uniform(0.5, 1.0) * np_heatmaps(kps[b], h, w, sigma_px=rng.uniform(1.0, 2.0))
        other = rng.uniform([0, 0], [w - 1, h - 1], size=(K, 2))
        hm[b] += rng.uniform(0.2, 0.8) * np_heatmaps(other, h, w, sigma_px=rng.uniform(1.0, 2.5))
    hm += rng.uniform(0.0, 0.05, hm.shape)
    as_t = lambda a: torch.from_numpy(a.astype(np.float32))  # noqa: E731
    return masks, as_t(prob)[:, None], as_t(vec), as_t(hm)


# ------------------------------------------------------------------ seeds


def test_seeds_are_farthest_point_sampling_over_object_pixels():
    rng = np.random.default_rng(3)
    mask = disc(20, 24, 11.3, 9.1, 6.5) & (rng.random((20, 24)) < 0.8)
    rows, cols = np.nonzero(mask)  # raster order
    pts = np.stack([cols, rows, np.zeros_like(cols)], axis=1).astype(np.float64)
    expect = farthest_point_sampling(pts, 10, init="center")[:, :2]
    mp, vec, hm = ideal_inputs(mask[None], [[[11.0, 9.0]]])
    out = hough_voting(mp, vec, hm, num_seeds=10)
    np.testing.assert_array_equal(out["seeds"][0].numpy(), expect)
    np.testing.assert_array_equal(out["seed_weights"][0].numpy(), np.ones(10))

    # fewer object pixels than seeds: the distinct ones are FPS, repeats weigh 0
    small = np.zeros((8, 9), dtype=bool)
    small[[2, 3, 5], [4, 6, 1]] = True
    rows, cols = np.nonzero(small)
    pts = np.stack([cols, rows, np.zeros_like(cols)], axis=1).astype(np.float64)
    mp, vec, hm = ideal_inputs(small[None], [[[4.0, 4.0]]])
    out = hough_voting(mp, vec, hm, num_seeds=10)
    np.testing.assert_array_equal(out["seeds"][0, :3].numpy(), farthest_point_sampling(pts, 3, init="center")[:, :2])
    np.testing.assert_array_equal(out["seed_weights"][0].numpy(), [1, 1, 1] + [0] * 7)
    assert bool(out["valid"].all())


# ------------------------------------------------------------------ accuracy


def test_hard_voting_recovers_ideal_keypoints_to_the_nearest_pixel():
    h, w = 48, 64
    masks = np.stack([disc(h, w, 30.2, 24.7, 14.0), disc(h, w, 40.0, 20.0, 10.0)])
    kps = np.array(
        [
            [[30.3, 24.6], [10.2, 5.7], [50.5, 40.1], [23.7, 31.9]],  # centre (on mask), off-mask points
            [[40.0, 20.0], [44.49, 27.51], [5.8, 44.3], [62.6, 0.4]],
        ]
    )
    out = hough_voting(*ideal_inputs(masks, kps))
    err = kp_error(out, kps)
    assert err.max() <= 0.75, err
    assert bool(out["valid"].all()) and bool(out["exact"].all())
    assert torch.all(out["scores"] > 0.7) and torch.all(out["scores"] <= 1.0 + 1e-6)
    assert torch.all(out["confidence"] >= 0.75) and torch.all(out["confidence"] <= 1.0)
    assert out["keypoints"].shape == (2, 4, 2) and out["covariance"].shape == (2, 4, 2, 2)


def test_keypoints_outside_the_image_need_the_border_margin():
    h, w = 40, 48
    masks = disc(h, w, 30.0, 20.0, 12.0)[None]
    kps = np.array([[[w + 3.6, 20.3], [-2.7, -3.2], [25.2, h + 2.4]]])
    inputs = ideal_inputs(masks, kps, sigma=1.5)
    inside = hough_voting(*inputs)
    outside = hough_voting(*inputs, border_margin=8)
    assert kp_error(inside, kps).min() > 2.0  # stuck on the border without the margin
    err = kp_error(outside, kps)
    assert err.max() <= 0.75, err
    assert bool(outside["valid"].all()) and bool(outside["exact"].all())
    soft = hough_voting(*inputs, mode="soft", border_margin=8)
    assert kp_error(soft, kps).max() <= 0.75


def test_hard_voting_with_30_percent_random_directions():
    h, w = 48, 64
    masks = np.stack([disc(h, w, 28.0, 22.0, 15.0), disc(h, w, 36.0, 26.0, 12.0)])
    rng = np.random.default_rng(7)
    kps = rng.uniform([4, 4], [w - 5, h - 5], size=(2, 6, 2))
    mp, vec, hm = ideal_inputs(masks, kps, sigma=1.5)
    hm = hm + 0.02 * torch.from_numpy(rng.random(hm.shape).astype(np.float32))
    noisy, hit = with_random_directions(vec, masks, 0.3, seed=11)
    out = hough_voting(mp, noisy, hm)
    seeds = out["seeds"].numpy().astype(int)
    outlier_seeds = sum(hit[b, seeds[b, :, 1], seeds[b, :, 0]].sum() for b in range(2))
    assert outlier_seeds >= 2  # the random directions really reach the vote
    assert kp_error(out, kps).max() <= 1.5
    assert kp_error(hough_voting(mp, noisy, hm, mode="soft"), kps).max() <= 1.5
    assert bool(out["valid"].all())


def test_soft_voting_is_subpixel_on_ideal_inputs():
    h, w = 40, 48
    masks = disc(h, w, 24.0, 20.0, 12.0)[None]
    rng = np.random.default_rng(5)
    kps = rng.uniform([5, 5], [w - 6, h - 6], size=(1, 8, 2))
    inputs = ideal_inputs(masks, kps)
    soft = kp_error(hough_voting(*inputs, mode="soft"), kps)
    hard = kp_error(hough_voting(*inputs, mode="hard"), kps)
    assert soft.max() <= 0.05, soft  # target 0.2 px
    assert hard.mean() > 0.2  # the hard arg-max keeps the pixel rounding error


def test_soft_voting_gradcheck_float64():
    torch.manual_seed(0)
    h = w = 10
    mask = torch.from_numpy(disc(h, w, 4.6, 5.2, 3.5)).to(torch.float64)[None, None]
    vec = torch.randn(1, 4, h, w, dtype=torch.float64, requires_grad=True)
    hm = (0.2 + torch.rand(1, 2, h, w, dtype=torch.float64)).requires_grad_(True)

    def f(v, m):
        out = hough_voting(mask, v, m, num_seeds=4, mode="soft", candidates=24, soft_radius=2.5)
        return out["keypoints"], out["scores"], out["covariance"]

    assert torch.autograd.gradcheck(f, (vec, hm), eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)
    kp = f(vec, hm)[0]
    kp.sum().backward()
    assert vec.grad.abs().sum() > 0 and hm.grad.abs().sum() > 0  # differentiable end to end


# ------------------------------------------------------------------ behaviour


def test_deterministic():
    masks, mp, vec, hm = random_problem(2, 3, 24, 28, seed=1)
    for mode in ("hard", "soft"):
        a = hough_voting(mp, vec, hm, mode=mode)
        b = hough_voting(mp.clone(), vec.clone(), hm.clone(), mode=mode)
        for key in a:
            assert torch.equal(a[key], b[key]), key


def test_empty_and_background_masks_are_invalid_without_nan():
    h, w = 16, 20
    rng = np.random.default_rng(2)
    good = disc(h, w, 10.0, 8.0, 5.0)
    mp, vec, hm = ideal_inputs(np.stack([good, good, good, good]), np.tile([[[9.4, 7.6], [2.2, 14.0]]], (4, 1, 1)))
    mp = mp.clone()
    mp[0] = 0.0  # empty mask
    mp[1] = 0.3  # all background: probability everywhere below the threshold
    mp[2] = 0.0
    mp[2, 0, 8, 10] = 1.0  # a single object pixel
    vec = vec + torch.from_numpy(rng.normal(0, 0.01, vec.shape).astype(np.float32))
    for mode in ("hard", "soft"):
        out = hough_voting(mp, vec, hm, mode=mode)
        for key, t in out.items():
            assert torch.isfinite(t.float()).all(), key
        assert not out["valid"][:3].any() and bool(out["valid"][3].all())
        assert torch.all(out["confidence"][:3] == 0)
        solo = hough_voting(mp[3:], vec[3:], hm[3:], mode=mode)
        torch.testing.assert_close(out["keypoints"][3:], solo["keypoints"])
    # the whole image as object, and a (B, H, W) boolean mask, work too
    full = hough_voting(
        torch.ones(1, h, w, dtype=torch.bool), *ideal_inputs(np.ones((1, h, w), bool), [[[9.4, 7.6]]])[1:]
    )
    assert bool(full["valid"].all()) and kp_error(full, [[[9.4, 7.6]]]).max() <= 0.75


def test_batched_equals_per_item():
    masks, mp, vec, hm = random_problem(3, 4, 24, 28, seed=4)
    for mode, margin in (("hard", 0), ("soft", 0), ("hard", 3)):
        batched = hough_voting(mp, vec, hm, mode=mode, border_margin=margin)
        for b in range(3):
            solo = hough_voting(mp[b : b + 1], vec[b : b + 1], hm[b : b + 1], mode=mode, border_margin=margin)
            for key in batched:
                torch.testing.assert_close(batched[key][b : b + 1], solo[key], atol=1e-5, rtol=1e-5, msg=key)


def test_covariance_grows_with_noisier_fields():
    h, w = 48, 64
    masks = disc(h, w, 30.0, 24.0, 15.0)[None]
    rng = np.random.default_rng(9)
    kps = rng.uniform([6, 6], [w - 7, h - 7], size=(1, 6, 2))
    mp, vec, hm = ideal_inputs(masks, kps, sigma=1.5)
    clean = hough_voting(mp, vec, hm)
    noisy = hough_voting(mp, with_random_directions(vec, masks, 0.3, seed=2)[0], hm)
    tr = lambda o: torch.diagonal(o["covariance"], dim1=-2, dim2=-1).sum(-1)  # noqa: E731
    assert torch.all(tr(noisy) > tr(clean))
    assert torch.all(noisy["confidence"] < clean["confidence"] + 1e-6)
    for out in (clean, noisy):
        c = out["covariance"]
        torch.testing.assert_close(c, c.transpose(-1, -2))
        det = c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]
        assert torch.all(c[..., 0, 0] > 0) and torch.all(det > 0)
        # the floor is hvnet.pose's, applied once, to what the weighted PnP gets
        floored = torch.as_tensor(pnp_covariances(c.reshape(-1, 2, 2).double().numpy()))
        assert torch.all(floored[..., 0, 0] >= 1 / 12 - 1e-6)


def test_covariance_is_not_floored_so_a_peak_without_spread_gets_no_pnp_weight():
    """The Hough covariance carries no floor of its own (hvnet.pose floors it, once): a keypoint
    whose score peak and rays have no spread stays below DEGENERATE_VARIANCE_PX2 → no PnP weight."""
    h, w = 48, 64
    masks = disc(h, w, 30.0, 24.0, 15.0)[None]
    kps = np.array([[[30.0, 24.0], [20.0, 20.0], [40.0, 28.0]]])
    mp, vec, hm = ideal_inputs(masks, kps, sigma=1.5)
    one_hot = torch.zeros_like(hm)
    for k, (x, y) in enumerate(kps[0]):
        one_hot[0, k, int(y), int(x)] = 1.0  # a single-pixel peak: no score spread
    c = hough_voting(mp, vec, one_hot)["covariance"][0].double().numpy()
    assert np.all(np.linalg.eigvalsh(c)[:, -1] < DEGENERATE_VARIANCE_PX2)
    assert np.allclose(pnp_covariances(c), INVALID_VARIANCE_PX2 * np.eye(2))


def test_candidate_restriction_matches_brute_force():
    inexact = 0
    for seed, margin in ((0, 0), (1, 0), (2, 3)):
        masks, mp, vec, hm = random_problem(2, 3, 20, 24, seed=seed)
        full = hough_voting(mp, vec, hm, candidates=None, border_margin=margin)
        assert bool(full["exact"].all())
        for b in range(2):
            pos, score = brute_force(full["seeds"][b], full["seed_weights"][b], vec[b], hm[b], margin)
            np.testing.assert_allclose(full["keypoints"][b].numpy(), pos)
            np.testing.assert_allclose(full["scores"][b].numpy(), score, atol=1e-5)
            for m in (2, 32):  # 2 candidates: the flag must catch the misses
                restricted = hough_voting(
                    mp[b : b + 1], vec[b : b + 1], hm[b : b + 1], candidates=m, border_margin=margin
                )
                assert torch.equal(restricted["seeds"][0], full["seeds"][b])
                ex = restricted["exact"][0].numpy()
                inexact += int((~ex).sum())
                assert m == 2 or ex.all()
                np.testing.assert_allclose(restricted["keypoints"][0].numpy()[ex], pos[ex])
                np.testing.assert_allclose(restricted["scores"][0].numpy()[ex], score[ex], atol=1e-5)
    assert inexact > 0


def test_bad_inputs_raise_value_error_naming_the_argument():
    mp, vec, hm = torch.ones(1, 1, 8, 8), torch.zeros(1, 4, 8, 8), torch.zeros(1, 2, 8, 8)
    cases = [
        ((mp, vec[:, :3], hm), {}, "vectors"),
        ((mp[..., :7], vec, hm), {}, "mask_prob"),
        ((mp, vec, hm[0]), {}, "heatmaps"),
        ((mp, vec, hm), {"mode": "median"}, "mode"),
        ((mp, vec, hm), {"num_seeds": 0}, "num_seeds"),
        ((mp, vec, hm), {"candidates": 0}, "candidates"),
        ((mp, vec, hm), {"border_margin": -1}, "border_margin"),
        ((mp, vec, hm), {"temperature": 0.0}, "temperature"),
        ((mp.numpy(), vec, hm), {}, "mask_prob"),
    ]
    for args, kwargs, name in cases:
        with pytest.raises(ValueError, match=name):
            hough_voting(*args, **kwargs)


# ------------------------------------------------------------------ export


@pytest.mark.filterwarnings("ignore:# The axis name")
def test_onnx_export_with_dynamic_shapes_matches_onnxruntime(tmp_path):
    import onnxruntime as ort

    class Voting(torch.nn.Module):
        def forward(self, mask_prob, vectors, heatmaps):
            out = hough_voting(mask_prob, vectors, heatmaps, mode="hard")
            return out["keypoints"], out["scores"], out["valid"], out["exact"]

    _, *example = random_problem(2, 3, 32, 40, seed=0)
    B, H, W = (torch.export.Dim(n, min=1) for n in ("B", "H", "W"))
    dyn = {name: {0: B, 2: H, 3: W} for name in ("mask_prob", "vectors", "heatmaps")}
    path = tmp_path / "hough.onnx"
    torch.onnx.export(
        Voting().eval(), tuple(example), str(path), dynamo=True, dynamic_shapes=dyn, opset_version=18, optimize=False
    )
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    # the export example, another size and batch, and a map with fewer pixels than candidates
    for shape, seed in (((2, 3, 32, 40), 0), ((3, 3, 24, 29), 5), ((1, 3, 6, 7), 6)):
        _, *inputs = random_problem(*shape, seed=seed)
        ref = Voting()(*inputs)
        got = sess.run(None, {n: t.numpy() for n, t in zip(names, inputs, strict=True)})
        np.testing.assert_allclose(got[0], ref[0].numpy(), atol=1e-3, rtol=0)
        np.testing.assert_allclose(got[1], ref[1].numpy(), atol=1e-4, rtol=0)
        np.testing.assert_array_equal(got[2], ref[2].numpy())
        np.testing.assert_array_equal(got[3], ref[3].numpy())
