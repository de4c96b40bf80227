"""hvnet.pose.Symmetries: BOP's fields read in full, the canonical pose invariant under the declared
symmetries, ADD-S against the best symmetric representative, the object round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hvnet.eval.metrics import add, adds
from hvnet.geometry import axis_angle_to_matrix, project, rot_x, rot_z
from hvnet.pose import ObjectInfo, Symmetries


def _T(R, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return [(axis_angle_to_matrix(rng.normal(size=3)), np.array([*rng.uniform(-50, 50, 2), 800.0])) for _ in range(n)]


def _compose(R, t, S):
    """The pose P·S: (R R_s, R t_s + t)."""
    return R @ S[:3, :3], R @ S[:3, 3] + t


#: A 180° turn about a z axis through (5, −3, 0) mm, as a box's BOP entry would list it.
FLIP_Z = _T(rot_z(180.0), np.array([10.0, -6.0, 0.0]))
KP = np.array([[40.0, 10.0, 5.0], [-20.0, 30.0, -10.0], [0.0, -25.0, 15.0], [12.0, 3.0, 0.0]])


def test_discrete_canonical_pose_is_the_same_for_every_equivalent_pose():
    sym = Symmetries.from_models_info({"symmetries_discrete": [FLIP_Z.ravel().tolist()]})
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    for R, t in _random_poses(20):
        Rc, tc, _ = sym.canonical(R, t)
        Rs, ts = _compose(R, t, FLIP_Z)
        Rc2, tc2, _ = sym.canonical(Rs, ts)
        np.testing.assert_allclose(Rc2, Rc, atol=1e-12)
        np.testing.assert_allclose(tc2, tc, atol=1e-9)
        np.testing.assert_allclose(project(KP, K, Rc2, tc2), project(KP, K, Rc, tc), atol=1e-9)
        # The chosen one is an equivalent pose with the largest trace of the two.
        assert np.trace(Rc) == pytest.approx(max(np.trace(R), np.trace(Rs)), abs=1e-12)


def test_continuous_symmetry_of_a_cylinder_about_z():
    offset = np.array([0.0, 0.0, 20.0])
    sym = Symmetries.from_models_info({"symmetries_continuous": [{"axis": [0, 0, 2.0], "offset": offset}]})
    rng = np.random.default_rng(1)
    brute = sym.transformations(step_deg=0.05)
    for R, t in _random_poses(10, seed=2):
        Rc, tc, S = sym.canonical(R, t)
        np.testing.assert_allclose(S[:3, :3] @ [0, 0, 1], [0, 0, 1], atol=1e-12)  # a turn about z …
        np.testing.assert_allclose(S[:3, :3] @ offset + S[:3, 3], offset, atol=1e-9)  # … through the offset
        for alpha in rng.uniform(0, 360, 3):
            C = _T(rot_z(alpha), offset - rot_z(alpha) @ offset)
            Rc2, tc2, _ = sym.canonical(*_compose(R, t, C))
            np.testing.assert_allclose(Rc2, Rc, atol=1e-9)
            np.testing.assert_allclose(tc2, tc, atol=1e-6)
        # Truth by brute force: no turn of a fine discretisation is closer to the identity.
        best = max(np.trace(R @ T[:3, :3]) for T in brute)
        assert np.trace(Rc) >= best - 1e-9 and np.trace(Rc) <= best + 1e-6


def test_continuous_with_discrete_flip():
    """A cylinder with both ends alike: every turn about z, and a half turn about x."""
    entry = {
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
        "symmetries_discrete": [_T(rot_x(180.0)).ravel().tolist()],
    }
    sym = Symmetries.from_models_info(entry)
    assert len(sym.transformations(step_deg=10.0)) == 2 * 36
    for R, t in _random_poses(10, seed=3):
        Rc, tc, _ = sym.canonical(R, t)
        for S in (_T(rot_x(180.0)), _T(rot_z(33.0) @ rot_x(180.0)), _T(rot_z(-120.0))):
            Rc2, tc2, _ = sym.canonical(*_compose(R, t, S))
            np.testing.assert_allclose(Rc2, Rc, atol=1e-9)
            np.testing.assert_allclose(tc2, tc, atol=1e-6)


def test_no_symmetries_leave_the_pose_alone():
    R, t = _random_poses(1)[0]
    Rc, tc, S = Symmetries.none().canonical(R, t)
    assert np.array_equal(Rc, R) and np.array_equal(tc, t) and np.array_equal(S, np.eye(4))


def test_transformations_follow_bop_order_identity_first():
    sym = Symmetries.from_models_info({"symmetries_discrete": [FLIP_Z.ravel().tolist()]})
    T = sym.transformations()
    assert T.shape == (2, 4, 4)
    np.testing.assert_array_equal(T[0], np.eye(4))
    np.testing.assert_array_equal(T[1], FLIP_Z)


def test_adds_with_declared_symmetries_is_add_of_the_best_representative():
    """For model points the declared symmetry maps onto themselves, ADD-S (nearest model point)
    equals the ADD of the best symmetric representative of the ground truth (the min over the
    symmetry transforms, as BOP's MSSD takes it)."""
    rng = np.random.default_rng(4)
    half = rng.uniform(-40, 40, size=(50, 3))
    pts = np.vstack([half, half @ rot_z(90.0).T, half @ rot_z(180.0).T, half @ rot_z(270.0).T])  # C4 about z
    sym = Symmetries.from_models_info({"symmetries_discrete": [_T(rot_z(a)).ravel().tolist() for a in (90, 180, 270)]})
    transforms = sym.transformations()
    for R_gt, t_gt in _random_poses(10, seed=5):
        j = rng.integers(len(transforms))
        R_est, t_est = _compose(R_gt, t_gt, transforms[j])
        R_est = axis_angle_to_matrix(rng.normal(scale=1e-3, size=3)) @ R_est  # a small error
        t_est = t_est + rng.normal(scale=0.05, size=3)
        truth = min(add(R_est, t_est, *_compose(R_gt, t_gt, S), pts) for S in transforms)
        assert adds(R_est, t_est, R_gt, t_gt, pts) == pytest.approx(truth, rel=1e-9)
        assert truth < add(R_est, t_est, R_gt, t_gt, pts) or j == 0


def test_object_carries_the_set_and_derives_symmetric():
    kp = np.zeros((4, 3))
    entry = {"symmetries_discrete": [FLIP_Z.ravel().tolist()], "symmetries_continuous": []}
    o = ObjectInfo(obj_id=3, name="", diameter_mm=10.0, symmetric=False, keypoints_3d=kp, symmetries=entry)
    assert o.symmetric and o.symmetries.discrete.shape == (1, 4, 4)
    back = ObjectInfo.from_dict(json.loads(json.dumps(o.to_dict())))
    np.testing.assert_array_equal(back.symmetries.discrete, o.symmetries.discrete)
    assert back.symmetric
    # An older checkpoint's object: the bool only, no set.
    old = ObjectInfo.from_dict({"obj_id": 3, "diameter_mm": 10.0, "symmetric": True}, keypoints_3d=kp)
    assert old.symmetric and old.symmetries.empty
    plain = ObjectInfo(obj_id=3, name="", diameter_mm=10.0, symmetric=False, keypoints_3d=kp)
    assert not plain.symmetric and "symmetries_discrete" not in plain.to_dict()


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ({"symmetries_discrete": [[1.0] * 12]}, r"obj\.symmetries_discrete\[0\]: expected 16"),
        (
            {"symmetries_discrete": [np.diag([1.0, 1, -1, 1]).ravel().tolist()]},
            r"symmetries_discrete\[0\]: not a rigid",
        ),
        ({"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]}, r"continuous\[0\]\.axis"),
        ({"symmetries_continuous": [{"offset": [0, 0, 0]}]}, r"obj\.symmetries_continuous\[0\]"),
    ],
)
def test_bad_symmetries_are_named(entry, match):
    with pytest.raises(ValueError, match=match):
        Symmetries.from_models_info(entry, "obj")


def test_lmo_eggbox_and_glue_declare_their_full_set(lmo_root):
    from scipy.spatial import cKDTree

    from hvnet.data.io.sources import bop_source, object_info

    raw = json.loads((lmo_root / "models" / "models_info.json").read_text())
    for obj_id in (10, 11):
        o = object_info(bop_source(lmo_root, "test", obj_id), obj_id)
        want = raw[str(obj_id)]
        assert o.symmetric
        assert len(o.symmetries.discrete) == len(want.get("symmetries_discrete", []))
        assert len(o.symmetries.continuous) == len(want.get("symmetries_continuous", []))
        np.testing.assert_array_equal(
            o.symmetries.discrete.reshape(-1, 16), np.asarray(want["symmetries_discrete"], float)
        )
        # The set is a symmetry of the mesh: its transform maps the model points near themselves.
        S = o.symmetries.discrete[0]
        moved = o.model_points @ S[:3, :3].T + S[:3, 3]
        assert cKDTree(o.model_points).query(moved)[0].mean() < 0.02 * o.diameter_mm
    assert not object_info(bop_source(lmo_root, "test", 8), 8).symmetric
