"""`hvnet infer --video` on live sources and the frame's time: a camera index, a device path and a
URL go to OpenCV's VideoCapture; every stream line carries ``timestamp_s``; a source that cannot be
opened is one line (exit 2); end of stream and Ctrl-C end cleanly with every output whole.

Live sources are simulated: ``cv2.VideoCapture`` is replaced by a fake camera for the sources the
test names (every other source, e.g. the overlay video's read-back, gets OpenCV's own), and the
runtime's clock by one the fake advances by a fixed step per frame read.  The model is
tests/runtime/zoom_dot_model.py's hand-made zoom-in graph."""

from __future__ import annotations

import json
import os
import signal

import cv2
import numpy as np
import pytest
from zoom_dot_model import FRAME, R1, T1, write_zoom_dot_model, zoom_frame

import hvnet.runtime.cli as cli
from hvnet.geometry import euler_to_matrix
from hvnet.runtime.cli import EXIT_INTERRUPTED, EXIT_NO_POSE, EXIT_OK, EXIT_USAGE, main, video_source

REAL_CAPTURE = cv2.VideoCapture
FPS = 5.0
STEP_S = 0.04  # the fake camera's time between frames


def frames() -> list[np.ndarray]:
    """A pose, another, an empty frame (lost), the other again (re-localised), a small move (tracked)."""
    R2, t2 = euler_to_matrix([3.0, -4.0, 20.0]), T1 + np.array([8.0, 5.0, 20.0])
    black = np.zeros((*FRAME, 3), np.uint8)
    return [zoom_frame(), zoom_frame(R2, t2), black, zoom_frame(R2, t2), zoom_frame(R1, T1 + [10.0, 0.0, 0.0])]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_zoom_dot_model(tmp_path_factory.mktemp("live") / "zoom.onnx")


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def lines_of(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines()]


class FakeCamera:
    """A live source: ``frames`` (RGB) one per read, then ``end``: ``"eof"`` (read gives False),
    ``"interrupt"`` (read raises KeyboardInterrupt) or ``"sigint"`` (a real SIGINT to this process
    while the frame at ``sigint_at`` is read); ``opens`` False: never opened."""

    def __init__(self, frames, end="eof", opens=True, clock=None, sigint_at=None):
        self.frames, self.end, self.opens, self.clock, self.sigint_at = list(frames), end, opens, clock, sigint_at
        self.read_count, self.released = 0, False

    def isOpened(self):  # noqa: N802 - OpenCV's name
        return self.opens

    def get(self, prop):
        return {cv2.CAP_PROP_FRAME_COUNT: -1.0, cv2.CAP_PROP_FPS: 0.0}.get(prop, 0.0)

    def read(self):
        if self.clock is not None:
            self.clock["now"] += STEP_S
        i, self.read_count = self.read_count, self.read_count + 1
        if i == self.sigint_at:
            os.kill(os.getpid(), signal.SIGINT)
        if i < len(self.frames):
            return True, cv2.cvtColor(self.frames[i], cv2.COLOR_RGB2BGR)
        if self.end == "interrupt":
            raise KeyboardInterrupt
        return False, None

    def release(self):
        self.released = True


@pytest.fixture
def camera(monkeypatch):
    """``install(source, **fake)``: VideoCapture(source) gives a FakeCamera, others OpenCV's;
    returns (the fake, the sources VideoCapture was called with, the clock)."""
    clock = {"now": 100.0}
    monkeypatch.setattr(cli, "_clock", lambda: clock["now"])

    def install(source, frames_=(), **kw):
        fake, calls = FakeCamera(frames_, clock=clock, **kw), []

        def capture(src, *args):
            calls.append(src)
            return fake if src == source and type(src) is type(source) else REAL_CAPTURE(src, *args)

        monkeypatch.setattr(cv2, "VideoCapture", capture)
        return fake, calls, clock

    return install


def test_video_source_kinds(tmp_path):
    assert video_source("0") == ("camera", 0) and video_source("12") == ("camera", 12)
    assert video_source("/dev/video0") == ("device", "/dev/video0")
    assert video_source("/dev/null") == ("device", "/dev/null")  # a character device
    for url in ("rtsp://cam.local:554/stream", "http://host/mjpg", "https://host/a.mp4", "udp://@:5000"):
        assert video_source(url) == ("url", url)
    for path in ("clip.avi", "./0", str(tmp_path / "x.mp4"), "-1"):
        assert video_source(path) == ("file", path)


def test_a_video_file_gives_its_stream_position(model, capsys, tmp_path):
    video = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (FRAME[1], FRAME[0]))
    assert w.isOpened()
    for f in frames()[:4]:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    w.release()
    code, out, err = run(capsys, "--model", model, "--video", video, "--json", tmp_path / "r.jsonl")
    assert code in (EXIT_OK, EXIT_NO_POSE) and err == "", err  # MJPG is lossy: the dots' colours may not survive
    lines = lines_of(out)
    np.testing.assert_allclose([d["timestamp_s"] for d in lines], np.arange(4) / FPS, atol=1e-6)
    assert lines_of((tmp_path / "r.jsonl").read_text()) == lines
    # a folder of images has no clock: the key is there, null
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames()[:2]):
        cv2.imwrite(str(folder / f"{i}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    code, out, _ = run(capsys, "--model", model, "--images", folder)
    assert code == EXIT_OK and [d["timestamp_s"] for d in lines_of(out)] == [None, None]


def test_a_camera_index_streams_until_its_end_with_tracking(model, camera, capsys, tmp_path):
    fake, calls, _ = camera(0, frames())
    over, r = tmp_path / "over.avi", tmp_path / "r.jsonl"
    code, out, err = run(
        capsys, "--model", model, "--video", "0", "--track", "--json", r, "--overlay-video", over, "--no-progress"
    )
    assert code == EXIT_OK, err
    assert calls[0] == 0 and type(calls[0]) is int  # "0" is the camera index, not a file name
    lines = lines_of(out)
    assert [d["index"] for d in lines] == [0, 1, 2, 3, 4] and [d["frame"] for d in lines] == [0, 1, 2, 3, 4]
    assert [d["status"] for d in lines] == ["ok", "ok", "no_object", "ok", "ok"]
    assert [d["tracked"] for d in lines] == [False, True, True, False, True]  # --track follows a live source
    # the time since the stream opened, as each frame was read: the fake clock's steps
    np.testing.assert_allclose([d["timestamp_s"] for d in lines], STEP_S * np.arange(1, 6), atol=1e-9)
    assert lines_of(r.read_text()) == lines
    assert cli._count_frames(over) == 5 and fake.released
    assert "--video 0: the stream ended after 5 frames" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("end", ["interrupt", "sigint"])
def test_ctrl_c_ends_a_live_stream_with_its_outputs_whole(model, camera, capsys, tmp_path, end):
    """KeyboardInterrupt out of a read, or a real SIGINT while a frame is read (that frame is still
    finished): the lines so far printed and in --json, the overlay video holding them, exit 0."""
    url = "rtsp://cam.local:554/stream"
    kept = 3
    fake, _, _ = camera(url, frames()[:kept] if end == "interrupt" else frames(), end=end, sigint_at=kept - 1)
    over, r = tmp_path / "over.avi", tmp_path / "r.jsonl"
    before = signal.getsignal(signal.SIGINT)
    code, out, err = run(capsys, "--model", model, "--video", url, "--track", "--json", r, "--overlay-video", over)
    assert code == EXIT_OK, err
    lines = lines_of(out)
    assert [d["index"] for d in lines] == list(range(kept))
    assert [d["status"] for d in lines] == ["ok", "ok", "no_object"]
    assert r.read_text() == "".join(line + "\n" for line in out.splitlines())  # whole lines, all of them
    assert cli._count_frames(over) == kept and not list(tmp_path.glob(".*writing*"))
    assert f"interrupted (Ctrl-C) after {kept} frames" in err and len(err.splitlines()) == 1, err
    assert fake.released and signal.getsignal(signal.SIGINT) is before  # the handler is given back


def test_ctrl_c_inside_a_json_write_leaves_whole_lines(model, camera, capsys, tmp_path, monkeypatch):
    camera(0, frames()[:3])
    r = tmp_path / "r.jsonl"
    real_write, calls = os.write, {"n": 0}

    def write(fd, data):  # the second line: half of it written, then Ctrl-C
        if os.readlink(f"/proc/self/fd/{fd}") != str(r):
            return real_write(fd, data)
        calls["n"] += 1
        if calls["n"] == 2:
            real_write(fd, bytes(data[: len(data) // 2]))
            raise KeyboardInterrupt
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", write)
    code, out, err = run(capsys, "--model", model, "--video", "0", "--json", r)
    monkeypatch.setattr(os, "write", real_write)
    assert code == EXIT_OK and len(out.splitlines()) == 2 and "interrupted (Ctrl-C)" in err
    assert r.read_text() == out.splitlines()[0] + "\n"


def test_a_source_that_cannot_be_opened_is_one_line(model, camera, capsys, monkeypatch):
    for source, shown, expect in (
        (0, "0", ["--video 0: OpenCV cannot open this camera", "cv2.VideoCapture(0)", "/dev/video0"]),
        (
            "rtsp://user:secret@cam.local/live",
            "rtsp://user:secret@cam.local/live",
            ["--video rtsp://user:***@cam.local/live: OpenCV cannot open this url", "backends", "address"],
        ),
    ):
        fake, calls, _ = camera(source, opens=False)
        code, out, err = run(capsys, "--model", model, "--video", shown)
        assert code == EXIT_USAGE and out == "" and len(err.splitlines()) == 1, err
        assert all(e in err for e in expect) and "secret" not in err, err
        assert calls == [source] and fake.released
    # a camera that opens but gives nothing
    camera(1, [])
    code, out, err = run(capsys, "--model", model, "--video", "1")
    assert code == EXIT_USAGE and out == "" and "--video 1: the camera opens but gives no frame" in err
    # OpenCV's own: a device that is no camera, a device that is not there
    monkeypatch.setattr(cv2, "VideoCapture", REAL_CAPTURE)
    code, out, err = run(capsys, "--model", model, "--video", "/dev/null")
    assert code == EXIT_USAGE and out == "" and len(err.splitlines()) == 1
    assert "--video /dev/null: OpenCV cannot open this device" in err, err
    code, out, err = run(capsys, "--model", model, "--video", "/dev/video_not_there")
    assert code == EXIT_USAGE and "--video /dev/video_not_there: no such device" in err, err


def test_ctrl_c_before_the_first_frame_is_exit_130(model, capsys, monkeypatch):
    def capture(src, *args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cv2, "VideoCapture", capture)
    code, out, err = run(capsys, "--model", model, "--video", "0")
    assert code == EXIT_INTERRUPTED and out == "" and "interrupted" in err
