"""A regular (non-editable) wheel carries every subpackage and the Hydra configs,
and `hvnet` run from that wheel (outside the repository) finds its configs; the package
parses and runs on its oldest Python (vermin); the runtime-only install (README
"Requirements") runs `hvnet infer` without the training side's packages."""

import importlib.util
import json
import os
import re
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


#: The oldest Python the package supports: pyproject's ``requires-python`` says the same (tested below).
MIN_PYTHON = (3, 10)
#: What vermin reads: the package (the onboard runtime and the training side alike) and the examples
#: (the ROS 2 node runs on ROS 2 Humble's Python 3.10).
MIN_PYTHON_PATHS = ("hvnet", "examples")


def _too_new_reasons(path: Path) -> list[str]:
    """vermin's lines for ``path`` that name a Python 3 newer than :data:`MIN_PYTHON`."""
    import vermin

    config = vermin.Config()
    config.set_eval_annotations(True)
    config.set_verbose(2)
    config.add_exclusion("long")
    visitor = vermin.visit(path.read_text(encoding="utf-8"), config, str(path))
    if not isinstance(visitor, vermin.SourceVisitor):
        return ["does not parse as Python 3"]
    newer = re.compile(r"3\.(\d+)")
    return [
        line
        for line in visitor.output_text().splitlines()
        if any(int(m) > MIN_PYTHON[1] for m in newer.findall(line.rpartition("requires")[2]))
    ]


def test_every_module_runs_on_the_oldest_supported_python():
    """vermin's minimum version of each file (its syntax, the standard library names it uses,
    annotations evaluated) is at most :data:`MIN_PYTHON`: no ``datetime.UTC``, ``tomllib``,
    ``typing.Self``, ``except*``, ``enum.StrEnum`` … in code that a Python 3.10 machine runs."""
    import vermin

    config = vermin.Config()
    config.set_eval_annotations(True)
    # `tensor.long()` reads to vermin as Python 2's builtin `long`, which no Python 3 code can name.
    config.add_exclusion("long")
    files = sorted(f for d in MIN_PYTHON_PATHS for f in (ROOT / d).rglob("*.py"))
    assert len(files) > 50, files
    too_new = {}
    for f in files:
        visitor = vermin.visit(f.read_text(encoding="utf-8"), config, str(f))
        mins = visitor.minimum_versions() if isinstance(visitor, vermin.SourceVisitor) else visitor
        py3 = mins[1]
        if py3 is None or py3 == 0 or tuple(py3) > MIN_PYTHON:  # None / 0: no Python 3 parses it
            too_new[f.relative_to(ROOT).as_posix()] = (py3, _too_new_reasons(f))
    assert not too_new, f"needs a Python newer than {MIN_PYTHON}: {too_new}"


def test_vermin_finds_what_python_3_10_lacks():
    """The check above sees the names it is there for (so a passing check means something)."""
    import vermin

    config = vermin.Config()
    config.set_eval_annotations(True)
    for code in (
        "import tomllib\n",
        "from datetime import UTC\n",
        "from typing import Self\n",
        "from enum import StrEnum\n",
        "try:\n    pass\nexcept* ValueError:\n    pass\n",
    ):
        assert tuple(vermin.detect(code, config)[1]) >= (3, 11), code


def test_requires_python_is_the_checked_minimum():
    tomllib = pytest.importorskip("tomllib")  # the test suite itself runs on 3.11 in CI
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["requires-python"] == ">={}.{}".format(*MIN_PYTHON)
    # torch and torchvision: no upper cap, so a newer release is never downgraded by `pip install .`
    pins = {re.split(r"[<>=!~ ]", d)[0]: d for d in project["dependencies"]}
    for name in ("torch", "torchvision"):
        assert "<" not in pins[name] and "==" not in pins[name], pins[name]


#: pyproject dependencies → the import names they give (where the two differ).
_IMPORT_NAMES = {"opencv-python-headless": "cv2", "hydra-core": "hydra", "onnxruntime": "onnxruntime"}


def _requirement_names(lines) -> set[str]:
    out = set()
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if line:
            out.add(re.split(r"[<>=!~;\[ ]", line)[0].lower())
    return out


def _training_side_modules() -> list[str]:
    """Import names of the dependencies that ``requirements-runtime.txt`` does not install."""
    text = (ROOT / "pyproject.toml").read_text()
    deps = re.search(r"^dependencies = \[(.*?)^\]", text, re.S | re.M).group(1)
    full = _requirement_names(re.findall(r'^\s*"([^"]+)"', deps, re.M))
    runtime = _requirement_names((ROOT / "requirements-runtime.txt").read_text().splitlines())
    assert runtime and runtime <= full, (runtime, full)
    names = {_IMPORT_NAMES.get(n, n.replace("-", "_")) for n in full - runtime}
    return sorted(names | {"omegaconf"})  # hydra's config library: with hydra-core, not the runtime


def _load_dot_model():
    spec = importlib.util.spec_from_file_location("dot_model", ROOT / "tests/runtime/dot_model.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_runtime_only_install_runs_hvnet_infer(tmp_path):
    """What ``pip install -r requirements-runtime.txt && pip install --no-deps .`` leaves: every
    other dependency unimportable, ``hvnet --help``, ``hvnet infer --help``, the runtime's packages
    and a real ``hvnet infer`` on an ONNX file work."""
    import cv2

    blocked = _training_side_modules()
    assert {"torch", "torchvision", "hydra", "scipy", "onnx"} <= set(blocked), blocked
    dots = _load_dot_model()
    model = dots.write_dot_model(tmp_path / "dots.onnx")
    cv2.imwrite(str(tmp_path / "frame.png"), cv2.cvtColor(dots.dot_image(), cv2.COLOR_RGB2BGR))
    (tmp_path / "camera.json").write_text(json.dumps({"K": dots.K0.tolist()}))
    # The training side's packages refuse to import, as on a machine without them.
    blocker = (
        "import sys\n"
        f"BLOCKED = {blocked!r}\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in BLOCKED:\n"
        "            raise ModuleNotFoundError(f'No module named {name!r} (blocked: not a runtime dependency)')\n"
        "sys.meta_path.insert(0, Block())\n"
    )
    (tmp_path / "sitecustomize.py").write_text(blocker)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}

    def hvnet(*argv):
        return subprocess.run(
            [sys.executable, "-m", "hvnet", *argv], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120
        )

    probe = subprocess.run(
        [sys.executable, "-c", "import torch"], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=60
    )
    assert probe.returncode != 0 and "blocked" in probe.stderr  # the blocker is in force
    res = hvnet("--help")
    assert res.returncode == 0 and "infer" in res.stdout, res.stderr
    res = hvnet("infer", "--help")
    assert res.returncode == 0 and "--model" in res.stdout, res.stderr
    code = "import hvnet.runtime, hvnet.runtime.cli, hvnet.pose, hvnet.geometry, hvnet.common; print('ok')"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr
    res = hvnet("infer", "--model", model, "--image", "frame.png", "--camera", "camera.json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["status"] == "ok"
