"""hvnet synth's pose modes (uniform: the full view sphere; list: given poses) and declared symmetries."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hvnet.data.io.mesh import load_models_info
from hvnet.data.synth.config import synth_config
from hvnet.data.synth.scenes import read_pose_file, sample_uniform_pose, synthesize, uniform_rotation
from hvnet.geometry import matrix_to_axis_angle, rot_z


def small_cfg(out_dir, **overrides):
    ov = [f"out_dir={out_dir}", "width=160", "height=120", "progress=false", "workers=1", "render_backend=numpy"]
    return synth_config(ov + [f"{k}={v}" for k, v in overrides.items()])


def test_uniform_rotations_follow_the_haar_measure():
    """Mean of R ≈ 0, and the rotation angle θ has the Haar CDF (θ − sin θ)/π (a KS bound, seeded)."""
    rng = np.random.default_rng(0)
    n = 4000
    Rs = np.stack([uniform_rotation(rng) for _ in range(n)])
    np.testing.assert_allclose(np.einsum("nij,njk->nik", Rs.transpose(0, 2, 1), Rs)[0], np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(Rs), 1.0)
    assert np.abs(Rs.mean(axis=0)).max() < 4 / np.sqrt(n)
    theta = np.sort(np.linalg.norm([matrix_to_axis_angle(R) for R in Rs], axis=1))
    cdf = (theta - np.sin(theta)) / np.pi
    ks = max(np.max(np.arange(1, n + 1) / n - cdf), np.max(cdf - np.arange(n) / n))
    assert ks < 1.63 / np.sqrt(n)  # the 1 % critical value
    # Not uniform in angle: a rotation with θ uniform on [0, π] would fail the same bound.
    wrong = np.sort(rng.uniform(0, np.pi, n))
    wrong_cdf = (wrong - np.sin(wrong)) / np.pi
    assert np.max(np.abs(np.arange(1, n + 1) / n - wrong_cdf)) > 1.63 / np.sqrt(n)


def test_uniform_pose_puts_the_object_on_the_axis_at_the_distance():
    rng = np.random.default_rng(1)
    K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
    center = np.array([5.0, -2.0, 10.0])
    R, t = sample_uniform_pose(rng, K, 160, 120, center, (400.0, 500.0), center_jitter=0.0)
    c = R @ center + t
    np.testing.assert_allclose(c[:2], 0.0, atol=1e-9)
    assert 400.0 <= c[2] <= 500.0


def test_uniform_mode_synthesizes_and_the_default_stays_sphere(tmp_path):
    assert synth_config(["out_dir=x"]).poses.mode == "sphere"
    assert synth_config(["out_dir=x"]).poses.elevation_deg == (15.0, 89.0)
    synthesize(small_cfg(tmp_path / "u", num_images=3, **{"poses.mode": "uniform"}))
    gt = json.loads((tmp_path / "u/train/000000/scene_gt.json").read_text())
    assert len(gt) == 3


def _poses():
    rng = np.random.default_rng(2)
    out = []
    for _ in range(3):
        R = uniform_rotation(rng)
        out.append((R, np.array([*rng.uniform(-20, 20, 2), rng.uniform(1300, 1600)])))
    return out


@pytest.mark.parametrize("kind", ["list", "scene_gt", "npz"])
def test_list_mode_reproduces_the_given_poses(tmp_path, kind):
    poses = _poses()
    if kind == "npz":
        path = tmp_path / "poses.npz"
        np.savez(path, R=np.stack([R for R, _ in poses]), t=np.stack([t for _, t in poses]))
    elif kind == "list":
        path = tmp_path / "poses.json"
        path.write_text(json.dumps([{"R_m2c": R.ravel().tolist(), "t_m2c": t.tolist()} for R, t in poses]))
    else:  # a BOP scene_gt.json to reuse: image ids out of order, a second instance ignored
        path = tmp_path / "scene_gt.json"
        entry = {
            str(10 + i): [{"cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist(), "obj_id": 1}] * 2
            for i, (R, t) in enumerate(poses)
        }
        path.write_text(json.dumps(dict(reversed(list(entry.items())))))
    for (R, t), (R2, t2) in zip(poses, read_pose_file(path), strict=True):
        np.testing.assert_array_equal(R2, R)
        np.testing.assert_array_equal(t2, t)
    synthesize(small_cfg(tmp_path / "out", **{"poses.mode": "list", "poses.file": str(path)}))
    gt = json.loads((tmp_path / "out/train/000000/scene_gt.json").read_text())
    assert len(gt) == len(poses)
    for i, (R, t) in enumerate(poses):
        np.testing.assert_allclose(gt[str(i)][0]["cam_R_m2c"], R.ravel(), atol=1e-6)
        np.testing.assert_allclose(gt[str(i)][0]["cam_t_m2c"], t, atol=1e-6)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"poses.mode": "list"}, r"poses\.file: required with poses\.mode=list"),
        ({"poses.file": "poses.csv"}, r"poses\.file: expected a \.json or \.npz"),
        ({"poses.mode": "tumble"}, r"poses\.mode"),
        ({"symmetries.discrete": "[[1,0,0]]"}, r"symmetries\.discrete\[0\]"),
        ({"symmetries.continuous": "[{axis:[0,0,0],offset:[0,0,0]}]"}, r"symmetries\.continuous\[0\]\.axis"),
        ({"symmetries.continuous": "[{axis:[0,0,1],offset:[0,0,0]}]", "object": "[docking_ring,shore_plug]"},
         r"symmetries: declared for one object"),
    ],
)  # fmt: skip
def test_config_errors_name_the_key(tmp_path, overrides, match):
    with pytest.raises(ValueError, match=match):
        small_cfg(tmp_path, **overrides)


@pytest.mark.parametrize("bad", [{"x": 1}, [{"R_m2c": [1, 0, 0], "t_m2c": [0, 0, 1]}], []])
def test_bad_pose_files_are_named(tmp_path, bad):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"poses\.file: .*p\.json"):
        read_pose_file(path)


def test_declared_symmetries_reach_models_info_and_the_object(tmp_path):
    from hvnet.data.io.sources import bop_source, object_info

    turn = np.eye(4)
    turn[:3, :3] = rot_z(180.0)
    flat = "[" + ",".join(f"{v:g}" for v in turn.ravel()) + "]"
    cfg = small_cfg(
        tmp_path / "d",
        num_images=2,
        object="shore_plug",
        **{"symmetries.discrete": f"[{flat}]", "symmetries.continuous": "[{axis:[0,1,0],offset:[0,0,0]}]"},
    )
    synthesize(cfg)
    info = load_models_info(tmp_path / "d/models/models_info.json")[1]
    np.testing.assert_allclose(info["symmetries_discrete"][0], turn, atol=1e-9)
    np.testing.assert_allclose(info["symmetries_continuous"][0]["axis"], [0, 1, 0])
    o = object_info(bop_source(tmp_path / "d", "train", 1, mask_source="files"), 1)
    assert o.symmetric and o.symmetries.discrete.shape == (1, 4, 4) and o.symmetries.continuous.shape == (1, 2, 3)


@pytest.mark.lmo
def test_real_bop_ground_truth_reads_as_given_poses_made_exact(lmo_root, tmp_path):
    """LM-O's scene_gt.json stores rotations to a few digits (|RᵀR − I| up to ~1e-2): read as given poses,
    each is accepted and made an exact rotation next to the stored one; a matrix that is no rotation is refused."""
    gt_path = lmo_root / "test/000002/scene_gt.json"
    poses = read_pose_file(gt_path)
    gt = json.loads(gt_path.read_text())
    first = [np.asarray(gt[k][0]["cam_R_m2c"], np.float64).reshape(3, 3) for k in sorted(gt, key=int)]
    assert len(poses) == len(first)
    for (R, _), R_gt in zip(poses, first, strict=True):
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-9 and np.linalg.det(R) > 0
        assert np.abs(R - R_gt).max() < 2e-2
    sheared = np.eye(3)
    sheared[0, 1] = 0.3
    path = tmp_path / "sheared.json"
    path.write_text(json.dumps([{"R_m2c": sheared.ravel().tolist(), "t_m2c": [0, 0, 500]}]))
    with pytest.raises(ValueError, match=r"sheared\.json: pose 0: R_m2c"):
        read_pose_file(path)
