"""`hvnet infer` exit codes: 0 a pose, 1 no pose, 2 every usage problem (one line on stderr,
checked before the model runs where it can be), never a traceback for bad input.

The model is tests/runtime/dot_model.py's hand-made ONNX graph (no training, no torch)."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest
from dot_model import K0, T0, dot_image, write_dot_model

from hvnet.runtime.cli import EXIT_NO_POSE, EXIT_OK, EXIT_USAGE, check_output_path, main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("infer")
    cv2.imwrite(str(d / "frame.png"), cv2.cvtColor(dot_image(), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "black.png"), np.zeros((96, 128, 3), np.uint8))
    (d / "camera.json").write_text(json.dumps({"K": K0.tolist()}))
    (d / "a_file").write_text("not a directory")
    (d / "a_dir").mkdir()
    return {
        "dir": d,
        "model": write_dot_model(d / "dots.onnx"),
        "image": str(d / "frame.png"),
        "black": str(d / "black.png"),
        "camera": str(d / "camera.json"),
        "float_model": write_dot_model(d / "bad_format.onnx", input_format="float32", graph_input_format="uint8"),
    }


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_a_pose_is_0_and_no_pose_is_1(files, capsys, tmp_path):
    code, out, err = run(
        capsys,
        "--model",
        files["model"],
        "--image",
        files["image"],
        "--out",
        tmp_path / "o.png",
        "--json",
        tmp_path / "sub" / "r.json",
    )
    assert code == EXIT_OK, err
    res = json.loads(out)
    assert res["status"] == "ok" and (tmp_path / "o.png").is_file()
    assert json.loads((tmp_path / "sub" / "r.json").read_text())["status"] == "ok"
    code, out, err = run(capsys, "--model", files["model"], "--image", files["black"], "--camera", files["camera"])
    assert code == EXIT_NO_POSE and json.loads(out)["status"] == "no_object"


@pytest.mark.parametrize(
    "case,match",
    [
        ("out_extension", r"--out: OpenCV cannot write \.xyz images"),
        ("out_no_extension", "--out: OpenCV cannot write files without an extension"),
        ("out_is_dir", r"--out: .*a_dir is a directory"),
        ("json_is_dir", r"--json: .*a_dir is a directory"),
        ("json_parent_is_file", r"--json: .*a_file is a file, not a directory"),
        ("out_parent_is_file", r"--out: .*a_file is a file, not a directory"),
        ("image_is_dir", r"image is a directory, not a file: .*a_dir"),
        ("model_is_dir", r"ONNX model is a directory, not a \.onnx file: .*a_dir"),
        ("camera_is_dir", r"camera file is a directory, not a file: .*a_dir"),
        ("image_missing", r"image not found: .*none\.png"),
        ("input_format", r"input_format 'float32' contradicts the graph's input type tensor\(uint8\)"),
        ("wrong_size_without_K", r"pass this camera's K"),
    ],
)
def test_usage_problems_are_one_line_with_exit_code_2(files, capsys, case, match):
    d = files["dir"]
    argv = {"model": files["model"], "image": files["image"]}
    extra = []
    if case == "out_extension":
        extra = ["--out", d / "overlay.xyz"]
    elif case == "out_no_extension":
        extra = ["--out", d / "overlay"]
    elif case == "out_is_dir":
        extra = ["--out", d / "a_dir"]
    elif case == "json_is_dir":
        extra = ["--json", d / "a_dir"]
    elif case == "json_parent_is_file":
        extra = ["--json", d / "a_file" / "r.json"]
    elif case == "out_parent_is_file":
        extra = ["--out", d / "a_file" / "deeper" / "o.png"]
    elif case in ("image_is_dir", "model_is_dir"):
        argv[case.split("_")[0]] = d / "a_dir"
    elif case == "camera_is_dir":
        extra = ["--camera", d / "a_dir"]
    elif case == "image_missing":
        argv["image"] = d / "none.png"
    elif case == "input_format":
        argv["model"] = files["float_model"]
    elif case == "wrong_size_without_K":
        big = d / "big.png"
        cv2.imwrite(str(big), cv2.resize(cv2.imread(files["image"]), (256, 192)))
        argv["image"] = big
    code, out, err = run(capsys, "--model", argv["model"], "--image", argv["image"], *extra)
    assert code == EXIT_USAGE, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hvnet infer: error: "), err
    assert re.search(match, lines[0]), lines[0]
    assert out == ""  # nothing half-done on stdout


def test_outputs_are_checked_before_the_model_runs(files, capsys, tmp_path):
    # the model does not even exist: the bad --out is what is reported
    code, _, err = run(
        capsys, "--model", tmp_path / "missing.onnx", "--image", files["image"], "--out", tmp_path / "o.nope"
    )
    assert code == EXIT_USAGE and "--out" in err
    assert check_output_path(tmp_path / "new" / "r.json", "--json") == tmp_path / "new" / "r.json"


def test_the_command_line_entry_point(files, tmp_path):
    """Through `python -m hvnet.runtime.cli` (as `hvnet infer` runs it): the exit code and one line."""
    proc = subprocess.run(
        [sys.executable, "-m", "hvnet.runtime.cli", "--model", files["model"], "--image", str(files["dir"] / "a_dir")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_USAGE and "Traceback" not in proc.stderr
    assert proc.stderr.strip().endswith("a_dir") and "is a directory" in proc.stderr


def test_the_json_has_a_quaternion_a_pose_covariance_and_units(files, capsys):
    code, out, err = run(capsys, "--model", files["model"], "--image", files["image"])
    assert code == EXIT_OK, err
    mm = json.loads(out)
    assert mm["units"] == "mm"
    R = np.array(mm["R_m2c"])
    q = np.array(mm["q_m2c"])
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-9
    # R from the quaternion (w, x, y, z), written out: the JSON's rotation, scalar first
    w, x, y, z = q
    Rq = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(Rq, R, atol=1e-9)
    cov = np.array(mm["pose_covariance"])
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)
    code, out, err = run(capsys, "--model", files["model"], "--image", files["image"], "--units", "m")
    assert code == EXIT_OK, err
    m = json.loads(out)
    assert m["units"] == "m" and m["R_m2c"] == mm["R_m2c"] and m["q_m2c"] == mm["q_m2c"]
    np.testing.assert_allclose(np.array(m["t_m2c"]), np.array(mm["t_m2c"]) / 1000, rtol=1e-12)
    cov_m = np.array(m["pose_covariance"])
    np.testing.assert_allclose(cov_m[:3, :3], cov[:3, :3], rtol=1e-12)
    np.testing.assert_allclose(cov_m[:3, 3:], cov[:3, 3:] / 1e3, rtol=1e-12)
    np.testing.assert_allclose(cov_m[3:, 3:], cov[3:, 3:] / 1e6, rtol=1e-12)
    with pytest.raises(SystemExit) as exc:  # argparse's one line
        main(["--model", str(files["model"]), "--image", files["image"], "--units", "km"])
    assert exc.value.code == EXIT_USAGE and "--units" in capsys.readouterr().err


def test_the_reference_consumer_gives_the_runtime_pose_of_the_dot_model(tmp_path, load_example):
    """examples/onnx_consumer.py on a whole-frame file with nine non-coplanar keypoints (its EPnP-only start):
    the runtime's pose, and both near the drawn one."""
    consumer = load_example("onnx_consumer")
    path = write_dot_model(tmp_path / "dots.onnx")
    image = dot_image()
    mine = consumer.estimate(consumer.Model(path), image, K0)
    from hvnet.runtime import PoseEstimator

    ref = PoseEstimator(path, threads=1).estimate(image, K0)
    assert mine["status"] == ref.status == "ok"
    np.testing.assert_allclose(np.asarray(mine["t_m2c"]), ref.t, rtol=5e-4)
    np.testing.assert_allclose(np.asarray(mine["R_m2c"]), ref.R, atol=1e-3)
    assert np.linalg.norm(ref.t - T0) < 0.01 * T0[2]
