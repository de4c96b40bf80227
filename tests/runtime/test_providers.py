"""Execution providers and their options: the automatic order, (name, options) pairs through
PoseEstimator and `hvnet infer --providers`, clear refusals; the int8 advice per CPU feature.

What onnxruntime is asked for is recorded by a stand-in ``InferenceSession`` that opens the real
session on the CPU provider (the only one this machine has), so the pipeline still runs."""

from __future__ import annotations

import json

import cv2
import onnxruntime as ort
import pytest
from dot_model import dot_image, write_dot_model

from hvnet.runtime import PoseEstimator
from hvnet.runtime import session as session_mod
from hvnet.runtime.cli import EXIT_OK, EXIT_USAGE, main
from hvnet.runtime.session import cpu_int8_advice, execution_providers, open_session, parse_providers

GPU_ORT = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
OPENVINO_ORT = ["OpenVINOExecutionProvider", "CPUExecutionProvider"]
EVERYTHING = ["AzureExecutionProvider", "CUDAExecutionProvider", "OpenVINOExecutionProvider"]
EVERYTHING += ["TensorrtExecutionProvider", "CPUExecutionProvider"]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("providers")
    cv2.imwrite(str(d / "frame.png"), cv2.cvtColor(dot_image(), cv2.COLOR_RGB2BGR))
    return {"model": write_dot_model(d / "dots.onnx"), "image": str(d / "frame.png")}


@pytest.fixture
def recorder(monkeypatch):
    """``onnxruntime.InferenceSession`` recording its ``providers=`` and opening the real CPU session."""
    calls = []
    real = ort.InferenceSession

    def record(path, sess_options=None, providers=None, **kwargs):
        calls.append(providers)
        return real(path, sess_options=sess_options, providers=["CPUExecutionProvider"])

    monkeypatch.setattr(ort, "InferenceSession", record)
    return calls


def _available(monkeypatch, names):
    monkeypatch.setattr(ort, "get_available_providers", lambda: list(names))


@pytest.mark.parametrize(
    "available,want",
    [
        (["CPUExecutionProvider"], ["CPUExecutionProvider"]),
        (["AzureExecutionProvider", "CPUExecutionProvider"], ["CPUExecutionProvider"]),
        (GPU_ORT, GPU_ORT),
        (["CUDAExecutionProvider", "CPUExecutionProvider"], ["CUDAExecutionProvider", "CPUExecutionProvider"]),
        (OPENVINO_ORT, OPENVINO_ORT),
        (
            EVERYTHING,
            ["TensorrtExecutionProvider", "CUDAExecutionProvider", "OpenVINOExecutionProvider", "CPUExecutionProvider"],
        ),
    ],
)
def test_the_automatic_order_is_tensorrt_cuda_openvino_cpu_where_installed(
    monkeypatch, recorder, model, available, want
):
    _available(monkeypatch, available)
    est = PoseEstimator(model["model"])
    assert recorder == [want]
    assert est.providers == ["CPUExecutionProvider"]  # what the (real) session runs on
    assert est.estimate(dot_image()).status == "ok"


def test_provider_options_reach_onnxruntime(monkeypatch, recorder, model):
    _available(monkeypatch, GPU_ORT)
    trt = {"trt_engine_cache_enable": True, "trt_engine_cache_path": "/tmp/cache", "trt_fp16_enable": True}
    asked = [("TensorrtExecutionProvider", trt), ["CUDAExecutionProvider", {"device_id": 0}], "CPUExecutionProvider"]
    est = PoseEstimator(model["model"], providers=asked)
    assert recorder == [
        [("TensorrtExecutionProvider", trt), ("CUDAExecutionProvider", {"device_id": 0}), "CPUExecutionProvider"]
    ]
    assert est.estimate(dot_image()).status == "ok"
    recorder.clear()
    open_session(model["model"], providers=["cuda", ("cpu", {})])  # short names; empty options: a plain name
    assert recorder == [["CUDAExecutionProvider", "CPUExecutionProvider"]]


def test_what_onnxruntime_prints_while_opening_goes_to_stderr(monkeypatch, model, capsys):
    """onnxruntime prints a provider it could not start on stdout: not into `hvnet infer`'s JSON."""
    real = ort.InferenceSession

    def noisy(path, sess_options=None, providers=None, **kwargs):
        print("EP Error: TensorRT libraries not found; falling back")
        return real(path, sess_options=sess_options, providers=["CPUExecutionProvider"])

    monkeypatch.setattr(ort, "InferenceSession", noisy)
    code = main(["--model", model["model"], "--image", model["image"]])
    out, err = capsys.readouterr()
    assert code == EXIT_OK and json.loads(out)["status"] == "ok"
    assert "EP Error" in err and "EP Error" not in out


def test_a_real_cpu_session_takes_cpu_options(model):
    """The CPU provider with options (the refusal this replaces) on a real session, not a recorder."""
    est = PoseEstimator(
        model["model"], providers=[("CPUExecutionProvider", {"arena_extend_strategy": "kSameAsRequested"})]
    )
    assert est.providers == ["CPUExecutionProvider"]
    assert est.estimate(dot_image()).status == "ok"


@pytest.mark.parametrize(
    "providers,match",
    [
        (["CUDAExecutionProvider"], r"\['CUDAExecutionProvider'\] not available in this onnxruntime; available: \["),
        ([("TensorrtExecutionProvider", {"trt_fp16_enable": True})], "TensorrtExecutionProvider.*not available"),
        ([], "an empty list"),
        (
            [("CPUExecutionProvider", "fast")],
            r"providers\[0\]: the options of 'CPUExecutionProvider' must be a mapping",
        ),
        ([("CPUExecutionProvider", {"x": [1]})], r"providers\[0\]: options .* take strings, numbers or booleans"),
        ([42], r"providers\[0\]: expected a provider name or a \[name, \{options\}\] pair"),
        (["cpu", "CPUExecutionProvider"], r"\['CPUExecutionProvider'\] given more than once"),
    ],
)
def test_bad_providers_are_refused_naming_what_is_available(model, providers, match):
    with pytest.raises(ValueError, match=match):
        execution_providers(providers)
    with pytest.raises(ValueError, match=match):
        PoseEstimator(model["model"], providers=providers)


def test_parse_providers_names_or_one_json_list():
    assert parse_providers(None) is None
    assert parse_providers(["cuda", "CPUExecutionProvider"]) == ["cuda", "CPUExecutionProvider"]
    text = '[["CUDAExecutionProvider", {"device_id": 0}], "CPUExecutionProvider"]'
    assert parse_providers([text]) == [["CUDAExecutionProvider", {"device_id": 0}], "CPUExecutionProvider"]
    assert parse_providers(['"CPUExecutionProvider"']) == ["CPUExecutionProvider"]
    with pytest.raises(ValueError, match="--providers: not valid JSON"):
        parse_providers(['[["CUDAExecutionProvider", {device_id: 0}]]'])
    with pytest.raises(ValueError, match="--providers: expected a JSON list"):
        parse_providers(['{"CUDAExecutionProvider": {}}'])


def test_infer_providers_json_with_options(monkeypatch, recorder, model, capsys):
    _available(monkeypatch, GPU_ORT)
    text = '[["CUDAExecutionProvider", {"device_id": 0}], "CPUExecutionProvider"]'
    code = main(["--model", model["model"], "--image", model["image"], "--providers", text])
    out, err = capsys.readouterr()
    assert code == EXIT_OK, err
    assert json.loads(out)["status"] == "ok"
    assert recorder == [[("CUDAExecutionProvider", {"device_id": 0}), "CPUExecutionProvider"]]


@pytest.mark.parametrize(
    "argv,match",
    [
        (
            ["--providers", "CUDAExecutionProvider"],
            r"--providers: \['CUDAExecutionProvider'\] not available .*available",
        ),
        (["--providers", '[["CPUExecutionProvider", 1]]'], r"--providers\[0\]: the options"),
        (["--providers", "[oops"], "--providers: not valid JSON"),
    ],
)
def test_infer_bad_providers_one_line_exit_2(model, capsys, argv, match):
    import re

    code = main(["--model", model["model"], "--image", model["image"], *argv])
    out, err = capsys.readouterr()
    assert code == EXIT_USAGE and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.search(match, lines[0]), err


CPUINFO_X86 = "processor\t: 0\nvendor_id\t: {v}\nflags\t\t: fpu sse sse2 ssse3 avx {f}\nbogomips\t: 4000\n"
CPUINFO_ARM = "processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd evtstrm aes crc32 {f}\nCPU part\t: 0xd42\n"


@pytest.mark.parametrize(
    "text,verdict,feature",
    [
        (CPUINFO_X86.format(v="GenuineIntel", f="avx2 fma avx512f avx512_vnni"), "int8", "avx512_vnni"),
        (CPUINFO_X86.format(v="GenuineIntel", f="avx2 fma avx_vnni"), "int8", "avx_vnni"),
        (CPUINFO_X86.format(v="GenuineIntel", f="avx2 avx512f amx_tile amx_int8 avx512_vnni"), "int8", "amx_int8"),
        (CPUINFO_X86.format(v="AuthenticAMD", f="avx2 fma"), "fp32", "avx2"),
        (CPUINFO_X86.format(v="AuthenticAMD", f=""), "fp32", None),
        (CPUINFO_ARM.format(f="atomics asimdrdm asimddp"), "int8", "asimddp"),
        (CPUINFO_ARM.format(f="atomics"), "fp32", None),
        ("", "unknown", None),
    ],
)
def test_cpu_int8_advice_reads_the_flags(text, verdict, feature):
    advice = cpu_int8_advice(text)
    assert (advice.verdict, advice.feature) == (verdict, feature)
    assert advice.reason


def test_cpu_int8_advice_on_this_machine():
    assert cpu_int8_advice().verdict in ("int8", "fp32", "unknown")
    assert session_mod.cpu_int8_advice is cpu_int8_advice


def test_onnxruntime_threads_sleep_between_calls_unless_asked_to_spin(model):
    """The pipeline's PnP and mask fit run between two network calls on the same cores: a PoseEstimator's session
    lets onnxruntime's threads sleep there by default (``spinning=False``); ``spinning=True`` keeps onnxruntime's
    own busy-wait.  Both give the same poses."""

    def entry(est):
        try:
            return est.backend.session.get_session_options().get_session_config_entry("session.intra_op.allow_spinning")
        except RuntimeError:  # not set: onnxruntime's default, which spins
            return None

    default, spin = PoseEstimator(model["model"], threads=2), PoseEstimator(model["model"], threads=2, spinning=True)
    assert entry(default) == "0" and entry(spin) is None
    a, b = default.estimate(dot_image()), spin.estimate(dot_image())
    assert a.status == b.status == "ok" and (a.R == b.R).all() and (a.t == b.t).all()
    with pytest.raises(ValueError, match="spinning: expected true or false"):
        open_session(model["model"], spinning="no")
