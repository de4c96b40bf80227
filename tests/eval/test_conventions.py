"""`hvnet eval`'s reference conventions: bop_toolkit's evaluation models and diameters (and clean-pvnet's
diameters on request), strict JSON with the reason of every null, and bop_toolkit's BOP19 file-name rule."""

import json
from pathlib import Path

import cv2
import numpy as np
import plyfile
import pytest
import torch

from hvnet.apps.eval import run_eval
from hvnet.common.config import load_config
from hvnet.data.io.bop import BopReader
from hvnet.data.io.linemod import LinemodReader
from hvnet.data.io.mesh import Mesh, save_mesh
from hvnet.data.synth.objects import box_mesh
from hvnet.data.synth.smoke import make_smoke_dataset
from hvnet.eval.loop import evaluate_models
from hvnet.eval.metric_objects import PVNET_LINEMOD_DIAMETERS_MM, metric_object
from hvnet.eval.records import ORACLE
from hvnet.eval.report import bop_result_name, json_ready, metrics_json, strict_json, write_reports
from hvnet.geometry import LINEMOD_K, euler_to_matrix, project
from hvnet.pose import ObjectInfo

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _strict_load(text: str):
    """json.loads that refuses NaN / Infinity (Python's json accepts them by default)."""

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def _bop_toolkit_parse(name: str) -> tuple[str, str, str]:
    """(method, dataset, split) as bop_toolkit's eval scripts read a results file name."""
    stem = Path(name).stem
    info = stem.split("_")
    dataset_info = info[1].split("-")
    return info[0], dataset_info[0], dataset_info[1]


def _ply_vertices(path: Path) -> np.ndarray:
    """The vertices of a PLY file, read here independently of hvnet's reader."""
    v = plyfile.PlyData.read(str(path))["vertex"].data
    return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)


class _PosesOnlyReader(BopReader):
    """LM-O without rendered masks (the evaluator needs only poses, K and ids here)."""

    def masks(self, image, ann):
        z = np.zeros((image.height, image.width), dtype=bool)
        return z, z


def _lmo_reader(lmo_root, obj_id, n=3):
    ids = sorted(int(p.stem) for p in (lmo_root / "test/000002/rgb").glob("*.png"))[:n]
    return _PosesOnlyReader(lmo_root, split="test", obj_ids=[obj_id], image_ids=ids)


class _ShiftedGroundTruth(torch.nn.Module):
    """The ground-truth keypoints of each sample moved by a per-keypoint offset (a wrong but solvable pose)."""

    def __init__(self, keypoints):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 1, 1)
        self.queue = [np.asarray(k, np.float32) for k in keypoints]

    def forward(self, image, vote=True):
        self.body(image)
        kp = torch.from_numpy(np.stack([self.queue.pop(0) for _ in range(image.shape[0])]))
        B, K = kp.shape[:2]
        return {
            "keypoints": kp,
            "covariance": torch.eye(2).expand(B, K, 2, 2).clone(),
            "confidence": torch.full((B, K), 0.5),
            "valid": torch.ones(B, K, dtype=torch.bool),
        }


# ----------------------------------------------------------------------------- models_eval (real LM-O)


@pytest.mark.parametrize("obj_id", [8, 11])  # driller (ADD), glue (symmetric: ADD-S)
def test_lmo_metrics_use_models_eval_like_bop_toolkit(lmo_root, obj_id):
    """On LM-O the metrics measure with models_eval/ (points and models_info.json), as bop_toolkit: ADD and
    ADD-S equal bop_toolkit's definitions computed here from the models_eval PLY, not the models/ one."""
    assert (lmo_root / "models_eval").is_dir()
    reader = _lmo_reader(lmo_root, obj_id)
    obj, mm = metric_object(reader, obj_id)
    pts_eval = _ply_vertices(lmo_root / f"models_eval/obj_{obj_id:06d}.ply")
    pts_full = _ply_vertices(lmo_root / f"models/obj_{obj_id:06d}.ply")
    info_eval = json.loads((lmo_root / "models_eval/models_info.json").read_text())[str(obj_id)]
    np.testing.assert_allclose(obj.model_points, pts_eval)
    assert obj.diameter_mm == info_eval["diameter"] and obj.symmetric == (obj_id == 11)
    assert (mm.points_folder, mm.num_points, mm.diameter_source) == (
        "models_eval",
        len(pts_eval),
        "models_eval/models_info.json",
    )
    assert len(pts_eval) != len(pts_full)

    rng = np.random.default_rng(obj_id)
    kp3d = reader.keypoints_3d(obj_id)
    shifted = [
        project(kp3d, s.K, s.R_m2c, s.t_m2c) + rng.normal(0, 4.0, (len(kp3d), 2))
        for s in (reader.get_sample(i) for i in range(len(reader)))
    ]
    res = evaluate_models(
        {"net": _ShiftedGroundTruth(shifted)}, reader, objects={obj_id: obj}, pnp="epnp", progress=False, num_examples=0
    )
    assert len(res.records) == len(reader) and all(r.success for r in res.records)
    for r in res.records:
        s = reader.get_sample(r.index)
        est, gt = pts_eval @ r.R.T + r.t, pts_eval @ s.R_m2c.T + s.t_m2c
        if obj_id == 11:  # bop_toolkit's ADI: mean over the GT points of the distance to the nearest estimate
            expected = np.mean([np.min(np.linalg.norm(est - g, axis=1)) for g in gt])
        else:  # bop_toolkit's ADD: mean distance of corresponding points
            expected = np.linalg.norm(est - gt, axis=1).mean()
        full = np.linalg.norm((pts_full @ r.R.T + r.t) - (pts_full @ s.R_m2c.T + s.t_m2c), axis=1).mean()
        assert r.add_s_err_mm == pytest.approx(expected, rel=1e-9)
        if obj_id == 8:
            assert abs(full - expected) > 1e-4 * expected  # the two point sets do give different numbers


def test_run_eval_on_lmo_records_points_and_diameters(lmo_root, tmp_path):
    out = tmp_path / "run"
    res = run_eval(
        load_config(
            "eval",
            [
                "oracle=true",
                f"data.root={lmo_root}",
                "data.obj_id=8",
                "data.max_images=2",
                f"out_dir={out}",
                "progress=false",
                "num_overlays=0",
            ],
        )
    )
    m = _strict_load((out / "metrics.json").read_text())["oracle"]
    n_eval = len(_ply_vertices(lmo_root / "models_eval/obj_000008.ply"))
    assert m["model_points"]["folder"] == "models_eval" and m["model_points"]["count"] == {"8": n_eval}
    assert m["diameters"] == {
        "source": "models_eval/models_info.json",
        "values": {"8": 261.472},
        "dataset_values": {"8": 261.472},
    }
    assert res["metrics"]["oracle"]["model_points"] == m["model_points"]
    md = (out / "metrics.md").read_text()
    assert f"Model points: `models_eval`; diameters: `models_eval/models_info.json` (obj 8: {n_eval} points" in md


# ----------------------------------------------------------------------------- eval.diameters=pvnet


def test_pvnet_diameters_on_lmo(lmo_root, tmp_path):
    for obj_id, ratio in ((11, 0.937), (10, 1.071), (8, 0.992)):  # glue, eggbox, driller
        obj, mm = metric_object(_lmo_reader(lmo_root, obj_id, n=1), obj_id, diameters="pvnet")
        assert mm.diameter_source == "pvnet" and obj.diameter_mm == mm.diameter_mm
        assert obj.diameter_mm / mm.dataset_diameter_mm == pytest.approx(ratio, abs=5e-4)
        assert mm.points_folder == "models_eval"  # the points stay bop_toolkit's
    assert PVNET_LINEMOD_DIAMETERS_MM["glue"] == pytest.approx(164.857)
    out = tmp_path / "run"
    run_eval(
        load_config(
            "eval",
            [
                "oracle=true",
                f"data.root={lmo_root}",
                "data.obj_id=11",
                "data.max_images=1",
                f"out_dir={out}",
                "progress=false",
                "num_overlays=0",
                "eval.diameters=pvnet",
            ],
        )
    )
    d = _strict_load((out / "metrics.json").read_text())["oracle"]["diameters"]
    assert d["source"] == "pvnet" and d["values"] == {"11": pytest.approx(164.857)}
    assert d["dataset_values"] == {"11": pytest.approx(175.889)}


def test_pvnet_diameters_refuse_an_object_pvnet_has_none_for(tmp_path):
    root = make_smoke_dataset(tmp_path / "ring", num_images=1)  # obj 1 is the docking ring, not LINEMOD's ape
    reader = BopReader(root, split="test")
    with pytest.raises(ValueError, match=r"eval\.diameters.*not the LINEMOD object"):
        metric_object(reader, 1, diameters="pvnet")
    with pytest.raises(ValueError, match=r"eval\.diameters"):
        metric_object(reader, 1, diameters="linemod")
    _make_linemod(tmp_path / "lm", "ring")
    with pytest.raises(ValueError, match=r"eval\.diameters=pvnet.*no diameter for object 20 \('ring'\)"):
        metric_object(LinemodReader(tmp_path / "lm", "ring", split="test", obj_id=20), 20, diameters="pvnet")
    with pytest.raises(ValueError, match=r"eval\.diameters"):
        run_eval(
            load_config(
                "eval",
                [
                    "oracle=true",
                    f"data.root={root}",
                    "data.obj_id=1",
                    f"out_dir={tmp_path / 'r'}",
                    "progress=false",
                    "eval.diameters=pvnet",
                ],
            )
        )


def test_a_bop_dataset_without_models_eval_uses_models(tmp_path):
    root = make_smoke_dataset(tmp_path / "ring", num_images=1)
    obj, mm = metric_object(BopReader(root, split="test"), 1)
    assert (mm.points_folder, mm.diameter_source) == ("models", "models/models_info.json")
    assert mm.num_points == len(obj.model_points) == mm.num_vertices


# ----------------------------------------------------------------------------- strict JSON


@pytest.fixture(scope="module")
def sequence_root(tmp_path_factory):
    return make_smoke_dataset(tmp_path_factory.mktemp("ring_seq"), num_images=4, sequence=True)


def _ring(reader) -> dict:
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


class _TooFewValid(torch.nn.Module):
    """Keypoints with only 3 valid: every PnP variant fails (too_few_keypoints)."""

    def __init__(self, k):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 1, 1)
        self.k = k

    def forward(self, image, vote=True):
        self.body(image)
        B, K = image.shape[0], self.k
        valid = torch.zeros(B, K, dtype=torch.bool)
        valid[:, :3] = True
        return {
            "keypoints": torch.full((B, K, 2), 10.0),
            "covariance": torch.eye(2).expand(B, K, 2, 2).clone(),
            "confidence": torch.full((B, K), 0.5),
            "valid": valid,
        }


def test_metrics_json_is_strict_and_says_why_a_field_is_null(sequence_root, tmp_path):
    reader = BopReader(sequence_root, split="test")
    objects = _ring(reader)
    models = {"failing": _TooFewValid(len(objects[1].keypoints_3d)), ORACLE: ORACLE}
    res = evaluate_models(models, reader, objects=objects, pnp=("epnp", "weighted"), progress=False, num_examples=0)
    res.info["odd"] = float("nan")  # eval_info.json too stays strict JSON
    write_reports(res, tmp_path)
    for name in ("metrics.json", "eval_info.json"):
        _strict_load((tmp_path / name).read_text())
    m = _strict_load((tmp_path / "metrics.json").read_text())
    fail = m["failing"]
    assert fail["num_failed"] == 4 and fail["rot_err_deg_mean"] is None and fail["trans_err_mm_median"] is None
    assert fail["nulls"]["trans_err_mm_median"] == "no successful estimate (4 of 4 PnP failed)"
    assert fail["variants"]["weighted"]["nulls"]["rot_err_deg_mean"].startswith("no successful estimate")
    assert fail["sequence"]["epnp"]["error"].startswith("only 0 successful")
    # The oracle's sequence: x/y never move, so their relative errors are null, with the paper's reason.
    table1 = m["oracle"]["sequence"]["epnp"]["table1"]
    assert table1["x"]["rel_max"] is None
    assert "offset along this axis is 0" in m["oracle"]["nulls"]["sequence.epnp.table1.x.rel_max"]
    # Every null in the file has a reason.
    for method, entry in m.items():
        for path in _null_paths(entry):
            assert _explained(entry, path), (method, path)
    md = (tmp_path / "metrics.md").read_text()
    assert "Empty cells (–, null in metrics.json):" in md
    assert "- failing, epnp: rotation" not in md and "no successful estimate (4 of 4 PnP failed)" in md


def _null_paths(entry, where=""):
    if isinstance(entry, dict):
        for k, v in entry.items():
            if k == "nulls":
                continue
            p = f"{where}.{k}" if where else k
            if v is None:
                yield p
            yield from _null_paths(v, p)
    elif isinstance(entry, list):
        for i, v in enumerate(entry):
            yield from _null_paths(v, f"{where}[{i}]")


def _explained(entry: dict, path: str) -> bool:
    """Whether ``path``'s null is explained: by the entry's top-level nulls or by its parent mapping's own."""
    if path in entry.get("nulls", {}):
        return True
    parent, _, key = path.rpartition(".")
    node = entry
    for part in parent.split(".") if parent else ():
        node = node[part]
    return key in node.get("nulls", {})


class _Broken(torch.nn.Module):
    """A method whose forward always fails: every instance is skipped for it."""

    def __init__(self):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 1, 1)

    def forward(self, image, vote=True):
        raise RuntimeError("broken on purpose")


def test_a_method_with_no_instance_has_null_variants_with_a_reason(sequence_root):
    reader = BopReader(sequence_root, split="test")
    res = evaluate_models(
        {"broken": _Broken(), ORACLE: ORACLE},
        reader,
        objects=_ring(reader),
        pnp="epnp",
        progress=False,
        indices=[0, 1],
        num_examples=0,
    )
    m = metrics_json(res)
    assert m["broken"]["variants"] == {"epnp": None} and m["broken"]["num_instances"] == 0
    assert m["broken"]["nulls"]["variants.epnp"].startswith("no instance of this method was evaluated")
    json.dumps(m, allow_nan=False)


def test_json_ready_replaces_every_non_finite_number_and_names_it():
    found = {}
    out = json_ready({"a": float("inf"), "b": [np.float32("nan"), 1.5], "c": {"d": None, "nulls": {"d": "why"}}}, found)
    assert out == {"a": None, "b": [None, 1.5], "c": {"d": None, "nulls": {"d": "why"}}}
    assert found == {"a": "infinite (inf)", "b[0]": "not a number (NaN)"}
    assert strict_json({"x": np.inf}) == '{"x": null}'


# ----------------------------------------------------------------------------- BOP19 file names


def _box_mesh() -> Mesh:
    """A 90 × 60 × 40 mm box (in metres, PVNet's unit)."""
    return box_mesh((0.0, 0.0, 0.0), (0.09, 0.06, 0.04))


def _make_linemod(root: Path, name: str, n: int = 2) -> Path:
    """A tiny PVNet-layout object folder: n 640×480 images of the box, poses in metres, test.txt = all."""
    d = root / name
    for sub in ("JPEGImages", "mask", "pose"):
        (d / sub).mkdir(parents=True)
    mesh = _box_mesh()
    save_mesh(d / f"{name}.ply", mesh)
    for i in range(n):
        R, t = euler_to_matrix([10.0 * i, 20.0, -15.0]), np.array([0.01 * i, -0.02, 0.7])
        uv = np.round(project(mesh.vertices, LINEMOD_K, R, t)).astype(np.int32)
        mask = np.zeros((480, 640), np.uint8)
        cv2.fillPoly(mask, [cv2.convexHull(uv)], 255)
        img = np.full((480, 640, 3), 30, np.uint8)
        img[mask > 0] = (200, 180, 40)
        cv2.imwrite(str(d / "JPEGImages" / f"{i:06d}.jpg"), img)
        cv2.imwrite(str(d / "mask" / f"{i:04d}.png"), np.repeat(mask[:, :, None], 3, axis=2))
        np.save(d / "pose" / f"pose{i}.npy", np.hstack([R, t[:, None]]))
    (d / "test.txt").write_text("".join(f"{i}\n" for i in range(n)))
    return d


def test_bop19_name_of_linemod_layout_data_parses_as_lm_test(tmp_path):
    _make_linemod(tmp_path / "linemod", "duck")
    out = tmp_path / "run"
    res = run_eval(
        load_config(
            "eval",
            [
                "data=linemod",
                f"data.root={tmp_path / 'linemod'}",
                "data.obj_name=duck",
                "data.split=test",
                "oracle=true",
                f"out_dir={out}",
                "progress=false",
                "num_overlays=0",
            ],
        )
    )
    (csv_file,) = (out / "bop19").iterdir()
    assert _bop_toolkit_parse(csv_file.name) == ("oracle", "lm", "test")
    assert csv_file.name == "oracle_lm-test.csv"
    rows = csv_file.read_text().splitlines()[1:]
    assert len(rows) == 2 and all(r.split(",")[2] == "9" for r in rows)  # LINEMOD duck = BOP LM obj 9
    mp = res["metrics"]["oracle"]["model_points"]
    assert mp["folder"] == "duck" and res["metrics"]["oracle"]["diameters"]["source"] == "mesh"
    # eval.diameters=pvnet accepts LINEMOD's duck (this box's 115 mm is within PVNet's 107 mm ± 20 %)
    res = run_eval(
        load_config(
            "eval",
            [
                "data=linemod",
                f"data.root={tmp_path / 'linemod'}",
                "data.obj_name=duck",
                "data.split=test",
                "oracle=true",
                f"out_dir={tmp_path / 'pv'}",
                "progress=false",
                "num_overlays=0",
                "eval.diameters=pvnet",
            ],
        )
    )
    assert res["metrics"]["oracle"]["diameters"]["values"] == {"9": pytest.approx(107.131)}


@pytest.mark.parametrize(
    "method, dataset, split, parsed",
    [
        ("hvnet", "lmo", "test", ("hvnet", "lmo", "test")),
        ("pvnet_own", "lm", "test", ("pvnet-own", "lm", "test")),
        ("onnx_model.int8", "lm", "test", ("onnx-model-int8", "lm", "test")),
        ("hvnet", "ring_seq", "train", ("hvnet", "ringseq", "train")),
        ("hvnet", "lm", "train_pbr", ("hvnet", "lm", "train")),  # split type "pbr": bop_toolkit's train_pbr
    ],
)
def test_bop19_names_parse_back_with_bop_toolkits_rule(method, dataset, split, parsed):
    name = bop_result_name(method, dataset, split)
    assert name.endswith(".csv") and _bop_toolkit_parse(name) == parsed
    with pytest.raises(ValueError, match="method"):
        bop_result_name("__", dataset, split)


def test_written_bop19_names_of_a_bop_folder_with_separators(sequence_root, tmp_path):
    reader = BopReader(sequence_root, split="test")
    res = evaluate_models(
        {ORACLE: ORACLE}, reader, objects=_ring(reader), pnp="epnp", progress=False, indices=[0], num_examples=0
    )
    paths = write_reports(res, tmp_path)
    name = paths["bop_csv_oracle"].name
    assert "_" in sequence_root.name  # "ring_seq0": an underscore that must not end the method part
    method, dataset, split = _bop_toolkit_parse(name)
    assert (method, split) == ("oracle", "test") and dataset == "".join(c for c in sequence_root.name if c.isalnum())


# ----------------------------------------------------------------------------- another object, same obj id


def _models_info_diameter(root: Path, obj_id: int = 1) -> float:
    """The object's diameter as the dataset's models_info.json says, read here without hvnet."""
    return float(json.loads((root / "models" / "models_info.json").read_text())[str(obj_id)]["diameter"])


@pytest.mark.slow
def test_a_checkpoint_of_another_object_is_refused_unless_allowed_and_then_recorded(tmp_path, capsys):
    """A docking-ring checkpoint on a shore-plug dataset (both obj 1): `hvnet eval` exits 2 naming both
    diameters; ``allow_object_mismatch=true`` evaluates and metrics.json / eval_info.json / metrics.md say so."""
    from hvnet.apps.eval import smoke_checkpoint
    from hvnet.cli import main

    ring_ckpt, ring_root = smoke_checkpoint(
        tmp_path / "ring",
        object="docking_ring",
        num_images=1,
        width=96,
        height=64,
        seed=0,
        stage1={"fc_dim": 16, "decoder_channels": [8, 8, 8, 8]},
        confidence_channels=[4, 4, 4, 4],
    )
    plug_root = make_smoke_dataset(tmp_path / "plug", "shore_plug", num_images=2, width=96, height=64)
    ring_d, plug_d = _models_info_diameter(ring_root), _models_info_diameter(plug_root)
    assert abs(ring_d - plug_d) > 0.5 * plug_d  # truly two objects
    args = [f"ckpt={ring_ckpt}", f"data.root={plug_root}", "progress=false", "num_overlays=0", "pnp=[epnp]"]
    with pytest.raises(ValueError, match="allow_object_mismatch=true") as info:
        run_eval(load_config("eval", [*args, f"out_dir={tmp_path / 'refused'}"]))
    assert f"{ring_d:.1f} mm" in str(info.value) and f"{plug_d:.1f} mm" in str(info.value)
    assert not (tmp_path / "refused" / "metrics.json").exists()
    rc = main(["eval", *args, f"out_dir={tmp_path / 'cli'}", f"hydra.run.dir={tmp_path / 'h'}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("hvnet eval: data: ") and f"{plug_d:.1f} mm" in err[0]
    with pytest.raises(ValueError, match="allow_object_mismatch: expected true or false"):
        run_eval(load_config("eval", [*args, "allow_object_mismatch=yes", f"out_dir={tmp_path / 'bad'}"]))
    # allowed: evaluated, and every report says which object the model describes
    out = tmp_path / "allowed"
    res = run_eval(load_config("eval", [*args, "allow_object_mismatch=true", f"out_dir={out}"]))
    m = _strict_load((out / "metrics.json").read_text())
    for method in ("hvnet", "pvnet"):
        mis = m[method]["object_mismatch"]
        assert mis["allowed_by"] == "allow_object_mismatch=true" and str(ring_ckpt) in mis["described_by"]
        assert mis["model_object"]["diameter_mm"] == pytest.approx(ring_d)
        assert mis["dataset_object"] == {"obj_id": 1, "diameter_mm": pytest.approx(plug_d)}
    assert res["metrics"]["hvnet"]["num_instances"] == 2
    info_json = _strict_load((out / "eval_info.json").read_text())
    assert info_json["allow_object_mismatch"] is True and info_json["object_mismatch"] == m["hvnet"]["object_mismatch"]
    assert "**Another object** (`allow_object_mismatch=true`)" in (out / "metrics.md").read_text()
    # the checkpoint on its own object's data: nothing to allow, nothing recorded
    own = tmp_path / "own"
    run_eval(load_config("eval", [*args[:1], f"data.root={ring_root}", *args[2:], f"out_dir={own}"]))
    assert "object_mismatch" not in _strict_load((own / "metrics.json").read_text())["hvnet"]
    assert _strict_load((own / "eval_info.json").read_text())["object_mismatch"] is None
