"""Export without ``parity.dataset``: the checkpoint's recorded training dataset while it exists,
else renders of its mesh or built-in object, else an error naming the override; the stored
camera's image size (and the runtime's check on it); PVNet's RANSAC parameters in the
metadata; a console without the ONNX exporter's INFO lines."""

from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pytest
from tiny_export_model import tiny_hvnet

from hvnet.checkpoint import build_model, load_checkpoint, save_checkpoint
from hvnet.cli import main
from hvnet.data.io.bop import BopReader
from hvnet.data.synth.objects import builtin_object
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.export import GraphOptions, ParityOptions, export_onnx
from hvnet.export.images import load_planned, plan_images
from hvnet.export.onnx import EXPORTER_LOGGERS, voting_entry
from hvnet.geometry import LINEMOD_K
from hvnet.pose import ObjectInfo, RansacParams
from hvnet.runtime import PoseEstimator, read_metadata

pytestmark = pytest.mark.slow

CROP = (64, 64)  # the checkpoints' input size: crops, not the dataset's 96×128 frames


def bop_object(name: str = "obj_000001") -> ObjectInfo:
    """Object 1 of a BOP folder (the docking ring rendered by hvnet synth), named as BOP names it."""
    return ObjectInfo(
        obj_id=1,
        name=name,
        diameter_mm=469.0,
        symmetric=False,
        keypoints_3d=builtin_object("docking_ring").keypoints_3d,
    )


def data_config(root, split: str = "train", obj_id: int = 1, target: str = "hvnet.data.io.sources.bop_source") -> dict:
    return {"data": {"_target_": target, "root": str(root), "split": split, "obj_id": obj_id}}


def checkpoint(path, config: dict, name: str = "obj_000001", camera_K=None, camera_size=None):
    return save_checkpoint(
        path,
        tiny_hvnet(),
        obj=bop_object(name),
        input_size=CROP,
        camera_K=camera_K,
        camera_size=camera_size,
        config=config,
    )


@pytest.fixture(scope="module")
def bop_root(tmp_path_factory):
    """A BOP folder with a train split of 3 images (96×128) of object 1, and its models/."""
    return make_smoke_dataset(
        tmp_path_factory.mktemp("bop") / "ring", "docking_ring", num_images=3, width=128, height=96, split="train"
    )


def test_plan_prefers_given_then_recorded_dataset_then_mesh_then_builtin(bop_root, tmp_path):
    obj = bop_object()
    plan = plan_images(obj, data_config(bop_root), dataset=tmp_path, split="test")
    assert (plan.dataset, plan.split, plan.explicit) == (tmp_path, "test", True)
    plan = plan_images(obj, data_config(bop_root))
    assert (plan.dataset, plan.split, plan.obj_id, plan.explicit) == (bop_root, "train", 1, False)
    assert plan.render == str(bop_root / "models" / "obj_000001.ply") and plan.problem is None
    assert plan_images(obj, data_config(bop_root, split="val")).split is None  # not there: the first split present
    # the images gone, models/ kept: its mesh is rendered
    no_images = tmp_path / "no_images"
    shutil.copytree(bop_root / "models", no_images / "models")
    plan = plan_images(obj, data_config(no_images))
    assert plan.dataset is None and plan.render == str(no_images / "models" / "obj_000001.ply")
    assert any("has no split folder" in n for n in plan.notes)
    # the folder gone: a built-in object by name, else the mesh the export was given
    gone = tmp_path / "gone"
    plan = plan_images(bop_object("docking_ring"), data_config(gone))
    assert plan.render == "docking_ring" and any("no longer exists" in n for n in plan.notes)
    mesh = no_images / "models" / "obj_000001.ply"
    assert plan_images(obj, data_config(gone), mesh=mesh).render == str(mesh)
    # a LINEMOD-layout training source is not read for parity (it needs a BOP folder)
    plan = plan_images(bop_object("docking_ring"), data_config(bop_root, target="hvnet.data.io.sources.linemod_source"))
    assert plan.dataset is None and plan.render == "docking_ring" and "has no JPEGImages/" in plan.notes[0]


def test_a_recorded_linemod_folder_gives_its_images(tmp_path):
    """A checkpoint trained on the LINEMOD / PVNet layout: parity on its object folder's images."""
    d = tmp_path / "linemod" / "cat"
    (d / "JPEGImages").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(4):
        cv2.imwrite(str(d / "JPEGImages" / f"{i:06d}.jpg"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    (d / "train.txt").write_text("".join(f"data/linemod/cat/JPEGImages/{i:06d}.jpg\n" for i in (0, 2, 3)))
    config = {
        "data": {
            "_target_": "hvnet.data.io.sources.linemod_source",
            "root": str(tmp_path / "linemod"),
            "obj_name": "cat",
            "split": "train",
            "obj_id": None,
        }
    }
    plan = plan_images(bop_object(), config)
    assert plan.linemod and plan.dataset == d and plan.split == "train" and plan.problem is None
    got = load_planned(plan, 5)
    assert len(got.images) == 3 and got.images[0].shape == (48, 64, 3) and got.camera_size == (48, 64)
    np.testing.assert_array_equal(got.camera_K, LINEMOD_K)
    assert got.where.startswith(str(d / "JPEGImages"))
    shutil.rmtree(d / "JPEGImages")
    plan = plan_images(bop_object(), config)
    assert plan.problem is not None and "has no JPEGImages/" in plan.problem and "parity.dataset=" in plan.problem


def test_the_recorded_source_function_decides_the_layout(bop_root):
    """The layout is the one the recorded source function reads (hvnet.data.spec.source_kind), also under
    the path an older checkpoint recorded; a source that reads no BOP or LINEMOD folder is not read for
    parity, and the note says why."""
    old = plan_images(bop_object("docking_ring"), data_config(bop_root, target="hvnet.data.sources.linemod_source"))
    assert old.dataset is None and "has no JPEGImages/" in old.notes[0]
    assert plan_images(bop_object(), data_config(bop_root, target="hvnet.data.sources.bop_source")).dataset == bop_root
    plan = plan_images(
        bop_object("docking_ring"), data_config(bop_root, target="hvnet.data.synth.sources.fusion_source")
    )
    assert plan.dataset is None and plan.render == "docking_ring"
    assert "cannot be read for parity" in plan.notes[0] and "reads no BOP or LINEMOD folder" in plan.notes[0]


def test_no_dataset_and_nothing_to_render_names_the_override(tmp_path):
    """The recorded folder is gone and the object is not built-in: the error says so and names
    ``parity.dataset=`` (and ``mesh=``); nothing is written."""
    gone = tmp_path / "gone" / "lmo"
    ckpt = checkpoint(tmp_path / "c.pt", data_config(gone))
    with pytest.raises(ValueError, match="parity.dataset=") as err:
        export_onnx(ckpt, tmp_path / "m.onnx", progress=False)
    msg = str(err.value)
    assert str(gone) in msg and "no longer exists" in msg and "mesh=" in msg and "'obj_000001'" in msg
    assert not list(tmp_path.glob("*.onnx"))
    # without any record either
    with pytest.raises(ValueError, match="records no training dataset"):
        export_onnx(checkpoint(tmp_path / "d.pt", {}), tmp_path / "m.onnx", progress=False)


def test_a_recorded_dataset_without_images_of_the_object_falls_back_to_renders(bop_root):
    """Object 5 has no image in the folder: the built-in object is rendered and the reason kept."""
    obj = ObjectInfo(
        obj_id=5,
        name="docking_ring",
        diameter_mm=469.0,
        symmetric=False,
        keypoints_3d=builtin_object("docking_ring").keypoints_3d,
    )
    got = load_planned(plan_images(obj, data_config(bop_root, obj_id=5)), 1, size=(32, 40))
    assert len(got.images) == 1 and got.images[0].shape == (32, 40, 3) and got.camera_size == (32, 40)
    assert "synthetic images of docking_ring" in got.where and "has no image of object 5" in got.where


def test_export_reads_the_recorded_bop_dataset_and_the_runtime_checks_its_camera_size(bop_root, tmp_path, capfd):
    """`hvnet export ckpt=… output=…` of a checkpoint trained on a BOP folder (no
    ``parity.dataset``): parity on the folder's frames; their camera is the checkpoint's, so the
    file records its image size, and the runtime refuses, without K, a frame of another size."""
    K = BopReader(bop_root, split="train").images[0].K
    ckpt = checkpoint(tmp_path / "bop.pt", data_config(bop_root), camera_K=K)  # an older checkpoint: no camera_size
    out = tmp_path / "m.onnx"
    rc = main(
        [
            "export",
            f"ckpt={ckpt}",
            f"output={out}",
            "dynamic=false",
            "parity.num_images=2",
            f"hydra.run.dir={tmp_path / 'run'}",
        ]
    )
    assert rc == 0
    console = "".join(capfd.readouterr())
    assert "hvnet export:" in console and "passed" in console and "parity images:" in console
    assert "onnx_ir" not in console and "onnxscript" not in console  # the exporter's INFO lines held back
    assert all(logging.getLogger(n).level == logging.NOTSET for n in EXPORTER_LOGGERS)  # and restored
    info = read_metadata(out)
    assert str(bop_root / "train") in info.raw["export"]["images"] and info.raw["parity"]["size"] == [96, 128]
    assert info.camera_size == (96, 128) and info.input_size == CROP and info.bbox_3d_source == "mesh"
    np.testing.assert_allclose(info.camera_K, K)
    est = PoseEstimator(out, threads=1, min_mask_pixels=0)
    frame = read_rgb(BopReader(bop_root, split="train").images[0].rgb_path)
    assert est.estimate(frame).status in ("ok", "no_object", "too_few_keypoints", "pnp_failed")
    big = cv2.resize(frame, (256, 192), interpolation=cv2.INTER_LINEAR)
    with pytest.raises(ValueError, match="192x256 but the camera stored .* is for 96x128.*pass"):
        est.estimate(big)
    K2 = K.copy()
    K2[:2] *= 2.0
    K2[:2, 2] += 0.5  # pixel centres stay pixel centres
    assert est.estimate(big, K2).status in ("ok", "no_object", "too_few_keypoints", "pnp_failed")


def read_rgb(path):
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_export_renders_the_mesh_of_a_dataset_whose_images_are_gone(bop_root, tmp_path):
    """The training folder keeps models/ but lost its images: parity on renders of that mesh; the
    checkpoint's recorded camera size goes into the file and the runtime holds frames to it."""
    root = tmp_path / "ring"
    shutil.copytree(bop_root / "models", root / "models")
    ckpt = checkpoint(tmp_path / "c.pt", data_config(root), camera_K=LINEMOD_K, camera_size=(480, 640))
    res = export_onnx(
        ckpt, tmp_path / "m.onnx", graph=GraphOptions(dynamic=False), parity=ParityOptions(num_images=1), progress=False
    )
    info = read_metadata(res.path)
    where = info.raw["export"]["images"]
    assert "synthetic images of the mesh" in where and str(root / "models" / "obj_000001.ply") in where
    assert "has no split folder" in where and info.raw["parity"]["passed"] and info.raw["parity"]["size"] == [64, 64]
    assert info.camera_size == (480, 640) and info.bbox_3d_source == "mesh"
    est = PoseEstimator(res.path, threads=1)
    with pytest.raises(ValueError, match="64x64 but the camera stored .* is for 480x640"):
        est.estimate(np.zeros((64, 64, 3), np.uint8))


def test_pvnet_export_writes_its_ransac_parameters(pvnet_export):
    """A ``variant=pvnet`` export of an HVNet checkpoint: the metadata's voting is every RANSAC
    parameter the runtime runs (none of HVNet's Hough arguments), and the runtime takes it."""
    info = read_metadata(pvnet_export.path)
    assert info.voting == RansacParams().to_dict() and "num_seeds" not in info.voting
    assert PoseEstimator(pvnet_export.path, threads=1).ransac_params == RansacParams()


def test_voting_entry_is_the_pvnet_voting_of_the_checkpoint(tiny_ckpt):
    ckpt = load_checkpoint(tiny_ckpt)
    hv = build_model(ckpt)
    assert voting_entry(hv, "hvnet") == {"num_seeds": 5}
    assert voting_entry(hv, "pvnet") == RansacParams().to_dict()  # never the Hough arguments
    ckpt["config"] = dict(ckpt["config"], pvnet_voting={"num_hypotheses": 64, "max_rounds": 8})
    entry = voting_entry(build_model(ckpt, "PVNet"), "pvnet")
    assert entry == RansacParams(num_hypotheses=64, max_rounds=8).to_dict()
    assert RansacParams.from_mapping(entry) == RansacParams(num_hypotheses=64, max_rounds=8)
