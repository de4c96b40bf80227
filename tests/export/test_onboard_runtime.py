"""hvnet.runtime on exported files: the pose equals the PyTorch pipeline's, every bad input has
its clear error, `hvnet infer` works, and the whole onboard path runs with torch unimportable.

(These live beside the export tests because they share its session-scoped exported files;
the model-free runtime tests are in tests/runtime.)"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest
import torch
from tiny_export_model import K_TINY, SIZE

from hvnet.checkpoint import build_model, load_checkpoint
from hvnet.pose import keypoints_to_pose
from hvnet.runtime import PoseEstimator, ransac_voting_np

pytestmark = pytest.mark.slow


def torch_pose(model, image, K, weighted: bool):
    """The PyTorch pipeline: HVNet's forward (Hough voting), its valid keypoints, hvnet.pose's policy
    with `hvnet eval`'s "weighted" variant (EPnP weighted by the voting covariances) or "epnp"."""
    from hvnet.data.samples.dataset import normalize_image

    with torch.inference_mode():
        out = model(normalize_image(image)[None])
    kp = out["keypoints"][0].double().numpy()
    cov = out["covariance"][0].double().numpy()
    valid = out["valid"][0].numpy()
    kp3d = model.keypoints_3d.double().numpy()
    res = keypoints_to_pose(kp, kp3d, K, valid=valid, covariance=cov, spec="weighted" if weighted else "epnp")
    return res, kp, cov, valid


@pytest.mark.parametrize("weighted", [False, True])
def test_hvnet_runtime_pose_equals_the_torch_pipeline(hvnet_export, tiny_ckpt, ring_images, weighted):
    """Same keypoints → same pose.  Skipped per image where the inputs of PnP legitimately differ:
    a keypoint moved by an arg-max near tie, or (weighted) a covariance whose soft window changed
    because the top-M candidate set of a flat random-weight heatmap is cut at another tie."""
    model = build_model(load_checkpoint(tiny_ckpt))
    est = PoseEstimator(hvnet_export.path, threads=1, min_mask_pixels=0, weighted=weighted)
    compared = 0
    for key, K in (("size1", ring_images["K1"]), ("size2", ring_images["K2"])):
        for img in ring_images[key]:
            ref, kp, cov, valid = torch_pose(model, img, K, weighted)
            got = est.estimate(img, K)
            np.testing.assert_array_equal(got.valid, valid)
            same_kp = np.all(np.linalg.norm(got.keypoints - kp, axis=1)[valid] <= 0.05)
            same_cov = np.allclose(got.covariances[valid], cov[valid], rtol=1e-4, atol=1e-6)
            if not same_kp or (weighted and not same_cov):
                continue
            assert got.status == ("ok" if ref.success else "pnp_failed")
            assert got.status == ref.status
            if ref.success:  # random weights: some keypoint sets put the object behind the camera
                np.testing.assert_allclose(got.R, ref.R, atol=1e-4)
                np.testing.assert_allclose(got.t, ref.t, rtol=1e-4, atol=1e-3)
                compared += 1
    assert compared >= 2


def test_pvnet_runtime_votes_in_numpy_on_the_exported_fields(pvnet_export, tiny_ckpt, ring_images):
    """PVNet variant: the runtime's keypoints are ransac_voting_np on the graph's fields, and the
    graph's fields are the torch stage 1's (the torch/numpy RANSAC tie is tests/runtime)."""
    from hvnet.export import as_batch, run_onnx

    est = PoseEstimator(pvnet_export.path, threads=1)
    img = ring_images["size1"][0]
    fields = run_onnx(pvnet_export.path, as_batch([img]))
    expect = ransac_voting_np(fields["mask"][0, 0], fields["vectors"][0], **est.voting)
    got = est.estimate(img, ring_images["K1"])
    np.testing.assert_allclose(got.keypoints, expect["keypoints"], atol=1e-9)
    np.testing.assert_array_equal(got.valid, expect["valid"])
    assert got.timings["voting"] > 0 and set(got.timings) == {"preprocess", "network", "voting", "pnp", "total"}
    assert got.status in ("ok", "no_object", "too_few_keypoints", "pnp_failed")


def test_statuses_and_the_pnp_round_trip(hvnet_export, monkeypatch):
    """The estimator's post-processing on keypoints with a known answer: projected ground truth."""
    from hvnet.geometry import euler_to_matrix, project

    est = PoseEstimator(hvnet_export.path, threads=1)
    kp3d = est.info.keypoints_3d
    R, t = euler_to_matrix([20.0, -15.0, 30.0]), np.array([30.0, -20.0, 1500.0])
    K = K_TINY
    kp2d = project(kp3d, K, R, t)
    cases = {}

    def fake_predict(valid, conf, mask_px):
        mask = np.zeros(SIZE, np.float32)
        mask.flat[:mask_px] = 1.0
        return lambda images: [  # the pipeline's network call: one prediction per image
            {
                "keypoints": kp2d.copy(),
                "confidence": conf,
                "valid": valid,
                "covariance": np.tile(0.5 * np.eye(2), (9, 1, 1)),
                "mask": mask,
                "timings": {"preprocess": 0.0, "network": 0.0, "voting": 0.0},
            }
            for _ in images
        ]

    img = np.zeros((*SIZE, 3), np.uint8)
    for name, valid, conf, mask_px in (
        ("ok", np.ones(9, bool), np.full(9, 0.9), 500),
        ("no_object", np.ones(9, bool), np.full(9, 0.9), 3),
        ("too_few", np.arange(9) < 3, np.full(9, 0.9), 500),
        ("low_conf", np.ones(9, bool), np.r_[np.full(3, 0.9), np.full(6, 0.01)], 500),
    ):
        monkeypatch.setattr(est, "predict_batch", fake_predict(valid, conf, mask_px))
        est.min_confidence = 0.5
        cases[name] = est.estimate(img, K)
    assert cases["ok"].status == "ok" and cases["ok"].used.all()
    np.testing.assert_allclose(cases["ok"].R, R, atol=1e-6)
    np.testing.assert_allclose(cases["ok"].t, t, atol=1e-3)
    assert cases["no_object"].status == "no_object" and cases["no_object"].R is None
    assert cases["too_few"].status == "too_few_keypoints" and "3 of 9" in cases["too_few"].message
    assert cases["low_conf"].status == "too_few_keypoints" and cases["low_conf"].used.sum() == 3
    # collinear 3D keypoints: PnP cannot solve it → pnp_failed with the reason, not an exception
    import dataclasses

    monkeypatch.setattr(est, "predict_batch", fake_predict(np.ones(9, bool), np.full(9, 0.9), 500))
    line = np.array([[x, 0.0, 0.0] for x in np.linspace(-200.0, 200.0, 9)])
    monkeypatch.setattr(est, "info", dataclasses.replace(est.info, keypoints_3d=line))
    failed = est.estimate(img, K)
    assert failed.status == "pnp_failed" and "collinear" in failed.message and failed.R is None
    d = cases["ok"].to_dict()
    assert json.loads(json.dumps(d))["status"] == "ok" and len(d["R_m2c"]) == 3


def test_bad_inputs_give_clear_errors(hvnet_export, pvnet_export, tmp_path):
    est = PoseEstimator(hvnet_export.path, threads=1)
    rgb = np.zeros((*SIZE, 3), np.uint8)
    bad_images = [
        (rgb.astype(np.float32), "dtype uint8"),
        (rgb.astype(np.uint16), "dtype uint8"),
        (rgb[..., 0], "grayscale"),
        (rgb[..., :1], "grayscale"),
        (np.zeros((*SIZE, 4), np.uint8), "RGBA"),
        (np.zeros((8, 8, 3), np.uint8), "size 8x8"),
        (rgb.tolist(), "numpy array"),
    ]
    for image, match in bad_images:
        with pytest.raises(ValueError, match=match):
            est.estimate(image)
    K_nan = K_TINY.copy()
    K_nan[0, 2] = np.nan
    for K, match in ((K_nan, "finite"), (np.eye(2), "shape"), (-K_TINY, "focal")):
        with pytest.raises(ValueError, match=match):
            est.estimate(rgb, K)
    # a static-shape export refuses other sizes with the size it takes
    pv = PoseEstimator(pvnet_export.path, threads=1)
    with pytest.raises(ValueError, match="96x128"):
        pv.estimate(np.zeros((64, 80, 3), np.uint8))
    # files
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        PoseEstimator(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf" * 10)
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(hvnet_export.path.read_bytes()[:5000])
    for path in (junk, truncated):
        with pytest.raises(ValueError, match=path.name):
            PoseEstimator(path)
    # a valid ONNX file without hvnet metadata
    import onnx

    m = onnx.load(str(hvnet_export.path))
    del m.metadata_props[:]
    plain = tmp_path / "plain.onnx"
    onnx.save(m, str(plain))
    with pytest.raises(ValueError, match="lacks the metadata"):
        PoseEstimator(plain)
    with pytest.raises(ValueError, match="providers"):
        PoseEstimator(hvnet_export.path, providers=["NoSuchExecutionProvider"])
    with pytest.raises(ValueError, match="threads"):
        PoseEstimator(hvnet_export.path, threads=0)
    # the low-memory default: no memory-pattern pre-planning (docs/BENCHMARKS.md, "Inference")
    assert est.session.get_session_options().enable_mem_pattern is False


def test_hvnet_infer_cli(hvnet_export, ring_images, tmp_path, capsys):
    from hvnet.runtime.cli import main

    img_path = tmp_path / "frame.png"
    cv2.imwrite(str(img_path), cv2.cvtColor(ring_images["size1"][0], cv2.COLOR_RGB2BGR))
    cam = tmp_path / "camera.json"
    K = ring_images["K1"]
    cam.write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 128}))
    out = tmp_path / "over" / "overlay.png"
    rc = main(
        [
            "--model",
            str(hvnet_export.path),
            "--image",
            str(img_path),
            "--camera",
            str(cam),
            "--out",
            str(out),
            "--threads",
            "1",
        ]
    )
    res = json.loads(capsys.readouterr().out)
    assert rc == (0 if res["status"] == "ok" else 1)
    np.testing.assert_allclose(res["K"], K)
    assert len(res["keypoints"]) == 9 and res["object"]["name"] == "docking_ring"
    assert res["variant"] == "keypoints" and set(res["timings_ms"]) >= {"network", "pnp", "total"}
    over = cv2.imread(str(out))
    assert over.shape == (*SIZE, 3) and np.any(over != cv2.imread(str(img_path)))
    # the same as the library call
    est = PoseEstimator(hvnet_export.path, threads=1)
    lib = est.estimate(ring_images["size1"][0], K)
    assert lib.status == res["status"]
    if lib.success:
        np.testing.assert_allclose(res["t_m2c"], lib.t, rtol=1e-9)
    # errors: exit code 2 and a message on stderr
    assert main(["--model", str(hvnet_export.path), "--image", str(tmp_path / "none.png")]) == 2
    assert "none.png" in capsys.readouterr().err
    cam.write_text('{"fx": 100}')
    assert main(["--model", str(hvnet_export.path), "--image", str(img_path), "--camera", str(cam)]) == 2
    assert "fx, fy, cx, cy" in capsys.readouterr().err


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
    from hvnet.runtime.cli import main
    out = {}
    for path in sys.argv[1:3]:
        est = PoseEstimator(path, threads=1)
        img = cv2.cvtColor(cv2.imread(sys.argv[3]), cv2.COLOR_BGR2RGB)
        r = est.estimate(img)
        out[est.info.variant] = r.to_dict()
    out["cli_rc"] = main(["--model", sys.argv[1], "--image", sys.argv[3], "--out", sys.argv[4]])
    out["loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print("RESULT" + json.dumps(out))
""")


def test_onboard_path_runs_with_torch_unimportable(hvnet_export, pvnet_export, ring_images, tmp_path):
    img_path = tmp_path / "frame.png"
    img = ring_images["size1"][1]
    cv2.imwrite(str(img_path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _NO_TORCH,
            str(hvnet_export.path),
            str(pvnet_export.path),
            str(img_path),
            str(tmp_path / "o.png"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT"))
    out = json.loads(line[len("RESULT") :])
    assert out["loaded"] == []
    assert out["cli_rc"] in (0, 1) and (tmp_path / "o.png").is_file()
    # same numbers as in this (torch-importing) process
    for path, variant in ((hvnet_export.path, "keypoints"), (pvnet_export.path, "vector_field")):
        here = PoseEstimator(path, threads=1).estimate(img)
        assert out[variant]["status"] == here.status
        np.testing.assert_allclose(out[variant]["keypoints"], here.keypoints, atol=1e-9)


def test_benchmark_torch_estimator_is_the_runtime_pipeline_in_torch(hvnet_export, pvnet_export, tiny_ckpt, ring_images):
    """hvnet.benchmarks.inference.TorchEstimator (torch eager behind the runtime's interface) gives
    the onnxruntime estimator's keypoints: the benchmark compares like with like."""
    from hvnet.benchmarks.inference import TorchEstimator, dense_conv_rate
    from hvnet.models import PVNet

    model = build_model(load_checkpoint(tiny_ckpt))
    img, K = ring_images["size1"][2], ring_images["K1"]
    for path, m in ((hvnet_export.path, model), (pvnet_export.path, PVNet.from_stage1(model))):
        ort_est = PoseEstimator(path, threads=1)
        for cl in (False, True):
            t = TorchEstimator(m, ort_est.info, channels_last=cl).predict(img)
            o = ort_est.predict(img)
            np.testing.assert_allclose(t["mask"], o["mask"], atol=1e-4)
            if ort_est.info.variant == "keypoints":  # (PVNet: torch vs numpy RANSAC, tied in tests/runtime)
                np.testing.assert_array_equal(t["valid"], o["valid"])
                assert np.mean(np.linalg.norm(t["keypoints"] - o["keypoints"], axis=1) <= 0.05) >= 0.8
            assert set(t["timings"]) == {"preprocess", "network", "voting"}
        assert TorchEstimator(m, ort_est.info).estimate(img, K).status in (
            "ok",
            "no_object",
            "too_few_keypoints",
            "pnp_failed",
        )
    rate = dense_conv_rate(threads=1, repeats=1, channels=8, size=(16, 16))
    assert all(rate[k] > 0 for k in ("ort_fp32_gflops", "ort_int8_gflops", "torch_fp32_gflops"))


def test_hvnet_eval_scores_exported_files_like_the_torch_model(hvnet_export, pvnet_export, tiny_ckpt, tmp_path):
    """`hvnet eval onnx=[...]`: each exported file is a method of the same tables; the fp32 HVNet
    graph gives the torch model's keypoints (within the export's parity tolerance) and poses."""
    from hvnet.apps.eval import run_eval
    from hvnet.common.config import load_config
    from hvnet.data.synth.smoke import make_smoke_dataset
    from hvnet.eval.inputs import INPUT_RGB_UINT8, input_kind, method_input
    from hvnet.eval.onnx_model import OnnxPoseModel

    root = make_smoke_dataset(tmp_path / "seq", num_images=4, sequence=True)
    cfg = load_config(
        "eval",
        [
            f"ckpt={tiny_ckpt}",
            f"onnx=[{hvnet_export.path},{pvnet_export.path}]",
            f"data.root={root}",
            "pnp=[epnp]",
            "progress=false",
            "num_overlays=1",
            f"out_dir={tmp_path / 'run'}",
            "threads=1",
        ],
    )
    res = run_eval(cfg)
    assert list(res["metrics"]) == ["hvnet", "pvnet", "onnx_model", "onnx_pvnet"]
    recs = {
        m: sorted((r for r in res["result"].records if r.method == m), key=lambda r: r.index) for m in res["metrics"]
    }
    assert all(len(v) == 4 for v in recs.values())
    a, b = recs["hvnet"], recs["onnx_model"]
    assert sum(np.isfinite(r.kp_err_px) for r in a) >= 2  # something to compare
    np.testing.assert_allclose([r.kp_err_px for r in b], [r.kp_err_px for r in a], atol=0.05)
    assert [r.status for r in b] == [r.status for r in a]
    ok = [(x, y) for x, y in zip(a, b, strict=True) if x.R is not None and y.R is not None]
    for x, y in ok:
        assert abs(x.proj2d_err_px - y.proj2d_err_px) < 0.5
    # The file gets the camera's bytes: the evaluator's input for it is the uint8 image exactly,
    # and the wrapper's output is the onboard runtime's own prediction on those bytes.
    img = np.random.default_rng(0).integers(0, 256, (32, 48, 3), dtype=np.uint8)
    m = OnnxPoseModel(hvnet_export.path)
    assert input_kind(m) == INPUT_RGB_UINT8
    x = method_input([img], input_kind(m))
    np.testing.assert_array_equal(x[0].numpy(), img)
    np.testing.assert_array_equal(
        m(x)["keypoints"][0].numpy(), m.estimator.predict(img)["keypoints"].astype(np.float32)
    )
    with pytest.raises(FileNotFoundError, match="onnx: no such file"):
        OnnxPoseModel(tmp_path / "missing.onnx")


def test_hvnet_eval_with_only_an_exported_file_reads_the_object_from_its_metadata(hvnet_export, tmp_path):
    from hvnet.apps.eval import run_eval
    from hvnet.common.config import load_config
    from hvnet.data.synth.smoke import make_smoke_dataset

    root = make_smoke_dataset(tmp_path / "seq", num_images=2, sequence=False)
    cfg = load_config(
        "eval",
        [
            f"onnx=[{hvnet_export.path}]",
            f"data.root={root}",
            "pnp=[epnp]",
            "progress=false",
            "num_overlays=0",
            f"out_dir={tmp_path / 'run'}",
            "oracle=true",
        ],
    )
    res = run_eval(cfg)
    assert list(res["metrics"]) == ["onnx_model", "oracle"]
    assert res["metrics"]["oracle"]["num_images"] == 2 and res["metrics"]["oracle"]["add_s_recall"] == 1.0
    assert (tmp_path / "run" / "metrics.json").is_file()
