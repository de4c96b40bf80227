"""`hvnet infer` on damaged, mismatched or missing input and on full disks: one line naming the file
and the fix, exit code 2 (or a warning where the frames read are still good), and nothing of the
user's lost — no unreadable file left, the results already printed kept.

Full disks are made two ways: a patched write (always), and a real 64 kB tmpfs where this process
may mount one (root; skipped elsewhere).  The model is tests/runtime/dot_model.py's hand-made
whole-frame graph (96x128 frames, its camera K0 stored)."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import subprocess

import cv2
import numpy as np
import pytest
from dot_model import K0, SIZE, dot_image, scale_camera, write_dot_model

from hvnet.runtime.cli import EXIT_NO_POSE, EXIT_OK, EXIT_USAGE, jpeg_truncated, main


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_dot_model(tmp_path_factory.mktemp("faults") / "dots.onnx")


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def write_png(path, rgb) -> str:
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return str(path)


def write_camera(path, K) -> str:
    path.write_text(json.dumps({"K": np.asarray(K).tolist()}))
    return str(path)


def frames_folder(path, n: int = 3):
    path.mkdir()
    for i in range(n):
        write_png(path / f"{i}.png", dot_image())
    return path


@contextlib.contextmanager
def tmpfs(path, size: str = "64k"):
    """A small RAM disk at ``path`` (skips the test where it cannot be mounted)."""
    path.mkdir()
    try:
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True, capture_output=True
        )
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc})")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False, capture_output=True)


def fill(folder, leave: int = 0) -> None:
    """Fill ``folder``'s disk, leaving about ``leave`` bytes."""
    free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
    with open(folder / "filler", "wb") as f:
        with contextlib.suppress(OSError):
            f.write(b"\0" * max(0, free - leave))
            f.flush()


# ----------------------------------------------------------------------------- a camera for another size


def test_a_camera_for_another_image_size_is_refused_naming_both_sizes(model, capsys, tmp_path):
    image = write_png(tmp_path / "f.png", dot_image())
    cam = write_camera(tmp_path / "cam640.json", scale_camera(K0, 5.0))  # a 480x640 camera on a 96x128 frame
    code, out, err = run(capsys, "--model", model, "--image", image, "--camera", cam)
    assert code == EXIT_USAGE and out == ""
    assert re.search(r"--camera .*cam640\.json: K: .*outside this 96x128 image.*480x640", err), err
    # every frame of a stream: the first frame's K for a later frame of another size is refused there
    folder = frames_folder(tmp_path / "mixed", 2)
    write_png(folder / "2.png", cv2.resize(dot_image(), (256, 192), interpolation=cv2.INTER_NEAREST))
    code, out, err = run(
        capsys, "--model", model, "--images", folder, "--camera", write_camera(tmp_path / "k.json", K0)
    )
    assert code == EXIT_USAGE and [json.loads(x)["frame"] for x in out.splitlines()] == ["0.png", "1.png"]
    assert "frame 2 (2.png): --camera" in err and "this frame is 192x256, the first was 96x128" in err
    code, out, err = run(capsys, "--model", model, "--images", folder, "--camera", cam)
    assert code == EXIT_USAGE and out == "" and "frame 0 (0.png)" in err and "480x640" in err


def test_a_1x1_image_is_too_small_not_a_camera_problem(model, capsys, tmp_path):
    tiny = write_png(tmp_path / "tiny.png", np.zeros((1, 1, 3), np.uint8))
    for extra in ([], ["--camera", write_camera(tmp_path / "k.json", K0)]):
        code, out, err = run(capsys, "--model", model, "--image", tiny, *extra)
        assert code == EXIT_USAGE and out == ""
        assert "image size 1x1 is smaller than the model's minimum (16 px" in err and "pass" not in err, err


# ----------------------------------------------------------------------------- damaged images and videos


def jpeg_bytes(rgb) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def test_jpeg_truncated_finds_the_end_marker_of_the_image_data():
    rng = np.random.default_rng(0)
    data = jpeg_bytes((rng.random((64, 80, 3)) * 255).astype(np.uint8))
    assert not jpeg_truncated(data) and not jpeg_truncated(data + b"appended video bytes")
    for cut in (3, 100, len(data) // 2, len(data) - 1):
        assert jpeg_truncated(data[:cut]), cut
    # an EXIF thumbnail's own end marker (FF D9, before the image's start of scan) does not count
    thumb = jpeg_bytes(np.full((8, 8, 3), 128, np.uint8))
    app1 = b"Exif\0\0" + thumb
    with_thumb = data[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + data[2:]
    assert cv2.imdecode(np.frombuffer(with_thumb, np.uint8), cv2.IMREAD_COLOR).shape == (64, 80, 3)
    assert not jpeg_truncated(with_thumb) and jpeg_truncated(with_thumb[: len(with_thumb) // 2 + len(app1)])


def test_a_truncated_jpeg_is_refused_as_damaged(model, capsys, tmp_path):
    data = jpeg_bytes(dot_image())
    bad = tmp_path / "cut.jpg"
    bad.write_bytes(data[: len(data) * 2 // 3])
    assert cv2.imread(str(bad)) is not None  # OpenCV decodes it (grey where the data is missing)
    code, out, err = run(capsys, "--model", model, "--image", bad)
    assert code == EXIT_USAGE and out == ""
    assert re.search(r"cut\.jpg is damaged: its JPEG data stops before the end-of-image marker", err), err
    # in a stream: the frames before it keep their lines, the stream stops at it
    folder = frames_folder(tmp_path / "frames", 2)
    (folder / "2.jpg").write_bytes(bad.read_bytes())
    code, out, err = run(capsys, "--model", model, "--images", folder)
    assert code == EXIT_USAGE and len(out.splitlines()) == 2
    assert "frame 2 (2.jpg): image:" in err and "is damaged" in err
    # a truncated PNG (OpenCV cannot decode it) is named as damaged too
    png = (tmp_path / "f.png").write_bytes(cv2.imencode(".png", dot_image())[1].tobytes()[:200]) and tmp_path / "f.png"
    code, _, err = run(capsys, "--model", model, "--image", png)
    assert code == EXIT_USAGE and "f.png is damaged: OpenCV cannot decode this PNG file" in err


def write_video(path, frames, fourcc: str = "MJPG") -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 5.0, (SIZE[1], SIZE[0]))
    assert w.isOpened()
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    w.release()


def frames_read(path) -> tuple[int, int]:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    return n, int(cap.get(cv2.CAP_PROP_FRAME_COUNT))


def test_a_truncated_video_says_where_it_ended_and_what_its_header_promised(model, capsys, tmp_path):
    rng = np.random.default_rng(1)  # noise on the dots: big frames, so a cut loses whole frames
    frames = [np.maximum(dot_image(), (rng.random((*SIZE, 3)) * 60).astype(np.uint8)) for _ in range(8)]
    full, cut = tmp_path / "full.avi", tmp_path / "cut.avi"
    write_video(full, frames)
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    n, promised = frames_read(cut)
    assert promised == 8 and 0 < n < 8
    code, out, err = run(capsys, "--model", model, "--video", cut)
    assert code in (EXIT_OK, EXIT_NO_POSE) and len(out.splitlines()) == n
    assert f"the stream ended after frame {n - 1} ({n} frames read), but its header promises 8 frames" in err, err
    code, out, err = run(capsys, "--model", model, "--video", full)  # the whole file: no warning
    assert len(out.splitlines()) == 8 and "warning" not in err


def test_a_video_without_frames_is_a_usage_error(model, capsys, tmp_path):
    empty = tmp_path / "empty.avi"
    write_video(empty, [])
    code, out, err = run(capsys, "--model", model, "--video", empty)
    assert code == EXIT_USAGE and out == "" and re.search(r"--video: no frames in .*empty\.avi", err), err


# ----------------------------------------------------------------------------- full disks


class _DroppingWriter:
    """cv2.VideoWriter that silently drops every frame after the first ``keep`` (as on a full disk)."""

    keep = 1

    def __init__(self, *args):
        self.inner, self.n = _REAL_WRITER(*args), 0

    def isOpened(self):  # noqa: N802 - OpenCV's name
        return self.inner.isOpened()

    def write(self, frame):
        self.n += 1
        if self.n <= self.keep:
            self.inner.write(frame)

    def release(self):
        self.inner.release()


_REAL_WRITER = cv2.VideoWriter


def check_overlay_refused(code, out, err, folder, name="over.avi", frames=3):
    assert code == EXIT_USAGE and len(out.splitlines()) == frames  # the lines are kept
    assert re.search(rf"--overlay-video: .*{name}: only \d of its {frames} frames could be written", err), err
    assert name not in os.listdir(folder) and not [p for p in os.listdir(folder) if ".writing" in p]


def test_overlay_video_that_the_disk_cuts_short_is_an_error_and_removed(model, capsys, tmp_path, monkeypatch):
    folder = frames_folder(tmp_path / "frames")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    monkeypatch.setattr(cv2, "VideoWriter", _DroppingWriter)
    code, out, err = run(capsys, "--model", model, "--images", folder, "--overlay-video", out_dir / "over.avi")
    check_overlay_refused(code, out, err, out_dir)
    monkeypatch.undo()
    code, out, err = run(capsys, "--model", model, "--images", folder, "--overlay-video", out_dir / "over.avi")
    assert code == EXIT_OK and frames_read(out_dir / "over.avi")[0] == 3 and os.listdir(out_dir) == ["over.avi"]


def test_overlay_video_on_a_full_tmpfs(model, capsys, tmp_path):
    folder = frames_folder(tmp_path / "frames")
    with tmpfs(tmp_path / "disk") as disk:
        fill(disk, leave=6000)
        code, out, err = run(capsys, "--model", model, "--images", folder, "--overlay-video", disk / "over.avi")
        check_overlay_refused(code, out, err, disk)
        assert "MB free on its disk" in err


def _no_space_line(err: str, path) -> bool:
    """One ``--json`` line that says the disk is full and names the file (the atomic write of one image also
    gives the free space: hvnet.common.io.NoSpaceError)."""
    line = err.strip()
    return "\n" not in line and "--json: " in line and "no space left on" in line.lower() and line.endswith(f": {path}")


def test_json_on_a_full_disk_names_the_file_and_keeps_the_result(model, capsys, tmp_path, monkeypatch):
    image = write_png(tmp_path / "f.png", dot_image())
    r = tmp_path / "r.json"
    r.write_text("earlier result\n")
    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    code, out, err = run(capsys, "--model", model, "--image", image, "--json", r)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert code == EXIT_USAGE and json.loads(out)["status"] == "ok"  # the pose is on stdout
    assert _no_space_line(err, r), err
    assert r.read_text() == "earlier result\n" and sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "r.json"]


def test_stream_json_on_a_full_disk_keeps_whole_lines(model, capsys, tmp_path, monkeypatch):
    folder = frames_folder(tmp_path / "frames")
    r = tmp_path / "r.jsonl"
    real_write = os.write
    budget = {"left": None}

    def write(fd, data):  # the disk fills up inside the second line
        if os.readlink(f"/proc/self/fd/{fd}") != str(r):
            return real_write(fd, data)
        if budget["left"] is None:
            budget["left"] = len(data) + 100
        if budget["left"] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = real_write(fd, bytes(data[: budget["left"]]))
        budget["left"] -= n
        return n

    monkeypatch.setattr(os, "write", write)
    code, out, err = run(capsys, "--model", model, "--images", folder, "--json", r)
    monkeypatch.undo()
    assert code == EXIT_USAGE and len(out.splitlines()) == 2  # the frame whose line did not fit stops the stream
    assert _no_space_line(err, r), err
    assert r.read_text() == out.splitlines()[0] + "\n"  # whole lines only


def test_json_on_a_full_tmpfs(model, capsys, tmp_path):
    image = write_png(tmp_path / "f.png", dot_image())
    with tmpfs(tmp_path / "disk") as disk:
        fill(disk)
        code, out, err = run(capsys, "--model", model, "--image", image, "--json", disk / "r.json")
        assert code == EXIT_USAGE and json.loads(out)["status"] == "ok", err
        assert _no_space_line(err, disk / "r.json"), err
        assert os.listdir(disk) == ["filler"]  # no temp file left
        folder = frames_folder(tmp_path / "frames")
        code, out, err = run(capsys, "--model", model, "--images", folder, "--json", disk / "r.jsonl")
        assert code == EXIT_USAGE and len(out.splitlines()) == 1, err
        assert _no_space_line(err, disk / "r.jsonl"), err
        assert (disk / "r.jsonl").read_text() == ""  # no part of a line
