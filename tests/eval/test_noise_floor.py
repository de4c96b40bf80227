"""hvnet.eval.noise_floor on the real LM-O driller: exact keypoints give exact poses, noise costs recall."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from hvnet.data.io.bop import BopReader
from hvnet.data.io.sources import object_info
from hvnet.eval.noise_floor import noise_floor, object_samples

pytestmark = pytest.mark.lmo


@pytest.fixture(scope="module")
def driller(lmo_root):
    reader = BopReader(lmo_root, split="test", obj_ids=[8])
    return object_samples(reader, 8, limit=8), object_info(reader, 8)


def test_zero_noise_is_the_oracle_and_noise_lowers_the_recall(driller):
    samples, obj = driller
    rows = noise_floor(samples, obj, [0.0, 2.0, 12.0], ["weighted", "epnp"], draws=2, progress=False)
    by = {(r["sigma_px"], r["pnp"]): r for r in rows}
    for v in ("weighted", "epnp"):
        assert by[(0.0, v)]["add_s"] == 1.0 and by[(0.0, v)]["proj2d"] == 1.0  # the exact keypoints: the GT pose
        assert by[(0.0, v)]["add_median_mm"] < 2.0  # LM-O's stored rotations are not exactly orthonormal
        assert by[(12.0, v)]["add_s"] < 1.0 and by[(12.0, v)]["proj2d"] < by[(2.0, v)]["proj2d"] + 1e-9
        assert by[(12.0, v)]["add_median_mm"] > by[(2.0, v)]["add_median_mm"] > by[(0.0, v)]["add_median_mm"]
        assert by[(2.0, v)]["n"] == 2 * len(samples)
    assert by[(2.0, "weighted")]["kp_err_px"] == pytest.approx(2.0 * 1.2533, rel=1e-4)


def _script():
    path = Path(__file__).resolve().parents[2] / "scripts" / "pnp_noise_floor.py"
    spec = importlib.util.spec_from_file_location("pnp_noise_floor", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_script_prints_the_table_and_names_bad_arguments(lmo_root, capsys):
    mod = _script()
    assert mod.main(["--root", str(lmo_root), "--obj-id", "8", "--quick"]) == 0
    out = capsys.readouterr().out
    assert "| σ (px) |" in out and out.count("| weighted |") == 2 and "object 8" in out
    with pytest.raises(ValueError, match="--draws"):
        mod.main(["--root", str(lmo_root), "--obj-id", "8", "--draws", "0"])
    with pytest.raises(ValueError, match="obj_id"):
        object_samples(BopReader(lmo_root, split="test", obj_ids=[8]), 99)
