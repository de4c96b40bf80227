"""hvnet.data.synth.sources: renders cached in the run folder, made from the training images only.

A 9-image smoke dataset (128×96): holding out every 3rd image leaves 6 training images; a few
renders of its mesh, in-process (workers=1), keep each call to a second or two.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import hvnet.data.synth.sources as renders
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.data.synth.sources import fusion_source, render_source, training_images

HOLD_OUT = 3


@pytest.fixture(scope="module")
def smoke_root(tmp_path_factory):
    return make_smoke_dataset(tmp_path_factory.mktemp("renders") / "smoke", num_images=9, width=128, height=96)


def _held_out(root) -> tuple[set, set]:
    """(train, validation) ``(scene, im)`` ids by the rule of hvnet.apps.data, from scene_gt.json itself."""
    ids = sorted(int(k) for k in json.loads((root / "test/000000/scene_gt.json").read_text()))
    val = {(0, im) for i, im in enumerate(ids) if i % HOLD_OUT == 0}
    return {(0, im) for im in ids} - val, val


def _args(cache, **kw) -> dict:
    args = dict(
        cache_dir=cache,
        num_images=4,
        hold_out_every=HOLD_OUT,
        seed=0,
        scenes=None,
        image_ids=None,
        split_file=None,
        min_visib_fract=0.0,
        mask_source="auto",
        lighting=["normal"],
        rot_deg=10.0,
        dist_frac=0.1,
        fill="patch",
        synth_overrides=["distractors.count=[0,0]", "distractors.occluder_prob=0.0"],
        workers=1,
        progress=False,
    )
    return args | kw


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_training_images_hold_out_the_validation_ids(smoke_root):
    train, val = _held_out(smoke_root)
    reader, keys = training_images(
        smoke_root,
        "test",
        1,
        hold_out_every=HOLD_OUT,
        scenes=None,
        image_ids=None,
        split_file=None,
        min_visib_fract=0.0,
        mask_source="auto",
        exclude_image_ids=[sorted(train)[0][1]],
    )
    assert set(keys) == train - {sorted(train)[0]}
    assert {(im.scene_id, im.im_id) for im in reader.images} == set(keys)


def test_render_source_renders_once_from_training_poses_only(smoke_root, tmp_path, monkeypatch):
    cache = tmp_path / "run" / "renders"
    src = render_source(smoke_root, "test", 1, **_args(cache))
    assert len(src) == 4
    train, val = _held_out(smoke_root)
    # every rendered pose comes from a training image and stays within the jitter of its pose
    gt = json.loads((smoke_root / "test/000000/scene_gt.json").read_text())
    poses = json.loads((cache / "poses.json").read_text())
    assert len(poses) == 4
    for p in poses:
        key = tuple(p["from_image"])
        assert key in train and key not in val
        e = gt[str(key[1])][0]
        R0, t0 = np.reshape(e["cam_R_m2c"], (3, 3)), np.asarray(e["cam_t_m2c"], float)
        assert _angle_deg(np.reshape(p["R_m2c"], (3, 3)), R0) <= 10.0 + 1e-6
        ratio = np.asarray(p["t_m2c"]) / t0
        assert np.allclose(ratio, ratio[2]) and abs(ratio[2] - 1) <= 0.1 + 1e-9
    # the backgrounds are the training frames, the object removed
    names = sorted(p.name for p in (cache / "backgrounds").iterdir())
    assert names == [f"{s:06d}_{im:06d}.png" for s, im in sorted(train)]
    bg = cv2.imread(str(cache / "backgrounds" / names[0]))
    real = cv2.imread(str(smoke_root / f"test/000000/rgb/{sorted(train)[0][1]:06d}.png"))
    vis = cv2.imread(str(smoke_root / f"test/000000/mask_visib/{sorted(train)[0][1]:06d}_000000.png"), 0) > 0
    assert (np.abs(bg.astype(int) - real.astype(int)).max(-1)[vis] > 0).mean() > 0.9
    # a second call with the same arguments reuses the cache (no render)
    monkeypatch.setattr(renders, "synthesize", lambda *a, **k: pytest.fail("re-rendered an unchanged cache"))
    again = render_source(smoke_root, "test", 1, **_args(cache, workers=2, progress=True))
    assert len(again) == 4 and np.array_equal(again.get_sample(0).rgb, src.get_sample(0).rgb)


def test_render_source_gives_every_node_the_same_renders(smoke_root, tmp_path):
    """A per-node render cache (README, "Training on more than one machine"): two folders rendered with
    the same arguments, on another worker count, hold the same poses, backgrounds and images."""
    a = render_source(smoke_root, "test", 1, **_args(tmp_path / "node0" / "renders", workers=1))
    b = render_source(smoke_root, "test", 1, **_args(tmp_path / "node1" / "renders", workers=2))
    ca, cb = tmp_path / "node0" / "renders", tmp_path / "node1" / "renders"
    assert (ca / "poses.json").read_text() == (cb / "poses.json").read_text()
    files = sorted(p.relative_to(ca) for p in ca.rglob("*.png"))
    assert len(files) >= 8  # backgrounds, renders, masks
    for f in files:
        assert np.array_equal(cv2.imread(str(ca / f), cv2.IMREAD_UNCHANGED), cv2.imread(str(cb / f), -1)), f
    assert len(a) == len(b) == 4


def test_render_source_rerenders_when_arguments_change(smoke_root, tmp_path):
    cache = tmp_path / "renders"
    render_source(smoke_root, "test", 1, **_args(cache))
    first = json.loads((cache / "manifest.json").read_text())
    src = render_source(smoke_root, "test", 1, **_args(cache, num_images=3, seed=5))
    second = json.loads((cache / "manifest.json").read_text())
    assert len(src) == 3 and second["seed"] == 5 and first["seed"] == 0
    assert len(list((cache / "dataset/train/000000/rgb").iterdir())) == 3


def test_render_source_refuses_a_foreign_folder_and_bad_arguments(smoke_root, tmp_path):
    cache = tmp_path / "mine"
    cache.mkdir()
    (cache / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="cache_dir"):
        render_source(smoke_root, "test", 1, **_args(cache))
    assert (cache / "notes.txt").read_text() == "keep me"
    with pytest.raises(ValueError, match="lighting"):
        render_source(smoke_root, "test", 1, **_args(tmp_path / "x", lighting=["sunny"]))
    with pytest.raises(ValueError, match="hold_out_every"):
        render_source(smoke_root, "test", 1, **_args(tmp_path / "x", hold_out_every=1))


def test_fusion_source_uses_training_frames_only(smoke_root):
    train, _ = _held_out(smoke_root)
    src = fusion_source(
        smoke_root,
        "test",
        1,
        num_samples=6,
        hold_out_every=HOLD_OUT,
        seed=0,
        scenes=None,
        image_ids=None,
        split_file=None,
        min_visib_fract=0.0,
        mask_source="auto",
        real_prob=0.0,
        occluder_prob=0.5,
        max_occluders=1,
        max_occluded_fraction=0.5,
        fill="patch",
        progress=False,
    )
    for i in range(len(src)):
        f = src.get_sample(i).meta["fusion"]
        used = [f["frame"], f["background"], (f["fill"] or {}).get("donor")] + [o["frame"] for o in f["occluders"]]
        assert {tuple(k) for k in used if k is not None} <= train
