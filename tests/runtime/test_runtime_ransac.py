"""The runtime's numpy RANSAC voting tied to hvnet.voting.ransac_voting (torch).

The two draw different random numbers (numpy vs torch generators), so the tie is:
exact where the algorithm is deterministic (a consistent field: every pixel is an inlier of
the winner, and the least-squares step decides), statistical elsewhere (30 % random
directions, ± 2° noise: same error against the truth, same inlier ratio, same spread)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hvnet.benchmarks.models import synthetic_scene
from hvnet.pose import INVALID_VARIANCE_PX2 as POSE_INVALID
from hvnet.pose import RansacParams
from hvnet.runtime.ransac import INVALID_VARIANCE_PX2, ransac_voting_np
from hvnet.voting import ransac_voting
from hvnet.voting.ransac import INVALID_VARIANCE_PX2 as TORCH_INVALID


def both(scene, seed=0, **kw):
    t = ransac_voting(scene["mask"], scene["vectors"], seed=seed, **kw)
    n = ransac_voting_np(scene["mask"][0, 0].numpy(), scene["vectors"][0].numpy(), seed=seed, **kw)
    return {k: v[0].numpy() for k, v in t.items()}, n


def test_consistent_field_gives_the_same_keypoints_as_torch():
    for seed in range(3):
        s = synthetic_scene(72, 96, 9, outlier_fraction=0.0, seed=seed)
        t, n = both(s, seed)
        truth = s["keypoints"][0].numpy()
        assert t["valid"].all() and n["valid"].all()
        np.testing.assert_allclose(n["keypoints"], truth, atol=1e-3)
        np.testing.assert_allclose(n["keypoints"], t["keypoints"], atol=1e-3)
        np.testing.assert_allclose(n["inlier_ratio"], t["inlier_ratio"], atol=1e-9)
        np.testing.assert_array_equal(n["num_pixels"], t["num_pixels"])


def test_noisy_fields_have_the_same_statistics_as_torch():
    err_t, err_n, gaps, ratios, spread = [], [], [], [], []
    for seed in range(4):
        s = synthetic_scene(72, 96, 9, outlier_fraction=0.3, noise_deg=2.0, seed=seed)
        t, n = both(s, seed)
        truth = s["keypoints"][0].numpy()
        assert t["valid"].all() and n["valid"].all()
        err_t.append(np.linalg.norm(t["keypoints"] - truth, axis=1))
        err_n.append(np.linalg.norm(n["keypoints"] - truth, axis=1))
        gaps.append(np.linalg.norm(t["keypoints"] - n["keypoints"], axis=1))
        ratios.append(np.abs(t["inlier_ratio"] - n["inlier_ratio"]))
        spread.append(np.trace(n["covariance"], axis1=1, axis2=2) / np.trace(t["covariance"], axis1=1, axis2=2))
    err_t, err_n = np.concatenate(err_t), np.concatenate(err_n)
    assert abs(err_t.mean() - err_n.mean()) <= 0.02 and err_n.max() < 1.0
    assert np.concatenate(gaps).max() <= 0.1  # both refine on (nearly) the same inlier set
    assert np.concatenate(ratios).max() <= 0.01
    s = np.concatenate(spread)
    assert 0.5 <= np.median(s) <= 2.0, s


def test_determinism_and_seed():
    s = synthetic_scene(48, 64, 4, outlier_fraction=0.3, noise_deg=2.0, seed=7)
    args = (s["mask"][0, 0].numpy(), s["vectors"][0].numpy())
    a, b, c = ransac_voting_np(*args, seed=3), ransac_voting_np(*args, seed=3), ransac_voting_np(*args, seed=4)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["covariance"], c["covariance"])  # other hypotheses …
    np.testing.assert_allclose(a["keypoints"], c["keypoints"], atol=0.1)  # … the same answer


def test_subsampling_above_max_pixels_keeps_the_answer():
    s = synthetic_scene(96, 128, 4, outlier_fraction=0.3, seed=2)
    n_obj = int(s["mask"].sum())
    assert n_obj > 600
    full = ransac_voting_np(s["mask"][0, 0].numpy(), s["vectors"][0].numpy(), max_pixels=n_obj + 1)
    sub = ransac_voting_np(s["mask"][0, 0].numpy(), s["vectors"][0].numpy(), max_pixels=300)
    np.testing.assert_allclose(sub["keypoints"], full["keypoints"], atol=0.05)


def test_degenerate_inputs_are_invalid_never_nan():
    h, w, K = 32, 40, 3
    vec = np.random.default_rng(0).normal(size=(2 * K, h, w)).astype(np.float32)
    empty = ransac_voting_np(np.zeros((h, w), bool), vec)
    zero = ransac_voting_np(np.ones((h, w), bool), np.zeros_like(vec))
    nan = ransac_voting_np(np.ones((h, w), bool), np.full_like(vec, np.nan))
    tiny = np.zeros((h, w), bool)
    tiny[3, 4:7] = True  # 3 pixels < min_pixels = 5
    few = ransac_voting_np(tiny, vec)
    assert INVALID_VARIANCE_PX2 == TORCH_INVALID
    for r in (empty, zero, nan, few):
        assert not r["valid"].any()
        assert np.all(np.isfinite(r["keypoints"])) and np.all(r["keypoints"] == 0)
        np.testing.assert_array_equal(r["covariance"], np.tile(INVALID_VARIANCE_PX2 * np.eye(2), (K, 1, 1)))
    assert zero["num_pixels"].tolist() == [0] * K and few["num_pixels"].tolist() == [3] * K
    # the torch layer agrees on the same degenerate cases
    t = ransac_voting(torch.zeros(1, h, w, dtype=torch.bool), torch.from_numpy(vec)[None])
    assert not t["valid"].any()


def test_bad_arguments():
    m, v = np.ones((8, 8), bool), np.ones((4, 8, 8), np.float32)
    with pytest.raises(ValueError, match="vectors"):
        ransac_voting_np(m, v[:3])
    with pytest.raises(ValueError, match="mask"):
        ransac_voting_np(np.ones((8, 9), bool), v)
    with pytest.raises(ValueError, match="inlier_threshold"):
        ransac_voting_np(m, v, inlier_threshold=1.5)
    with pytest.raises(ValueError, match="max_pixels"):
        ransac_voting_np(m, v, max_pixels=1)


def test_one_set_of_parameters_and_constants():
    assert INVALID_VARIANCE_PX2 == TORCH_INVALID == POSE_INVALID
    s = synthetic_scene(48, 64, 4, outlier_fraction=0.3, noise_deg=2.0, seed=7)
    args = (s["mask"][0, 0].numpy(), s["vectors"][0].numpy())
    a = ransac_voting_np(*args, seed=3, max_rounds=4)
    b = ransac_voting_np(*args, RansacParams(seed=3, max_rounds=4))
    c = ransac_voting_np(*args, RansacParams(max_rounds=4), seed=3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        np.testing.assert_array_equal(a[k], c[k])
    assert RansacParams.resolve() == RansacParams() and RansacParams.resolve(seed=2).seed == 2
    p = RansacParams(seed=4)
    assert RansacParams.resolve(p) is p and RansacParams.resolve(p, max_rounds=2) == RansacParams(seed=4, max_rounds=2)
    with pytest.raises(ValueError, match="params"):
        RansacParams.resolve({"seed": 1})
    with pytest.raises(ValueError, match="unknown"):
        ransac_voting_np(*args, rounds=3)


def test_the_uncertainty_set_ties_numpy_to_torch_and_leaves_the_keypoints():
    s = synthetic_scene(72, 96, 9, outlier_fraction=0.3, noise_deg=2.0, seed=1)
    m, v = s["mask"][0, 0].numpy(), s["vectors"][0].numpy()
    tr_t, tr_n = [], []
    for seed in range(5):
        t, n = both(s, seed)
        tr_t.append(np.trace(t["covariance"], axis1=1, axis2=2))
        tr_n.append(np.trace(n["covariance"], axis1=1, axis2=2))
        old = ransac_voting_np(m, v, seed=seed, uncertainty_hypotheses=0)
        for key in ("keypoints", "valid", "inlier_ratio", "rounds", "num_pixels"):
            np.testing.assert_array_equal(n[key], old[key])
        assert not np.allclose(n["covariance"], old["covariance"])
    ratio = np.mean(tr_n, 0) / np.mean(tr_t, 0)
    assert np.all(np.abs(ratio - 1) < 0.1), ratio  # the same spread (the rounds' 128: ±25 %)
    assert np.max(np.std(tr_n, 0) / np.mean(tr_n, 0)) < 0.1
