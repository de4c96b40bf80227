"""experiment=lmo_cpu: it composes, every setting passes `hvnet train`'s checks, and its training sources
(the real images and the fusions; the renders when switched on) build on the real LM-O files
(../shared/data/lmo) without touching a validation or test image.

To stay fast the primary source is cut to LM-O's first 12 images (4 test frames, 2 validation, 6 training) and the
renders to 3 in-process; everything else is the recipe as it ships.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hvnet.apps.data import build_training_data
from hvnet.apps.train import localizer_size, settings_from_config
from hvnet.common.config import load_config, override_value


def _recipe(lmo_root, out_dir, *more):
    return load_config(
        "train",
        [
            "experiment=lmo_cpu",
            f"data.root={override_value(str(lmo_root))}",
            "data.split=test",
            "data.obj_id=8",
            f"out_dir={override_value(str(out_dir))}",
            *more,
        ],
    )


def test_lmo_cpu_composes_with_its_settings(lmo_root, tmp_path):
    cfg = _recipe(lmo_root, tmp_path)
    s = settings_from_config(cfg)
    assert s.trainer.time_budget_min == 45
    assert cfg.data.zoom.enabled and cfg.data.zoom.size == 96  # docs/RESULTS.md §0a-4
    assert cfg.model.localizer.enabled and list(cfg.model.localizer.input_size) == [120, 160]
    assert cfg.loss.weights.localizer == 1.0
    assert cfg.model.voting.num_seeds == 50 and cfg.model.voting.candidates == 1024  # docs/RESULTS.md §0a-4
    assert cfg.pnp == "ransac_weighted_mask"  # the exported file's PnP, docs/RESULTS.md §0a-4
    assert cfg.sched._target_.endswith("BudgetCosine")
    targets = [e._target_ for e in cfg.data.extra]
    assert targets == ["hvnet.data.synth.sources.render_source", "hvnet.data.synth.sources.fusion_source"]
    assert cfg.data.extra[0].cache_dir == f"{tmp_path}/renders"
    assert cfg.data.extra[0].hold_out_every == cfg.data.extra[1].hold_out_every == cfg.data.val.val_every
    assert cfg.data.extra[0].test_every == cfg.data.extra[1].test_every == cfg.data.val.test_every == 3
    # the renders ship switched off (why: docs/RESULTS.md §0a-3)
    assert cfg.data.extra[0].enabled is False and "enabled" not in cfg.data.extra[1]


def test_lmo_cpu_sources_build_on_real_lmo(lmo_root, tmp_path):
    gt = json.loads((lmo_root / "test/000002/scene_gt.json").read_text())
    first = sorted(int(k) for k in gt)[:12]
    cfg = _recipe(
        lmo_root,
        tmp_path,
        f"data.image_ids={override_value([[2, i] for i in first])}",
        "data.extra.0.enabled=true",
        "data.extra.0.num_images=3",
        "data.extra.0.workers=1",
        "data.extra.0.progress=false",
        "data.extra.1.num_samples=4",
    )
    data = build_training_data(cfg.data, seed=0, localizer_size=localizer_size(cfg.model))
    val = {tuple(k) for k in data.split["val_images"]}
    train = {tuple(k) for k in data.split["train_images"]}
    test = {tuple(k) for k in data.split["test_images"]}
    # every 3rd id is a test frame; every 6th of the rest validates; the others train
    assert test == {(2, i) for n, i in enumerate(first) if n % 3 == 0}
    rest = [i for n, i in enumerate(first) if n % 3 != 0]
    assert val == {(2, i) for n, i in enumerate(rest) if n % 6 == 0}
    assert train == {(2, i) for n, i in enumerate(rest) if n % 6 != 0}
    assert len(test) == 4 and len(val) == 2 and len(train) == 6
    assert [e["images"] for e in data.split["extra_train_sources"]] == [3, 4]
    # the renders' poses come from training images; their backgrounds are the training frames
    poses = json.loads((tmp_path / "renders/poses.json").read_text())
    assert {tuple(p["from_image"]) for p in poses} <= train
    backgrounds = {tuple(int(x) for x in p.stem.split("_")) for p in (tmp_path / "renders/backgrounds").iterdir()}
    assert backgrounds == train
    # one item of each source: the 96-px zoom crop and the localiser's whole frame
    render_ds, fusion_ds = data.train.datasets[1], data.train.datasets[2]
    for ds in (data.train.datasets[0], render_ds, fusion_ds):
        item = ds[0]
        assert tuple(item["image"].shape) == (3, 96, 96) and tuple(item["loc_image"].shape) == (3, 120, 160)
        assert item["mask"].sum() > 0 and item["loc_mask"].sum() > 0
    for i in range(len(fusion_ds)):
        f = fusion_ds.source.get_sample(i).meta["fusion"]
        used = [f["frame"], f["background"], (f["fill"] or {}).get("donor")] + [o["frame"] for o in f["occluders"]]
        assert {tuple(k) for k in used if k is not None} <= train
    assert np.allclose(
        data.camera_K,
        np.asarray(
            json.loads((lmo_root / "test/000002/scene_camera.json").read_text())[str(first[0])]["cam_K"]
        ).reshape(3, 3),
    )


def test_a_switched_off_or_null_extra_entry_leaves_that_source_out(lmo_root, tmp_path, caplog):
    """The recipe as it ships trains on the real images and the fusions only (its renders are
    ``enabled: false``: no renders are made, the cache folder stays absent); ``data.extra.1=null`` is the
    other ablation switch (no fusions: the renders alone once switched on); a non-mapping entry or a
    non-bool ``enabled`` is refused by name."""
    gt = json.loads((lmo_root / "test/000002/scene_gt.json").read_text())
    first = sorted(int(k) for k in gt)[:6]
    ids = f"data.image_ids={override_value([[2, i] for i in first])}"
    cfg = _recipe(lmo_root, tmp_path, ids, "data.extra.1.num_samples=4")
    with caplog.at_level("INFO", logger="hvnet.data.spec"):
        data = build_training_data(cfg.data, seed=0, localizer_size=localizer_size(cfg.model))
    assert "data.extra[0]: enabled=false, left out of training" in caplog.text
    assert [e["images"] for e in data.split["extra_train_sources"]] == [4]
    assert len(data.train.datasets) == 2 and len(data.train.datasets[1]) == 4
    assert "fusion" in data.train.datasets[1].source.get_sample(0).meta
    assert not (tmp_path / "renders").exists()
    more = ("data.extra.0.enabled=true", "data.extra.0.num_images=2", "data.extra.0.workers=1", "data.extra.1=null")
    cfg = _recipe(lmo_root, tmp_path, ids, "data.extra.0.progress=false", *more)
    caplog.clear()
    with caplog.at_level("INFO", logger="hvnet.data.spec"):
        data = build_training_data(cfg.data, seed=0, localizer_size=localizer_size(cfg.model))
    assert "data.extra[1]: null, left out of training" in caplog.text
    assert [e["images"] for e in data.split["extra_train_sources"]] == [2]
    assert len(data.train.datasets) == 2 and "fusion" not in data.train.datasets[1].source.get_sample(0).meta
    assert (tmp_path / "renders/poses.json").is_file()
    bad = _recipe(lmo_root, tmp_path, ids, "data.extra.0=renders")
    with pytest.raises(ValueError, match=r"data\.extra: expected a list of data specs"):
        build_training_data(bad.data, seed=0, localizer_size=localizer_size(bad.model))
    bad = _recipe(lmo_root, tmp_path, ids, "data.extra.0.enabled=sometimes")
    with pytest.raises(ValueError, match=r"data\.extra\[0\]\.enabled: expected true or false, got 'sometimes'"):
        build_training_data(bad.data, seed=0, localizer_size=localizer_size(bad.model))
