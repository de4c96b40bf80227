"""`hvnet beacon` at its smallest setting through the real CLI path, and the no-torch rule."""

import json
import subprocess
import sys

import pytest

from hvnet.baselines.lv.config import BeaconConfig
from hvnet.cli import main
from hvnet.common.config import load_config


@pytest.mark.slow  # ~6 s: Hydra start-up plus 9 small jobs
def test_beacon_smoke_run(tmp_path):
    out = tmp_path / "run"
    rc = main(["beacon", "smoke=true", "workers=1", "progress=false", f"hydra.run.dir={out}"])
    assert rc == 0
    data = json.loads((out / "results.json").read_text())
    s = data["summary"]
    t1 = s["table1"]["rows"]
    assert len(t1) == 1 and t1[0]["N_P"] == 6 and 0.0 <= t1[0]["eta_L"] <= 100.0
    for row in s["table2"]["rows"]:
        assert row["valid"]["L-V exact"] == 4
        assert abs(row["methods"]["L-V exact"]["theta"] - row["true"]["theta"]) < 3.0
        assert abs(row["methods"]["L-V exact"]["phi"]) < 1.0
    for row in s["table3"]["rows"]:
        assert abs(row["methods"]["L-V"]["phi"] - row["true"]["phi"]) < 1.0
    assert {r["true"]["psi"] for r in s["extension"]["rows"]} == {-10.0, 10.0}
    tables = (out / "tables.md").read_text()
    for published in ("91.38", "19.126", "10.690", "(19.281, -18.633)", "9.132"):  # the paper's numbers beside ours
        assert published in tables
    for name in ("table1", "fig7", "table2", "table3", "table4", "fig9", "extension", "frames"):
        assert (out / f"beacon_{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data["raw"]) == 9 and all("example" not in r for r in data["raw"])  # image crops stay out


def test_config_checks():
    with pytest.raises(ValueError, match="tables: unknown"):
        BeaconConfig.from_mapping(load_config("beacon", ["tables=[table9]", "out_dir=x"]))
    with pytest.raises(ValueError, match="missing"):
        BeaconConfig.from_mapping({"seed": 0})
    with pytest.raises(ValueError, match="fx = fy"):
        BeaconConfig.from_mapping(load_config("beacon", ["camera.fy=600.0", "out_dir=x"]))
    with pytest.raises(ValueError, match="table1.frames"):
        BeaconConfig.from_mapping(load_config("beacon", ["table1.frames=0", "out_dir=x"]))
    c = BeaconConfig.from_mapping(load_config("beacon", ["smoke=true", "out_dir=x"]))
    assert c.table1.frames == 6 and c.table2 == (20.0, -20.0) and c.K[0, 0] == 615.0 and c.workers == 2


def test_baselines_do_not_import_torch():
    code = (
        "import sys, pkgutil, importlib, numpy as np\n"
        "import hvnet.baselines.lv as lv\n"
        "for m in pkgutil.iter_modules(lv.__path__):\n"
        "    importlib.import_module('hvnet.baselines.lv.' + m.name)\n"
        "from hvnet.baselines.lv.sim import PlugScene, plug_rotation\n"
        "from hvnet.baselines.lv.pipeline import estimate_frame\n"
        "K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])\n"
        "out = PlugScene(K, 640, 480).render(plug_rotation(20, 5), np.array([0, 0, 700.0]), True,"
        " np.zeros((480, 640, 3), np.uint8))\n"
        "est = estimate_frame(out['rgb'], out['depth'], out['mask'], K)\n"
        "assert est.lv['exact'].ok, est.lv['exact'].status\n"
        "heavy = [m for m in ('torch', 'torchvision') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
