"""examples/onnx_consumer.py, the reference consumer written from docs/ONNX.md alone, gives
hvnet.runtime.PoseEstimator's results: on real LM-O frames with the tiny zoom-in export (int8 and fp32)
and the whole-frame exports (keypoints and vector-field), on the ring with roll normalisation's turned
passes, and with hvnet unimportable.  The document is complete when a program that knows only it agrees
with the runtime.

Random-weight networks give ill-conditioned poses, so what is compared exactly is what decides them
(statuses, boxes, keypoints in frame pixels); poses are compared where both are ok, to the export's
parity (tests/export/test_export_zoom.py's _same_pose)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from tiny_export_model import K_TINY, ZOOM

from hvnet.eval.metrics import rotation_error_deg
from hvnet.runtime import PoseEstimator

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "onnx_consumer.py"


@pytest.fixture(scope="module")
def consumer(load_example):
    return load_example("onnx_consumer")


@pytest.fixture(scope="module")
def lmo_frames(lmo_root):
    """Six real LM-O frames (640×480 RGB) with their cameras."""
    scene = lmo_root / "test/000002"
    cams = json.loads((scene / "scene_camera.json").read_text())
    ids = sorted(int(p.stem) for p in (scene / "rgb").glob("*.png"))[:6]
    frames = []
    for i in ids:
        img = cv2.cvtColor(cv2.imread(str(scene / "rgb" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        frames.append((img, np.asarray(cams[str(i)]["cam_K"], np.float64).reshape(3, 3)))
    return frames


def _same_pose(mine: dict, theirs) -> bool:
    """The export's parity: rotations 0.05° apart, translations 0.05 % of the distance."""
    R, t = np.asarray(mine["R_m2c"]), np.asarray(mine["t_m2c"])
    return rotation_error_deg(R, theirs.R) < 0.05 and np.linalg.norm(t - theirs.t) < 5e-4 * np.linalg.norm(theirs.t)


def _compare(consumer, path, frames, zoom: bool):
    """The consumer and the runtime on the same frames: the same statuses, boxes and frame keypoints, and the
    same poses where both have one.  Returns how many frames had a pose."""
    model = consumer.Model(path)
    est = PoseEstimator(path, threads=1)
    posed = 0
    for img, K in frames:
        mine, ref = consumer.estimate(model, img, K), est.estimate(img, K)
        assert mine["status"] == ref.status, (mine["message"], ref.message)
        assert ("box" in mine) == zoom
        if zoom:
            assert (mine["box"] is None) == (ref.box is None)
        if zoom and ref.box is not None:
            np.testing.assert_allclose(mine["box"], ref.box, atol=1e-6)
        np.testing.assert_allclose(np.reshape(mine["keypoints"], (-1, 2)), ref.keypoints, atol=1e-3)
        if ref.status == "ok":
            posed += 1
            assert _same_pose(mine, ref), (mine, ref.R, ref.t)
        else:
            assert mine["R_m2c"] is None and mine["t_m2c"] is None
        if "roll_deg" in ref.extra:
            assert mine["roll_deg"] == pytest.approx(ref.extra["roll_deg"], abs=1e-3)
    return posed


@pytest.mark.parametrize("precision", ["int8", "fp32"])
def test_the_consumer_gives_the_runtime_results_of_a_zoom_in_file_on_real_lmo_frames(
    consumer, zoom_export, lmo_frames, precision
):
    path = zoom_export.path if precision == "int8" else zoom_export.fp32_path
    assert _compare(consumer, path, lmo_frames, zoom=True) >= 1  # poses were compared, not only failures


def test_the_consumer_gives_the_runtime_results_of_a_whole_frame_file_on_real_lmo_frames(
    consumer, hvnet_export, lmo_frames
):
    """LM-O's camera resolves five times the tiny model's: the frame is shrunk to its working resolution first."""
    assert _compare(consumer, hvnet_export.path, lmo_frames, zoom=False) >= 1


def test_the_consumer_runs_roll_normalisations_turned_passes_as_the_runtime(
    consumer, zoom_export, ring_images, tmp_path
):
    """The fp32 zoom-in file with a roll axis in its metadata (the graph is the same), on ring frames."""
    m = onnx.load(str(zoom_export.fp32_path))
    for p in m.metadata_props:
        if p.key == "zoom":
            p.value = json.dumps(dict(ZOOM, roll_axis=[1.0, 0.0, 0.0]))
    path = tmp_path / "roll.onnx"
    onnx.save(m, str(path))
    frames = [(img, K_TINY) for img in ring_images["size1"]]
    posed = _compare(consumer, path, frames, zoom=True)
    mine = consumer.estimate(consumer.Model(path), *frames[0])
    assert "roll_deg" in mine and posed >= 1


def _mask_fit_file(src, path, pnp: str) -> Path:
    """The fp32 zoom-in file (the same graph) with a mask-fitting PnP in its metadata: the ring mesh's vertices as
    its mesh tracking points (every 7th: ~100 points), a calibration for the RANSAC variant."""
    from hvnet.data.synth.objects import builtin_object

    verts = np.asarray(builtin_object("docking_ring").mesh.vertices, np.float64)[::7]
    m = onnx.load(str(src))
    entries = {
        "pnp": pnp,
        "track_points_3d": json.dumps(verts.tolist()),
        "track_points_source": "mesh",
        "keypoint_sigma_px": json.dumps([1.5 + 0.25 * k for k in range(9)]),
    }
    for p in list(m.metadata_props):
        if p.key in entries:
            m.metadata_props.remove(p)
    for k, v in entries.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(path))
    return path


def test_the_consumer_fits_the_pose_to_the_crops_mask_as_the_runtime(consumer, zoom_export, lmo_frames, tmp_path):
    """§10's one-sided mask fit (the demo's ``weighted_mask``: the ring's coplanar keypoints, from the weighted
    pose and its planar mirror), ported from the document alone, gives the runtime's statuses and poses on real
    LM-O frames, and the fit moved the pose.  The two-sided fit: tests/runtime/test_runtime_pnp_choice.py (this
    random-weight network's keypoints find no RANSAC consensus)."""
    path = _mask_fit_file(zoom_export.fp32_path, tmp_path / "mask.onnx", "weighted_mask")
    assert consumer.Model(path).pnp == "weighted_mask" and PoseEstimator(path, threads=1).pnp_spec.uses_mask
    assert _compare(consumer, path, lmo_frames, zoom=True) >= 1
    plain, fitted = consumer.Model(path), consumer.Model(path)
    plain.pnp = "weighted"
    moved = 0
    for img, K in lmo_frames:
        a, b = consumer.estimate(plain, img, K), consumer.estimate(fitted, img, K)
        if a["status"] == b["status"] == "ok":
            moved += rotation_error_deg(np.asarray(a["R_m2c"]), np.asarray(b["R_m2c"])) > 0.05
    assert moved >= 1


def test_the_consumer_refuses_a_mask_fit_it_cannot_run(consumer, zoom_export, hvnet_export, tmp_path):
    """A mask fit needs a zoom-in file with the mesh's tracking points; the one-sided one coplanar keypoints; the
    RANSAC one a calibration: each refusal names the file and what it lacks."""
    whole = _mask_fit_file(hvnet_export.path, tmp_path / "whole.onnx", "weighted_mask")  # no crop, no zoom entry
    with pytest.raises(consumer.InputError, match=r"whole\.onnx names pnp 'weighted_mask'.*zoom-in file"):
        consumer.Model(whole)
    path = _mask_fit_file(zoom_export.fp32_path, tmp_path / "m.onnx", "ransac_weighted_mask")
    m = onnx.load(str(path))
    for p in m.metadata_props:
        if p.key == "track_points_source":
            p.value = "bbox_3d"
    onnx.save(m, str(tmp_path / "box.onnx"))
    with pytest.raises(consumer.InputError, match=r"box\.onnx names pnp 'ransac_weighted_mask'.*track_points_3d"):
        consumer.Model(tmp_path / "box.onnx")
    for p in m.metadata_props:
        if p.key == "track_points_source":
            p.value = "mesh"
        if p.key == "keypoint_sigma_px":
            m.metadata_props.remove(p)
            break
    onnx.save(m, str(tmp_path / "nocal.onnx"))
    with pytest.raises(consumer.InputError, match=r"nocal\.onnx names pnp 'ransac_weighted_mask'.*keypoint_sigma_px"):
        consumer.Model(tmp_path / "nocal.onnx")
    for p in m.metadata_props:
        if p.key == "keypoints_3d":
            kp = np.asarray(json.loads(p.value), np.float64)
            kp[0, 2] += 50.0  # off the ring's plane
            p.value = json.dumps(kp.tolist())
        if p.key == "pnp":
            p.value = "weighted_mask"
    onnx.save(m, str(tmp_path / "solid.onnx"))
    with pytest.raises(consumer.InputError, match=r"solid\.onnx names pnp 'weighted_mask'.*coplanar"):
        consumer.Model(tmp_path / "solid.onnx")


def test_the_consumer_votes_on_a_vector_field_file_as_the_runtime(consumer, pvnet_export, lmo_frames, ring_images):
    """The whole-frame vector-field file on real LM-O frames (shrunk to the fixed 96×128 graph) and ring images:
    §9's seeded RANSAC gives the runtime's statuses and keypoints (the same draws, not only their distribution)."""
    assert consumer.Model(pvnet_export.path).variant == "vector_field"
    _compare(consumer, pvnet_export.path, lmo_frames, zoom=False)
    _compare(consumer, pvnet_export.path, [(img, ring_images["K1"]) for img in ring_images["size1"]], zoom=False)


def test_the_consumers_voting_follows_the_documented_draws_on_an_ideal_field(consumer):
    """Independent truth: a field pointing exactly at known keypoints gives them back, valid, with confidence 1."""
    H, W = 40, 50
    mask = np.zeros((H, W), np.float32)
    mask[10:30, 12:40] = 0.9
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    targets = np.array([[20.0, 15.0], [35.5, 25.25], [5.0, 2.0]])
    vectors = np.zeros((6, H, W), np.float32)
    for k, (tx, ty) in enumerate(targets):
        d = np.hypot(tx - cols, ty - rows) + 1e-12
        vectors[2 * k], vectors[2 * k + 1] = (tx - cols) / d, (ty - rows) / d
    out = consumer.ransac_voting(mask, vectors, {"max_pixels": 100, "uncertainty_pixels": 50})
    assert out["valid"].all()
    np.testing.assert_allclose(out["keypoints"], targets, atol=1e-3)
    np.testing.assert_allclose(out["confidence"], 1.0, atol=0.01)
    empty = consumer.ransac_voting(np.zeros((H, W), np.float32), vectors, {})
    assert not empty["valid"].any() and np.allclose(empty["covariance"][:, 0, 0], 1e8)


def test_the_consumer_refuses_bad_input_in_one_line(consumer, pvnet_export, tmp_path, capsys):
    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), np.zeros((96, 128, 3), np.uint8))
    cam = tmp_path / "K.json"
    cam.write_text('{"fx": 100}')
    assert consumer.main(["--model", str(pvnet_export.path), "--image", str(img), "--camera", str(cam)]) == 2
    err = capsys.readouterr().err
    assert "fx, fy, cx, cy" in err and len(err.strip().splitlines()) == 1
    assert consumer.main(["--model", str(pvnet_export.path), "--image", str(tmp_path / "none.png")]) == 2
    assert "none.png" in capsys.readouterr().err
    assert consumer.main(["--model", str(tmp_path / "none.onnx"), "--image", str(img)]) == 2
    err = capsys.readouterr().err
    assert "--model" in err and len(err.strip().splitlines()) == 1


_NO_HVNET = textwrap.dedent("""
    import importlib.abc, runpy, sys

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("hvnet", "torch"):
                raise ImportError(f"{name} is blocked: the reference consumer must not need it")
            return None

    sys.meta_path.insert(0, Block())
    sys.argv = [sys.argv[1], *sys.argv[2:]]
    try:
        runpy.run_path(sys.argv[0], run_name="__main__")
    finally:
        print("LOADED", sorted(m for m in sys.modules if m.split(".")[0] in ("hvnet", "torch")), file=sys.stderr)
""")


@pytest.mark.parametrize("camera", ["K", "cam_K", "fx"])
def test_the_consumer_runs_with_hvnet_unimportable(zoom_export, lmo_frames, tmp_path, camera):
    """The command line of the brief, in a process where importing hvnet (or torch) fails: one JSON line, the
    runtime's status and pose."""
    img, K = lmo_frames[0]
    img_path, cam_path = tmp_path / "frame.png", tmp_path / "K.json"
    cv2.imwrite(str(img_path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    cam = {
        "K": {"K": K.tolist()},
        "cam_K": {"cam_K": K.ravel().tolist()},
        "fx": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
    }[camera]
    cam_path.write_text(json.dumps(cam))
    args = ["--model", str(zoom_export.path), "--image", str(img_path), "--camera", str(cam_path)]
    proc = subprocess.run(
        [sys.executable, "-c", _NO_HVNET, str(EXAMPLE), *args], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "LOADED []" in proc.stderr
    (line,) = proc.stdout.splitlines()
    out = json.loads(line)
    ref = PoseEstimator(zoom_export.path, threads=1).estimate(img, K)
    assert {"R_m2c", "t_m2c", "status"} <= set(out) and out["status"] == ref.status
    if ref.status == "ok":
        assert rotation_error_deg(np.asarray(out["R_m2c"]), ref.R) < 0.05
