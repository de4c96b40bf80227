"""A regular (non-editable) wheel carries every subpackage and the Hydra configs,
and `hvnet` run from that wheel (outside the repository) finds its configs."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (whl,) = out.glob("hvnet-*.whl")
    return whl


def test_wheel_holds_every_module_and_config(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "hvnet").rglob("*.py")}
    missing = sorted(m for m in modules if m not in names)
    assert not missing, f"not in the wheel (add the package to pyproject's packages list): {missing}"
    configs = {
        "hvnet/configs/" + p.relative_to(ROOT / "configs").as_posix() for p in (ROOT / "configs").rglob("*.yaml")
    }
    assert configs and configs <= names, sorted(configs - names)
    assert "hvnet/configs/__init__.py" in names
    assert not any(n.startswith(("tests/", "configs/", "examples/", "onnx_consumer")) for n in names)


def test_configs_resolve_from_the_installed_wheel(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = (
        "import hvnet, hvnet.configs\n"
        f"assert hvnet.__file__.startswith({str(site)!r}), hvnet.__file__\n"
        "from hydra import compose, initialize_config_module\n"
        "with initialize_config_module(config_module='hvnet.configs', version_base='1.3'):\n"
        "    cfg = compose(config_name='bench')\n"
        "print(cfg.geometry.epnp.num_points)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "9"
    # The console entry point itself, through Hydra's pkg:// search path.
    res = subprocess.run(
        [sys.executable, "-m", "hvnet", "bench", "--cfg", "job", "geometry.epnp.num_points=12"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "num_points: 12" in res.stdout
