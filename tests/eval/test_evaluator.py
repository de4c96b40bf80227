"""`hvnet eval`: the evaluator against analytic truth (ground-truth and scripted keypoints), the report files,
the Hydra entry (checkpoints, debug=smoke) and the real LM-O files."""

import csv
import dataclasses
import json

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module

from hvnet.apps.eval import run_eval
from hvnet.checkpoint import save_checkpoint
from hvnet.data.io.bop import BopReader
from hvnet.data.samples.augment import augment_sample
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.eval.inputs import INPUT_NORMALIZED, INPUT_RGB_UINT8, method_input
from hvnet.eval.loop import evaluate_models
from hvnet.eval.metrics import (
    CHI2_6DOF_SIGMA,
    SIGMA_PROBABILITIES,
    is_symmetric,
    pose_mahalanobis_sq,
)
from hvnet.eval.records import ORACLE, PoseRecord
from hvnet.eval.report import PER_IMAGE_COLUMNS, metrics_json, write_reports
from hvnet.eval.sequence import PAPER_TABLE1, PAPER_TABLE2
from hvnet.eval.summary import summarize
from hvnet.geometry import project
from hvnet.geometry.pnp import planar_mirror_pose
from hvnet.models import HVNet, PVNet
from hvnet.pose import MIN_MASK_PIXELS, STATUSES, ObjectInfo, keypoints_to_pose

N_POS = 5  # positions of the synthetic translation sequence


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def sequence_root(tmp_path_factory):
    """A 128×96 docking-ring translation sequence (`hvnet synth sequence=true`) of N_POS positions."""
    return make_smoke_dataset(tmp_path_factory.mktemp("ring_seq"), num_images=N_POS, sequence=True)


def _ring(reader, obj_id=1) -> ObjectInfo:
    return ObjectInfo(
        obj_id=obj_id,
        name="ring",
        diameter_mm=reader.models_info[obj_id]["diameter"],
        symmetric=False,
        keypoints_3d=reader.keypoints_3d(obj_id),
        model_points=reader.mesh(obj_id).vertices,
    )


def _objects(reader, obj_id=1):
    return {obj_id: _ring(reader, obj_id)}


def _tiny_hvnet(kp3d, seed=0):
    torch.manual_seed(seed)
    return HVNet(
        num_keypoints=len(kp3d),
        keypoints_3d=kp3d,
        stage1={"decoder_channels": [16, 16, 8, 8], "fc_dim": 32},
        confidence={"channels": [8, 8, 8, 8]},
    )


class ScriptedNet(torch.nn.Module):
    """Returns given keypoints, one (K, 2) array per image in call order (valid: (K,) bool for all)."""

    def __init__(self, keypoints, valid=None, covariance=None):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 1, 1)  # a child module, as the network stage of a real model
        self.queue = [np.asarray(k, np.float32) for k in keypoints]
        self.valid = valid
        self.covariance = covariance  # (K, 2, 2) px² for every image (None: zeros, no spread)

    def forward(self, image, vote=True):
        self.body(image)
        kp = torch.from_numpy(np.stack([self.queue.pop(0) for _ in range(image.shape[0])]))
        B, K = kp.shape[:2]
        valid = torch.ones(B, K, dtype=torch.bool) if self.valid is None else torch.as_tensor(self.valid).expand(B, K)
        return {
            "keypoints": kp,
            "covariance": torch.zeros(B, K, 2, 2)
            if self.covariance is None
            else torch.as_tensor(self.covariance, dtype=torch.float32).expand(B, K, 2, 2).clone(),
            "confidence": torch.full((B, K), 0.5),
            "valid": valid,
        }


def _gt_keypoints(reader, shift_t=(0.0, 0.0, 0.0), shift_px=(0.0, 0.0)):
    """Per sample: the keypoints projected with the GT pose (t + i·shift_t for position i) + shift_px."""
    kp3d = reader.keypoints_3d(1)
    out = []
    for i in range(len(reader)):
        s = reader.get_sample(i)
        t = s.t_m2c + s.meta["im_id"] * np.asarray(shift_t)
        out.append(project(kp3d, s.K, s.R_m2c, t) + np.asarray(shift_px))
    return out


# ----------------------------------------------------------------------------- analytic truth


def test_oracle_keypoints_give_add_zero_and_recall_one(sequence_root):
    reader = BopReader(sequence_root, split="test")
    res = evaluate_models(
        {"oracle": ORACLE},
        reader,
        objects=_objects(reader),
        pnp=("epnp", "epnp_refine", "weighted", "sqpnp"),
        progress=False,
    )
    assert len(res.records) == N_POS * 4 and not res.skipped
    for r in res.records:
        assert r.success and r.add_s_err_mm < 1e-2 and r.proj2d_err_px < 1e-3 and r.rot_err_deg < 1e-3
        assert r.kp_err_px == 0.0
    for v in res.pnp:
        m = res.metrics("oracle", v)
        assert m["add_s_recall"] == 1.0 and m["proj2d_recall"] == 1.0 and m["deg5_cm5_recall"] == 1.0
        assert m["num_images"] == N_POS and m["num_failed"] == 0
    # The sequence: no error beyond PnP round-off.
    t1 = res.sequence["methods"]["oracle"]["epnp"]["table1"]
    assert max(t1[a]["delta_max"] for a in "xyz") < 1e-2


def test_estimates_on_the_rings_mirror_pose_are_counted(sequence_root):
    """Keypoints imaged by the ring's planar mirror pose (IPPE's other solution of the truth's image) → PnP lands
    on the mirror: every estimate counted on it, and each an ADD miss; the truth's keypoints → none; keypoints
    off the ring's plane → no mirror numbers at all."""
    reader = BopReader(sequence_root, split="test")
    kp3d = reader.keypoints_3d(1)
    mirrored = []
    for i in range(len(reader)):
        s = reader.get_sample(i)
        R_m, t_m = planar_mirror_pose(s.R_m2c, s.t_m2c, kp3d, s.K)
        mirrored.append(project(kp3d, s.K, R_m, t_m))
    models = {"mirror": ScriptedNet(mirrored), "oracle": ORACLE}
    res = evaluate_models(models, reader, objects=_objects(reader), pnp=("weighted",), progress=False)
    for r in res.records:
        assert np.isfinite(r.mirror_err_deg) and r.mirrored == (r.method == "mirror")
        if r.method == "mirror":
            assert r.mirror_err_deg < 0.5 and r.rot_err_deg > 20.0
    m, o = res.metrics("mirror"), res.metrics("oracle")
    assert (m["mirror_num"], m["mirror_fraction"], m["mirror_failures"]) == (N_POS, 1.0, N_POS)
    assert m["add_s_recall"] == 0.0
    assert (o["mirror_num"], o["mirror_fraction"], o["mirror_failures"]) == (N_POS, 0.0, 0)
    lifted = kp3d + np.array([0.0, 0.0, 40.0]) * (np.arange(len(kp3d)) == 0)[:, None]  # one point off the plane
    objects = {1: _ring(reader).with_keypoints(lifted)}
    res = evaluate_models({"oracle": ORACLE}, reader, objects=objects, pnp=("weighted",), progress=False)
    assert all(np.isnan(r.mirror_err_deg) and not r.mirrored for r in res.records)
    assert "mirror_fraction" not in res.metrics("oracle")


def test_crops_keep_the_pose(sequence_root):
    """input_size crops move the principal point; the oracle's pose is still the ground truth."""
    reader = BopReader(sequence_root, split="test")
    res = evaluate_models(
        {"oracle": ORACLE},
        reader,
        objects=_objects(reader),
        pnp="epnp",
        progress=False,
        input_size=(64, 64),
        num_examples=1,
    )
    assert res.examples[0]["rgb"].shape == (64, 64, 3)
    gt = json.loads((sequence_root / "test/000000/scene_gt.json").read_text())
    for r in res.records:
        np.testing.assert_allclose(r.t, gt[str(r.im_id)][0]["cam_t_m2c"], atol=1e-2)
        assert r.add_s_err_mm < 1e-2


class _OffAxis:
    """The sequence with the object moved 200 px right of the optical axis: the frames padded on the left,
    K kept, t shifted to match (``(t_x' − t_x) f / t_z = 200``), so a GT-centred crop's principal point lies
    far outside it."""

    PAD = 200

    def __init__(self, reader):
        self.reader = reader

    def __len__(self):
        return len(self.reader)

    def keypoints_3d(self, obj_id):
        return self.reader.keypoints_3d(obj_id)

    def get_sample(self, i):
        s = self.reader.get_sample(i)
        pad = ((0, 0), (self.PAD, 0))
        t = s.t_m2c + np.array([self.PAD * s.t_m2c[2] / s.K[0, 0], 0.0, 0.0])
        mask_full = None if s.mask_full is None else np.pad(s.mask_full, pad)
        return dataclasses.replace(
            s, rgb=np.pad(s.rgb, (*pad, (0, 0))), mask=np.pad(s.mask, pad), mask_full=mask_full, t_m2c=t, depth=None
        )


def test_crops_whose_principal_point_lies_outside_them_run_through_the_pipeline(sequence_root):
    """A GT-centred crop keeps the frame's principal point, which may lie outside the crop: the evaluator's
    pipeline takes such a crop's K (the runtime refuses it for whole frames), and the pose is the truth."""
    src = _OffAxis(BopReader(sequence_root, split="test"))
    crops = [
        augment_sample(src.get_sample(i), np.random.default_rng(0), None, (64, 64), train=False)[0]
        for i in range(len(src))
    ]
    assert all(c.K[0, 2] < -100 for c in crops)  # the principal point is far left of every crop
    kp3d = src.keypoints_3d(1)
    net = ScriptedNet([project(kp3d, c.K, c.R_m2c, c.t_m2c) for c in crops])
    res = evaluate_models(
        {"scripted": net}, src, objects=_objects(src.reader), pnp="epnp", progress=False, input_size=(64, 64)
    )
    assert not res.skipped and len(res.records) == len(src)
    for r, c in zip(res.records, crops, strict=True):
        assert r.success and r.add_s_err_mm < 0.5, r
        np.testing.assert_allclose(r.t, c.t_m2c, atol=0.5)


class _FakeExport:
    """The runtime's interface for a whole-frame export (``estimate``), recording its principal-point check."""

    def __init__(self, keypoints_3d, keypoints_by_image):
        from types import SimpleNamespace

        self.info = SimpleNamespace(keypoints_3d=keypoints_3d, zoom=None, variant="keypoints")
        self.voting, self.path, self.check_principal_point, self.checks = {}, "fake.onnx", True, []
        self.kp = keypoints_by_image

    def estimate(self, image, K=None, **kw):
        from hvnet.runtime import PoseResult

        self.checks.append(self.check_principal_point)
        kp = self.kp[image.tobytes()]
        n = len(kp)
        return PoseResult(
            R=None, t=None, keypoints=kp, confidences=np.ones(n), status="ok", timings={},
            covariances=np.broadcast_to(np.eye(2), (n, 2, 2)).copy(), valid=np.ones(n, bool), mask_pixels=None,
        )  # fmt: skip


def test_an_exports_principal_point_check_is_off_for_crops_and_restored_after_the_run(sequence_root):
    """GT-centred crops switch the export's principal-point check off for that run only: the file's estimator
    is the caller's, and after the run it checks whole frames again."""
    from hvnet.eval.onnx_model import OnnxPoseModel

    src = _OffAxis(BopReader(sequence_root, split="test"))
    crops = [
        augment_sample(src.get_sample(i), np.random.default_rng(0), None, (64, 64), train=False)[0]
        for i in range(len(src))
    ]
    kp3d = src.keypoints_3d(1)
    fake = _FakeExport(kp3d, {c.rgb.tobytes(): project(kp3d, c.K, c.R_m2c, c.t_m2c) for c in crops})
    res = evaluate_models(
        {"file": OnnxPoseModel.from_estimator(fake)}, src, objects=_objects(src.reader), pnp="epnp",
        progress=False, input_size=(64, 64),
    )  # fmt: skip
    assert len(res.records) == len(src) and all(r.success for r in res.records)
    assert fake.checks == [False] * len(src) and fake.check_principal_point is True


def test_scripted_errors_are_measured_exactly(sequence_root):
    """A translation drift of i mm at position i → ADD = i mm and Table 1's x row = |0 − i|;
    keypoints off by (3, 4) px → keypoint error 5 px; 3 valid keypoints → a counted failure."""
    reader = BopReader(sequence_root, split="test")
    models = {
        "drift": ScriptedNet(_gt_keypoints(reader, shift_t=(1.0, 0.0, 0.0))),
        "shift": ScriptedNet(_gt_keypoints(reader, shift_px=(3.0, 4.0))),
        "few": ScriptedNet(_gt_keypoints(reader), valid=np.arange(9) < 3),
    }
    res = evaluate_models(models, reader, objects=_objects(reader), pnp=("epnp", "weighted"), progress=False)
    for r in (r for r in res.records if r.method == "drift"):
        assert r.success
        assert r.add_s_err_mm == pytest.approx(r.im_id, abs=2e-2)
        assert r.trans_err_mm == pytest.approx(r.im_id, abs=2e-2)
        assert r.rot_err_deg < 1e-3
    t1 = res.sequence["methods"]["drift"]["epnp"]["table1"]
    steps = np.arange(1, N_POS, dtype=float)
    assert t1["x"]["delta_max"] == pytest.approx(steps.max(), abs=2e-2)
    assert t1["x"]["delta_mean"] == pytest.approx(steps.mean(), abs=2e-2)
    assert t1["x"]["delta_std"] == pytest.approx(steps.std(), abs=2e-2)
    assert t1["y"]["delta_max"] < 2e-2 and t1["z"]["delta_max"] < 2e-2
    assert t1["x"]["rel_max"] is None and t1["z"]["rel_max"] < 1.0  # x never moves: the paper's '-'
    t2 = res.sequence["methods"]["drift"]["epnp"]["table2"]
    assert max(t2[a]["max"] for a in ("pitch", "yaw", "roll")) < 1e-2
    assert all(r.kp_err_px == pytest.approx(5.0, abs=1e-4) for r in res.records if r.method == "shift")
    few = [r for r in res.records if r.method == "few"]
    assert all(r.status.startswith("too_few_keypoints") and r.add_s_err_mm == np.inf for r in few)
    m = res.metrics("few")
    assert m["num_failed"] == N_POS and m["add_s_recall"] == 0.0 and m["rot_err_deg_mean"] is None
    assert res.sequence["methods"]["few"]["epnp"]["error"].startswith("only 0")


def test_unreadable_samples_and_unknown_objects_are_listed_not_fatal(sequence_root):
    reader = BopReader(sequence_root, split="test")

    class Broken:
        """Sample 1 cannot be read; sample 3 is an object the caller has no facts for."""

        def __len__(self):
            return len(reader)

        def get_sample(self, i):
            if i == 1:
                raise FileNotFoundError(2, "no such file", "rgb/000001.png")
            s = reader.get_sample(i)
            if i == 3:
                s.obj_id = 7
            return s

        def keypoints_3d(self, obj_id):
            return reader.keypoints_3d(obj_id)

    res = evaluate_models({"oracle": ORACLE}, Broken(), objects=_objects(reader), pnp="epnp", progress=False)
    assert [s["index"] for s in res.skipped] == [1, 3]
    assert "rgb/000001.png" in res.skipped[0]["reason"] and "object 7" in res.skipped[1]["reason"]
    assert res.metrics("oracle")["num_instances"] == N_POS - 2
    assert res.info["num_skipped"] == 2


def test_bad_arguments_name_themselves(sequence_root):
    reader = BopReader(sequence_root, split="test")
    objs = _objects(reader)
    with pytest.raises(ValueError, match="pnp"):
        evaluate_models({"oracle": ORACLE}, reader, objects=objs, pnp=("dlt",))
    with pytest.raises(ValueError, match="diameter_mm"):
        evaluate_models({"oracle": ORACLE}, reader, objects={1: {"model_points": np.zeros((3, 3))}})
    with pytest.raises(ValueError, match=r"objects\[1\].model_points"):  # the metrics need the mesh
        evaluate_models({"oracle": ORACLE}, reader, objects={1: _ring(reader).with_model_points(None)})
    with pytest.raises(ValueError, match=r"objects\[2\].obj_id"):
        evaluate_models({"oracle": ORACLE}, reader, objects={2: _ring(reader)})
    with pytest.raises(ValueError, match="models"):
        evaluate_models({"x": "not a model"}, reader, objects=objs)
    with pytest.raises(ValueError, match="indices"):
        evaluate_models({"oracle": ORACLE}, reader, objects=objs, indices=[99])


class BytesNet(ScriptedNet):
    """A method that declares the uint8 input (as an exported file does) and records what it gets."""

    input_kind = INPUT_RGB_UINT8

    def __init__(self, keypoints):
        super().__init__(keypoints)
        self.seen = []

    def forward(self, image, vote=True):
        self.seen.append(image.numpy().copy())
        return super().forward(image.permute(0, 3, 1, 2).float(), vote)


def test_each_method_gets_the_input_it_declares(sequence_root):
    """A uint8 method gets the samples' bytes (crops included); the others the normalised floats."""
    reader = BopReader(sequence_root, split="test")
    net = BytesNet(_gt_keypoints(reader)[:2])
    res = evaluate_models(
        {"bytes": net, ORACLE: ORACLE},
        reader,
        objects=_objects(reader),
        pnp="epnp",
        progress=False,
        indices=[0, 1],
        batch_size=2,
    )
    assert len(net.seen) == 1 and net.seen[0].dtype == np.uint8
    np.testing.assert_array_equal(net.seen[0], np.stack([reader.get_sample(i).rgb for i in (0, 1)]))
    assert all(r.success and r.kp_err_px < 1e-3 for r in res.records)
    x = method_input([reader.get_sample(0).rgb], INPUT_NORMALIZED)
    assert x.dtype == torch.float32 and x.shape == (1, 3, 96, 128)
    with pytest.raises(ValueError, match="input_kind"):
        bad = ScriptedNet([])
        bad.input_kind = "jpeg"
        evaluate_models({"bad": bad}, reader, objects=_objects(reader))


class MaskedNet(ScriptedNet):
    """ScriptedNet with a mask output of ``pixels`` object pixels (probability 0.8) per image."""

    def __init__(self, keypoints, pixels: int, voting=None):
        super().__init__(keypoints)
        self.pixels, self.voting = pixels, dict(voting or {})

    def forward(self, image, vote=True):
        out = super().forward(image, vote)
        mask = torch.zeros(image.shape[0], 1, *image.shape[2:])
        mask.view(image.shape[0], -1)[:, : self.pixels] = 0.8
        return out | {"mask": mask}


def test_eval_says_no_object_where_the_runtime_does(sequence_root):
    """hvnet eval counts the model's mask with hvnet.pose's rule (its voting's mask_threshold,
    MIN_MASK_PIXELS) as the onboard runtime does."""
    reader = BopReader(sequence_root, split="test")
    kps = _gt_keypoints(reader)[:1]
    cases = {
        "empty": MaskedNet(kps, MIN_MASK_PIXELS - 1),
        "enough": MaskedNet(kps, MIN_MASK_PIXELS),
        "strict": MaskedNet(kps, 50, voting={"mask_threshold": 0.9}),
    }
    res = evaluate_models(cases, reader, objects=_objects(reader), pnp="epnp", progress=False, indices=[0])
    status = {r.method: r for r in res.records}
    assert status["empty"].status == "no_object" and f"{MIN_MASK_PIXELS - 1} object pixels" in status["empty"].message
    assert status["enough"].status == "ok"
    assert status["strict"].status == "no_object" and "0 object pixels" in status["strict"].message


def test_failures_carry_the_shared_status_and_its_reason(sequence_root):
    """The statuses are hvnet.pose's (one policy with the onboard runtime); the reason is the message."""
    reader = BopReader(sequence_root, split="test")
    res = evaluate_models(
        {"few": ScriptedNet(_gt_keypoints(reader)[:1], valid=np.arange(9) < 3)},
        reader,
        objects=_objects(reader),
        pnp="epnp",
        progress=False,
        indices=[0],
    )
    (r,) = res.records
    assert r.status == "too_few_keypoints" and r.status in STATUSES and "3 of 9" in r.message
    assert r.R is None and r.reproj_err_px == np.inf


def test_batches_give_the_per_image_results(sequence_root):
    reader = BopReader(sequence_root, split="test")
    kp3d = reader.keypoints_3d(1)
    net = _tiny_hvnet(kp3d)
    one = evaluate_models({"hvnet": net}, reader, objects=_objects(reader), pnp="epnp", progress=False, indices=[0, 1])
    two = evaluate_models(
        {"hvnet": net}, reader, objects=_objects(reader), pnp="epnp", progress=False, indices=[0, 1], batch_size=2
    )
    assert [r.kp_err_px for r in one.records] == pytest.approx([r.kp_err_px for r in two.records], abs=1e-3)
    assert net.training is True  # the caller's mode is restored


# ----------------------------------------------------------------------------- report files


@pytest.mark.slow
def test_reports_of_tiny_random_models(sequence_root, tmp_path):
    reader = BopReader(sequence_root, split="test")
    kp3d = reader.keypoints_3d(1)
    hv = _tiny_hvnet(kp3d)
    models = {"hvnet": hv, "pvnet": PVNet.from_stage1(hv), ORACLE: ORACLE}
    res = evaluate_models(models, reader, objects=_objects(reader), progress=False, num_examples=2)
    paths = write_reports(res, tmp_path)

    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert list(metrics) == ["hvnet", "pvnet", "oracle"]
    for m in metrics.values():
        for key in (
            "add_s_recall",
            "proj2d_recall",
            "rot_err_deg_mean",
            "trans_err_mm_mean",
            "kp_err_px_mean",
            "num_images",
        ):
            assert key in m
        assert m["num_images"] == N_POS and m["pnp"] == "epnp"
        assert set(m["variants"]) == {"epnp", "epnp_refine", "weighted"}
        assert set(m["per_object"]["1"]["variants"]) == set(m["variants"])
        assert set(m["sequence"]["epnp"]) >= {"positions", "missing"}
    assert metrics["oracle"]["add_s_recall"] == 1.0
    assert (metrics["oracle"]["mirror_num"], metrics["oracle"]["mirror_fraction"]) == (N_POS, 0.0)  # coplanar ring
    assert metrics == json.loads(json.dumps(metrics_json(res)))

    md = (tmp_path / "metrics.md").read_text()
    assert "| metric | method | epnp | epnp_refine | weighted |" in md
    assert "| estimates nearer the planar mirror pose | hvnet |" in md
    # The paper's Table 1 / 2 numbers sit beside ours.
    assert f"| {PAPER_TABLE1['pvnet']['z'][3]:.1f} |" in md and f"| {PAPER_TABLE2['hvnet']['pitch'][0]:.1f} |" in md

    with open(tmp_path / "per_image.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == PER_IMAGE_COLUMNS and len(rows) == N_POS * 3 * 3
    assert all(float(r["mirror_err_deg"]) > 0.0 for r in rows if r["method"] == "oracle")
    for name in ("hvnet", "pvnet", "oracle"):
        bop = paths[f"bop_csv_{name}"]
        assert bop.parent.name == "bop19" and bop.name.startswith(f"{name}_")
        with open(bop) as f:
            lines = f.read().splitlines()
        assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
        for line in lines[1:]:
            scene, im, obj, score, R, t, sec = next(csv.reader([line]))
            assert len(R.split()) == 9 and len(t.split()) == 3 and float(sec) >= 0 and 0 <= float(score) <= 1
    with open(paths["bop_csv_oracle"]) as f:
        oracle_rows = list(csv.DictReader(f))
    gt = json.loads((sequence_root / "test/000000/scene_gt.json").read_text())
    assert len(oracle_rows) == N_POS
    for row in oracle_rows:
        np.testing.assert_allclose([float(v) for v in row["t"].split()], gt[row["im_id"]][0]["cam_t_m2c"], atol=1e-2)
        np.testing.assert_allclose([float(v) for v in row["R"].split()], gt[row["im_id"]][0]["cam_R_m2c"], atol=1e-5)

    for key in ("error_cdfs", "fig16", "fig17", "overlay_0", "overlay_1"):
        img = cv2.imread(str(paths[key]))
        assert img is not None and img.shape[0] >= 200 and img.std() > 0, key
    assert "overlay_2" not in paths
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert info["default_pnp"] == "epnp" and info["skipped"] == []


# ----------------------------------------------------------------------------- Hydra entry


def _eval_cfg(overrides):
    with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
        return compose(config_name="eval", overrides=overrides)


@pytest.mark.slow
def test_run_eval_with_an_hvnet_and_a_pvnet_checkpoint(sequence_root, tmp_path, capsys):
    reader = BopReader(sequence_root, split="test")
    kp3d = reader.keypoints_3d(1)
    obj = _ring(reader)
    hv = save_checkpoint(tmp_path / "hv.pt", _tiny_hvnet(kp3d), obj=obj, input_size=(64, 64))
    pv = save_checkpoint(tmp_path / "pv.pt", PVNet.from_stage1(_tiny_hvnet(kp3d, seed=1)), obj=obj, input_size=(64, 64))
    out = tmp_path / "run"
    cfg = _eval_cfg(
        [
            f"ckpt={hv}",
            f"pvnet_ckpt={pv}",
            f"data.root={sequence_root}",
            "data.max_images=2",
            f"out_dir={out}",
            "progress=false",
            "num_overlays=1",
            "pnp=[epnp]",
        ]
    )
    res = run_eval(cfg)
    assert list(res["metrics"]) == ["hvnet", "pvnet", "pvnet_own"]
    assert res["metrics"]["hvnet"]["num_images"] == 2  # data.obj_id came from the checkpoint
    assert (out / "metrics.json").is_file() and (out / "bop19").is_dir()
    assert "| metric | method | epnp |" in capsys.readouterr().out


@pytest.mark.slow
def test_run_eval_puts_the_pnp_the_checkpoint_recommends_first(sequence_root, tmp_path):
    """pnp=null (eval.yaml's default): the training config's pnp (e.g. experiment=lmo_cpu's) is the
    first column and the top level of metrics.json, then the usual ones; a checkpoint that names none gives
    weighted first; one that names an unknown variant, or a calibrated one without its calibration
    (``metrics.val.kp_sigma_px``), is refused naming the checkpoint."""
    reader = BopReader(sequence_root, split="test")
    kp3d, obj = reader.keypoints_3d(1), _ring(reader)
    runs = {}
    calibrated = {"val": {"kp_sigma_px": [1.0 + 0.5 * k for k in range(len(kp3d))]}}
    cases = (
        ("ransac", {"pnp": "ransac"}, {}),
        ("none", {}, {}),
        ("bad", {"pnp": "nope"}, {}),
        ("cal", {"pnp": "ransac_weighted"}, calibrated),
        ("uncal", {"pnp": "ransac_weighted"}, {}),
    )

    def cfg_args(ckpt, out):
        return [f"ckpt={ckpt}", f"data.root={sequence_root}", "data.max_images=1", f"out_dir={tmp_path / out}"] + [
            "progress=false",
            "num_overlays=0",
        ]

    for name, config, metrics in cases:
        ckpt = save_checkpoint(
            tmp_path / f"{name}.pt", _tiny_hvnet(kp3d), obj=obj, input_size=(64, 64), config=config, metrics=metrics
        )
        cfg = _eval_cfg(cfg_args(ckpt, name))
        if name == "bad":
            with pytest.raises(ValueError, match=r"ckpt: .*bad\.pt \(config pnp\): unknown PnP variant 'nope'"):
                run_eval(cfg)
        elif name == "uncal":  # a calibrated PnP recommended by a checkpoint without the calibration
            with pytest.raises(
                ValueError,
                match=r"ckpt: .*uncal\.pt \(config pnp\): 'ransac_weighted' weighs keypoints by their calibration, "
                r"which the checkpoint \(metrics\.val\.kp_sigma_px",
            ):
                run_eval(cfg)
            # asked for by name: that column says why it has no pose, the others are scored
            asked = run_eval(_eval_cfg([*cfg_args(ckpt, name + "_asked"), "pnp=[ransac_weighted,ransac]"]))
            assert list(asked["metrics"]["hvnet"]["variants"]) == ["ransac_weighted", "ransac"]
            rows = list(csv.DictReader(open(tmp_path / f"{name}_asked" / "per_image.csv")))
            cal_rows = [r for r in rows if r["pnp"] == "ransac_weighted"]
            assert cal_rows and all(
                r["status"] == "pnp_failed" and "no per-keypoint calibration" in r["message"] for r in cal_rows
            )
            assert any(r["pnp"] == "ransac" and "calibration" not in r["message"] for r in rows)
        else:
            runs[name] = run_eval(cfg)["metrics"]["hvnet"]
    assert runs["ransac"]["pnp"] == "ransac"
    assert list(runs["ransac"]["variants"]) == ["ransac", "epnp", "epnp_refine", "weighted"]
    assert runs["none"]["pnp"] == "weighted" and list(runs["none"]["variants"]) == ["weighted", "epnp", "epnp_refine"]
    assert runs["cal"]["pnp"] == "ransac_weighted"
    assert list(runs["cal"]["variants"]) == ["ransac_weighted", "epnp", "epnp_refine", "weighted"]
    rows = [r for r in csv.DictReader(open(tmp_path / "cal" / "per_image.csv")) if r["pnp"] == "ransac_weighted"]
    assert {r["method"] for r in rows} == {"hvnet", "pvnet"}  # the baseline's keypoints vote on the same stage 1
    assert not any("calibration" in r["message"] for r in rows)


def test_run_eval_without_a_checkpoint_says_what_is_missing(tmp_path):
    with pytest.raises(ValueError, match="ckpt"):
        run_eval(_eval_cfg([f"out_dir={tmp_path}", "data.root=/nonexistent"]))


@pytest.mark.slow
def test_debug_smoke_writes_everything(tmp_path):
    out = tmp_path / "smoke"
    res = run_eval(_eval_cfg(["debug=smoke", "smoke.num_images=4", f"out_dir={out}", "progress=false"]))
    for rel in (
        "metrics.json",
        "metrics.md",
        "per_image.csv",
        "eval_info.json",
        "plots/error_cdfs.png",
        "plots/fig16_position_error.png",
        "plots/fig17_angle_error.png",
        "smoke_ckpt.pt",
    ):
        assert (out / rel).is_file(), rel
    assert sorted(p.name.split("_")[0] for p in (out / "bop19").iterdir()) == ["hvnet", "oracle", "pvnet"]
    assert list((out / "overlays").glob("*.png"))
    m = res["metrics"]
    assert set(m) == {"hvnet", "pvnet", "oracle"} and m["oracle"]["add_s_recall"] == 1.0


# ----------------------------------------------------------------------------- real LM-O


class _PosesOnlyReader(BopReader):
    """LM-O without its masks: the oracle reads only the poses, K and ids (rendering the
    masks of all 8 objects would load every mesh, for nothing)."""

    def masks(self, image, ann):
        z = np.zeros((image.height, image.width), dtype=bool)
        return z, z


@pytest.mark.parametrize("obj_id", [8, 10])  # driller (ADD), eggbox (symmetric: ADD-S)
def test_lmo_oracle_every_instance_of_the_first_images(lmo_root, obj_id):
    """Ground-truth keypoints → PnP recovers LM-O's poses: recall 1.0 on every instance.

    Not exactly 0: LM-O's ground-truth rotations are not orthonormal (det ≈ 1.003, RᵀR off
    I by ~2e-3), so no rigid pose reprojects the keypoints exactly; the gap is ≲ 1 % of d."""
    ids = sorted(int(p.stem) for p in (lmo_root / "test/000002/rgb").glob("*.png"))[:12]
    reader = _PosesOnlyReader(lmo_root, split="test", obj_ids=[obj_id], image_ids=ids)
    info = reader.models_info[obj_id]
    objects = {
        obj_id: ObjectInfo(
            obj_id=obj_id,
            name=str(obj_id),
            diameter_mm=info["diameter"],
            symmetric=is_symmetric(info),
            keypoints_3d=reader.keypoints_3d(obj_id),
            model_points=reader.mesh(obj_id).vertices,
        )
    }
    assert objects[obj_id].symmetric == (obj_id == 10)
    res = evaluate_models(
        {"oracle": ORACLE}, reader, objects=objects, pnp=("epnp", "weighted"), progress=False, num_examples=0
    )
    for v in res.pnp:
        m = res.metrics("oracle", v, obj_id=obj_id)
        assert m["num_instances"] == len(reader) >= 10 and m["num_failed"] == 0
        assert m["add_s_recall"] == 1.0 and m["proj2d_recall"] == 1.0 and m["deg5_cm5_recall"] == 1.0
        assert m["add_s_err_mm_mean"] < 5e-3 * info["diameter"]
        assert max(r.add_s_err_mm for r in res.records if r.pnp == v) < 0.02 * info["diameter"]
    assert res.sequence is None and res.info["dataset"]["name"] == "lmo"


def test_pose_covariance_calibration_of_known_keypoint_noise():
    """Keypoints with Gaussian noise of known covariances → each pose's propagated covariance; the errors'
    6-dof Mahalanobis distances fall inside the 1σ / 2σ / 3σ ellipsoids 68.3 / 95.4 / 99.7 % of the time."""
    rng = np.random.default_rng(0)
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    kp3d = rng.uniform(-60, 60, size=(9, 3))
    vals = rng.uniform(0.5, 4.0, size=(9, 2))
    ang = rng.uniform(0, np.pi, 9)
    V = np.stack([np.stack([np.cos(ang), -np.sin(ang)], -1), np.stack([np.sin(ang), np.cos(ang)], -1)], -2)
    cov = np.einsum("nij,nj,nkj->nik", V, vals, V)
    L = np.linalg.cholesky(cov)
    recs = []
    for i in range(1000):
        R = cv2.Rodrigues(rng.normal(0, 1.0, 3))[0]
        t = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(500, 900)])
        x = project(kp3d, K, R, t) + np.einsum("nij,nj->ni", L, rng.standard_normal((9, 2)))
        est = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted")
        assert est.success
        d2 = pose_mahalanobis_sq(est.R, est.t, est.covariance, R, t)
        recs.append(
            PoseRecord(
                i,
                0,
                i,
                0,
                1,
                "noisy",
                "weighted",
                "ok",
                est.R,
                est.t,
                *([0.0] * 5),
                9,
                0.0,
                1.0,
                0,
                0,
                0,
                pose_mahalanobis_sq=d2,
            )
        )
    obj = ObjectInfo(obj_id=1, name="o", diameter_mm=170.0, symmetric=False, keypoints_3d=kp3d)
    m = summarize(recs, {1: obj}, ["noisy"], ["weighted"])["noisy"]["weighted"]["overall"]
    assert m["cov_num"] == 1000
    assert SIGMA_PROBABILITIES == pytest.approx((0.6827, 0.9545, 0.9973), abs=1e-4)
    assert CHI2_6DOF_SIGMA == pytest.approx((7.04, 12.85, 20.06), abs=1e-2)
    assert m["cov_within_1sigma"] == pytest.approx(0.683, abs=0.05)
    assert m["cov_within_2sigma"] == pytest.approx(0.954, abs=0.025)
    assert m["cov_within_3sigma"] >= 0.985
    assert m["cov_mahalanobis_sq_median"] == pytest.approx(5.35, rel=0.12)


def test_eval_reports_the_pose_covariance_calibration(sequence_root, tmp_path):
    """The loop takes each variant's covariance from keypoints_to_pose; metrics.json / metrics.md report it;
    the oracle and a method without keypoint covariances have none (a null with its reason)."""
    reader = BopReader(sequence_root, split="test")
    rng = np.random.default_rng(1)
    noisy = [k + rng.normal(0, 1.0, k.shape) for k in _gt_keypoints(reader)]
    models = {
        "noisy": ScriptedNet(noisy, covariance=np.eye(2)),
        "zeros": ScriptedNet(_gt_keypoints(reader)),
        "oracle": ORACLE,
    }
    res = evaluate_models(models, reader, objects=_objects(reader), pnp=("epnp", "weighted"), progress=False)
    for r in res.records:
        assert np.isfinite(r.pose_mahalanobis_sq) == (r.method == "noisy")
    assert res.metrics("noisy", "weighted")["cov_num"] == N_POS
    write_reports(res, tmp_path)
    mj = json.loads((tmp_path / "metrics.json").read_text())
    assert mj["noisy"]["variants"]["weighted"]["cov_num"] == N_POS
    assert mj["zeros"]["cov_within_1sigma"] is None and "cov_within_1sigma" in mj["zeros"]["nulls"]
    md = (tmp_path / "metrics.md").read_text()
    assert "## Pose covariance calibration" in md and "| noisy" in md
