"""The PnP variant a file recommends (metadata ``pnp``): written by the export from its own ``pnp``, else
the training config's, else ``weighted``; read by the runtime as its default; older files without it are
``weighted``; a name the reference consumer does not implement is refused.  The ransac pipeline itself:
tests/runtime/test_runtime_pnp_choice.py."""

from __future__ import annotations

import onnx
import pytest

from hvnet.export.onnx import _recommended_pnp
from hvnet.pose import PNP_VARIANTS
from hvnet.runtime import PoseEstimator
from hvnet.runtime.metadata import read_metadata

pytestmark = pytest.mark.slow


def _with_pnp(src, dst, value):
    """A copy of the exported file ``src`` whose metadata ``pnp`` is ``value`` (None: the entry removed)."""
    m = onnx.load(str(src))
    props = [p for p in m.metadata_props if p.key != "pnp"]
    del m.metadata_props[:]
    m.metadata_props.extend(props)
    if value is not None:
        entry = m.metadata_props.add()
        entry.key, entry.value = "pnp", value
    onnx.save(m, str(dst))
    return dst


def test_the_export_takes_the_pnp_from_its_argument_then_the_training_config_then_weighted():
    assert _recommended_pnp(None, {"pnp": "ransac"}) == "ransac"
    assert _recommended_pnp("epnp", {"pnp": "ransac"}) == "epnp"  # the export's own setting wins
    assert _recommended_pnp(None, {}) == "weighted" and _recommended_pnp(None, None) == "weighted"
    with pytest.raises(ValueError, match="^pnp: unknown PnP variant 'bogus'"):
        _recommended_pnp("bogus", {})
    with pytest.raises(ValueError, match="the checkpoint's config pnp: unknown PnP variant 'nope'"):
        _recommended_pnp(None, {"pnp": "nope"})


def test_the_file_names_its_pnp_and_the_runtime_defaults_to_it(zoom_export, tmp_path):
    """The tiny checkpoint's config names no pnp: its file says weighted.  A file that says ransac gets the
    ransac spec by default and the weighted one when asked; a file without the entry (older) is weighted;
    an unknown name is refused when the file is read, naming the file and the entry."""
    assert zoom_export.metadata["pnp"] == "weighted"
    fp32 = zoom_export.fp32_path
    assert read_metadata(fp32).pnp == "weighted"
    ransac = _with_pnp(fp32, tmp_path / "ransac.onnx", "ransac")
    assert read_metadata(ransac).pnp == "ransac"
    assert PoseEstimator(ransac, threads=1).pnp_spec == PNP_VARIANTS["ransac"]
    assert PoseEstimator(ransac, threads=1, pnp="weighted").pnp_spec == PNP_VARIANTS["weighted"]
    old = _with_pnp(fp32, tmp_path / "old.onnx", None)
    assert PoseEstimator(old, threads=1).pnp_spec == PNP_VARIANTS["weighted"]
    bad = _with_pnp(fp32, tmp_path / "bad.onnx", "bogus")
    with pytest.raises(ValueError, match=r"bad\.onnx: metadata pnp: unknown PnP variant 'bogus'"):
        read_metadata(bad)


def test_the_consumer_refuses_a_pnp_it_does_not_implement(zoom_export, load_example, tmp_path):
    consumer = load_example("onnx_consumer")
    path = _with_pnp(zoom_export.fp32_path, tmp_path / "sq.onnx", "sqpnp")
    with pytest.raises(consumer.InputError, match=r"sq\.onnx names the PnP variant 'sqpnp'"):
        consumer.Model(path)


def test_the_export_writes_the_recipes_pnp_for_the_models_own_graph_only(tmp_path):
    """A checkpoint trained with pnp=ransac: its keypoints file says ransac; its stage 1 exported as a PVNet
    (vector-field) file says weighted (PVNet's uncertainty-driven PnP: the recipe chose for HVNet's
    keypoints), unless the export names one."""
    from tiny_export_model import CONFIG, K_TINY, SIZE, ring_object, tiny_hvnet

    from hvnet.checkpoint import save_checkpoint
    from hvnet.export import GraphOptions, ParityOptions, export_onnx

    ckpt = save_checkpoint(
        tmp_path / "ransac.pt",
        tiny_hvnet(),
        obj=ring_object(),
        input_size=SIZE,
        camera_K=K_TINY,
        config=dict(CONFIG, pnp="ransac"),
    )
    common = dict(parity=ParityOptions(num_images=1), progress=False)
    own = export_onnx(ckpt, tmp_path / "own.onnx", graph=GraphOptions(dynamic=False), **common)
    assert own.metadata["pnp"] == "ransac" and read_metadata(own.path).pnp == "ransac"
    pv = GraphOptions(variant="vector_field", dynamic=False)
    assert export_onnx(ckpt, tmp_path / "pv.onnx", graph=pv, **common).metadata["pnp"] == "weighted"
    assert export_onnx(ckpt, tmp_path / "pv2.onnx", graph=pv, pnp="sqpnp", **common).metadata["pnp"] == "sqpnp"
    # a whole-frame file carries no surface points for the mask fit: refused before any work, naming the way out
    with pytest.raises(ValueError, match=r"^pnp: 'weighted_mask' fits the pose to the network's mask.*pnp=weighted"):
        export_onnx(ckpt, tmp_path / "mask.onnx", graph=GraphOptions(dynamic=False), pnp="weighted_mask", **common)
    assert not (tmp_path / "mask.onnx").exists()


def test_a_zoom_file_with_its_meshs_surface_points_runs_the_mask_fit(zoom_export):
    """The zoom-in file's tracking points come from the ring's mesh: the runtime takes weighted_mask for it
    (what the fit then does: tests/runtime/test_zoom_runtime.py, tests/geometry/test_maskfit.py)."""
    fp32 = zoom_export.fp32_path
    assert read_metadata(fp32).raw["track_points_source"] == "mesh"
    est = PoseEstimator(fp32, threads=1, pnp="weighted_mask")
    assert est.pnp_spec == PNP_VARIANTS["weighted_mask"]
