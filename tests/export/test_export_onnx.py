"""hvnet export: one self-contained ONNX file, dynamic shapes, metadata, parity with PyTorch,
int8 / fp16.  The independent truth is the PyTorch model's own forward (HVNet.forward with its
Hough voting), run here on fresh images the export never saw."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from tiny_export_model import CONFIG, K_TINY, SIZE, tiny_hvnet

from hvnet.checkpoint import build_model, load_checkpoint
from hvnet.export import (
    GraphOptions,
    Int8Options,
    ModelDescription,
    ParityError,
    ParityOptions,
    as_batch,
    export_onnx,
    parity_check,
    quantize_int8,
    run_onnx,
    torch_reference,
)
from hvnet.runtime import read_metadata

pytestmark = pytest.mark.slow


def test_file_is_self_contained_opset_18_with_symbolic_batch_height_width(hvnet_export):
    path = Path(hvnet_export.path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.onnx"]  # no external data, no leftovers
    m = onnx.load(str(path), load_external_data=False)
    assert not any(t.data_location == onnx.TensorProto.EXTERNAL for t in m.graph.initializer)
    assert max(o.version for o in m.opset_import if o.domain in ("", "ai.onnx")) >= 18
    dims = [d.dim_param or d.dim_value for d in m.graph.input[0].type.tensor_type.shape.dim]
    assert dims[1] == 3 and all(isinstance(dims[i], str) and dims[i] for i in (0, 2, 3)), dims
    assert m.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8
    assert [o.name for o in m.graph.output] == [
        "keypoints",
        "scores",
        "confidence",
        "covariance",
        "valid",
        "mask",
        "vectors",
        "heatmaps",
    ]
    # the weights are inside: the file is at least as large as the float32 parameters
    n_params = sum(p.numel() for p in tiny_hvnet().parameters())
    assert path.stat().st_size > 4 * n_params


def test_export_parity_passed_on_its_images(hvnet_export):
    rep = hvnet_export.parity
    assert rep["passed"] and rep["images"] == 3 and rep["size"] == list(SIZE)
    assert max(rep["max_abs"].values()) <= 1e-4 and set(rep["max_abs"]) == {"mask", "vectors", "heatmaps"}
    assert rep["keypoints_checked"] > 0


@pytest.mark.parametrize("size_key,batch", [("size1", 1), ("size1", 3), ("size2", 1), ("size2", 3)])
def test_onnxruntime_matches_torch_at_other_batches_and_sizes(hvnet_export, tiny_ckpt, ring_images, size_key, batch):
    model = build_model(load_checkpoint(tiny_ckpt))
    images = ring_images[size_key][:batch]
    rep = parity_check(hvnet_export.path, model, images, normalize=hvnet_export.metadata["normalize"], variant="hvnet")
    assert rep["passed"] and rep["images"] == batch
    assert max(rep["max_abs"].values()) <= 1e-4
    # keypoints equal to 0.05 px wherever the arg-max is not a near tie (and those are reproduced
    # by torch's voting on onnxruntime's own fields, checked inside parity_check)
    assert rep["near_ties"] <= 0.05 * rep["keypoints_checked"]


def test_metadata_round_trip(hvnet_export, tiny_ckpt):
    ckpt = load_checkpoint(tiny_ckpt)
    info = read_metadata(hvnet_export.path)
    np.testing.assert_array_equal(info.keypoints_3d, np.asarray(ckpt["keypoints_3d"]))
    assert info.num_keypoints == 9 and info.model_name == "HVNet" and info.variant == "keypoints"
    assert (info.obj_id, info.object_name, info.diameter_mm, info.symmetric) == (1, "docking_ring", 469.0, False)
    assert info.input_size == SIZE and info.input_format == "uint8" and info.precision == "fp32"
    np.testing.assert_allclose(info.mean, ckpt["input"]["normalize"]["mean"])
    np.testing.assert_allclose(info.std, ckpt["input"]["normalize"]["std"])
    np.testing.assert_array_equal(info.camera_K, K_TINY)
    import hvnet

    assert info.hvnet_version == hvnet.__version__
    assert info.raw["config"] == CONFIG and info.raw["metrics"] == {"add_s_recall": 0.0}
    assert info.voting == {"num_seeds": 5}
    assert info.raw["parity"]["passed"] is True
    assert info.raw["export"]["opset"] >= 18 and len(info.raw["export"]["source_sha256"]) == 64
    # the overlay box comes from the built-in ring mesh: 469 mm across, 40 mm high
    lo, hi = info.bbox_3d
    assert info.bbox_3d_source == "mesh"
    np.testing.assert_allclose(hi[:2] - lo[:2], [469.0, 469.0], atol=1.0)


def test_a_model_that_differs_fails_the_parity_check(hvnet_export, ring_images):
    other = tiny_hvnet(seed=1)  # same architecture, other weights
    with pytest.raises(ParityError, match="mask|vectors|heatmaps") as err:
        parity_check(
            hvnet_export.path,
            other,
            ring_images["size1"][:1],
            normalize=hvnet_export.metadata["normalize"],
            variant="hvnet",
        )
    assert err.value.report["passed"] is False


def test_pvnet_variant_is_stage_1_only(pvnet_export, tiny_ckpt, ring_images):
    info = read_metadata(pvnet_export.path)
    assert info.variant == "vector_field" and info.model_name == "HVNet" and info.outputs == ("mask", "vectors")
    assert info.raw["variant"] == "vector_field"  # the output contract's name (variant=pvnet asked for it)
    assert pvnet_export.parity["passed"] and max(pvnet_export.parity["max_abs"].values()) <= 1e-4
    # its stage 1 equals the HVNet checkpoint's (PVNet.from_stage1 shares it)
    model = build_model(load_checkpoint(tiny_ckpt))
    x = as_batch(ring_images["size1"][:2])
    ref = torch_reference(model, x, {"mean": info.mean, "std": info.std}, "hvnet")
    got = run_onnx(pvnet_export.path, x)
    for f in ("mask", "vectors"):
        np.testing.assert_allclose(got[f], ref[f], atol=1e-4, rtol=0)
    assert info.voting == {} or "num_hypotheses" in info.voting  # PVNet defaults (ransac_voting's) or the ckpt's


def test_int8_quantisation_of_the_dynamic_graph(hvnet_export, ring_images, tmp_path):
    """QDQ U8S8 per channel, heads fp32; calibration on 4 images; runs at two sizes and stays
    within the stated field tolerances of fp32 (random weights: keypoint shifts mean nothing)."""
    out = tmp_path / "int8.onnx"
    q = quantize_int8(hvnet_export.path, out, ring_images["size1"], progress=False)
    assert q["fp32_convs"] == 2 and q["quantized_convs"] > 30 and q["activations"] == "QUInt8"
    m = onnx.load(str(out))
    ops = {n.op_type for n in m.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    w_q = [t for t in m.graph.initializer if t.data_type == onnx.TensorProto.INT8]
    assert w_q, "weights must be int8"
    info = read_metadata(out)
    assert info.precision == "int8" and info.raw["export"]["int8"]["per_channel"] is True
    for key in ("size1", "size2"):
        x = as_batch(ring_images[key])
        a, b = run_onnx(hvnet_export.path, x), run_onnx(out, x)
        assert b["keypoints"].shape == a["keypoints"].shape
        assert np.mean(np.abs(a["mask"] - b["mask"])) <= 0.01
        assert np.mean((a["mask"] > 0.5) == (b["mask"] > 0.5)) >= 0.99
        assert np.mean(np.abs(a["vectors"] - b["vectors"])) <= 0.03
        assert np.mean(np.abs(a["heatmaps"] - b["heatmaps"])) <= 0.01


def test_export_onnx_int8_keeps_the_fp32_graph_and_reports_the_deviation(tiny_ckpt, tmp_path):
    res = export_onnx(
        tiny_ckpt,
        tmp_path / "m.onnx",
        graph=GraphOptions(precision="int8", dynamic=False),
        parity=ParityOptions(num_images=2),
        int8=Int8Options(num_calibration=3),
        progress=False,
    )
    assert res.precision == "int8" and res.path == tmp_path / "m.onnx"
    assert res.fp32_path == tmp_path / "m.fp32.onnx" and read_metadata(res.fp32_path).precision == "fp32"
    assert read_metadata(res.path).raw["parity"]["int8_vs_fp32"]["images"] == 2
    assert res.int8["mask_agreement"] >= 0.99 and res.quantization["calibration_images"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.fp32.onnx", "m.onnx"]


def test_hvnet_export_cli_fp16(tiny_ckpt, tmp_path):
    """`hvnet export` through Hydra: fp16 networks (for GPUs), checked against fp32 at 2e-2."""
    from hvnet.cli import run_hydra

    out = tmp_path / "half.onnx"
    run_hydra(
        "export",
        [
            f"ckpt={tiny_ckpt}",
            f"output={out}",
            "precision=fp16",
            "dynamic=false",
            "parity.num_images=1",
            "progress=false",
            f"hydra.run.dir={tmp_path / 'run'}",
        ],
    )
    info = read_metadata(out)
    assert info.precision == "fp16" and info.raw["parity"]["passed"]
    m = onnx.load(str(out))
    assert any(t.data_type == onnx.TensorProto.FLOAT16 for t in m.graph.initializer)
    assert {o.name: o.type.tensor_type.elem_type for o in m.graph.output}["mask"] == onnx.TensorProto.FLOAT


def test_export_bad_arguments(tiny_ckpt, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        export_onnx(tmp_path / "nope.pt", tmp_path / "x.onnx")
    for kwargs, match in (
        ({"precision": "int4"}, "precision"),
        ({"opset": 17}, "opset"),
        ({"example_batch": 1}, "example_batch"),
        ({"variant": "yolo"}, "variant"),
    ):
        with pytest.raises(ValueError, match=match):
            export_onnx(tiny_ckpt, tmp_path / "x.onnx", graph=GraphOptions(**kwargs), progress=False)
    with pytest.raises(ValueError, match="output"):
        export_onnx(tiny_ckpt, tmp_path / "x.pt", progress=False)
    with pytest.raises(ValueError, match="obj"):
        export_onnx(tiny_hvnet(), tmp_path / "x.onnx", progress=False)
    with pytest.raises(ValueError, match="obj"):
        ModelDescription(obj={"obj_id": 1, "diameter_mm": 469.0})
    # an HVNet graph from a PVNet checkpoint is refused (no confidence net)
    from hvnet.checkpoint import save_checkpoint
    from hvnet.models import PVNet
    from hvnet.pose import ObjectInfo

    pv = PVNet.from_stage1(tiny_hvnet())
    obj = ObjectInfo(obj_id=1, name="", diameter_mm=469.0, symmetric=False, keypoints_3d=pv.keypoints_3d.numpy())
    p = save_checkpoint(tmp_path / "pv.pt", pv, obj=obj, input_size=SIZE)
    with pytest.raises(ValueError, match="HVNet"):
        export_onnx(p, tmp_path / "x.onnx", graph=GraphOptions(variant="hvnet"), progress=False)
    # an unknown object without a dataset: nothing to check parity on
    with pytest.raises(ValueError, match="dataset"):
        export_onnx(p, tmp_path / "x.onnx", progress=False)
    assert not list(tmp_path.glob("*.onnx"))


def test_parity_images_from_a_bop_dataset(tmp_path):
    """`parity.dataset`: images are read from the BOP folder (here a tiny synthetic one)."""
    from hvnet.data.synth.smoke import make_smoke_dataset
    from hvnet.export import load_images

    root = make_smoke_dataset(tmp_path / "d", "docking_ring", num_images=3, width=80, height=64, sequence=False)
    images, K, where = load_images(2, obj_id=1, object_name="not_builtin", dataset=root)
    assert len(images) == 2 and images[0].shape == (64, 80, 3) and images[0].dtype == np.uint8
    assert where.endswith("test") and K.shape == (3, 3)
    with pytest.raises(FileNotFoundError):
        load_images(2, obj_id=1, object_name="not_builtin", dataset=tmp_path / "missing")


def test_graph_matches_the_model_forward_in_torch_too(tiny_ckpt, ring_images):
    """The wrapper's normalisation (one multiply-add on uint8) equals the dataset's (x/255 − mean)/std."""
    from hvnet.data.samples.dataset import normalize_image
    from hvnet.export import InferenceGraph

    model = build_model(load_checkpoint(tiny_ckpt))
    img = ring_images["size2"][0]
    g = InferenceGraph(model, "hvnet").eval()
    with torch.inference_mode():
        got = g(torch.from_numpy(img).permute(2, 0, 1)[None].contiguous())
        ref = model(normalize_image(img)[None])
    names = g.output_names
    for name in ("mask", "vectors", "heatmaps"):
        torch.testing.assert_close(got[names.index(name)], ref[name], atol=1e-5, rtol=0)
    assert json.dumps(g.voting) == json.dumps(model.voting)
