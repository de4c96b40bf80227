"""`hvnet export output=` on a location that cannot take the file: a read-only or full folder is refused
before the trace (exit 2, one line naming it); a disk that fills up during the write is one line naming
the file, and no temp file is left.  Read-only and full disks are patched (always) and, where this
process may mount one, a real tmpfs."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import subprocess

import pytest

import hvnet.export.onnx as onnx_export
from hvnet.cli import EXIT_USAGE, run_hydra
from hvnet.export import GraphOptions, ParityOptions, export_onnx


@pytest.fixture
def no_trace(monkeypatch):
    """The trace must not start: every refusal here comes before it."""

    def trace(*args, **kwargs):
        raise AssertionError("the output should have been refused before tracing")

    monkeypatch.setattr(onnx_export, "trace_onnx", trace)


@contextlib.contextmanager
def tmpfs(path, options: str):
    path.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc})")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False, capture_output=True)


def test_a_read_only_folder_is_refused_before_the_trace(tiny_ckpt, tmp_path, monkeypatch, no_trace, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(ro) else real_access(p, mode))
    with pytest.raises(ValueError, match=rf"output: cannot write in {ro} \(a read-only disk or folder\)"):
        export_onnx(tiny_ckpt, ro / "sub" / "m.onnx", progress=False)  # a folder still to be made: its parent
    code = run_hydra(
        "export", [f"ckpt={tiny_ckpt}", f"output={ro / 'm.onnx'}", "progress=false", f"hydra.run.dir={tmp_path / 'h'}"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_USAGE and len(err) == 1 and err[0].startswith("hvnet export: output: cannot write in"), err
    (tmp_path / "d.onnx").mkdir()
    (tmp_path / "f").write_text("a file")
    for bad, match in ((tmp_path / "d.onnx", "is a directory"), (tmp_path / "f" / "m.onnx", "is a file, not a dir")):
        with pytest.raises(ValueError, match=match):
            export_onnx(tiny_ckpt, bad, progress=False)


def test_a_read_only_tmpfs_is_refused_before_the_trace(tiny_ckpt, tmp_path, no_trace):
    with tmpfs(tmp_path / "ro", "size=1m,ro") as ro:
        with pytest.raises(ValueError, match="read-only"):
            export_onnx(tiny_ckpt, ro / "m.onnx", progress=False)


def test_a_full_folder_is_refused_before_the_trace(tiny_ckpt, tmp_path, monkeypatch, no_trace):
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=100_000))
    with pytest.raises(ValueError, match=rf"output: {tmp_path} has 0\.1 MB free, the export of m\.onnx needs about"):
        export_onnx(tiny_ckpt, tmp_path / "m.onnx", progress=False)
    monkeypatch.undo()
    with tmpfs(tmp_path / "small", "size=64k") as small:
        with pytest.raises(ValueError, match="MB free, the export of m.onnx needs about"):
            export_onnx(tiny_ckpt, small / "m.onnx", graph=GraphOptions(precision="int8"), progress=False)
        assert os.listdir(small) == []


@pytest.mark.slow
def test_a_disk_that_fills_up_during_the_write_is_one_line_and_leaves_no_temp_file(tiny_ckpt, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real = onnx_export.atomic_write

    def fills_up(path, write, binary=True):  # the checked graph's write runs out of space half-way
        if path.name != "m.onnx":
            return real(path, write, binary)

        def half(f):
            f.write(b"\0" * 1000)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        return real(path, half, binary)

    monkeypatch.setattr(onnx_export, "atomic_write", fills_up)
    with pytest.raises(ValueError, match=rf"(?i)output: cannot write {out / 'm.onnx'}: no space left on"):
        export_onnx(
            tiny_ckpt,
            out / "m.onnx",
            graph=GraphOptions(dynamic=False),
            parity=ParityOptions(num_images=1),
            progress=False,
        )
    assert os.listdir(out) == []  # neither the unchecked graph nor a temp file
