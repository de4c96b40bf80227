"""A model from the mesh alone (experiment=synthetic_cpu, hvnet.data.synth.mesh_renders) and the standard
protocol: trained on one dataset (renders of a models/ + camera.json root), evaluated on another's BOP19
targets (the real LM-O frames, ../shared/data/lmo).

The root is LM-O's ape (obj 1, its smallest mesh) and LM-O's camera scaled to 128×96, so the renders are quick.
"""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

import hvnet.data.io.bop_reader as bop_reader
from hvnet.checkpoint import load_checkpoint, object_from_checkpoint
from hvnet.cli import main
from hvnet.common.config import load_config, override_value
from hvnet.data.io.mesh import load_mesh
from hvnet.data.spec import source_kind
from hvnet.data.synth import mesh_renders
from hvnet.data.synth.mesh_renders import mesh_source, other_meshes, read_mesh_root, render_seed
from hvnet.export.images import plan_images
from hvnet.keypoints import fps_keypoints

pytestmark = pytest.mark.lmo

OBJ_ID = 1


@pytest.fixture
def mesh_root(lmo_root, tmp_path):
    """A mesh-only root: models/ (one object) and camera.json, nothing else."""
    root = tmp_path / "mesh_only"
    (root / "models").mkdir(parents=True)
    shutil.copyfile(lmo_root / f"models/obj_{OBJ_ID:06d}.ply", root / f"models/obj_{OBJ_ID:06d}.ply")
    info = json.loads((lmo_root / "models/models_info.json").read_text())
    (root / "models/models_info.json").write_text(json.dumps({str(OBJ_ID): info[str(OBJ_ID)]}))
    cam = json.loads((lmo_root / "camera.json").read_text())
    s = 0.2  # 640×480 → 128×96
    small = {k: cam[k] * s for k in ("fx", "fy", "cx", "cy")} | {"width": 128, "height": 96, "depth_scale": 1.0}
    (root / "camera.json").write_text(json.dumps(small))
    return root


def _files(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _source(root, cache, split, **over):
    kwargs = {
        "cache_dir": cache,
        "num_images": 4,
        "num_val_images": 2,
        "seed": 0,
        "pose_mode": "uniform",
        "image_fraction": [0.3, 0.6],
        "lighting": ["weak", "strong"],
        "synth_overrides": ["distractors.count=[0,1]"],
        "workers": 1,
        "progress": False,
        "min_visib_fract": 0.0,
        "mask_source": "files",
        "distractor_meshes": "none",
    } | over
    return mesh_source(root, split, OBJ_ID, **kwargs)


def test_mesh_source_renders_training_and_validation_from_other_seeds(mesh_root, lmo_root, tmp_path):
    before = _files(mesh_root)
    cache = tmp_path / "renders"
    train, val = _source(mesh_root, cache, "train"), _source(mesh_root, cache, "val")
    assert len(train.images) == 4 and len(val.images) == 2
    assert train.object_ids == val.object_ids == [OBJ_ID]  # relabelled as the root's object
    assert _files(mesh_root) == before  # nothing written into (or read beside the mesh from) the root
    # the renders' object is the root's: its models_info entry, its mesh, PVNet's FPS keypoints of that mesh
    lmo_info = json.loads((lmo_root / "models/models_info.json").read_text())[str(OBJ_ID)]
    for reader in (train, val):
        info = json.loads((reader.models_dir / "models_info.json").read_text())
        assert info == {str(OBJ_ID): lmo_info}
        V = load_mesh(lmo_root / f"models/obj_{OBJ_ID:06d}.ply").vertices
        np.testing.assert_allclose(reader.keypoints_3d(OBJ_ID), fps_keypoints(V))
        assert reader.images[0].width == 128 and reader.images[0].height == 96
        np.testing.assert_allclose(reader.images[0].K[0, 0], 572.4114 * 0.2)
    # validation: other seeds, so no pose of a training render repeats
    seeds = {json.loads((cache / s / "manifest.json").read_text())["seed"] for s in ("train", "val")}
    assert seeds == {0}
    assert {render_seed(0, "train", g) for g in range(2)}.isdisjoint({render_seed(0, "val", g) for g in range(2)})
    t_train = [a.t_m2c for im in train.images for a in im.annotations]
    t_val = [a.t_m2c for im in val.images for a in im.annotations]
    assert min(np.linalg.norm(a - b) for a in t_train for b in t_val) > 1e-3
    # a second call with the same arguments reuses the renders; other arguments re-render
    stamp = (cache / "train/manifest.json").stat().st_mtime_ns
    _source(mesh_root, cache, "train")
    assert (cache / "train/manifest.json").stat().st_mtime_ns == stamp
    assert len(_source(mesh_root, cache, "train", num_images=3).images) == 3


def test_the_roots_other_meshes_become_the_distractors(mesh_root, lmo_root, tmp_path):
    """distractor_meshes=others: every other models/obj_*.ply of the root is handed to hvnet synth as
    distractors.meshes, and recorded in the manifest (a changed mesh re-renders); the object stays the only
    annotation."""
    assert other_meshes(mesh_root, OBJ_ID) == []
    shutil.copyfile(lmo_root / "models/obj_000005.ply", mesh_root / "models/obj_000005.ply")
    assert other_meshes(mesh_root, OBJ_ID) == [mesh_root / "models/obj_000005.ply"]
    seen = []
    real = mesh_renders.synthesize

    def spy(cfg):
        seen.append(cfg.distractors.meshes)
        return real(cfg)

    over = {"synth_overrides": ["distractors.count=[2,2]"], "lighting": ["normal"], "num_images": 2}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mesh_renders, "synthesize", spy)
        reader = _source(mesh_root, tmp_path / "r", "train", distractor_meshes="others", **over)
    assert seen == [(str((mesh_root / "models/obj_000005.ply").resolve()),)]
    manifest = json.loads((tmp_path / "r/train/manifest.json").read_text())
    assert [d["path"] for d in manifest["distractor_meshes"]] == list(seen[0])
    assert reader.object_ids == [OBJ_ID] and all(len(im.annotations) == 1 for im in reader.images)
    with pytest.raises(ValueError, match="distractor_meshes: expected one of"):
        _source(mesh_root, tmp_path / "r2", "train", distractor_meshes="all")


def test_a_mesh_only_root_missing_its_camera_or_object_is_named(mesh_root, tmp_path):
    with pytest.raises(ValueError, match="obj_id: object 5 is not in"):
        shutil.copyfile(mesh_root / "models/obj_000001.ply", mesh_root / "models/obj_000005.ply")
        read_mesh_root(mesh_root, 5)
    with pytest.raises(ValueError, match="split: expected one of"):
        _source(mesh_root, tmp_path / "r", "test")
    (mesh_root / "camera.json").write_text(json.dumps({"fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 40.0}))
    with pytest.raises(ValueError, match="camera.json: needs fx, fy, cx, cy, width and height"):
        read_mesh_root(mesh_root, OBJ_ID)
    (mesh_root / "camera.json").unlink()
    with pytest.raises(FileNotFoundError, match="camera.json not found"):
        read_mesh_root(mesh_root, OBJ_ID)


def test_synthetic_cpu_keeps_lmo_cpus_model_and_crops(tmp_path):
    common = ["data.root=/nowhere", "data.obj_id=8", f"out_dir={override_value(str(tmp_path))}"]
    syn = load_config("train", ["experiment=synthetic_cpu", *common])
    lmo = load_config("train", ["experiment=lmo_cpu", *common])
    assert syn.model == lmo.model and syn.loss == lmo.loss and syn.optim == lmo.optim and syn.trainer == lmo.trainer
    assert syn.data.zoom == lmo.data.zoom and syn.data.batch_size == lmo.data.batch_size
    assert syn.data._target_ == "hvnet.data.synth.mesh_renders.mesh_source" and list(syn.data.extra) == []
    assert syn.data.val.split == "val" and syn.data.cache_dir == f"{tmp_path}/renders"
    assert syn.data.val.test_every is None and lmo.data.val.test_every == 3  # renders: every one trains


@pytest.mark.slow
def test_train_from_the_mesh_alone_then_evaluate_on_real_lmo_bop19_targets(mesh_root, lmo_root, tmp_path, monkeypatch):
    """One tiny epoch of experiment=synthetic_cpu on the mesh-only root reads no image but its own renders;
    `hvnet eval` of its checkpoint on LM-O's BOP19 targets writes bop_toolkit CSVs naming target images."""
    run = tmp_path / "train"
    real_read = bop_reader.read_image
    renders, read = (run / "renders").resolve(), []

    def renders_only(path, flags):
        read.append(path)
        assert renders in bop_reader.Path(path).resolve().parents, f"a real image was read: {path}"
        return real_read(path, flags)

    monkeypatch.setattr(bop_reader, "read_image", renders_only)
    rc = main(
        [
            "train",
            "experiment=synthetic_cpu",
            "debug=smoke",
            f"data.root={override_value(str(mesh_root))}",
            f"data.obj_id={OBJ_ID}",
            "data.num_images=4",
            "data.num_val_images=2",
            "data.workers=1",
            "data.image_fraction=[0.3,0.6]",
            "data.min_visib_fract=0.0",
            f"out_dir={override_value(str(run))}",
            f"hydra.run.dir={override_value(str(tmp_path / 'hydra_train'))}",
            "trainer.progress=false",
            "logger.enabled=false",
            "trainer.epochs=1",
            "trainer.limit_train_batches=1",
            "trainer.limit_val_batches=1",
            "trainer.time_budget_min=null",
        ]
    )
    assert rc == 0 and read  # every image it read (the guard saw them) was a render
    monkeypatch.setattr(bop_reader, "read_image", real_read)
    split = json.loads((run / "split.json").read_text())
    assert split["train_samples"] == 4 and split["val_samples"] == 2  # renders only, validation its own
    assert split["extra_train_sources"] == []
    ckpt = run / "checkpoints" / "last.pt"
    assert ckpt.is_file() and (run / "renders/val/manifest.json").is_file()
    # `hvnet export` finds the root's mesh for its parity renders (a mesh-only root reads as a BOP folder)
    c = load_checkpoint(ckpt)
    assert source_kind(c["config"]["data"]) == "bop"
    plan = plan_images(object_from_checkpoint(c), c["config"])
    assert plan.problem is None and plan.render == str(mesh_root / f"models/obj_{OBJ_ID:06d}.ply")

    targets_file = lmo_root / "test_targets_bop19.json"
    ev = tmp_path / "eval"
    rc = main(
        [
            "eval",
            f"ckpt={override_value(str(ckpt))}",
            f"data.root={override_value(str(lmo_root))}",
            "data.split=test",
            f"data.split_file={override_value(str(targets_file))}",
            "data.max_images=4",
            "oracle=true",
            "progress=false",
            "num_overlays=0",
            f"out_dir={override_value(str(ev))}",
            f"hydra.run.dir={override_value(str(tmp_path / 'hydra_eval'))}",
        ]
    )
    assert rc == 0
    metrics = json.loads((ev / "metrics.json").read_text())
    assert metrics["hvnet"]["num_images"] == 4
    targets = {(t["scene_id"], t["im_id"]) for t in json.loads(targets_file.read_text()) if t["obj_id"] == OBJ_ID}
    header = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
    for method in ("hvnet", "oracle"):
        with open(ev / "bop19" / f"{method}_lmo-test.csv", newline="") as f:
            rows = list(csv.reader(f))
        assert rows[0] == header
        for scene_id, im_id, obj_id, score, R, t, time_s in rows[1:]:
            assert (int(scene_id), int(im_id)) in targets and int(obj_id) == OBJ_ID
            assert len(R.split()) == 9 and len(t.split()) == 3
            assert np.isfinite([float(score), float(time_s), *map(float, R.split()), *map(float, t.split())]).all()
        if method == "oracle":  # the ground truth's keypoints: a pose on every evaluated image
            assert len(rows) - 1 == 4
