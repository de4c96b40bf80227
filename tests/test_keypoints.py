"""hvnet.keypoints: farthest point sampling and the HVNet paper's sparse asymmetric circle points."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hvnet.keypoints import (
    DOCKING_RING_ANGLES,
    DOCKING_RING_DIAMETER_MM,
    central_angles,
    circle_keypoints,
    docking_ring_keypoints,
    farthest_point_sampling,
    fps_keypoints,
    is_asymmetric,
    sparse_circle_angles,
)

RULE_AS_WRITTEN = [60.0, 92.0, 125.0, 160.0, 198.0, 240.0, 287.0, 341.0]
CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * [30.0, 20.0, 10.0]


def _cloud(seed=0, n=2000):
    return np.random.default_rng(seed).normal(size=(n, 3)) * [40.0, 25.0, 10.0]


# --------------------------------------------------------------------------- FPS


def test_fps_deterministic_and_shapes():
    P = _cloud()
    a = farthest_point_sampling(P, 8)
    b = farthest_point_sampling(P, 8)
    assert a.shape == (8, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    sel, idx = farthest_point_sampling(P, 8, return_indices=True)
    np.testing.assert_array_equal(sel, a)
    np.testing.assert_array_equal(P[idx], a)
    assert len(set(idx.tolist())) == 8
    # The seed is irrelevant for init="center".
    np.testing.assert_array_equal(farthest_point_sampling(P, 8, seed=5), a)


def test_fps_random_init_seeded():
    P = _cloud(1)
    a = farthest_point_sampling(P, 6, seed=1, init="random")
    np.testing.assert_array_equal(a, farthest_point_sampling(P, 6, seed=1, init="random"))
    firsts = {tuple(farthest_point_sampling(P, 1, seed=s, init="random")[0]) for s in range(5)}
    assert len(firsts) > 1  # different seeds pick different first points


def test_fps_center_init_is_the_pvnet_rule():
    P = _cloud(2, 500)
    sel, idx = farthest_point_sampling(P, 5, return_indices=True)
    center = 0.5 * (P.min(0) + P.max(0))
    assert idx[0] == np.argmax(np.linalg.norm(P - center, axis=1))
    chosen = [center, P[idx[0]]]
    for i in range(1, 5):  # each next point maximises the distance to the chosen set incl. the centre
        d = np.min(np.linalg.norm(P[:, None] - np.array(chosen)[None], axis=2), axis=1)
        assert idx[i] == np.argmax(d)
        chosen.append(P[idx[i]])


def test_fps_picks_extreme_points():
    inner = np.random.default_rng(3).uniform(-0.5, 0.5, size=(300, 3)) * [30.0, 20.0, 10.0]
    P = np.vstack([inner[:150], CUBE, inner[150:]])
    sel = farthest_point_sampling(P, 8)
    assert {tuple(x) for x in sel} == {tuple(x) for x in CUBE}
    # Random init: the first point is the seeded numpy Generator's draw.
    _, idx = farthest_point_sampling(P, 8, init="random", seed=0, return_indices=True)
    first = int(np.random.default_rng(0).integers(P.shape[0]))
    assert idx[0] == first


def test_fps_duplicates_and_bounds():
    P = np.vstack([CUBE, CUBE, CUBE[:2]])
    sel = farthest_point_sampling(P, 8)
    assert len({tuple(x) for x in sel}) == 8
    with pytest.raises(ValueError, match="k"):
        farthest_point_sampling(P, 9)  # only 8 distinct points
    with pytest.raises(ValueError, match="k"):
        farthest_point_sampling(P, 0)
    with pytest.raises(ValueError, match="k"):
        farthest_point_sampling(P, 2.0)
    with pytest.raises(ValueError, match="init"):
        farthest_point_sampling(P, 2, init="middle")
    with pytest.raises(ValueError, match="points"):
        farthest_point_sampling(np.zeros((4, 2)), 2)
    with pytest.raises(ValueError, match="points"):
        farthest_point_sampling([[0.0, 0.0, np.inf], [1.0, 0.0, 0.0]], 1)
    # A point at the bbox centre is still picked last (k = all distinct points).
    Q = np.vstack([[0.0, 0.0, 0.0], CUBE])
    _, idx = farthest_point_sampling(Q, 9, return_indices=True)
    assert sorted(idx.tolist()) == list(range(9)) and idx[-1] == 0


def test_fps_keypoints_center_last():
    P = np.vstack([CUBE + [5.0, -3.0, 1.0], _cloud(4, 200) * 0.1])
    kp = fps_keypoints(P)
    assert kp.shape == (9, 3)
    np.testing.assert_allclose(kp[-1], 0.5 * (P.min(0) + P.max(0)))
    assert {tuple(x) for x in kp[:8]} == {tuple(x) for x in CUBE + [5.0, -3.0, 1.0]}
    assert fps_keypoints(P, num_surface=4).shape == (5, 3)
    with pytest.raises(ValueError, match="num_surface"):
        fps_keypoints(P, num_surface=0)


# --------------------------------------------------------------- the HVNet paper, §2.2


def test_central_angles():
    c = central_angles([10, 100, 350])
    np.testing.assert_allclose(c, [90, 20, 110])  # pairs (0,1), (0,2), (1,2)
    assert central_angles([0, 180]).tolist() == [180.0]
    assert central_angles(np.arange(8) * 45.0).shape == (28,)
    assert np.all(central_angles(DOCKING_RING_ANGLES) <= 180)


def test_sparse_circle_rule_as_written():
    assert sparse_circle_angles() == RULE_AS_WRITTEN
    assert sparse_circle_angles(k=8, alpha=60, beta=32) == RULE_AS_WRITTEN
    assert is_asymmetric(RULE_AS_WRITTEN)
    # Fewer points: the prefix of the same sequence.
    assert sparse_circle_angles(k=5) == RULE_AS_WRITTEN[:5]
    assert sparse_circle_angles(k=2, alpha=10, beta=5) == [10.0, 15.0]


def test_rule_skips_340_then_takes_341():
    # Step 47 + 6 = 53 -> 340 repeats central angles (60-160 and 240-340 are both 100 deg) ...
    assert not is_asymmetric(RULE_AS_WRITTEN[:7] + [340.0])
    # ... so the next increment (7) is used: 47 + 7 = 54 -> 341, which is asymmetric.
    assert is_asymmetric(RULE_AS_WRITTEN[:7] + [341.0])
    steps = np.diff(RULE_AS_WRITTEN)
    np.testing.assert_array_equal(steps, [32, 33, 35, 38, 42, 47, 54])
    # increments 1, 2, 3, 4, 5 used, 6 rejected, 7 used
    np.testing.assert_array_equal(np.diff(steps), [1, 2, 3, 4, 5, 7])


def test_published_set_differs_only_in_the_eighth_angle():
    published = list(DOCKING_RING_ANGLES)
    assert published == [60, 92, 125, 160, 198, 240, 287, 342]
    assert is_asymmetric(published) and is_asymmetric(RULE_AS_WRITTEN)
    diff = [i for i, (a, b) in enumerate(zip(published, RULE_AS_WRITTEN, strict=True)) if a != b]
    assert diff == [7]
    assert (published[7], RULE_AS_WRITTEN[7]) == (342, 341)


def test_is_asymmetric_false_for_symmetric_sets():
    assert not is_asymmetric(np.arange(8) * 45.0)  # regular octagon
    assert not is_asymmetric([10, 50, 130, 170])  # mirror-symmetric about 90 deg
    assert not is_asymmetric([0, 30, 330])  # mirror-symmetric about 0 deg (wraps)
    assert not is_asymmetric([0, 10, 10.0000001, 200])  # coincident points
    assert not is_asymmetric([0, 20, 50, 70])  # 0-20 and 50-70 equal (translated chord)
    assert is_asymmetric([0, 20, 50])
    assert is_asymmetric([0, 180])  # two points: a single central angle
    # tolerance
    assert not is_asymmetric([0, 20, 50, 70.0000001])
    assert is_asymmetric([0, 20, 50, 70.001], tol=1e-6)


def _has_mirror_symmetric_subset(a, tol=1e-6) -> bool:
    """Brute force: is there a reflection of the circle (axis at angle th through the
    centre, p -> 2 th - p) that maps at least 3 of the points onto points of the set?"""
    a = np.asarray(a, dtype=float)
    axes = [(a[i] + a[j]) / 2 for i in range(a.size) for j in range(i, a.size)]
    for th in axes:
        img = np.mod(2 * th - a, 360.0)
        d = np.abs(img[:, None] - a[None, :]) % 360.0
        hits = np.any(np.minimum(d, 360.0 - d) < tol, axis=1)
        if hits.sum() >= 3:
            return True
    return False


def test_is_asymmetric_matches_mirror_symmetry_brute_force():
    # The HVNet paper's equivalence: equal central angles <=> >= 3 points with a mirror symmetry.
    rng = np.random.default_rng(0)
    n_sym = 0
    for _ in range(300):
        a = rng.choice(72, size=int(rng.integers(3, 7)), replace=False) * 5.0
        sym = _has_mirror_symmetric_subset(a)
        n_sym += sym
        assert is_asymmetric(a) == (not sym), a
    assert 0 < n_sym < 300  # both cases exercised
    assert not _has_mirror_symmetric_subset(RULE_AS_WRITTEN)
    assert not _has_mirror_symmetric_subset(DOCKING_RING_ANGLES)
    assert _has_mirror_symmetric_subset(RULE_AS_WRITTEN[:7] + [340.0])


def test_sparse_circle_bad_inputs():
    with pytest.raises(ValueError, match="k"):
        sparse_circle_angles(k=1)
    with pytest.raises(ValueError, match="k"):
        sparse_circle_angles(k=3.5)
    with pytest.raises(ValueError, match="360"):
        sparse_circle_angles(k=12)  # runs past the circle
    with pytest.raises(ValueError, match="360"):
        sparse_circle_angles(k=2, alpha=350, beta=20)
    with pytest.raises(ValueError, match="alpha"):
        sparse_circle_angles(alpha=400)
    with pytest.raises(ValueError, match="beta"):
        sparse_circle_angles(beta=0)
    with pytest.raises(ValueError, match="angles_deg"):
        central_angles([10.0])
    with pytest.raises(ValueError, match="angles_deg"):
        is_asymmetric([[0, 1], [2, 3]])
    with pytest.raises(ValueError, match="angles_deg"):
        is_asymmetric([0, np.nan, 3])


# --------------------------------------------------------------------------- circle keypoints


def test_circle_keypoints_geometry():
    kp = circle_keypoints(100.0, [0, 90, 180, 270])
    assert kp.shape == (5, 3) and kp.dtype == np.float64
    np.testing.assert_allclose(kp, [[100, 0, 0], [0, 100, 0], [-100, 0, 0], [0, -100, 0], [0, 0, 0]], atol=1e-12)

    ring = docking_ring_keypoints()
    assert ring.shape == (9, 3)
    np.testing.assert_array_equal(ring[-1], [0, 0, 0])
    np.testing.assert_allclose(np.linalg.norm(ring[:-1], axis=1), DOCKING_RING_DIAMETER_MM / 2)
    np.testing.assert_array_equal(ring[:, 2], 0)
    np.testing.assert_allclose(np.rad2deg(np.arctan2(ring[:-1, 1], ring[:-1, 0])) % 360, DOCKING_RING_ANGLES)
    # No two ring points are mirror images of each other across a line through the centre.
    pairs = itertools.combinations(range(8), 2)
    chords = [np.linalg.norm(ring[i] - ring[j]) for i, j in pairs]
    assert len(set(np.round(chords, 6))) == 28


def test_circle_keypoints_bad_inputs():
    with pytest.raises(ValueError, match="radius"):
        circle_keypoints(0.0, [0, 90])
    with pytest.raises(ValueError, match="radius"):
        circle_keypoints(float("nan"), [0, 90])
    with pytest.raises(ValueError, match="angles_deg"):
        circle_keypoints(1.0, [])
    with pytest.raises(ValueError, match="angles_deg"):
        circle_keypoints(1.0, [[0, 90]])
