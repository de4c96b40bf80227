"""hvnet.data.synth.fusion: cut-and-paste fusion samples are exact (K shift), deterministic and duplicate-free.

The frames are rendered here: a flat pure-red box (the target, obj 1) and a flat pure-blue box
(another object, obj 2) over backgrounds whose red channel stays below 100, so "red pixels" of a
fused image are exactly the target's pixels and "blue pixels" the occluders'.
"""

from __future__ import annotations

import numpy as np
import pytest

from hvnet.data.io.sources import bop_source
from hvnet.data.render import render, render_scene
from hvnet.data.synth.fusion import (
    BopFrames,
    Frame,
    FrameList,
    FusionSource,
    Instance,
    remove_object,
    shift_camera,
    shift_mask,
)
from hvnet.data.synth.objects import box_mesh
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.geometry import euler_to_matrix, project

H, W = 96, 128
K = np.array([[120.0, 0.0, 63.5], [0.0, 120.0, 47.5], [0.0, 0.0, 1.0]])
RED, BLUE = (255, 0, 0), (0, 0, 255)
TARGET = box_mesh((0, 0, 0), (70, 50, 40), color=RED)
OTHER = box_mesh((0, 0, 0), (50, 50, 50), color=BLUE)
KEYPOINTS = np.array([[20, 15, 10], [-20, 15, -10], [20, -15, 10], [-20, -15, -10], [0, 0, 0]], float)


def _red(rgb: np.ndarray) -> np.ndarray:
    return (rgb[..., 0] > 200) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60)


def _blue(rgb: np.ndarray) -> np.ndarray:
    return (rgb[..., 2] > 200) & (rgb[..., 0] < 60) & (rgb[..., 1] < 60)


def _frame(i: int) -> Frame:
    """Frame ``i``: the red box and the blue box at poses of their own, over a red-free texture."""
    rng = np.random.default_rng(i)
    bg = np.stack([rng.integers(0, 100, (H, W)), rng.integers(60, 200, (H, W)), rng.integers(60, 180, (H, W))], -1)
    poses = [
        (euler_to_matrix(rng.uniform(-60, 60, 3)), np.array([rng.uniform(-130, 130), rng.uniform(-90, 90), 450.0])),
        (euler_to_matrix(rng.uniform(-60, 60, 3)), np.array([rng.uniform(-60, 60), rng.uniform(-40, 40), 500.0])),
    ]
    scene = [(TARGET, *poses[0]), (OTHER, *poses[1])]
    out = render_scene(scene, K, W, H, light=False, background=bg.astype(np.uint8))
    instances = tuple(
        Instance(
            obj_id=k + 1,
            R_m2c=R,
            t_m2c=t,
            mask=np.asarray(out["instance"]) == k,
            mask_full=render(mesh, K, R, t, W, H, light=False)["mask"],
        )
        for k, (mesh, (R, t)) in enumerate(zip((TARGET, OTHER), poses, strict=True))
    )
    return Frame(np.asarray(out["rgb"]), K, instances, (0, i), f"frame {i}")


@pytest.fixture(scope="module")
def frames() -> FrameList:
    return FrameList([_frame(i) for i in range(8)], keypoints={1: KEYPOINTS})


def _source(frames, **kw) -> FusionSource:
    args = dict(seed=3, real_prob=0.0, occluder_prob=0.0, max_occluders=2, max_occluded_fraction=0.5, fill="patch")
    return FusionSource(frames, 1, 12, **(args | kw))


def test_shift_camera_and_mask_are_a_translation():
    K2 = shift_camera(K, 7, -3)
    assert np.array_equal(K2 - K, [[0, 0, 7], [0, 0, -3], [0, 0, 0]])
    pts = project(KEYPOINTS, K, np.eye(3), np.array([0, 0, 400.0]))
    assert np.allclose(project(KEYPOINTS, K2, np.eye(3), np.array([0, 0, 400.0])), pts + [7, -3])
    m = np.zeros((5, 6), bool)
    m[1, 2] = m[4, 5] = True
    s = shift_mask(m, 1, -1)
    assert s.sum() == 1 and s[0, 3]  # (5, 2) → (6, 1) leaves the 6-wide canvas; (2, 1) → (3, 0)


def test_fused_pose_is_exact_for_the_pasted_pixels(frames):
    src = _source(frames)
    for i in range(len(src)):
        s = src.get_sample(i)
        f = s.meta["fusion"]
        a = frames.frame(f["frame"][1])
        dx, dy = f["shift"]
        assert f["background"] != f["frame"]
        assert np.array_equal(s.K - a.K, [[0, 0, dx], [0, 0, dy], [0, 0, 0]])
        # the model rendered with the new K (same R, t) covers exactly the pasted silhouette
        sil = render(TARGET, s.K, s.R_m2c, s.t_m2c, W, H, light=False)["mask"]
        assert np.count_nonzero(sil ^ s.mask_full) <= 2, i
        assert np.count_nonzero(s.mask & ~sil) == 0
        # the pasted pixels are frame a's, moved by (dx, dy): a pixel copy
        ys, xs = np.nonzero(s.mask)
        assert np.array_equal(s.rgb[ys, xs], a.rgb[ys - dy, xs - dx])
        # the keypoints project where frame a had them, moved by the shift
        kp_a = project(KEYPOINTS, a.K, s.R_m2c, s.t_m2c)
        assert np.allclose(project(KEYPOINTS, s.K, s.R_m2c, s.t_m2c), kp_a + [dx, dy])


@pytest.mark.parametrize("fill", ["patch", "inpaint"])
def test_no_unannotated_copy_of_the_object_remains(frames, fill):
    src = _source(frames, fill=fill)
    fills = set()
    for i in range(len(src)):
        s = src.get_sample(i)
        fills.add(s.meta["fusion"]["fill"]["fill"])
        # every red (target) pixel of the fused image is the annotated instance's, and vice versa
        assert np.array_equal(_red(s.rgb), s.mask), i
    assert fills <= {fill, "inpaint"} and fill in fills


def test_remove_object_patch_comes_from_a_frame_clear_of_the_region(frames):
    rgb, info = remove_object(frames, 0, 1, np.random.default_rng(0), fill="patch")
    assert info["fill"] == "patch" and info["pixels"] > 0
    assert not _red(rgb).any()
    donor = frames.frame(info["donor"][1])
    inside = frames.frame(0).instances[0].mask
    assert np.array_equal(rgb[inside], donor.rgb[inside])
    untouched, info0 = remove_object(frames, 0, 3, np.random.default_rng(0))  # no instance of obj 3
    assert info0["fill"] == "none" and np.array_equal(untouched, frames.frame(0).rgb)


def test_occluders_hide_at_most_the_allowed_fraction(frames):
    src = _source(frames, occluder_prob=1.0, max_occluded_fraction=0.3)
    n_occluded = 0
    for i in range(len(src)):
        s = src.get_sample(i)
        occ = s.meta["fusion"]["occluders"]
        n_occluded += bool(occ)
        assert all(o["obj_id"] == 2 for o in occ)
        assert np.array_equal(_red(s.rgb), s.mask)  # red left = the visible mask, occluded part gone
        pasted = shift_mask(frames.frame(s.meta["fusion"]["frame"][1]).instances[0].mask, *s.meta["fusion"]["shift"])
        assert s.mask.sum() >= 0.7 * pasted.sum() - 1
        if occ:
            assert (_blue(s.rgb) & pasted).any()
    assert n_occluded >= len(src) // 2


def test_deterministic_by_index_and_seed(frames):
    a, b = _source(frames, occluder_prob=0.5), _source(frames, occluder_prob=0.5)
    for i in (5, 0, 11):
        x, y = a.get_sample(i), b.get_sample(i)
        assert np.array_equal(x.rgb, y.rgb) and np.array_equal(x.mask, y.mask) and np.array_equal(x.K, y.K)
    assert not np.array_equal(a.get_sample(1).rgb, a.get_sample(2).rgb)
    other = _source(frames, seed=4)
    assert not np.array_equal(other.get_sample(1).rgb, a.get_sample(1).rgb)


def test_real_prob_one_gives_the_real_frames(frames):
    src = _source(frames, real_prob=1.0)
    s = src.get_sample(0)
    a = frames.frame(s.meta["fusion"]["frame"][1])
    assert np.array_equal(s.rgb, a.rgb) and np.array_equal(s.K, a.K) and s.meta["fusion"]["background"] is None


def test_bad_arguments_name_themselves(frames):
    with pytest.raises(ValueError, match="fill"):
        _source(frames, fill="blur")
    with pytest.raises(ValueError, match="real_prob"):
        _source(frames, real_prob=1.5)
    with pytest.raises(ValueError, match="obj_id"):
        FusionSource(frames, 7, 4)
    with pytest.raises(IndexError):
        _source(frames).get_sample(12)


def test_bop_frames_of_a_smoke_dataset(tmp_path):
    root = make_smoke_dataset(tmp_path / "smoke", num_images=4, width=W, height=H)
    reader = bop_source(root, "test", 1)
    frames = BopFrames(reader)
    assert len(frames) == 4 and [c[2] for c in frames.catalog()] == [1, 1, 1, 1]
    src = FusionSource(frames, 1, 3, seed=0)
    s = src.get_sample(1)
    f = s.meta["fusion"]
    a = reader.get_sample([i for i, im in enumerate(reader.images) if im.im_id == f["frame"][1]][0])
    sil = render(reader.mesh(1), s.K, s.R_m2c, s.t_m2c, W, H, light=False)["mask"]
    assert np.count_nonzero(s.mask & ~sil) <= 2
    assert np.array_equal(s.R_m2c, a.R_m2c) and np.allclose(s.K[:2, 2] - a.K[:2, 2], f["shift"])
    assert np.array_equal(src.keypoints_3d(1), reader.keypoints_3d(1))
