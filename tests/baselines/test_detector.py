"""The L–V chain's detector option (hvnet.baselines.lv.detector): a checkpoint's localiser as the
plug detector, its box grown like the mask box's, misses counted as detection failures in Table 1,
and bad detector_ckpt values refused naming them."""

import math

import cv2
import numpy as np
import pytest
import torch

from hvnet.baselines.lv import experiments, report
from hvnet.baselines.lv.config import BeaconConfig
from hvnet.baselines.lv.detector import DETECTION_IOU, LocalizerDetector, detector_training_poses, load_detector
from hvnet.baselines.lv.pipeline import detector_box, estimate_frame, grow_box
from hvnet.baselines.lv.sim import plug_rotation
from hvnet.checkpoint import save_checkpoint
from hvnet.common.config import load_config, override_value
from hvnet.data.synth.objects import shore_plug
from hvnet.geometry.zoom import box_from_mask
from hvnet.models import PVNet
from hvnet.pose import ObjectInfo
from hvnet.pose.localize import Localization, localize_frame

LOC_SIZE = (24, 32)  # (h, w): the 480 × 640 frames / 20
NORM = {"mean": [0.4, 0.5, 0.6], "std": [0.2, 0.25, 0.3]}  # not ImageNet's: the checkpoint's must be used


def _tiny_pvnet(localizer: bool = True) -> PVNet:
    torch.manual_seed(0)
    return PVNet(
        num_keypoints=9,
        keypoints_3d=shore_plug().keypoints_3d,
        stage1={"decoder_channels": [8, 8, 8, 8], "fc_dim": 8},
        localizer={"input_size": list(LOC_SIZE), "channels": [4, 4, 4]} if localizer else {"enabled": False},
    ).eval()


def _save(path, localizer: bool = True):
    plug = shore_plug()
    obj = ObjectInfo(obj_id=1, name="shore_plug", diameter_mm=192.5, symmetric=False, keypoints_3d=plug.keypoints_3d)
    zoom = {"size": 32, "padding": 0.5} if localizer else None
    return save_checkpoint(
        path, _tiny_pvnet(localizer), obj=obj, input_size=(32, 32), normalize=NORM, zoom=zoom, with_rng=False
    )


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return _save(tmp_path_factory.mktemp("lv_detector") / "loc.pt")


class BrightLocalizer(torch.nn.Module):
    """Stands in for the trained net: logit +8 where the de-normalised input's grey level is above
    0.5, −8 elsewhere; records its input."""

    def __init__(self):
        super().__init__()
        self.seen = None

    def forward(self, x):
        self.seen = x.clone()
        mean = torch.tensor(NORM["mean"]).view(1, 3, 1, 1)
        std = torch.tensor(NORM["std"]).view(1, 3, 1, 1)
        grey = (x * std + mean).mean(dim=1, keepdim=True)
        return {"loc_logits": torch.where(grey > 0.5, 8.0, -8.0)}


def _frame(rect=(200, 100, 359, 219)) -> np.ndarray:
    x0, y0, x1, y1 = rect
    rgb = np.full((480, 640, 3), 20, np.uint8)
    rgb[y0 : y1 + 1, x0 : x1 + 1] = 230
    return rgb


def test_localizer_box_is_localize_frame_of_the_preprocessed_frame(ckpt):
    det = LocalizerDetector(ckpt, threads=1)
    assert det.input_size == LOC_SIZE and not det.localizer.training
    det.localizer = BrightLocalizer()
    rgb = _frame()
    loc = det.detect(rgb)
    # Independent truth: the frame resized as the brief says, normalised with the checkpoint's mean / std.
    small = cv2.resize(rgb, (LOC_SIZE[1], LOC_SIZE[0]), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    x = (small - np.array(NORM["mean"], np.float32)) / np.array(NORM["std"], np.float32)
    np.testing.assert_allclose(det.localizer.seen[0].numpy(), x.transpose(2, 0, 1), atol=1e-6)
    prob = 1.0 / (1.0 + np.exp(-np.where(small.mean(axis=2) > 0.5, 8.0, -8.0)))
    want = localize_frame(prob, (480, 640))
    np.testing.assert_array_equal(loc.box, want.box)
    assert loc.pixels == want.pixels == 8 * 6  # the rectangle: 160 × 120 px = 8 × 6 localiser pixels
    assert abs(loc.box[0] - 200) <= 10 and abs(loc.box[3] - 219) <= 10  # the rectangle, at 20 px per cell
    assert det.detect(np.full((480, 640, 3), 20, np.uint8)) is None  # nothing bright: a miss


def test_the_trained_net_runs_in_eval_mode(ckpt):
    det = LocalizerDetector(ckpt, threads=1)
    prob = det.probability(_frame())
    assert prob.shape == LOC_SIZE and np.all((prob >= 0) & (prob <= 1))
    # Its own forward on the same tensor (eval mode: BatchNorm running stats, deterministic).
    assert np.array_equal(prob, det.probability(_frame()))


def test_growth_is_the_mask_box_growth():
    mask = np.zeros((480, 640), bool)
    mask[101:260, 203:331] = True
    inclusive = box_from_mask(mask)
    for frac, px in ((0.05, 4), (0.0, 0), (0.3, 2)):
        assert grow_box(inclusive, frac, px, mask.shape) == detector_box(mask, frac, px, mask.shape)
    # A localiser's fractional box rounds to the nearest pixel centres first.
    assert grow_box(inclusive + [0.4, -0.4, 0.3, 0.49], 0.05, 4, mask.shape) == detector_box(mask, 0.05, 4, mask.shape)
    assert grow_box(np.array([0.0, 0.0, 639.0, 479.0]), 0.1, 4, mask.shape) == (0, 0, 640, 480)  # clipped
    assert grow_box(None, 0.05, 4, mask.shape) is None
    with pytest.raises(ValueError, match="box"):
        grow_box(np.array([0.0, 1.0, np.nan, 3.0]), 0.05, 4, mask.shape)


def test_estimate_frame_with_the_localiser_box_equals_the_mask_path(plug_scene, grey_background, K):
    from hvnet.data.render import Light

    R, t = plug_rotation(20.0, -5.0), np.array([10.0, 0.0, 650.0])
    out = plug_scene.render(R, t, Light(), grey_background)
    box = grow_box(box_from_mask(out["mask"]), 0.05, 4, out["mask"].shape)
    a = estimate_frame(out["rgb"], out["depth"], out["mask"], K, corners=False)
    b = estimate_frame(out["rgb"], out["depth"], out["mask"], K, corners=False, box=box)
    assert a.box == b.box and a.line.ok and np.array_equal(a.line.start, b.line.start)
    assert a.lv["exact"].theta_deg == b.lv["exact"].theta_deg


class EveryOther:
    """A detector that misses every other frame and otherwise returns the rendered mask's box
    (it wraps the scene's render to see the mask)."""

    def __init__(self, scene):
        self.calls, self.mask, render = 0, None, scene.render

        def spy(*args, **kwargs):
            out = render(*args, **kwargs)
            self.mask = out["mask"]
            return out

        scene.render = spy

    def detect(self, rgb):
        self.calls += 1
        if self.calls % 2 == 1:
            return None
        return Localization(box_from_mask(self.mask), 1.0, int(self.mask.sum()))


def _config(ckpt, *extra):
    over = ["smoke=true", "out_dir=x", "detector=localizer", f"detector_ckpt={override_value(ckpt)}"]
    over += ["table1.frames=6", *extra]
    return BeaconConfig.from_mapping(load_config("beacon", over))


def test_a_miss_is_a_detection_failure(ckpt):
    c = _config(ckpt)
    ctx = experiments._Context(c, threads=1)
    assert isinstance(ctx.detector, LocalizerDetector)
    ctx.detector = EveryOther(ctx.scene)
    out = experiments.sequence_job(ctx, 0, 0, 0)
    n = c.table1.frames
    assert out["in_view"] == [True] * n
    assert out["detected"] == [k % 2 == 1 for k in range(n)]  # misses at frames 0, 2, 4
    assert all(math.isnan(out["box_iou"][k]) for k in range(0, n, 2))
    assert all(out["box_iou"][k] >= DETECTION_IOU for k in range(1, n, 2))
    assert not any(out["correct"][k] or out["found"][k] for k in range(0, n, 2))
    assert len(out["gt_correct"]) == n and all(out["gt_correct"])  # the mask box's chain: every frame
    s = report.summarize([out], c)["table1"]
    row = s["rows"][0]
    hits = sum(out["correct"])
    assert row["N_view"] == n and row["N_P"] == n // 2 and row["N_L"] == hits
    assert row["detection_rate"] == pytest.approx(50.0)
    assert row["eta_L"] == pytest.approx(100.0 * hits / (n // 2))  # the paper's N_L / N_P
    assert row["eta_end_to_end"] == pytest.approx(100.0 * hits / n)  # a miss counts as a failed frame
    assert row["eta_L_mask_box_same_frames"] == pytest.approx(100.0)
    md = report.markdown({"table1": s})
    assert "detected %" in md and "Detector: localizer" in md and "| 50.00 |" in md


def test_static_rows_skip_missed_frames(ckpt):
    c = _config(ckpt)
    ctx = experiments._Context(c, threads=1)

    class Never:
        def detect(self, rgb):
            return None

    ctx.detector = Never()
    out = experiments.static_job(ctx, "table2", 0, 20.0, 0.0)
    n = c.static.max_frames
    assert out["frames_tried"] == n and out["failures"] == {"detector miss": n}
    assert all(v == 0 for v in out["valid"].values())


def test_bad_detector_settings_name_them(tmp_path, ckpt):
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="detector_ckpt") as info:
        LocalizerDetector(missing)
    assert info.value.filename == str(missing)
    with pytest.raises(FileNotFoundError, match="detector_ckpt"):
        BeaconConfig.from_mapping(
            load_config("beacon", ["out_dir=x", "detector=localizer", f"detector_ckpt={override_value(missing)}"])
        )
    with pytest.raises(ValueError, match="detector_ckpt: detector=localizer needs"):
        BeaconConfig.from_mapping(load_config("beacon", ["out_dir=x", "detector=localizer"]))
    with pytest.raises(ValueError, match="detector: expected one of"):
        BeaconConfig.from_mapping(load_config("beacon", ["out_dir=x", "detector=yolo"]))
    with pytest.raises(ValueError, match="detector: expected one of"):
        load_detector("yolo")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=f"detector_ckpt: {garbage}"):
        LocalizerDetector(garbage)
    no_loc = _save(tmp_path / "no_loc.pt", localizer=False)
    with pytest.raises(ValueError, match=f"detector_ckpt: {no_loc} has no localiser"):
        LocalizerDetector(no_loc)
    assert load_detector("gt", ckpt) is None
    c = BeaconConfig.from_mapping(load_config("beacon", ["out_dir=x"]))
    assert c.detector == "gt" and c.detector_ckpt is None


def test_training_poses_cover_the_experiments():
    poses = detector_training_poses(200, seed=3)
    assert len(poses) == 200 and poses == detector_training_poses(200, seed=3)
    R = np.array([p["R_m2c"] for p in poses]).reshape(-1, 3, 3)
    t = np.array([p["t_m2c"] for p in poses])
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    assert 430 <= t[:, 2].min() and t[:, 2].max() <= 1150 and np.abs(t[:, 0]).max() <= 110
    # Table 1's depths 480 … 1100 mm and offsets ± 100 mm are inside the drawn range.
    assert t[:, 2].min() < 480 and t[:, 2].max() > 1100 and np.abs(t[:, 0]).max() > 90
    with pytest.raises(ValueError, match="n:"):
        detector_training_poses(0)
