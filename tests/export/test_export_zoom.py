"""hvnet export of a zoom-in checkpoint: one file, two independent branches (the keypoint graph on
crops, the localiser on frames), parity with PyTorch on real crops and frames, the metadata the
runtime needs, int8 calibrated on both, and the runtime on it equal to the torch pipeline.  A
checkpoint without zoom exports as a whole-frame model, as before.  The independent truth is the
PyTorch model's own forward on fresh renders the export never saw."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import onnx
import pytest
import torch
from tiny_export_model import K_TINY, LOC_SIZE, SIZE, ZOOM, ring_object, tiny_hvnet, tiny_zoom_hvnet

from hvnet.checkpoint import build_model, load_checkpoint, save_checkpoint
from hvnet.data.samples.dataset import normalize_image
from hvnet.export import HVNET_OUTPUTS, GraphOptions, ModelDescription, ParityOptions, export_onnx, parity_check
from hvnet.export.images import load_planned_frames, plan_images
from hvnet.geometry.zoom import invert_affine, zoom_affine
from hvnet.pose import keypoints_to_pose
from hvnet.pose.localize import localize_frame
from hvnet.runtime import PoseEstimator, crop_frame, localizer_input, read_metadata

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fresh():
    """Fresh renders of the ring (96×128, seeds the export did not use) with the ring's box in each."""
    got = load_planned_frames(plan_images(ring_object()), 4, size=SIZE, seed=21)
    assert len(got.images) == 4 and all(b is not None for b in got.boxes)
    return got


def test_one_file_two_inputs_with_a_dynamic_batch_and_the_zoom_metadata(zoom_export):
    fp32 = zoom_export.fp32_path
    m = onnx.load(str(fp32))
    assert [i.name for i in m.graph.input] == ["image", "frame"]
    # a symbolic batch on both inputs (a pass feeds the unused one an empty batch), the sizes fixed
    # to the only ones the runtime feeds: the S×S crop and the localiser's input
    for i, size in zip(m.graph.input, [(ZOOM["size"],) * 2, LOC_SIZE], strict=True):
        dims = [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]
        assert isinstance(dims[0], str) and dims[0] and dims[1:] == [3, *size], dims
        assert i.type.tensor_type.elem_type == onnx.TensorProto.UINT8
    assert [o.name for o in m.graph.output] == [*HVNET_OUTPUTS, "loc_logits"]
    info = read_metadata(fp32)
    assert info.is_zoom and info.raw["hvnet_format_version"] == "2"
    assert (info.zoom.size, info.zoom.padding) == (ZOOM["size"], ZOOM["padding"])
    assert info.input_size == (64, 64) and info.camera_size == SIZE
    np.testing.assert_array_equal(info.camera_K, K_TINY)
    loc = info.localizer
    assert loc.input_size == LOC_SIZE and (loc.threshold, loc.min_pixels) == (0.5, 4)
    assert (loc.input, loc.output) == ("frame", "loc_logits") and info.raw["localizer"]["channels"] == [8, 8, 16]
    # the tracking box's model points: samples of the ring's mesh, inside its 3D box
    assert info.raw["track_points_source"] == "mesh" and info.track_points_3d.shape == (256, 3)
    pts, (lo, hi) = info.track_points_3d, info.bbox_3d
    assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)
    # the parity report covers both branches: the crops' fields and the localiser's probability
    par = info.raw["parity"]
    assert par["passed"] and par["size"] == [64, 64] and par["frame_size"] == list(LOC_SIZE)
    assert set(par["max_abs"]) == {"mask", "vectors", "heatmaps", "loc_prob"} and max(par["max_abs"].values()) <= 1e-4
    assert "synthetic images of docking_ring (96x128" in par["images_from"]


def test_parity_of_both_branches_on_fresh_crops_and_frames(zoom_export, zoom_ckpt, fresh):
    model = build_model(load_checkpoint(zoom_ckpt))
    crops = [crop_frame(f, b, ZOOM["size"], ZOOM["padding"])[0] for f, b in zip(fresh.images, fresh.boxes, strict=True)]
    small = [localizer_input(f, LOC_SIZE) for f in fresh.images]
    for n in (1, 4):
        rep = parity_check(
            zoom_export.fp32_path,
            model,
            crops[:n],
            normalize=zoom_export.metadata["normalize"],
            variant="hvnet",
            frames=small[:n],
        )
        assert rep["passed"] and rep["max_abs"]["loc_prob"] <= 1e-4 and max(rep["max_abs"].values()) <= 1e-4
        assert rep["near_ties"] <= 0.05 * rep["keypoints_checked"]


def test_runtime_on_the_zoom_file_is_the_torch_pipeline(zoom_export, zoom_ckpt, fresh):
    """Pass 1: the runtime's box = localize_frame of the torch localiser's probability; pass 2 on the
    ground-truth box: the runtime's frame keypoints = torch's crop keypoints through A⁻¹, and the
    pose = keypoints_to_pose with the frame's K on those."""
    model = build_model(load_checkpoint(zoom_ckpt))
    est = PoseEstimator(zoom_export.fp32_path, threads=1, min_mask_pixels=0, pnp="epnp")
    # the input a pass does not use gets an empty batch of its fixed size: it costs no network pass
    assert est.dummy_shapes == {"image": (0, 3, ZOOM["size"], ZOOM["size"]), "frame": (0, 3, *LOC_SIZE)}
    K = fresh.camera_K
    found = compared = 0
    for frame, box in zip(fresh.images, fresh.boxes, strict=True):
        with torch.inference_mode():
            logits = model.localizer(normalize_image(localizer_input(frame, LOC_SIZE))[None])["loc_logits"]
        ref_loc = localize_frame(torch.sigmoid(logits)[0, 0].numpy(), frame.shape[:2])
        got_loc = est.localize(frame)
        assert (ref_loc is None) == (got_loc is None)
        if ref_loc is not None:
            found += 1
            np.testing.assert_allclose(got_loc.box, ref_loc.box, atol=1e-9)
        # pass 2 on the given box
        A = zoom_affine(box, ZOOM["size"], ZOOM["padding"])
        crop = crop_frame(frame, box, ZOOM["size"], ZOOM["padding"])[0]
        with torch.inference_mode():
            out = model(normalize_image(crop)[None])
        kp_crop = out["keypoints"][0].double().numpy()
        valid = out["valid"][0].numpy()
        Ai = invert_affine(A)
        kp_frame = kp_crop @ Ai[:, :2].T + Ai[:, 2]
        r = est.estimate(frame, K, box=box)
        assert r.box_source == "given" and r.extra["crop_scale"] == pytest.approx(A[0, 0])
        np.testing.assert_array_equal(r.valid, valid)
        if not np.all(np.linalg.norm(r.keypoints - kp_frame, axis=1)[valid] <= 0.05 / A[0, 0]):
            continue  # an arg-max near tie (tests/export/test_export_onnx.py)
        ref = keypoints_to_pose(kp_frame, model.keypoints_3d.double().numpy(), K, valid=valid, spec="epnp")
        assert r.status == ref.status
        if ref.success:
            np.testing.assert_allclose(r.R, ref.R, atol=1e-4)
            np.testing.assert_allclose(r.t, ref.t, rtol=1e-4, atol=1e-3)
        compared += 1
    assert found >= 1 and compared >= 2


def test_int8_zoom_file_calibrated_on_crops_and_frames_loads_and_runs(zoom_export, fresh):
    assert zoom_export.precision == "int8" and zoom_export.path.name == "zoom.onnx"
    info = read_metadata(zoom_export.path)
    assert info.precision == "int8" and info.is_zoom
    q = info.raw["export"]["int8"]
    assert q["calibration_images"] == 4 and q["calibration_size"] == [64, 64]
    assert q["calibration_frame_size"] == list(LOC_SIZE)
    fp32 = onnx.load(str(zoom_export.fp32_path))
    heads = {n.name: n.input[1] for n in fp32.graph.node if n.op_type == "Conv" and n.input[1].endswith("head.weight")}
    assert sorted(heads[name] for name in q["excluded"]) == [  # the three heads stay fp32
        "confidence.head.weight",
        "localizer.head.weight",
        "stage1.head.weight",
    ]
    dev = zoom_export.int8
    assert dev["mask_agreement"] >= 0.99 and dev["loc_agreement"] >= 0.95 and dev["loc_prob_mean_abs"] <= 0.02
    m = onnx.load(str(zoom_export.path))
    assert {"QuantizeLinear", "DequantizeLinear"} <= {n.op_type for n in m.graph.node}
    est = PoseEstimator(zoom_export.path, threads=1)
    for frame, box in zip(fresh.images[:2], fresh.boxes[:2], strict=True):
        r = est.estimate(frame, box=box)
        assert r.keypoints.shape == (9, 2) and r.box_source == "given"
        est.localize(frame)
        t = est.track(frame)
        assert t.status in ("ok", "no_object", "too_few_keypoints", "pnp_failed")


def test_zoom_export_refusals(zoom_ckpt, tmp_path):
    with pytest.raises(ValueError, match="dynamic: a zoom-in export must have a dynamic batch"):
        export_onnx(zoom_ckpt, tmp_path / "x.onnx", graph=GraphOptions(dynamic=False), progress=False)
    frames = [np.zeros((*SIZE, 3), np.uint8)]
    with pytest.raises(ValueError, match="boxes: a zoom-in export's given frames need"):
        export_onnx(zoom_ckpt, tmp_path / "x.onnx", images=frames, progress=False)
    with pytest.raises(ValueError, match="boxes: expected one box per frame"):
        export_onnx(zoom_ckpt, tmp_path / "x.onnx", images=frames, boxes=[[0, 0, 9, 9]] * 2, progress=False)
    # zoom set but no localiser: nothing could find the box
    p = save_checkpoint(tmp_path / "noloc.pt", tiny_hvnet(), obj=ring_object(), input_size=(64, 64), zoom=ZOOM)
    with pytest.raises(ValueError, match="no localizer"):
        export_onnx(p, tmp_path / "x.onnx", progress=False)
    with pytest.raises(ValueError, match=r"input_size must be \(64, 64\)"):
        ModelDescription(obj=ring_object(), input_size=SIZE, zoom=ZOOM)
    assert not list(tmp_path.glob("*.onnx"))


def test_a_checkpoint_without_zoom_exports_as_a_whole_frame_model(tmp_path):
    """A localiser in a whole-frame checkpoint (model.localizer.enabled is the config default) is left
    out: one input, the whole-frame outputs, format version 1, no zoom entries."""
    p = save_checkpoint(tmp_path / "w.pt", tiny_zoom_hvnet(), obj=ring_object(), input_size=SIZE, camera_K=K_TINY)
    res = export_onnx(
        p, tmp_path / "w.onnx", graph=GraphOptions(dynamic=False), parity=ParityOptions(num_images=1), progress=False
    )
    m = onnx.load(str(res.path))
    assert [i.name for i in m.graph.input] == ["image"] and [o.name for o in m.graph.output] == list(HVNET_OUTPUTS)
    assert not any("localizer" in t.name for t in m.graph.initializer)
    info = read_metadata(res.path)
    assert not info.is_zoom and info.raw["hvnet_format_version"] == "1"
    assert not {"zoom", "localizer", "track_points_3d"} & set(info.raw)
    assert set(res.parity["max_abs"]) == {"mask", "vectors", "heatmaps"}
    # the zoom graph module with the PVNet variant: stage 1's fields + the localiser's logits
    from hvnet.export import InferenceGraph
    from hvnet.export.graph import ZoomInferenceGraph
    from hvnet.models import PVNet

    pv = PVNet.from_stage1(tiny_zoom_hvnet())
    crop = torch.randint(0, 256, (1, 3, 64, 64), dtype=torch.uint8)
    frame = torch.randint(0, 256, (1, 3, *LOC_SIZE), dtype=torch.uint8)
    g = ZoomInferenceGraph(pv, "pvnet").eval()
    with torch.inference_mode():
        out = g(crop, frame)
        plain = InferenceGraph(pv, "pvnet").eval()(crop)
    assert g.output_names == ("mask", "vectors", "loc_logits") and out[2].shape == (1, 1, *LOC_SIZE)
    torch.testing.assert_close(out[0], plain[0], atol=0, rtol=0)


_NO_TORCH = textwrap.dedent("""
    import importlib.abc, json, sys
    BLOCKED = {"torch", "torchvision", "hydra", "omegaconf", "tensorboard", "scipy", "onnx", "onnxscript"}

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked: the onboard runtime must not need it")
            return None

    sys.meta_path.insert(0, Block())
    import cv2
    from hvnet.runtime import PoseEstimator
    est = PoseEstimator(sys.argv[1], threads=1)
    img = cv2.cvtColor(cv2.imread(sys.argv[2]), cv2.COLOR_BGR2RGB)
    box = json.loads(sys.argv[3])
    out = {"given": est.estimate(img, box=box).to_dict(), "plain": est.estimate(img).to_dict()}
    out["tracked"] = [est.track(img).box_source for _ in range(2)]
    out["loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print("RESULT" + json.dumps(out))
""")


def test_the_zoom_onboard_path_runs_with_torch_unimportable(zoom_export, fresh, tmp_path):
    img_path = tmp_path / "frame.png"
    img, box = fresh.images[0], fresh.boxes[0]
    cv2.imwrite(str(img_path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    proc = subprocess.run(
        [sys.executable, "-c", _NO_TORCH, str(zoom_export.fp32_path), str(img_path), json.dumps(box.tolist())],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT"))[len("RESULT") :])
    assert out["loaded"] == []
    here = PoseEstimator(zoom_export.fp32_path, threads=1)
    given = here.estimate(img, box=box)
    np.testing.assert_allclose(out["given"]["keypoints"], given.keypoints, atol=1e-9)
    assert out["plain"]["status"] == here.estimate(img).status
    assert out["tracked"][0] == "localizer"


def test_a_roll_normalised_checkpoint_exports_and_runs_both_passes(zoom_export, zoom_ckpt, fresh, tmp_path):
    """zoom.roll_axis travels checkpoint → export description → file metadata, and the runtime's second pass
    is torch on the crop turned by the first pass's pose (derotation_deg), its keypoints back in the frame
    through that crop's map.  (The file is the zoom export's graph with roll_axis in its metadata: the
    graph does not depend on it.)"""
    from hvnet.geometry.zoom import derotation_deg

    roll = dict(ZOOM, roll_axis=[1.0, 0.0, 0.0])
    path = save_checkpoint(
        tmp_path / "roll.pt", build_model(load_checkpoint(zoom_ckpt)), obj=ring_object(),
        input_size=(ZOOM["size"], ZOOM["size"]), camera_K=K_TINY, camera_size=SIZE, zoom=roll,
    )  # fmt: skip
    assert load_checkpoint(path)["zoom"] == roll
    assert ModelDescription(obj=ring_object(), input_size=(64, 64), zoom=roll).zoom == roll
    with pytest.raises(ValueError, match="zoom.roll_axis"):
        ModelDescription(obj=ring_object(), input_size=(64, 64), zoom=dict(ZOOM, roll_axis=[0, 0, 0]))
    m = onnx.load(str(zoom_export.fp32_path))
    for p in m.metadata_props:
        if p.key == "zoom":
            p.value = json.dumps(roll)
    onnx.save(m, str(tmp_path / "roll.onnx"))
    info = read_metadata(tmp_path / "roll.onnx")
    assert info.zoom.roll_axis == (1.0, 0.0, 0.0)
    model = build_model(load_checkpoint(path))
    est = PoseEstimator(tmp_path / "roll.onnx", threads=1, min_mask_pixels=0, pnp="epnp", roll_passes=1)
    K = fresh.camera_K
    turned = 0
    for frame, box in zip(fresh.images, fresh.boxes, strict=True):
        first = est._pass2(est.check_image(frame), K, np.asarray(box, float), 0.0)
        r = est.estimate(frame, K, box=box)
        if not first["est"].success:
            assert r.extra["roll_deg"] == 0.0
            continue
        theta = derotation_deg(first["est"].R, [1.0, 0.0, 0.0])
        second = est._pass2(est.check_image(frame), K, np.asarray(box, float), theta)
        if not second["est"].success:  # random weights: the turned crop may give no pose; the first pass's stands
            assert r.extra["roll_deg"] == 0.0
            np.testing.assert_allclose(r.keypoints, first["kp"])
            continue
        assert r.extra["roll_deg"] == pytest.approx(theta, abs=1e-9)
        crop, A = crop_frame(frame, box, ZOOM["size"], ZOOM["padding"], K, theta)
        with torch.inference_mode():
            out = model(normalize_image(crop)[None])
        Ai = invert_affine(A)
        kp_frame = out["keypoints"][0].double().numpy() @ Ai[:, :2].T + Ai[:, 2]
        valid = out["valid"][0].numpy()
        np.testing.assert_array_equal(r.valid, valid)
        close = np.linalg.norm(r.keypoints - kp_frame, axis=1)[valid] <= 0.05 / np.hypot(*A[0, :2])
        assert close.mean() >= 0.8  # arg-max near ties aside (tests/export/test_export_onnx.py)
        turned += 1
    assert turned >= 1


# ----------------------------------------------------------------------------- one pipeline, two backends


def _roll_file(zoom_export, path):
    """The fp32 zoom-in file with roll normalisation switched on in its metadata (the graph is the same)."""
    m = onnx.load(str(zoom_export.fp32_path))
    for p in m.metadata_props:
        if p.key == "zoom":
            p.value = json.dumps(dict(ZOOM, roll_axis=[1.0, 0.0, 0.0]))
    onnx.save(m, str(path))
    return path


def _ring_with_points():
    from hvnet.data.synth.objects import builtin_object

    return ring_object().with_model_points(builtin_object("docking_ring").mesh.vertices)


def _same_pose(a, b) -> bool:
    """Two records of one frame agree: the same status, and within the export's parity where both have a pose
    (rotations 0.05° apart, translations 0.05 % of the distance)."""
    from hvnet.eval.metrics import rotation_error_deg

    if a.status != b.status:
        return False
    if a.R is None:
        return True
    return rotation_error_deg(a.R, b.R) < 0.05 and np.linalg.norm(a.t - b.t) < 5e-4 * np.linalg.norm(b.t)


def _tie_backends(zoom_ckpt, path, source, pnp="epnp", roll: bool = True, doubt: bool = True):
    """`hvnet eval` of the checkpoint (torch backend) and of its file (onnxruntime) through the one pipeline, frame
    by frame and tracked: the same statuses, boxes and poses (near ties of the arg-max aside:
    tests/export/test_export_onnx.py); a tracked frame whose previous poses agreed gets the same tracked box."""
    from hvnet.eval.loop import evaluate_models
    from hvnet.eval.onnx_model import OnnxPoseModel

    model = build_model(load_checkpoint(zoom_ckpt))
    zoom = dict(ZOOM, roll_axis=[1.0, 0.0, 0.0]) if roll else ZOOM
    res = evaluate_models(
        {"torch": model, "file": OnnxPoseModel(path, threads=1, roll_passes=4, pnp=pnp)}, source,
        objects={1: _ring_with_points()}, pnp=(pnp,), progress=False, zoom=zoom, localizer=model.localizer,
        track=True, num_examples=0, **({} if doubt else {"track_min_iou": 0.0, "track_relocalize_every": 0}),
    )  # fmt: skip
    pairs = {}
    for name, recs in (("frame", res.records), ("track", res.tracking.records)):
        by = {}
        for r in recs:
            by.setdefault(r.index, {})[r.method] = r
        pairs[name] = [(by[i]["torch"], by[i]["file"]) for i in sorted(by)]
        assert len(pairs[name]) == len(source)
    fbf = pairs["frame"]
    assert sum(_same_pose(a, b) for a, b in fbf) >= 0.8 * len(fbf), [(a.status, b.status) for a, b in fbf]
    assert sum(a.success and b.success for a, b in fbf) >= 2  # poses were compared, not only failures
    for a, b in fbf:  # pass 1: the same localiser, the same box
        assert (a.box is None) == (b.box is None) and (a.box is None or np.allclose(a.box, b.box, atol=1e-3))
    compared = same = 0
    for (pa, pb), (a, b) in zip(pairs["track"], pairs["track"][1:], strict=False):
        if pa.success and pb.success and _same_pose(pa, pb):  # the same previous pose → the same tracked box
            # (or, where that pose disagrees with its box, the same re-localisation: hvnet.runtime.tracking; a
            # doubt right at the IoU threshold may go either way, as an arg-max near tie does)
            compared += 1
            same += (
                a.crop == b.crop and a.box is not None and b.box is not None and np.allclose(a.box, b.box, atol=1e-2)
            )
    assert compared >= 1 and same >= 0.8 * compared, (same, compared)
    return res


def test_eval_of_a_checkpoint_and_of_its_file_give_the_same_poses_on_the_ring(zoom_export, zoom_ckpt, tmp_path):
    """The ring's translation sequence, tracking and roll normalisation's turned passes included."""
    from hvnet.data.io.bop import BopReader
    from hvnet.data.synth.smoke import make_smoke_dataset

    root = make_smoke_dataset(tmp_path / "seq", num_images=6, width=SIZE[1], height=SIZE[0], sequence=True)
    _tie_backends(zoom_ckpt, _roll_file(zoom_export, tmp_path / "roll.onnx"), BopReader(root, split="test"))


def test_eval_of_a_checkpoint_and_of_its_file_give_the_same_poses_on_real_lmo_frames(zoom_export, zoom_ckpt, lmo_root):
    """Real LM-O frames (640×480, their own camera) through both backends: the same pipeline, the same poses
    and tracked boxes.  The tracker's doubt test is off and so are roll normalisation's turns (both on the ring
    above): a random-weight network's poses on real frames are so ill-conditioned that its doubt sits at the
    IoU threshold and a turn chosen by one pose makes the next crop chaotic."""
    from hvnet.data.io.bop import BopReader

    ids = sorted(int(p.stem) for p in (lmo_root / "test/000002/rgb").glob("*.png"))[:6]
    source = BopReader(lmo_root, split="test", obj_ids=[1], image_ids=ids)
    _tie_backends(zoom_ckpt, zoom_export.fp32_path, source, pnp="weighted", roll=False, doubt=False)


def test_the_tracking_benchmark_runs_each_mode_through_the_runtime(zoom_export, tmp_path):
    """hvnet.benchmarks.tracking on a tiny two-scene sequence: per frame localises every frame, the tracked modes
    fewer, each scene starts over; recalls are k of n with an interval that holds them."""
    from hvnet.benchmarks.tracking import MODES, bench_tracking, format_tracking_report
    from hvnet.data.synth.smoke import make_smoke_dataset

    root = make_smoke_dataset(tmp_path / "seq", num_images=4, width=SIZE[1], height=SIZE[0], sequence=True)
    make_smoke_dataset(
        root, num_images=4, width=SIZE[1], height=SIZE[0], sequence=True, overrides=["append=true", "scene_id=1"]
    )
    res = bench_tracking(zoom_export.fp32_path, root)
    assert res["frames"] == 8 and [r["mode"] for r in res["rows"]] == list(MODES)
    rows = {r["mode"]: r for r in res["rows"]}
    assert rows["per frame"]["localized_frames"] == 8
    for r in res["rows"]:
        assert r["n"] == 8 and 0 <= r["add_s_k"] <= 8 and r["ci95"][0] <= r["add_s_recall"] <= r["ci95"][1]
        assert 0.0 <= r["box_iou_mean"] <= 1.0
        # the pairing with per frame: the counts' difference is the recalls' difference
        assert r["add_s_k"] - rows["per frame"]["add_s_k"] == r["only_this"] - r["only_first"]
        assert 0.0 < r["mcnemar_p"] <= 1.0
    assert rows["per frame"]["only_this"] == rows["per frame"]["only_first"] == 0
    # a tracked stream localises at least once per scene (its first frame), never more often than per frame
    for mode in ("tracked", "tracked, no interval", "tracked, no doubt"):
        assert 2 <= rows[mode]["localized_frames"] <= 8
    assert "| per frame |" in format_tracking_report(res)


def test_the_levers_benchmark_times_every_file_and_recentre_setting(zoom_export):
    """hvnet.benchmarks.levers: one row per (file, recentre passes), the first row the reference (1.00×)."""
    from hvnet.benchmarks.levers import bench_levers, format_levers_report

    rng = np.random.default_rng(0)
    frames = [(rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8), K_TINY) for _ in range(2)]
    res = bench_levers([zoom_export.fp32_path], frames, recentre=(0, 1), rounds=2, threads=1)
    name = zoom_export.fp32_path.name
    assert [(r["file"], r["recentre_passes"], r["pnp"]) for r in res["rows"]] == [
        (name, 0, "weighted"),  # the file's own PnP (its metadata pnp)
        (name, 1, "weighted"),
    ]
    assert res["rows"][0]["relative"] == 1.0 and all(r["ms_median"] > 0 for r in res["rows"])
    table = format_levers_report(res).splitlines()
    assert table[0].startswith("| file | recentre passes | PnP |") and len(table) == 2 + 2
    res = bench_levers([zoom_export.fp32_path], frames, recentre=(0,), rounds=2, threads=1, pnp=(None, "ransac"))
    assert [r["pnp"] for r in res["rows"]] == ["weighted", "ransac"] and not any(r["spinning"] for r in res["rows"])
    res = bench_levers([zoom_export.fp32_path], frames, recentre=(0,), rounds=2, threads=1, spinning=(False, True))
    assert [r["spinning"] for r in res["rows"]] == [False, True]
    assert "| off |" in format_levers_report(res) and "| on |" in format_levers_report(res)
    with pytest.raises(ValueError, match="rounds"):
        bench_levers([zoom_export.fp32_path], frames, rounds=1)
