"""hvnet.runtime without a model file: torch-free import, metadata parsing, camera files,
covariance floor, overlay geometry.  (Runtime tests on exported files: tests/export.)"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hvnet.runtime import COVARIANCE_FLOOR_PX2, floor_covariance, parse_metadata
from hvnet.runtime.cli import read_camera, read_image
from hvnet.runtime.metadata import encode_metadata
from hvnet.runtime.overlay import box_corners, box_edges


def test_importing_the_runtime_imports_no_torch_hydra_or_tensorboard():
    code = (
        "import sys, json; import hvnet.runtime, hvnet.runtime.cli, hvnet.runtime.overlay; "
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
        "{'torch', 'torchvision', 'hydra', 'omegaconf', 'tensorboard', 'scipy', 'onnx'})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def _props(**over):
    base = {
        "hvnet_format": "hvnet-onnx",
        "hvnet_format_version": 1,
        "model_name": "HVNet",
        "variant": "hvnet",
        "precision": "fp32",
        "num_keypoints": 2,
        "keypoints_3d": [[0.0, 1.0, 2.0], [3.0, 4.0, 5.5]],
        "obj_id": 7,
        "object_name": "thing",
        "diameter_mm": 12.5,
        "symmetric": True,
        "input_size": [48, 64],
        "input_format": "uint8",
        "normalize": {"mean": [0.1, 0.2, 0.3], "std": [0.5, 0.5, 0.5]},
        "outputs": ["keypoints", "mask"],
        "camera_K": [[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]],
        "config": {"a": {"b": [1, 2]}},
    }
    base.update(over)
    return encode_metadata({k: v for k, v in base.items() if v is not None})


def test_metadata_encode_parse_round_trip():
    props = _props()
    assert all(isinstance(v, str) for v in props.values()) and props["symmetric"] == "true"
    info = parse_metadata(props)
    np.testing.assert_array_equal(info.keypoints_3d, [[0, 1, 2], [3, 4, 5.5]])
    assert (info.obj_id, info.object_name, info.diameter_mm, info.symmetric) == (7, "thing", 12.5, True)
    assert info.input_size == (48, 64) and info.mean == (0.1, 0.2, 0.3) and info.num_keypoints == 2
    assert info.raw["config"] == {"a": {"b": [1, 2]}} and info.camera_K[0, 2] == 32
    assert info.bbox_3d is None and info.voting == {}
    obj = info.object  # the one object type
    assert (obj.obj_id, obj.name, obj.diameter_mm, obj.symmetric, obj.bbox_3d) == (7, "thing", 12.5, True, None)
    np.testing.assert_array_equal(obj.keypoints_3d, info.keypoints_3d)
    box = [[-1.0, -2.0, -3.0], [1.0, 2.0, 3.0]]
    np.testing.assert_array_equal(parse_metadata(_props(bbox_3d=box)).object.bbox_3d, box)


def test_metadata_reads_the_keypoint_calibration_and_refuses_a_bad_or_missing_one():
    """``keypoint_sigma_px``: K numbers > 0 (network px), absent = none; a calibrated pnp needs it."""
    assert parse_metadata(_props()).keypoint_sigma_px is None
    info = parse_metadata(_props(keypoint_sigma_px=[1.5, 3.0], pnp="ransac_weighted"), "m.onnx")
    assert info.keypoint_sigma_px == (1.5, 3.0) and info.pnp == "ransac_weighted"
    with pytest.raises(ValueError, match=r"^m\.onnx: metadata keypoint_sigma_px: expected 2 finite numbers"):
        parse_metadata(_props(keypoint_sigma_px=[1.5, -3.0]), "m.onnx")
    with pytest.raises(
        ValueError,
        match=r"^m\.onnx: metadata pnp: 'ransac_weighted' weighs keypoints by their calibration, "
        r"which the file",
    ):
        parse_metadata(_props(pnp="ransac_weighted"), "m.onnx")


def test_metadata_variant_is_the_output_contract_and_older_names_still_load():
    """``variant`` names the output contract; files written with the older network names keep loading."""
    assert parse_metadata(_props()).variant == "keypoints"  # an older file's "hvnet"
    assert parse_metadata(_props(variant="pvnet", outputs=["mask", "vectors"])).variant == "vector_field"
    for contract in ("keypoints", "vector_field"):
        info = parse_metadata(_props(variant=contract))
        assert info.variant == contract and info.raw["variant"] == contract


@pytest.mark.parametrize(
    "over,match",
    [
        ({"keypoints_3d": None}, "lacks the metadata"),
        ({"hvnet_format": "other"}, "hvnet_format"),
        ({"hvnet_format_version": 99}, "reads ≤"),
        ({"num_keypoints": 3}, r"\(3, 3\)"),
        ({"variant": "yolo"}, "variant"),
        ({"input_format": "bgr"}, "input_format"),
        ({"normalize": {"mean": [0, 0, 0], "std": [1, 0, 1]}}, "positive"),
    ],
)
def test_metadata_errors_name_the_entry(over, match):
    with pytest.raises(ValueError, match=match):
        parse_metadata(_props(**over), "m.onnx")
    props = _props()
    props["config"] = "{not json"
    with pytest.raises(ValueError, match="config"):
        parse_metadata(props)


def test_read_camera_formats_and_errors(tmp_path):
    K = np.array([[500.0, 0, 320.5], [0, 501.0, 240.25], [0, 0, 1]])
    files = {
        "bop.json": {"fx": 500.0, "fy": 501.0, "cx": 320.5, "cy": 240.25, "width": 640, "height": 480},
        "k.json": {"K": K.tolist()},
        "cam_k.json": {"cam_K": K.ravel().tolist(), "depth_scale": 1.0},
    }
    for name, raw in files.items():
        (tmp_path / name).write_text(json.dumps(raw))
        np.testing.assert_array_equal(read_camera(tmp_path / name), K)
    with pytest.raises(FileNotFoundError, match="none.json"):
        read_camera(tmp_path / "none.json")
    for name, text, match in (
        ("bad.json", "{", "not valid JSON"),
        ("list.json", "[1, 2]", "JSON object"),
        ("keys.json", '{"f": 1}', "fx, fy, cx, cy"),
        ("size.json", '{"K": [1, 2]}', "9 numbers"),
        ("nan.json", '{"K": [1, 0, 0, 0, 1, 0, 0, 0, NaN]}', "finite"),
    ):
        (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=match):
            read_camera(tmp_path / name)


def test_read_image(tmp_path):
    import cv2

    rgb = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(read_image(tmp_path / "a.png"), rgb)
    cv2.imwrite(str(tmp_path / "g.png"), rgb[..., 0])
    assert read_image(tmp_path / "g.png").shape == (12, 16, 3)
    (tmp_path / "x.png").write_bytes(b"no image")
    with pytest.raises(ValueError, match="x.png"):
        read_image(tmp_path / "x.png")
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "missing.png")


def test_floor_covariance_keeps_big_eigenvalues_and_lifts_small_ones():
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    cov = np.stack([rot @ np.diag([4.0, 0.0]) @ rot.T, np.zeros((2, 2)), np.diag([1.0, 2.0])])
    out = floor_covariance(cov)
    vals = np.linalg.eigvalsh(out)
    np.testing.assert_allclose(vals[0], [COVARIANCE_FLOOR_PX2, 4.0])
    np.testing.assert_allclose(vals[1], [COVARIANCE_FLOOR_PX2] * 2)
    np.testing.assert_allclose(out[2], cov[2])
    np.testing.assert_allclose(out[0] @ rot[:, 0], 4.0 * rot[:, 0])  # same axes


def test_estimator_re_exports_the_shared_post_processing():
    import hvnet.pose as pose
    from hvnet.runtime import estimator, session

    assert estimator.floor_covariance is pose.floor_covariance and estimator.STATUSES is pose.STATUSES
    assert estimator.COVARIANCE_FLOOR_PX2 == pose.COVARIANCE_FLOOR_PX2
    assert estimator.open_session is session.open_session
    with pytest.raises(FileNotFoundError, match="none.onnx"):
        session.open_session("/nonexistent/none.onnx")


def test_box_corners_and_edges():
    c = box_corners([[-1.0, -2.0, -3.0], [1.0, 2.0, 3.0]])
    assert c.shape == (8, 3) and {tuple(v) for v in np.abs(c)} == {(1.0, 2.0, 3.0)}
    edges = box_edges()
    assert len(edges) == 12
    lengths = sorted(round(float(np.linalg.norm(c[i] - c[j])), 6) for i, j in edges)
    assert lengths == [2.0] * 4 + [4.0] * 4 + [6.0] * 4  # each edge along one axis


def test_pose_result_json_quaternion_units_and_covariance():
    from hvnet.runtime import PoseResult

    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z
    cov = np.diag([1e-4, 2e-4, 3e-4, 4.0, 9.0, 100.0])
    cov[0, 5] = cov[5, 0] = 0.05
    kw = dict(keypoints=np.zeros((0, 2)), confidences=np.zeros(0), timings={})
    r = PoseResult(R=R, t=np.array([10.0, -20.0, 500.0]), status="ok", pose_covariance=cov, **kw)
    d = json.loads(json.dumps(r.to_dict()))
    np.testing.assert_allclose(d["q_m2c"], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    assert d["units"] == "mm" and d["t_m2c"] == [10.0, -20.0, 500.0] and d["pose_covariance"] == cov.tolist()
    m = r.to_dict(units="m")
    np.testing.assert_allclose(m["t_m2c"], [0.01, -0.02, 0.5])
    np.testing.assert_allclose(np.diag(m["pose_covariance"]), [1e-4, 2e-4, 3e-4, 4e-6, 9e-6, 1e-4])
    assert m["pose_covariance"][0][5] == pytest.approx(5e-5) and m["pose_covariance"][5][0] == pytest.approx(5e-5)
    none = PoseResult(R=None, t=None, status="pnp_failed", **kw).to_dict(units="m")
    assert none["q_m2c"] is None and none["t_m2c"] is None and none["pose_covariance"] is None
    with pytest.raises(ValueError, match="units: expected one of"):
        r.to_dict(units="km")
