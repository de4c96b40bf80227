"""Shared fixtures.  Real-data tests read ../shared/data/lmo (docs/ARCHITECTURE.md §2: tests/)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The repository root's parent holds shared/ (tests/conftest.py -> parents[1] is the repository root).
LMO_ROOT = (Path(__file__).resolve().parents[1] / "../shared/data/lmo").resolve()

#: Test folders whose session fixtures are expensive (tests/export traces ONNX graphs: ~50 s each):
#: under pytest-xdist (``-n 2 --dist loadgroup``, pyproject.toml) each folder's tests run on one worker,
#: so those fixtures are built once, not once per worker.
ONE_WORKER_FOLDERS = ("export", "baselines")
#: Files of those folders that share none of the folder's other session fixtures: a group of their own, so
#: that the other worker can take them (tests/export/test_export_zoom.py builds the zoom-in checkpoint and
#: its int8 export, which nothing else uses; one group made tests/export the suite's critical path).
OWN_GROUP_FILES = {("export", "test_export_zoom.py"): "export_zoom"}

#: The xdist worker's name (``gw0``…), None outside xdist.
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")


def pytest_collection_modifyitems(config, items):
    tests = Path(__file__).resolve().parent
    for item in items:
        try:
            first = Path(str(item.fspath)).resolve().relative_to(tests).parts[0]
        except ValueError:
            continue
        if first in ONE_WORKER_FOLDERS:
            group = OWN_GROUP_FILES.get((first, Path(str(item.fspath)).name), first)
            item.add_marker(pytest.mark.xdist_group(group))


#: The distributions whose versions head every test run (README "Requirements": what CI ran).
REPORTED_VERSIONS = ("torch", "torchvision", "onnxruntime", "numpy", "opencv-python-headless", "onnx", "hydra-core")


def pytest_report_header(config):
    """One line of the versions this run tests: Python, and torch's own build string (``+cpu`` /
    ``+cu…``) beside the installed distributions' versions."""
    import platform
    from importlib import metadata

    def version(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    versions = {name: version(name) for name in REPORTED_VERSIONS}
    try:
        import torch

        versions["torch"] = torch.__version__
    except ImportError:
        pass
    listed = ", ".join(f"{k} {v}" for k, v in versions.items())
    return f"hvnet versions: python {platform.python_version()}, {listed}"


def pytest_configure(config):
    """Two xdist workers on two cores: one torch thread each (two threads per worker would make four
    OpenMP threads spin-wait on two cores).  Tests that want more set it themselves."""
    if XDIST_WORKER is not None:
        import torch

        torch.set_num_threads(1)


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """The real LM-O files (BOP layout).

    A user's clone without ``../shared`` skips the real-data tests; CI (and
    ``HVNET_REQUIRE_LMO=1``) has the data and fails instead of skipping.
    """
    if not LMO_ROOT.is_dir():
        msg = f"real LM-O data not found at {LMO_ROOT}"
        if os.environ.get("HVNET_REQUIRE_LMO") == "1":
            pytest.fail(msg + " (HVNET_REQUIRE_LMO=1)")
        pytest.skip(msg)
    return LMO_ROOT


@pytest.fixture(scope="module")
def one_thread():
    """One torch intra-op thread for a module of tiny-tensor tests (on a shared 2-core
    machine two OpenMP threads spin-waiting on a busy core made them ~3x slower)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def read_only(monkeypatch):
    """``read_only(folder)``: ``folder`` (created, its contents kept) behaves as on a read-only disk.

    Its permission bits become read-only (0o555, restored after the test); for root, which
    ignores them, every ``os.mkdir`` and every ``os.open`` for writing below it fails as a
    read-only filesystem fails (``OSError`` EROFS).  ``pathlib``, ``tempfile`` and
    :mod:`hvnet.common.io` create folders and files through those two calls, so a write the
    code tries there fails as it would on the disk."""
    import errno

    folders: list[Path] = []
    real_mkdir, real_open = os.mkdir, os.open
    writing = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND

    def below(path) -> bool:
        p = Path(os.fsdecode(path)).absolute()
        return any(p == f or f in p.parents for f in folders)

    def refuse(path):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))

    def mkdir(path, *args, **kwargs):
        if below(path):
            refuse(path)
        return real_mkdir(path, *args, **kwargs)

    def open_(path, flags, *args, **kwargs):
        if flags & writing and below(path):
            refuse(path)
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setattr(os, "open", open_)
    modes: list[tuple[Path, int]] = []

    def make(folder) -> Path:
        folder = Path(folder).absolute()
        folder.mkdir(parents=True, exist_ok=True)
        for p in [folder, *(q for q in folder.rglob("*") if q.is_dir())]:
            modes.append((p, p.stat().st_mode))
            p.chmod(0o555)
        folders.append(folder)
        return folder

    yield make
    for p, mode in reversed(modes):
        p.chmod(mode)


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="session")
def load_example():
    """``load_example("onnx_consumer")``: a script of examples/ imported as a module (they are not a package)."""
    import importlib.util

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
