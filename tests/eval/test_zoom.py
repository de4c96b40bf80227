"""`hvnet eval` of zoom-in models on whole frames: pass 1 (localiser) → the S×S crop → pass 2 → the frame.

Truth is independent of the evaluator: keypoints projected with the crop's own camera K' = A₃K
(A from the box, ``zoom_affine``), boxes worked out by hand from a scripted localiser's
rectangle, coordinate images from which a fake network reads back where its crop came from."""

import csv
import dataclasses
import json
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module

from hvnet.apps.eval import run_eval
from hvnet.checkpoint import save_checkpoint
from hvnet.data.io.bop import BopReader
from hvnet.data.io.records import Sample
from hvnet.data.samples.dataset import IMAGENET_MEAN, IMAGENET_STD
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.eval.crops import CROP_LABELS
from hvnet.eval.inputs import INPUT_FRAME, INPUT_RGB_UINT8
from hvnet.eval.loop import evaluate_models
from hvnet.eval.onnx_model import OnnxPoseModel
from hvnet.eval.records import ORACLE
from hvnet.eval.report import PER_IMAGE_COLUMNS, ZOOM_COLUMNS, metrics_json, metrics_markdown, write_reports
from hvnet.geometry import project
from hvnet.geometry.zoom import box_from_mask, box_iou, crop_camera, crop_to_frame, zoom_affine
from hvnet.models import HVNet
from hvnet.models.localizer import Localizer
from hvnet.pose import ObjectInfo
from hvnet.runtime import PoseResult, ZoomInfo

N_POS = 5
S, PAD = 32, 0.5
ZOOM = {"size": S, "padding": PAD}
LOC_SIZE = (24, 32)  # the localiser's input (h, w) for the 96×128 frames: 4 frame px per localiser px

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def sequence_root(tmp_path_factory):
    """A 128×96 docking-ring translation sequence (`hvnet synth sequence=true`) of N_POS positions."""
    return make_smoke_dataset(tmp_path_factory.mktemp("zoom_seq"), num_images=N_POS, sequence=True)


@pytest.fixture(scope="module")
def reader(sequence_root):
    return BopReader(sequence_root, split="test")


def _objects(reader):
    return {
        1: ObjectInfo(
            obj_id=1,
            name="ring",
            diameter_mm=reader.models_info[1]["diameter"],
            symmetric=False,
            keypoints_3d=reader.keypoints_3d(1),
            model_points=reader.mesh(1).vertices,
        )
    }


class ScriptedNet(torch.nn.Module):
    """Returns given keypoints (one (K, 2) array per image, in call order) and records its inputs."""

    def __init__(self, keypoints, covariance=None):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 1, 1)
        self.queue = [np.asarray(k, np.float32) for k in keypoints]
        self.seen: list[tuple] = []

    def forward(self, image, vote=True):
        self.body(image.float() if image.dtype != torch.float32 else image)
        self.seen.append(tuple(image.shape))
        kp = torch.from_numpy(np.stack([self.queue.pop(0) for _ in range(image.shape[0])]))
        B, K = kp.shape[:2]
        return {
            "keypoints": kp,
            "covariance": torch.eye(2).expand(B, K, 2, 2).clone(),
            "confidence": torch.full((B, K), 0.5),
            "valid": torch.ones(B, K, dtype=torch.bool),
        }


class RectLocalizer(torch.nn.Module):
    """A scripted pass 1: logits +20 on a rectangle (rows r0..r1, cols c0..c1 at its input size), -20 elsewhere;
    ``rect=None``: nothing anywhere.  Records the frames it was given (un-normalised to 0-255)."""

    def __init__(self, rect, input_size=LOC_SIZE):
        super().__init__()
        self.input_size, self.rect = input_size, rect
        self.seen: list[np.ndarray] = []

    def forward(self, image):
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        self.seen.append(((image * std + mean) * 255.0).permute(0, 2, 3, 1).numpy())
        logits = torch.full((image.shape[0], 1, *image.shape[2:]), -20.0)
        if self.rect is not None:
            r0, r1, c0, c1 = self.rect
            logits[:, :, r0 : r1 + 1, c0 : c1 + 1] = 20.0
        return {"loc_logits": logits}


class BrightLocalizer(torch.nn.Module):
    """A pass 1 that looks at the pixels only: bright pixels (grey > 80) are the object."""

    input_size = LOC_SIZE

    def forward(self, image):
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        grey = ((image * std + mean) * 255.0).mean(dim=1, keepdim=True)
        return {"loc_logits": (grey - 80.0) / 5.0}


def _rect_box(rect) -> np.ndarray:
    """The frame box of a localiser rectangle: each localiser pixel is 4 × 4 frame pixels (128×96 → 32×24)."""
    r0, r1, c0, c1 = rect
    return np.array([4 * c0, 4 * r0, 4 * (c1 + 1) - 1, 4 * (r1 + 1) - 1], dtype=np.float64)


def _crop_keypoints(reader, box_of) -> list[np.ndarray]:
    """Per sample: the ground-truth keypoints in the crop of ``box_of(sample)``, projected with the crop's camera."""
    kp3d = reader.keypoints_3d(1)
    out = []
    for i in range(len(reader)):
        s = reader.get_sample(i)
        A = zoom_affine(box_of(s), S, PAD)
        out.append(project(kp3d, crop_camera(s.K, A), s.R_m2c, s.t_m2c))
    return out


# ----------------------------------------------------------------------------- back to the frame, exactly


def test_gt_crop_keypoints_map_back_to_the_oracle_pose(reader):
    """crop=gt: keypoints exact in the crop's camera → the oracle's pose, zero error in frame pixels."""
    net = ScriptedNet(_crop_keypoints(reader, lambda s: box_from_mask(s.mask)))
    res = evaluate_models(
        {"net": net, ORACLE: ORACLE}, reader, objects=_objects(reader), pnp=("epnp", "weighted"), progress=False,
        zoom=ZOOM, crop="gt", batch_size=2,
    )  # fmt: skip
    assert all(shape[-2:] == (S, S) for shape in net.seen)  # the network saw S×S crops only
    oracle = {(r.im_id, r.pnp): r for r in res.records if r.method == ORACLE}
    for r in (r for r in res.records if r.method == "net"):
        s = reader.get_sample(r.index)
        assert r.success and r.crop == "gt" and r.box_iou == 1.0
        np.testing.assert_array_equal(r.box, box_from_mask(s.mask))
        assert r.kp_err_px < 1e-4 and r.proj2d_err_px < 1e-3 and r.add_s_err_mm < 1e-2
        np.testing.assert_allclose(r.t, oracle[(r.im_id, r.pnp)].t, atol=1e-2)
    assert res.info["crop"] == "gt" and res.info["zoom"] == ZOOM and "localizer" not in res.info
    assert res.metrics("net")["box_recall"] == 1.0


def test_localizer_box_off_centre_and_scaled(reader):
    """crop=localizer: pass 1's rectangle (off-centre, larger than the object) is the box, worked out by hand."""
    rect = (2, 17, 4, 21)  # rows, cols at 24×32 → frame box [16, 8, 87, 71]
    box = _rect_box(rect)
    loc = RectLocalizer(rect)
    net = ScriptedNet(_crop_keypoints(reader, lambda s: box))
    res = evaluate_models(
        {"net": net}, reader, objects=_objects(reader), pnp="epnp", progress=False,
        zoom=ZOOM, crop="localizer", localizer=loc, batch_size=3,
    )  # fmt: skip
    for r in res.records:
        s = reader.get_sample(r.index)
        assert r.success and r.crop == "localizer" and r.time_localize_s > 0
        np.testing.assert_allclose(r.box, box, atol=1e-9)
        assert r.box_iou == pytest.approx(box_iou(box, box_from_mask(s.mask)))
        assert r.kp_err_px < 1e-4 and r.proj2d_err_px < 1e-3
    # pass 1 saw the frame resized with INTER_AREA to its input size (ImageNet-normalised)
    frames = np.concatenate(loc.seen)
    want = np.stack([cv2.resize(reader.get_sample(i).rgb, (32, 24), interpolation=cv2.INTER_AREA) for i in range(5)])
    np.testing.assert_allclose(frames, want, atol=1e-3)
    loc_info = res.info["localizer"]
    assert loc_info["num_frames"] == N_POS and loc_info["num_localized"] == N_POS
    ious = [box_iou(box, box_from_mask(reader.get_sample(i).mask)) for i in range(N_POS)]
    assert loc_info["box_recall"] == pytest.approx(np.mean(np.array(ious) >= 0.5))
    assert loc_info["box_iou_mean"] == pytest.approx(np.mean(ious))


def test_covariances_go_back_with_the_scale():
    """A crop covariance Σ becomes Σ / s² in the frame (s: the crop's scale), keypoints the inverse map."""
    A = zoom_affine([10.0, 20.0, 49.0, 39.0], S, PAD)  # side 40 · 1.5 = 60 px → s = 32 / 60
    s = A[0, 0]
    kp, cov = crop_to_frame(np.array([[0.0, 0.0], [S - 1.0, 15.5]]), np.diag([1.0, 4.0])[None].repeat(2, 0), A)
    np.testing.assert_allclose(cov, np.diag([1.0, 4.0])[None].repeat(2, 0) / s**2)
    np.testing.assert_allclose(kp[0], -A[:, 2] / s)
    np.testing.assert_allclose(kp @ A[:, :2].T + A[:, 2], [[0.0, 0.0], [S - 1.0, 15.5]], atol=1e-12)


# ----------------------------------------------------------------------------- no ground truth in pass 1


class _CorruptMasks:
    """The reader with every visible mask moved 30 px right: only the scoring (IoU) may notice."""

    def __init__(self, reader):
        self.reader = reader

    def __len__(self):
        return len(self.reader)

    def get_sample(self, i):
        s = self.reader.get_sample(i)
        return Sample(
            np.ascontiguousarray(s.rgb), np.roll(s.mask, 30, axis=1), s.K, s.R_m2c, s.t_m2c, s.obj_id,
            source=s.source, meta=s.meta,
        )  # fmt: skip

    def keypoints_3d(self, obj_id):
        return self.reader.keypoints_3d(obj_id)


def test_the_localised_box_reads_no_ground_truth(reader):
    torch.manual_seed(0)
    kp3d = reader.keypoints_3d(1)
    net = HVNet(
        num_keypoints=len(kp3d), keypoints_3d=kp3d, stage1={"decoder_channels": [8, 8, 8, 8], "fc_dim": 16},
        confidence={"channels": [4, 4, 4, 4]},
    )  # fmt: skip
    kw = dict(objects=_objects(reader), pnp="epnp", progress=False, zoom=ZOOM, crop="localizer", indices=[1, 2, 3])
    clean = evaluate_models({"hvnet": net}, reader, localizer=BrightLocalizer(), **kw)
    moved = evaluate_models({"hvnet": net}, _CorruptMasks(reader), localizer=BrightLocalizer(), **kw)
    assert len(clean.records) == len(moved.records) == 3
    for a, b in zip(clean.records, moved.records, strict=True):
        assert a.box is not None
        np.testing.assert_array_equal(a.box, b.box)  # the same box from the same pixels
        assert a.status == b.status and a.kp_err_px == pytest.approx(b.kp_err_px, rel=1e-6)
        # only the score against the (moved) ground truth changed
        mask = reader.get_sample(a.index).mask
        assert a.box_iou == pytest.approx(box_iou(a.box, box_from_mask(mask)))
        assert b.box_iou == pytest.approx(box_iou(b.box, box_from_mask(np.roll(mask, 30, axis=1))))
    assert any(a.box_iou != b.box_iou for a, b in zip(clean.records, moved.records, strict=True))


def test_no_localisation_is_no_object_for_every_method(reader):
    models = {"a": ScriptedNet([]), "b": ScriptedNet([]), ORACLE: ORACLE}
    res = evaluate_models(
        models, reader, objects=_objects(reader), pnp=("epnp", "weighted"), progress=False,
        zoom=ZOOM, crop="localizer", localizer=RectLocalizer(None),
    )  # fmt: skip
    for r in res.records:
        if r.method == ORACLE:
            assert r.success and r.crop == "none"
        else:
            assert r.status == "no_object" and "localiser found no object" in r.message
            assert r.box is None and r.box_iou == 0.0 and r.add_s_err_mm == math.inf
    assert models["a"].seen == []  # pass 2 never ran
    m = res.metrics("a", "weighted")
    assert m["num_failed"] == N_POS and m["add_s_recall"] == 0.0 and m["box_recall"] == 0.0
    assert m["num_no_box"] == N_POS and "without a box" in m["nulls"]["rot_err_deg_mean"]
    assert res.info["localizer"]["num_localized"] == 0 and res.info["localizer"]["box_recall"] == 0.0
    assert res.metrics(ORACLE)["box_recall"] is None


# ----------------------------------------------------------------------------- labels


def test_gt_and_localizer_runs_are_labelled(reader, tmp_path):
    rect = (2, 17, 4, 21)
    kw = dict(objects=_objects(reader), pnp="epnp", progress=False, zoom=ZOOM, indices=[0, 1])
    gt = evaluate_models(
        {"net": ScriptedNet(_crop_keypoints(reader, lambda s: box_from_mask(s.mask)))}, reader, crop="gt",
        num_examples=1, **kw,
    )  # fmt: skip
    loc = evaluate_models(
        {"net": ScriptedNet(_crop_keypoints(reader, lambda s: _rect_box(rect)))}, reader, crop="auto",
        localizer=RectLocalizer(rect), num_examples=0, **kw,
    )  # fmt: skip
    for res, mode, words in ((gt, "gt", "oracle-localisation ablation"), (loc, "localizer", "deployed pipeline")):
        m = metrics_json(res)["net"]
        assert m["crop"] == mode and words in m["crop_label"] and m["crop_label"] == CROP_LABELS[mode]
        assert {"box_recall", "box_iou_mean", "time_localize_ms", "time_crop_ms"} <= set(m)
        md = metrics_markdown(res)
        assert f"## All objects — crop={mode}: " in md and f"## Boxes (pass 1) — crop={mode}" in md and words in md
        assert "pass 1 (ms)" in md and ("Localiser (the checkpoint's pass 1" in md) == (mode == "localizer")
        assert res.info["crop"] == mode and res.info["zoom"] == ZOOM
        assert ("localizer" in res.info) == (mode == "localizer")
    # the run directory of the ablation says so too
    paths = write_reports(gt, tmp_path)
    assert json.loads((tmp_path / "metrics.json").read_text())["net"]["crop"] == "gt"
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert info["crop"] == "gt" and "oracle-localisation ablation" in info["crop_label"]
    with open(tmp_path / "per_image.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == PER_IMAGE_COLUMNS + ZOOM_COLUMNS and {r["crop"] for r in rows} == {"gt"}
    assert [float(v) for v in rows[0]["box"].split()] == box_from_mask(reader.get_sample(0).mask).tolist()
    assert cv2.imread(str(paths["overlay_0"])) is not None


def test_whole_frame_runs_are_unchanged(reader):
    """No zoom: no crop keys, columns or sections (test_evaluator.py checks the whole-frame files)."""
    res = evaluate_models({ORACLE: ORACLE}, reader, objects=_objects(reader), pnp="epnp", progress=False)
    m = metrics_json(res)["oracle"]
    assert not {"crop", "crop_label", "box_recall", "time_localize_ms", "tracking"} & set(m)
    assert "crop" not in res.info and res.tracking is None
    assert all(r.crop == "none" and r.box is None and r.time_localize_s == 0.0 for r in res.records)
    md = metrics_markdown(res)
    assert "## All objects\n" in md and "crop=" not in md and "pass 1" not in md


def test_impossible_crop_settings_name_themselves(reader):
    objs = _objects(reader)
    net = ScriptedNet([])
    with pytest.raises(ValueError, match="crop: 'gt' needs a zoom-in model"):
        evaluate_models({"n": net}, reader, objects=objs, crop="gt")
    with pytest.raises(ValueError, match="crop: 'none'"):
        evaluate_models({"n": net}, reader, objects=objs, crop="none", zoom=ZOOM)
    with pytest.raises(ValueError, match="crop: 'localizer' needs the checkpoint's localiser"):
        evaluate_models({"n": net}, reader, objects=objs, zoom=ZOOM)  # auto → localizer, but none given
    with pytest.raises(ValueError, match="crop: expected one of"):
        evaluate_models({"n": net}, reader, objects=objs, crop="box", zoom=ZOOM)
    with pytest.raises(ValueError, match="input_size"):
        evaluate_models({"n": net}, reader, objects=objs, crop="gt", zoom=ZOOM, input_size=(64, 64))
    with pytest.raises(ValueError, match="track"):
        evaluate_models({"n": net}, reader, objects=objs, track=True)
    with pytest.raises(ValueError, match="zoom.size"):
        evaluate_models({"n": net}, reader, objects=objs, crop="gt", zoom={"size": 0, "padding": 0.5})


# ----------------------------------------------------------------------------- tracking


class _CoordinateFrames:
    """The reader's samples with coordinate images: R = x·255/(W−1), G = y·255/(H−1), B = 200 + 10·position
    (anything else, e.g. the sequence facts the evaluator finds, is the reader's)."""

    def __init__(self, reader):
        self.reader = reader

    def __getattr__(self, name):
        return getattr(self.reader, name)

    def __len__(self):
        return len(self.reader)

    def get_sample(self, i):
        s = self.reader.get_sample(i)
        H, W = s.mask.shape
        y, x = np.mgrid[0:H, 0:W].astype(np.float64)
        rgb = np.stack([x * 255 / (W - 1), y * 255 / (H - 1), np.full((H, W), 200.0 + 10 * s.meta["im_id"])], -1)
        return Sample(
            np.rint(rgb).astype(np.uint8), s.mask, s.K, s.R_m2c, s.t_m2c, s.obj_id, source=s.source, meta=s.meta
        )

    def keypoints_3d(self, obj_id):
        return self.reader.keypoints_3d(obj_id)


class CoordinateNet(torch.nn.Module):
    """A perfect pass 2 on coordinate images: it reads the frame position (B) and where each crop pixel lies
    in the frame (R, G: a least-squares fit of the crop → frame map) and returns the ground-truth keypoints
    in the crop's pixels.  ``fail_at``: positions where it marks every keypoint invalid."""

    input_kind = INPUT_RGB_UINT8

    def __init__(self, keypoints_by_position, frame_size, fail_at=()):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 1, 1)
        self.kp, self.fail_at = keypoints_by_position, set(fail_at)
        self.H, self.W = frame_size

    @staticmethod
    def position_pixels(crop: np.ndarray):
        """(frame position, crop pixel rows v, columns u) of the crop's pixels well inside the frame."""
        b = crop[..., 2].astype(int)
        pos = int(np.bincount(b.ravel(), minlength=256)[200:].argmax()) // 10
        inner = cv2.erode((b == 200 + 10 * pos).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        v, u = np.nonzero(inner)
        return pos, v, u

    def _one(self, crop: np.ndarray):
        pos, v, u = self.position_pixels(crop)
        c = crop.astype(np.float64)
        fx = np.polyfit(u, c[v, u, 0] * (self.W - 1) / 255.0, 1)  # frame x = a·u + bx
        fy = np.polyfit(v, c[v, u, 1] * (self.H - 1) / 255.0, 1)
        a = 0.5 * (fx[0] + fy[0])
        kp = (self.kp[pos] - np.array([fx[1], fy[1]])) / a  # frame → crop
        return kp, pos not in self.fail_at

    def forward(self, image, vote=True):
        self.body(image.permute(0, 3, 1, 2).float())
        outs = [self._one(x) for x in image.numpy()]
        kp = torch.as_tensor(np.stack([o[0] for o in outs]), dtype=torch.float32)
        B, K = kp.shape[:2]
        valid = torch.as_tensor(np.array([[o[1]] * K for o in outs]))
        return {
            "keypoints": kp,
            "covariance": torch.eye(2).expand(B, K, 2, 2).clone(),
            "confidence": torch.full((B, K), 0.5),
            "valid": valid,
        }


def _model_box(reader, K, R, t, frame_size):
    """The tracking box: the runtime's tracking points (farthest-point samples of the mesh, as an export stores
    them) projected with (R, t), clipped to the frame."""
    from hvnet.pose.object import track_points_3d

    uv = project(track_points_3d(reader.mesh(1).vertices), K, R, t)
    H, W = frame_size
    return np.array(
        [max(uv[:, 0].min(), 0), max(uv[:, 1].min(), 0), min(uv[:, 0].max(), W - 1), min(uv[:, 1].max(), H - 1)]
    )


def _coordinate_run(reader):
    """The coordinate frames of ``reader``, the ground-truth keypoints by position, the frame size."""
    kp3d = reader.keypoints_3d(1)
    gt_kp = {}
    for i in range(N_POS):
        s = reader.get_sample(i)
        gt_kp[s.meta["im_id"]] = project(kp3d, s.K, s.R_m2c, s.t_m2c)
    return _CoordinateFrames(reader), gt_kp, reader.get_sample(0).mask.shape


def test_the_torch_methods_track_with_the_mesh_points_an_export_writes(reader):
    """The metrics' model points may be another sampling of the object (BOP's ``models_eval``); an export's
    tracking and mask-fit points are farthest-point samples of the dataset's mesh (``mesh_track_points``, what
    ``hvnet eval`` passes), and the torch methods run with those: here the metric points are every third vertex,
    and the tracked boxes are still the mesh's."""
    from hvnet.eval.loop import mesh_track_points
    from hvnet.pose.object import track_points_3d

    src, gt_kp, size = _coordinate_run(reader)
    objs = _objects(reader)
    objs[1] = dataclasses.replace(objs[1], model_points=reader.mesh(1).vertices[::3])
    res = evaluate_models(
        {"coord": CoordinateNet(gt_kp, size)}, src, objects=objs, pnp="epnp", progress=False, zoom=ZOOM,
        localizer=RectLocalizer((2, 17, 4, 21)), track=True, batch_size=2, num_examples=0,
        track_points={1: mesh_track_points(reader, 1)},
    )  # fmt: skip
    np.testing.assert_array_equal(mesh_track_points(reader, 1), track_points_3d(reader.mesh(1).vertices))
    recs = sorted((r for r in res.tracking.records if r.method == "coord"), key=lambda r: r.im_id)
    tracked = [(prev, r) for prev, r in zip(recs[:-1], recs[1:], strict=True) if r.crop == "track"]
    assert len(tracked) == N_POS - 1
    for prev, r in tracked:
        K = reader.get_sample(r.index).K
        np.testing.assert_allclose(r.box, _model_box(reader, K, prev.R, prev.t, size), atol=1e-6)


def test_tracking_follows_each_methods_previous_estimate(reader):
    src, gt_kp, size = _coordinate_run(reader)
    rect = (2, 17, 4, 21)
    models = {"coord": CoordinateNet(gt_kp, size), "flaky": CoordinateNet(gt_kp, size, fail_at={2}), ORACLE: ORACLE}
    res = evaluate_models(
        models, src, objects=_objects(reader), pnp=("epnp", "weighted"), progress=False, zoom=ZOOM,
        localizer=RectLocalizer(rect), track=True, batch_size=2, num_examples=0,
    )  # fmt: skip
    # frame by frame: every frame the localiser's box, and the fake is exact there too
    for r in (r for r in res.records if r.method == "coord"):
        assert r.crop == "localizer" and r.success and r.proj2d_err_px < 0.5
        np.testing.assert_allclose(r.box, _rect_box(rect))
    tr = res.tracking
    assert tr is not None and tr.methods == res.methods and tr.pnp == res.pnp
    for name, relocalised in (("coord", {0}), ("flaky", {0, 3})):
        recs = sorted((r for r in tr.records if r.method == name and r.pnp == "epnp"), key=lambda r: r.im_id)
        assert [r.im_id for r in recs] == list(range(N_POS))
        for prev, r in zip([None, *recs[:-1]], recs, strict=True):
            s = reader.get_sample(r.index)
            if r.im_id in relocalised:  # the first frame and the one after a lost estimate: pass 1 again
                assert r.crop == "localizer" and r.time_localize_s > 0
                np.testing.assert_allclose(r.box, _rect_box(rect))
            else:  # the previous estimate's projected model box
                assert r.crop == "track" and r.time_localize_s == 0.0 and prev.success
                np.testing.assert_allclose(r.box, _model_box(reader, s.K, prev.R, prev.t, size), atol=1e-6)
                np.testing.assert_allclose(r.box, _model_box(reader, s.K, s.R_m2c, s.t_m2c, size), atol=1.0)
            if name == "flaky" and r.im_id == 2:
                assert r.status == "too_few_keypoints"
            else:
                assert r.success and r.proj2d_err_px < 0.5
    assert tr.metrics("coord")["num_tracked"] == N_POS - 1 and tr.metrics("flaky")["num_tracked"] == N_POS - 2
    seq = tr.sequence["methods"]
    assert seq["coord"]["epnp"]["positions"] == list(range(N_POS)) and "table1" in seq["coord"]["epnp"]
    assert seq["flaky"]["epnp"]["missing"] == [2]
    # the reports carry both passes (the run directory's files: test_hvnet_eval_on_a_tiny_zoom_checkpoint)
    m = metrics_json(res)["coord"]
    assert m["tracking"]["num_tracked"] == N_POS - 1 and set(m["tracking"]["sequence"]) == {"epnp", "weighted"}
    assert "sequence" in m and m["num_tracked"] == 0
    md = metrics_markdown(res)
    assert "## Tracking" in md and "translation sequence, tracking" in md


# ----------------------------------------------------------------------------- an export's own two passes


class FakeZoomRuntime:
    """The runtime's contract for a zoom-in export: ``estimate(image, K=None, box=None, rotation=None)`` localises
    (or takes ``box``; ``rotation``: a tracked frame's previous pose, given only then), crops, and returns a
    PoseResult with frame-pixel keypoints and ``.box``.  This one answers the
    ground-truth keypoints of the frame it recognises, its own box a fixed one (none at ``lost``)."""

    def __init__(self, reader, lost=()):
        kp3d = reader.keypoints_3d(1)
        self.info = SimpleNamespace(keypoints_3d=kp3d, variant="hvnet", zoom=ZoomInfo(S, PAD))
        self.voting = {}
        self.path = "fake_zoom.onnx"
        self.truth = {}
        for i in range(len(reader)):
            s = reader.get_sample(i)
            self.truth[s.rgb.tobytes()] = (s.meta["im_id"], project(kp3d, s.K, s.R_m2c, s.t_m2c))
        self.lost, self.calls, self.rotations = set(lost), [], {}

    def estimate(self, image, K=None, box=None, **kw):
        im_id, kp = self.truth[image.tobytes()]
        self.calls.append((im_id, None if box is None else np.asarray(box, float)))
        if "rotation" in kw:
            self.rotations[im_id] = kw["rotation"]
        own = box is None
        if own and im_id in self.lost:
            box = None
        elif own:
            box = np.array([30.0, 20.0, 90.0, 70.0])
        n = len(kp)
        if box is None:  # as the runtime says it: no box, empty keypoint arrays
            kp, n = np.zeros((0, 2)), 0
        return PoseResult(
            R=None, t=None, keypoints=kp, confidences=np.ones(n), status="ok" if box is not None else "no_object",
            timings={"localize": 2.0 if own else 0.0, "crop": 0.5, "network": 3.0, "voting": 0.0},
            covariances=np.broadcast_to(np.eye(2), (n, 2, 2)).copy(), valid=np.ones(n, bool), mask_pixels=100,
            box=box, box_source="localizer" if own else "given",
        )  # fmt: skip


def test_a_zoom_export_runs_its_own_two_passes(reader):
    fake = FakeZoomRuntime(reader, lost={3})
    method = OnnxPoseModel.from_estimator(fake)
    assert method.input_kind == INPUT_FRAME and method.zoom == ZOOM
    objs = _objects(reader)
    res = evaluate_models({"onnx_zoom": method}, reader, objects=objs, pnp="epnp", progress=False, track=True)
    assert res.info["crop"] == "localizer"
    for r in res.records:
        if r.im_id == 3:
            assert r.status == "no_object" and r.box is None
        else:
            assert r.success and r.proj2d_err_px < 1e-3 and r.crop == "localizer"
            np.testing.assert_array_equal(r.box, [30.0, 20.0, 90.0, 70.0])
            assert r.time_localize_s == pytest.approx(2e-3) and r.time_network_s == pytest.approx(3e-3)
    fbf_calls = fake.calls[0::2]  # frame by frame, then the frame tracked (batch_size 1)
    assert all(box is None for _, box in fbf_calls)  # it localised itself
    tracked = {im: box for im, box in fake.calls[1::2]}
    assert tracked[0] is None  # the first frame: it localises itself
    assert all(tracked[im] is not None for im in range(1, N_POS))  # then the previous estimate's box
    prev = {r.im_id: r for r in res.tracking.records}
    for r in (r for r in res.tracking.records if r.im_id > 0):
        assert r.crop == "track" and r.success
        np.testing.assert_allclose(tracked[r.im_id], r.box)
        np.testing.assert_array_equal(fake.rotations[r.im_id], prev[r.im_id - 1].R)  # and its pose
    assert 0 not in fake.rotations
    # crop=gt hands it the ground-truth box
    fake.calls.clear()
    gt = evaluate_models({"onnx_zoom": method}, reader, objects=objs, pnp="epnp", progress=False, crop="gt")
    for (_, box), r in zip(fake.calls, gt.records, strict=True):
        np.testing.assert_array_equal(box, box_from_mask(reader.get_sample(r.index).mask))
        assert r.success and r.crop == "gt" and r.box_iou == 1.0


def test_whole_frame_and_zoom_methods_do_not_mix(reader):
    whole = FakeZoomRuntime(reader)
    whole.info = SimpleNamespace(keypoints_3d=whole.info.keypoints_3d, variant="hvnet", zoom=None)
    with pytest.raises(ValueError, match="whole-frame exports in a zoom-in run"):
        evaluate_models(
            {"w": OnnxPoseModel.from_estimator(whole), "n": ScriptedNet([])}, reader, objects=_objects(reader),
            zoom=ZOOM, crop="gt",
        )  # fmt: skip
    with pytest.raises(ValueError, match="zoom-in exports but"):
        evaluate_models(
            {"z": OnnxPoseModel.from_estimator(FakeZoomRuntime(reader)), "n": ScriptedNet([])}, reader,
            objects=_objects(reader),
        )  # fmt: skip


# ----------------------------------------------------------------------------- hvnet eval, end to end


def _tiny_zoom_checkpoint(reader, path, zoom=ZOOM):
    kp3d = reader.keypoints_3d(1)
    torch.manual_seed(0)
    model = HVNet(
        num_keypoints=len(kp3d), keypoints_3d=kp3d, stage1={"decoder_channels": [8, 8, 8, 8], "fc_dim": 16},
        confidence={"channels": [4, 4, 4, 4]}, localizer=Localizer(LOC_SIZE, (4, 8, 8)),
    )  # fmt: skip
    with torch.no_grad():  # a hand-set pass 1: "object" everywhere (logit 4)
        for mod in model.localizer.modules():
            if isinstance(mod, torch.nn.Conv2d):
                mod.weight.zero_()
        model.localizer.head.bias.fill_(4.0)
    obj = _objects(reader)[1]
    return save_checkpoint(path, model, obj=obj, input_size=(S, S), zoom=zoom)


@pytest.mark.slow
def test_hvnet_eval_on_a_tiny_zoom_checkpoint(sequence_root, reader, tmp_path):
    """`hvnet eval ckpt=ZOOM.pt track=true`: the checkpoint's own localiser → crops → both methods, both passes."""
    ckpt = _tiny_zoom_checkpoint(reader, tmp_path / "zoom.pt")
    out = tmp_path / "run"
    with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
        cfg = compose(
            config_name="eval",
            overrides=[
                f"ckpt={ckpt}", f"data.root={sequence_root}", f"out_dir={out}", "progress=false", "data.max_images=3",
                "num_overlays=0", "pnp=[epnp]", "track=true", "oracle=true",
            ],
        )  # fmt: skip
    res = run_eval(cfg)
    m = res["metrics"]
    assert list(m) == ["hvnet", "pvnet", "oracle"]
    for name in ("hvnet", "pvnet"):
        assert m[name]["crop"] == "localizer" and m[name]["num_instances"] == 3
        assert m[name]["tracking"]["num_instances"] == 3 and "sequence" in m[name]["tracking"]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["crop"] == "localizer" and info["zoom"] == ZOOM and info["track"] is True
    # the hand-set localiser calls everything object: the whole frame's box
    assert info["localizer"]["num_localized"] == 3 and info["localizer"]["input_size"] == list(LOC_SIZE)
    fbf = [r for r in res["result"].records if r.method != ORACLE]
    assert all(r.crop == "localizer" and r.box.tolist() == [0, 0, 127, 95] for r in fbf)
    md = (out / "metrics.md").read_text()
    assert "## All objects — crop=localizer" in md and "## Tracking" in md
    for rel in (
        "per_image_tracking.csv",
        "plots/fig16_position_error_tracking.png",
        "plots/fig17_angle_error_tracking.png",
    ):
        assert (out / rel).is_file(), rel
    with open(out / "per_image_tracking.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 3 and tuple(rows[0]) == PER_IMAGE_COLUMNS + ZOOM_COLUMNS


# ----------------------------------------------------------------------------- roll normalisation

ROLL_AXIS = (1.0, 0.0, 0.0)  # the ring's latch tab (model +x)


class RollCoordinateNet(CoordinateNet):
    """A pass 2 that is exact only near the canonical roll (the second pass of roll normalisation): it fits
    the full crop → frame affine from the coordinate image, and when the crop's roll leaves the ring's +x axis
    more than 30° from straight up it returns the ground-truth keypoints turned by 20° about their mean (a roll
    error, as a network that cannot read the roll); ``gain`` set: every crop's keypoints are turned by ``gain`` ×
    its residual roll instead (a network that reads the roll the better the closer the crop is to upright);
    ``thetas``: the residual roll (°) of every crop it saw."""

    def __init__(self, keypoints_by_position, frame_size, rotations, fail_turned=False, gain=None):
        super().__init__(keypoints_by_position, frame_size)
        self.rotations, self.thetas, self.fail_turned, self.gain = rotations, [], fail_turned, gain

    def _one(self, crop: np.ndarray):
        from hvnet.geometry.zoom import affine_points, derotation_deg, invert_affine

        pos, v, u = self.position_pixels(crop)
        c = crop.astype(np.float64)
        design = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64)
        frame_xy = np.stack([c[v, u, 0] * (self.W - 1) / 255.0, c[v, u, 1] * (self.H - 1) / 255.0], axis=1)
        M = np.linalg.lstsq(design, frame_xy, rcond=None)[0].T  # crop → frame (2, 3)
        A = invert_affine(M)
        theta = math.degrees(math.atan2(A[1, 0], A[0, 0]))  # the crop's camera roll (fx ≈ fy)
        residual = (theta - derotation_deg(self.rotations[pos], ROLL_AXIS) + 180.0) % 360.0 - 180.0
        self.thetas.append(residual)
        kp = self.kp[pos]
        if abs(residual) > 30.0 or self.gain is not None:
            m = kp.mean(axis=0)
            a = math.radians(20.0 if self.gain is None else self.gain * residual)
            kp = (kp - m) @ np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]]) + m
        return affine_points(A, kp), not (self.fail_turned and abs(residual) <= 30.0)


def _roll_truth(reader):
    """The sequence's ground-truth keypoints and rotations by image id, and its frame size."""
    kp3d = reader.keypoints_3d(1)
    gt_kp, rotations = {}, {}
    for i in range(N_POS):
        s = reader.get_sample(i)
        gt_kp[s.meta["im_id"]] = project(kp3d, s.K, s.R_m2c, s.t_m2c)
        rotations[s.meta["im_id"]] = s.R_m2c
        assert abs(s.K[0, 0] / s.K[1, 1] - 1.0) < 0.01  # fx ≈ fy: the crop map's angle is the roll
    return gt_kp, rotations, reader.get_sample(0).mask.shape


def test_roll_normalisation_runs_a_second_pass_on_the_turned_crop(reader):
    """zoom.roll_axis: each method's first-pass pose turns its second crop so that the axis points up, and each
    turned pass's pose the next until the turn settles; the last pass's keypoints, mapped back through the rolled
    crop's map, are the records (exact here); a tracked frame is turned by the previous estimate and settles in
    one pass.  roll_passes=1: one turned pass.  Without roll_axis the same net stays 20° off."""
    src = _CoordinateFrames(reader)
    gt_kp, rotations, size = _roll_truth(reader)
    rect = (2, 17, 4, 21)
    kw = dict(objects=_objects(reader), pnp=("weighted", "epnp"), progress=False, localizer=RectLocalizer(rect),
              num_examples=0, batch_size=1)  # fmt: skip
    net = RollCoordinateNet(gt_kp, size, rotations)
    res = evaluate_models({"net": net}, src, zoom=dict(ZOOM, roll_axis=list(ROLL_AXIS)), track=True, **kw)
    assert res.info["zoom"]["roll_axis"] == list(ROLL_AXIS)
    for r in res.records:
        assert r.success and r.crop == "localizer" and r.kp_err_px < 0.5 and r.rot_err_deg < 1.0
        assert r.time_network_s > 0
    for r in res.tracking.records:
        assert r.success and r.kp_err_px < 0.5
    # per frame: the plain crop (far from the canonical roll), the one turned by its pose (off by that pose's 20°
    # roll error), the one turned by that exact pose (settled: no fourth pass); then the tracking pass: frame 0
    # localises (three passes again), every later frame is turned by the previous exact pose (settled at once)
    th = [abs(x) for x in net.thetas]
    frame = [(lambda x: x > 30.0), (lambda x: 15.0 < x < 25.0), (lambda x: x < 0.5)]
    want = frame + frame + (frame + [lambda x: x < 0.5]) * (N_POS - 1)
    assert len(th) == len(want) and all(f(x) for f, x in zip(want, th, strict=True)), th
    # one turned pass at most: the plain crop and the first turned one, the records then 20°-crop keypoints
    one = RollCoordinateNet(gt_kp, size, rotations)
    res_one = evaluate_models({"net": one}, src, zoom=dict(ZOOM, roll_axis=list(ROLL_AXIS), roll_passes=1), **kw)
    assert res_one.info["zoom"]["roll_passes"] == 1
    assert [abs(x) > 30.0 for x in one.thetas] == [True, False] * N_POS
    for r in res_one.records:  # within the net's exact range (±30°), so exact too
        assert r.success and r.kp_err_px < 0.5
    # the same net without roll normalisation: one pass on the plain crop, the 20° roll error stays
    plain = RollCoordinateNet(gt_kp, size, rotations)
    res0 = evaluate_models({"net": plain}, src, zoom=ZOOM, **kw)
    assert len(plain.thetas) == N_POS
    assert all(r.kp_err_px > 3.0 for r in res0.records)
    # a turned crop that gives no pose (every keypoint invalid) keeps the first pass's records
    failing = RollCoordinateNet(gt_kp, size, rotations, fail_turned=True)
    res1 = evaluate_models({"net": failing}, src, zoom=dict(ZOOM, roll_axis=list(ROLL_AXIS)), **kw)
    assert len(failing.thetas) == 2 * N_POS
    for a, b in zip(res0.records, res1.records, strict=True):
        assert b.success and b.kp_err_px == pytest.approx(a.kp_err_px) and b.kp_valid == a.kp_valid


def test_turned_passes_shrink_a_roll_error_until_it_settles(reader):
    """A pass 2 whose roll error is half its crop's residual roll (gain 0.5): each turned pass halves the residual
    of the next crop, so more turned passes give a smaller error; the loop stops at roll_passes, or once the
    turn settles within ROLL_SETTLED_DEG."""
    from hvnet.geometry.zoom import ROLL_SETTLED_DEG

    src = _CoordinateFrames(reader)
    gt_kp, rotations, size = _roll_truth(reader)
    kw = dict(objects=_objects(reader), pnp=("epnp",), progress=False, localizer=RectLocalizer((2, 17, 4, 21)),
              num_examples=0, batch_size=1)  # fmt: skip
    errs, seqs = {}, {}
    for passes in (1, 4, 12):
        net = RollCoordinateNet(gt_kp, size, rotations, gain=0.5)
        res = evaluate_models({"net": net}, src, zoom=dict(ZOOM, roll_axis=list(ROLL_AXIS), roll_passes=passes), **kw)
        errs[passes] = np.array([r.rot_err_deg for r in res.records])
        seqs[passes] = [abs(x) for x in net.thetas]
    n4 = len(seqs[4]) // N_POS
    assert len(seqs[1]) == 2 * N_POS and len(seqs[4]) == 5 * N_POS  # 4 turned passes never settle from 120°
    frame = seqs[4][:n4]  # 120° → 60° → 30° → 15° → 7.5°: each residual about half the one before
    assert frame[0] == pytest.approx(120.0, abs=1.0)
    for a, b in zip(frame, frame[1:], strict=False):
        assert 0.35 < b / a < 0.65, frame
    assert np.all(errs[4] < 0.3 * errs[1]) and np.all(errs[4] < 6.0)
    # unbounded: the loop runs until the residual is inside the settle tolerance (its own pose asks for less)
    per = len(seqs[12]) // N_POS
    assert len(seqs[12]) == per * N_POS and 6 < per < 13
    assert seqs[12][per - 1] < 2 * ROLL_SETTLED_DEG and np.all(errs[12] < ROLL_SETTLED_DEG)


def test_hvnet_eval_of_a_roll_normalised_checkpoint_and_its_one_pass_ablation(sequence_root, reader, tmp_path):
    """`hvnet eval` takes roll normalisation from the checkpoint (eval_info's zoom says so, with roll_passes);
    roll_pass=false is the first pass alone, the same run otherwise; a bad roll_passes is refused by name."""
    zoom = dict(ZOOM, roll_axis=list(ROLL_AXIS))
    ckpt = _tiny_zoom_checkpoint(reader, tmp_path / "roll.pt", zoom)
    infos = {}
    for flag, passes in (("true", 3), ("false", 3), ("true", 0)):
        out = tmp_path / f"run_{flag}"
        with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
            cfg = compose(
                config_name="eval",
                overrides=[
                    f"ckpt={ckpt}", f"data.root={sequence_root}", f"out_dir={out}", "progress=false",
                    "data.max_images=2", "num_overlays=0", "pnp=[epnp]", f"roll_pass={flag}", f"roll_passes={passes}",
                ],
            )  # fmt: skip
        if passes < 1:
            with pytest.raises(ValueError, match="roll_passes"):
                run_eval(cfg)
            continue
        run_eval(cfg)
        infos[flag] = json.loads((out / "eval_info.json").read_text())
    assert infos["true"]["zoom"] == dict(zoom, roll_passes=3) and infos["false"]["zoom"] == ZOOM


def test_recentre_passes_reach_a_zoom_export_for_the_run_only(reader):
    """evaluate_models(recentre_passes=N): an export's estimator runs with N during the run and gets its own
    setting back after it; eval_info and each method's metrics.json entry say N; a bad N is refused by name."""
    from hvnet.eval.report import metrics_json

    fake = FakeZoomRuntime(reader)
    fake.recentre_passes = 0
    seen = []
    own = fake.estimate

    def estimate(*args, **kw):
        seen.append(fake.recentre_passes)
        return own(*args, **kw)

    fake.estimate = estimate
    method = OnnxPoseModel.from_estimator(fake)
    kw = {"objects": _objects(reader), "pnp": "epnp", "progress": False}
    res = evaluate_models({"onnx_zoom": method}, reader, recentre_passes=2, **kw)
    assert seen and set(seen) == {2} and fake.recentre_passes == 0
    assert res.info["recentre_passes"] == 2 and metrics_json(res)["onnx_zoom"]["recentre_passes"] == 2
    seen.clear()
    res = evaluate_models({"onnx_zoom": method}, reader, **kw)
    assert set(seen) == {0} and res.info["recentre_passes"] == 0
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="recentre_passes"):
            evaluate_models({"onnx_zoom": method}, reader, recentre_passes=bad, **kw)


@pytest.mark.slow
def test_hvnet_eval_recentre_passes_on_a_tiny_zoom_checkpoint(sequence_root, reader, tmp_path, monkeypatch):
    """`hvnet eval ckpt=ZOOM.pt recentre_passes=1`: every method's pipeline runs with it, the run records it in
    metrics.json and eval_info.json (0 by default); a negative one is refused by name."""
    import hvnet.eval.loop as loop

    pipes, torch_pipeline = [], loop.torch_pipeline

    def spy(*args, **kw):
        pipes.append(pipe := torch_pipeline(*args, **kw))
        return pipe

    monkeypatch.setattr(loop, "torch_pipeline", spy)
    ckpt = _tiny_zoom_checkpoint(reader, tmp_path / "zoom.pt")
    runs = {}
    for extra in ([], ["recentre_passes=1"], ["recentre_passes=-1"]):
        out = tmp_path / f"run{len(runs)}"
        with initialize_config_module(config_module="hvnet.configs", version_base="1.3"):
            cfg = compose(
                config_name="eval",
                overrides=[
                    f"ckpt={ckpt}", f"data.root={sequence_root}", f"out_dir={out}", "progress=false",
                    "data.max_images=2", "num_overlays=0", "pnp=[epnp]", *extra,
                ],
            )  # fmt: skip
        if extra == ["recentre_passes=-1"]:
            with pytest.raises(ValueError, match="recentre_passes"):
                run_eval(cfg)
            continue
        pipes.clear()
        run_eval(cfg)
        metrics = json.loads((out / "metrics.json").read_text())
        info = json.loads((out / "eval_info.json").read_text())
        runs[tuple(extra)] = (metrics, info, list(pipes))
    for extra, want in (((), 0), (("recentre_passes=1",), 1)):
        metrics, info, pipes = runs[extra]
        assert info["recentre_passes"] == want and pipes and {p.recentre_passes for p in pipes} == {want}
        for name in ("hvnet", "pvnet"):
            assert metrics[name]["recentre_passes"] == want and metrics[name]["num_instances"] == 2


class ScriptedMaskNet(ScriptedNet):
    """:class:`ScriptedNet` that also returns a mask: the object's rendered silhouette in each crop (given, one
    (S, S) array per image in call order), as probabilities."""

    def __init__(self, keypoints, masks):
        super().__init__(keypoints)
        self.masks = [np.asarray(m, np.float32) for m in masks]

    def forward(self, image, vote=True):
        out = super().forward(image, vote)
        out["mask"] = torch.from_numpy(np.stack([self.masks.pop(0) for _ in range(image.shape[0])]))[:, None]
        return out


def test_weighted_mask_fits_each_crops_mask_and_the_oracle_keeps_its_weighted_pose(reader):
    """crop=gt, keypoints exact in the crop and the ring's visible mask warped into it: the mask-fitted pose stays
    at the truth (keypoints and mask agree on it) within the crop's pixels, and the oracle — no network, no
    mask — keeps its weighted pose under weighted_mask."""
    boxes = [box_from_mask(reader.get_sample(i).mask) for i in range(len(reader))]
    masks = []
    for i, box in enumerate(boxes):
        A = zoom_affine(box, S, PAD)
        masks.append(cv2.warpAffine(reader.get_sample(i).mask.astype(np.float32), A, (S, S), flags=cv2.INTER_LINEAR))
    net = ScriptedMaskNet(_crop_keypoints(reader, lambda s: box_from_mask(s.mask)), masks)
    res = evaluate_models(
        {"net": net, ORACLE: ORACLE}, reader, objects=_objects(reader), pnp=("weighted_mask", "weighted"),
        progress=False, zoom=ZOOM, crop="gt",
    )  # fmt: skip
    recs = {(r.method, r.im_id, r.pnp): r for r in res.records}
    for (method, im_id, pnp), r in recs.items():
        assert r.success, r.message
        if method == "net" and pnp == "weighted_mask":
            # a ring about 21 px wide in the 32 px crop: its 1-px flange rasterised leaves a few mm
            assert r.add_s_err_mm < 0.05 * reader.models_info[1]["diameter"] and r.rot_err_deg < 5.0
        if method == ORACLE and pnp == "weighted_mask":
            w = recs[(ORACLE, im_id, "weighted")]
            np.testing.assert_array_equal(r.R, w.R)
            np.testing.assert_array_equal(r.t, w.t)
