"""`hvnet infer --images DIR` / `--video FILE`: one JSON line per frame, in frame order, on stdout
only; `--track`; overlays as a video or images; a stream's exit codes.

The model is tests/runtime/zoom_dot_model.py's hand-made zoom-in graph; the video is written
here with cv2.VideoWriter (FFV1, lossless, so the video's frames are the folder's frames)."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest
from dot_model import dot_image, write_dot_model
from zoom_dot_model import FRAME, R1, T1, write_zoom_dot_model, zoom_frame

from hvnet.geometry import euler_to_matrix
from hvnet.runtime.cli import EXIT_NO_POSE, EXIT_OK, EXIT_USAGE, list_images, main


def stream_frames() -> list[np.ndarray]:
    R2, t2 = euler_to_matrix([3.0, -4.0, 20.0]), T1 + np.array([8.0, 5.0, 20.0])
    black = np.zeros((*FRAME, 3), np.uint8)
    return [zoom_frame(), zoom_frame(R2, t2), black, zoom_frame(R2, t2), zoom_frame(R1, T1 + [10.0, 0.0, 0.0])]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("streams")
    frames = stream_frames()
    folder = d / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):  # names sort as 0 … 4; a non-image file is ignored
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    (folder / "notes.txt").write_text("not a frame")
    video = d / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 5.0, (FRAME[1], FRAME[0]))
    assert w.isOpened()
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    w.release()
    black = d / "black"
    black.mkdir()
    for i in range(2):
        cv2.imwrite(str(black / f"{i}.png"), np.zeros((*FRAME, 3), np.uint8))
    (d / "empty").mkdir()
    (d / "not_a_video.avi").write_text("text")
    return {
        "dir": d,
        "frames": folder,
        "video": video,
        "black": black,
        "model": write_zoom_dot_model(d / "zoom.onnx"),
        "whole": write_dot_model(d / "whole.onnx"),
    }


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def lines_of(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines()]  # every stdout line is one JSON object


def test_images_folder_one_line_per_frame_in_order(files, capsys, tmp_path):
    code, out, err = run(capsys, "--model", files["model"], "--images", files["frames"], "--json", tmp_path / "r.jsonl")
    assert code == EXIT_OK, err
    lines = lines_of(out)
    assert [d["index"] for d in lines] == [0, 1, 2, 3, 4]
    assert [d["frame"] for d in lines] == [f"frame_{i:03d}.png" for i in range(5)]
    assert [d["status"] for d in lines] == ["ok", "ok", "no_object", "ok", "ok"]
    assert all(d["box_source"] == "localizer" and not d["tracked"] for d in lines)  # no --track
    assert lines[2]["box"] is None and len(lines[0]["box"]) == 4
    assert {"localize", "crop", "network", "pnp", "total"} <= set(lines[0]["timings_ms"])
    assert np.linalg.norm(np.subtract(lines[0]["t_m2c"], T1)) < 0.01 * T1[2]
    assert lines_of((tmp_path / "r.jsonl").read_text()) == lines
    assert err == ""  # stderr is not a terminal here: no progress bar


def test_video_with_tracking_and_overlays(files, capsys, tmp_path):
    over = tmp_path / "over.avi"
    code, out, err = run(
        capsys,
        "--model",
        files["model"],
        "--video",
        files["video"],
        "--track",
        "--overlay-video",
        over,
        "--overlay-dir",
        tmp_path / "png",
    )
    assert code == EXIT_OK, err
    lines = lines_of(out)
    assert [d["frame"] for d in lines] == [0, 1, 2, 3, 4] and [d["index"] for d in lines] == [0, 1, 2, 3, 4]
    assert [d["status"] for d in lines] == ["ok", "ok", "no_object", "ok", "ok"]
    # tracked after a pose, re-localised after the lost frame
    assert [d["tracked"] for d in lines] == [False, True, True, False, True]
    # the lossless video gives the folder's results
    _, out2, _ = run(capsys, "--model", files["model"], "--images", files["frames"], "--track")
    for a, b in zip(lines, lines_of(out2), strict=True):
        assert a["status"] == b["status"] and a["tracked"] == b["tracked"]
        if a["t_m2c"] is not None:
            np.testing.assert_allclose(a["t_m2c"], b["t_m2c"], rtol=1e-9)
    cap = cv2.VideoCapture(str(over))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 5 and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == FRAME[1]
    assert sorted(p.name for p in (tmp_path / "png").iterdir())[0] == "000000_0.png"
    assert len(list((tmp_path / "png").iterdir())) == 5


def test_track_filter_and_prior_switches_reach_the_tracker(files, capsys):
    """--track filters the poses and applies the temporal prior (each says so in the line's extra once the
    filter has a pose); --no-track-prior keeps the filter without the prior; --no-track-filter drops both;
    --track-motion picks the filter's motion model (an unknown one is a usage error)."""
    base = ("--model", files["model"], "--images", files["frames"], "--track")
    extras = {}
    for flag in ((), ("--no-track-prior",), ("--no-track-filter",), ("--track-motion", "velocity")):
        code, out, err = run(capsys, *base, *flag)
        assert code in (EXIT_OK, EXIT_NO_POSE), err
        extras[flag] = [d.get("extra", {}) for d in lines_of(out) if d["status"] == "ok"]
    default = extras[()]
    assert all("filter" in e for e in default) and any("prior" in e for e in default)
    assert all("filter" in e and "prior" not in e for e in extras[("--no-track-prior",)])
    assert all("filter" not in e and "prior" not in e for e in extras[("--no-track-filter",)])
    assert all("filter" in e for e in extras[("--track-motion", "velocity")])
    with pytest.raises(SystemExit) as exit_info:  # argparse's usage error
        run(capsys, *base, "--track-motion", "spline")
    assert exit_info.value.code == EXIT_USAGE and "--track-motion" in capsys.readouterr().err


def test_max_frames_and_a_whole_frame_model(files, capsys, tmp_path):
    code, out, _ = run(capsys, "--model", files["model"], "--video", files["video"], "--max-frames", "2")
    assert code == EXIT_OK and [d["index"] for d in lines_of(out)] == [0, 1]
    # a whole-frame model in a stream: no box, never tracked
    folder = tmp_path / "whole"
    folder.mkdir()
    for i in range(2):
        cv2.imwrite(str(folder / f"{i}.png"), cv2.cvtColor(dot_image(), cv2.COLOR_RGB2BGR))
    code, out, _ = run(capsys, "--model", files["whole"], "--images", folder, "--track")
    lines = lines_of(out)
    assert code == EXIT_OK and all(d["status"] == "ok" and d["box"] is None and not d["tracked"] for d in lines)


def test_stream_exit_codes(files, capsys):
    d = files["dir"]
    code, out, _ = run(capsys, "--model", files["model"], "--images", files["black"])
    assert code == EXIT_NO_POSE and [x["status"] for x in lines_of(out)] == ["no_object", "no_object"]
    for argv, match in (
        (["--images", d / "empty"], "no image files"),
        (["--images", d / "missing"], "image folder not found"),
        (["--images", files["video"]], "is a file; give a folder"),
        (["--video", d / "not_a_video.avi"], "OpenCV cannot open"),
        (["--video", d / "missing.avi"], "video not found"),
        (["--images", files["frames"], "--out", d / "o.png"], "--out: for one --image"),
        (["--images", files["frames"], "--overlay-video", d / "o.gif"], r"--overlay-video: .*\.avi"),
        (["--image", d / "x.png", "--overlay-dir", d / "o"], "--overlay-dir: for --images / --video"),
        (["--images", files["frames"], "--max-frames", "0"], "--max-frames"),
    ):
        code, out, err = run(capsys, "--model", files["model"], *argv)
        assert code == EXIT_USAGE and out == "", (argv, out, err)
        assert re.search(match, err), err
    # a frame the model cannot take stops the stream with exit 2 after the lines before it
    folder = d / "mixed"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), cv2.cvtColor(zoom_frame(), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "b.png"), np.zeros((50, 60, 3), np.uint8))  # not the stored camera's size
    code, out, err = run(capsys, "--model", files["model"], "--images", folder)
    assert code == EXIT_USAGE and [x["frame"] for x in lines_of(out)] == ["a.png"]
    assert "frame 1 (b.png)" in err and "pass this camera's K" in err


def test_list_images_sorts_by_name(tmp_path):
    for name in ("b.PNG", "a.jpg", "c.txt", "10.png", "2.png"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in list_images(tmp_path)] == ["10.png", "2.png", "a.jpg", "b.PNG"]


def test_roll_passes_reaches_a_roll_normalised_file_and_is_checked(files, capsys, tmp_path):
    """--roll-passes caps the turned passes of a roll-normalised file (each JSON line's extra says how many
    ran and the crop's turn); 0 is a usage error naming the flag's argument."""
    zoom = {"size": 64, "padding": 0.5, "roll_axis": [1.0, 0.0, 0.0]}
    model = write_zoom_dot_model(tmp_path / "roll.onnx", zoom=zoom)
    passes = {}
    for n in (1, 3):
        code, out, err = run(capsys, "--model", model, "--images", files["frames"], "--roll-passes", n)
        assert code == EXIT_OK, err
        lines = lines_of(out)
        ok = [d for d in lines if d["status"] == "ok"]
        assert len(ok) == 4 and all("roll_deg" in d["extra"] and "crop_scale" in d["extra"] for d in ok)
        passes[n] = [d["extra"]["roll_passes"] for d in ok]
        assert all(1 <= p <= n + 1 for p in passes[n])
    assert max(passes[1]) == 2  # the rotation-blind dot graph: its plain crop asks for a turn
    code, out, err = run(capsys, "--model", model, "--images", files["frames"], "--roll-passes", 0)
    assert code == EXIT_USAGE and out == "" and "roll_passes" in err


def test_recentre_passes_reaches_the_estimator_and_is_checked(files, capsys):
    """--recentre-passes N runs the recentre passes (each ok line's extra says how many and their boxes); the
    default runs none (no such entry); -1 is a usage error naming the setting, nothing on stdout."""
    code, out, err = run(capsys, "--model", files["model"], "--images", files["frames"], "--recentre-passes", 1)
    assert code == EXIT_OK, err
    ok = [d for d in lines_of(out) if d["status"] == "ok"]
    assert len(ok) == 4
    assert all(d["extra"]["recentre_passes"] == 1 and len(d["extra"]["recentre_boxes"]) == 1 for d in ok)
    code, out, err = run(capsys, "--model", files["model"], "--images", files["frames"])
    assert code == EXIT_OK and not any("recentre_passes" in d.get("extra", {}) for d in lines_of(out))
    code, out, err = run(capsys, "--model", files["model"], "--images", files["frames"], "--recentre-passes", -1)
    assert code == EXIT_USAGE and out == ""
    assert "recentre_passes: must be >= 0, got -1" in err and len(err.strip().splitlines()) == 1
