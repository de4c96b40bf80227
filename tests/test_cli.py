"""Entry points: `hvnet --help` stays torch-free, `hvnet bench` runs end to end."""

import json
import subprocess
import sys

import pytest

from hvnet.cli import COMMANDS, main, resolve_target


def run_py(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_import_and_help_do_not_import_torch_or_hydra():
    code = (
        "import sys, io, contextlib\n"
        "import hvnet\n"
        "from hvnet.cli import main\n"
        "buf = io.StringIO()\n"
        "with contextlib.redirect_stdout(buf):\n"
        "    rc = main(['--help'])\n"
        "assert rc == 0, rc\n"
        "heavy = [m for m in ('torch', 'torchvision', 'hydra', 'omegaconf', 'tensorboard', 'cv2')\n"
        "         if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "print(buf.getvalue())\n"
    )
    res = run_py(code)
    assert res.returncode == 0, res.stderr
    for name in COMMANDS:
        assert name in res.stdout


def test_version_and_unknown_command(capsys):
    from hvnet import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == __version__
    assert main(["no-such-command"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_console_script_bench_smoke(tmp_path):
    """The installed `hvnet` script runs the benchmark with small sizes and writes its results."""
    out = tmp_path / "run"
    cmd = [
        "hvnet",
        "bench",
        "suites=[geometry]",
        "geometry.adds.num_points=500",
        "geometry.adds.num_poses=10",
        "geometry.adds.brute_poses=2",
        "geometry.adds.memory_points=2000",
        "geometry.epnp.num_problems=20",
        "geometry.noise_study.trials=4",
        "geometry.noise_study.sigmas_px=[0.0,1.0]",
        f"hydra.run.dir={out}",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "| case |" in res.stdout
    data = json.loads((out / "bench.json").read_text())
    assert data["machine"]["cores"] >= 1
    assert len(data["geometry"]["adds"]) == 5 and len(data["geometry"]["epnp"]) == 3
    noise = data["geometry"]["pnp_noise"]
    assert {r["sigma_px"] for r in noise} == {0.0, 1.0}
    # With exact keypoints every method recovers the pose (an independent check of the study).
    assert all(r["rot_err_deg_mean"] < 1e-6 for r in noise if r["sigma_px"] == 0.0 and "noisy" not in r["method"])
    png = (out / "pnp_noise.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert (out / ".hydra" / "config.yaml").is_file()  # Hydra's run directory holds the resolved config


def test_bench_rejects_unknown_suite(tmp_path):
    res = subprocess.run(
        ["hvnet", "bench", "suites=[nope]", f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=120
    )
    assert res.returncode != 0
    assert "suites: unknown suite" in res.stderr + res.stdout


@pytest.mark.parametrize("name", sorted(n for n, c in COMMANDS.items() if c.kind == "hydra"))
def test_every_hydra_config_composes(name):
    from hvnet.common.config import load_config

    cfg = load_config(COMMANDS[name].config, hydra_block=True)
    assert cfg.hydra.job.name == name
    assert callable(resolve_target(COMMANDS[name].target))
    assert cfg.hydra.callbacks.output_folder._target_ == "hvnet.apps.hydra_output.OutputFolderCheck"


def test_bench_data_suite_smoke(tmp_path):
    out = tmp_path / "run"
    res = subprocess.run(
        [
            "hvnet",
            "bench",
            "suites=[data]",
            "data.render_frames=2",
            "data.synth_images=8",
            "data.synth_workers=1",
            "data.loader_batches=1",
            "data.loader_workers=0",
            "data.batch_size=2",
            "data.crop_size=[64,64]",
            f"hydra.run.dir={out}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    data = json.loads((out / "bench.json").read_text())["data"]
    assert {r["mesh"] for r in data["render"]} >= {"docking_ring", "shore_plug"}
    assert {r["backend"] for r in data["render"]} >= {"numpy"}
    assert all(r["fps"] > 0 for r in data["render"])
    assert len(data["synth"]) == 1 and data["synth"][0]["images"] == 8
    assert [r["input"] for r in data["dataloader"]] == ["480x640 (full)", "64x64 crop", "64x64 crop"]


def test_load_config_reads_yaml_overrides():
    from hvnet.common.config import load_config

    cfg = load_config(
        "synth", ["num_images=8", "object=[docking_ring,shore_plug]", "progress=false", "poses.distance_mm=[500,900]"]
    )
    assert cfg.num_images == 8 and list(cfg.object) == ["docking_ring", "shore_plug"] and cfg.progress is False
    assert list(cfg.poses.distance_mm) == [500, 900] and "hydra" not in cfg
    with pytest.raises(ValueError, match="key=value"):
        load_config("synth", ["num_images"])
    with pytest.raises(FileNotFoundError):
        load_config("nope")


def test_resolve_target_names_the_argument():
    assert resolve_target("hvnet.cli:main") is main
    with pytest.raises(ValueError, match="target"):
        resolve_target("hvnet.cli")


def _nonempty_dir(tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("not a dataset")
    return d


def test_a_refused_argument_is_one_line_and_exit_code_2(tmp_path, capsys):
    """`hvnet synth` refusing a non-empty out_dir, `hvnet export` without its checkpoint: one line
    ``hvnet <command>: <message>`` on stderr, exit code 2, no traceback; the folder is untouched."""
    d = _nonempty_dir(tmp_path)
    rc = main(["synth", f"out_dir={d}", "num_images=2", "progress=false", f"hydra.run.dir={tmp_path / 'r1'}"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith("hvnet synth: out_dir: ") and "not empty" in line
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"]
    rc = main(
        ["export", f"ckpt={tmp_path / 'nope.pt'}", f"output={tmp_path / 'm.onnx'}", f"hydra.run.dir={tmp_path / 'r2'}"]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().splitlines()[-1] == f"hvnet export: checkpoint not found: {tmp_path / 'nope.pt'}"


def test_run_hydra_raises_the_error_when_asked(tmp_path):
    from hvnet.cli import run_hydra

    with pytest.raises(ValueError, match="out_dir"):
        run_hydra(
            "synth",
            [f"out_dir={_nonempty_dir(tmp_path)}", "progress=false", f"hydra.run.dir={tmp_path / 'r'}"],
            raise_errors=True,
        )


def test_usage_errors_and_what_hydra_wraps():
    from hydra.errors import InstantiationException

    from hvnet.cli import _usage_error, error_line

    wrapped = InstantiationException("Error in call to target 'x':\nValueError('lr: must be > 0')")
    wrapped.__cause__ = ValueError("lr: must be > 0")
    assert str(_usage_error(wrapped)) == "lr: must be > 0"
    assert _usage_error(RuntimeError("a bug")) is None and _usage_error(KeyError("k")) is None
    assert (
        error_line("eval", FileNotFoundError(2, "checkpoint not found", "a.pt"))
        == "hvnet eval: checkpoint not found: a.pt"
    )
    assert (
        error_line("train", ValueError("trainer.epochs: expected an integer, got 'abc'"))
        == "hvnet train: trainer.epochs: expected an integer, got 'abc'"
    )


def test_a_full_disk_is_one_line_naming_the_file_and_the_free_space(tmp_path):
    """A :class:`hvnet.common.io.NoSpaceError` (a write that found the disk full) is reported like a refused
    argument: one line, the file and the free space of its folder, exit code 2."""
    import errno

    from hvnet.cli import USAGE_ERRORS, _usage_error, error_line
    from hvnet.common.io import NoSpaceError, atomic_write

    target = tmp_path / "metrics.json"
    target.write_text("{}")

    def full(f):
        f.write("{")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(NoSpaceError) as info:
        atomic_write(target, full, binary=False)
    assert NoSpaceError in USAGE_ERRORS and _usage_error(info.value) is info.value
    line = error_line("eval", info.value)
    assert line.startswith(f"hvnet eval: no space left on the device of {tmp_path} (") and line.endswith(f": {target}")
    assert " MB free" in line and "the earlier file is left as it was" in line and "\n" not in line
    assert target.read_text() == "{}" and [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_console_script_usage_error_and_full_error(tmp_path):
    """The installed script: one line and exit 2; HYDRA_FULL_ERROR=1 shows the whole traceback."""
    import os

    d = _nonempty_dir(tmp_path)
    cmd = ["hvnet", "synth", f"out_dir={d}", "num_images=2", f"hydra.run.dir={tmp_path / 'r'}"]
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().startswith("hvnet synth: out_dir: ") and len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr + res.stdout
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=dict(env, HYDRA_FULL_ERROR="1"))
    assert res.returncode == 1 and "Traceback" in res.stderr and "ValueError: out_dir: " in res.stderr


def _last_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return err.strip().splitlines()[-1]


def test_a_read_only_run_folder_or_out_dir_is_one_line_and_exit_code_2(tmp_path, capsys, read_only):
    """A training run folder or `hvnet synth out_dir` on a read-only disk ended in a traceback: now one line naming
    the folder, exit 2, nothing written (the disk is simulated: the `read_only` fixture of tests/conftest.py)."""
    ro = read_only(tmp_path / "ro")
    how = "(Read-only file system); nothing was written: give a folder on a writable disk"
    smoke = ["debug=smoke", "trainer.progress=false", "logger.enabled=false"]
    assert main(["train", *smoke, f"hydra.run.dir={ro / 'run'}"]) == 2
    assert _last_line(capsys) == f"hvnet train: hydra.run.dir: cannot write in {ro / 'run'} {how}"
    run = tmp_path / "run"
    assert main(["train", *smoke, f"out_dir={ro / 'out'}", f"hydra.run.dir={run}"]) == 2
    assert _last_line(capsys) == f"hvnet train: out_dir: cannot write in {ro / 'out'} {how}"
    assert not (run / "smoke_data").exists()  # refused before any work
    assert main(["synth", "num_images=1", f"out_dir={ro / 'd'}", f"hydra.run.dir={tmp_path / 'r'}"]) == 2
    assert _last_line(capsys) == f"hvnet synth: out_dir: cannot write in {ro / 'd'} {how}"
    assert main(["synth", "-m", "seed=1,2", f"hydra.sweep.dir={ro / 'sweep'}"]) == 2
    assert _last_line(capsys) == f"hvnet synth: hydra.sweep.dir: cannot write in {ro / 'sweep'} {how}"
    assert list(ro.iterdir()) == []


_HOLD_LOCK = """
import fcntl, sys
f = open(sys.argv[1], "w")
fcntl.flock(f, fcntl.LOCK_EX)
print("locked", flush=True)
sys.stdin.read()
"""


def test_a_second_synth_writer_and_a_rerun_that_would_replace_images_are_exit_code_2(tmp_path, capsys):
    """Another process holds the dataset folder's lock (plain fcntl here): `hvnet synth` on it is one line naming
    the folder and the lock, exit 2; an 8-image dataset rerun with 2 images and another seed likewise."""
    out = tmp_path / "d"
    out.mkdir()
    lock = out / ".hvnet_synth.lock"
    args = ["synth", f"out_dir={out}", "width=64", "height=48", "workers=1", "progress=false"]
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD_LOCK, str(lock)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main([*args, "num_images=8", f"hydra.run.dir={tmp_path / 'r1'}"]) == 2
        assert _last_line(capsys) == (
            f"hvnet synth: out_dir: {out} is being written by another hvnet synth run (it holds the lock {lock}); "
            "nothing was written: wait for that run to end, or give another out_dir"
        )
        assert sorted(p.name for p in out.iterdir()) == [lock.name]
    finally:
        holder.communicate("", timeout=60)
    assert main([*args, "num_images=8", f"hydra.run.dir={tmp_path / 'r2'}"]) == 0
    assert main([*args, "num_images=2", "seed=5", f"hydra.run.dir={tmp_path / 'r3'}"]) == 2
    line = _last_line(capsys)
    assert line.startswith(f"hvnet synth: out_dir: {out}: the scene train/000000 already holds 8 images") and (
        "overwrite=true" in line
    )
    assert len(list((out / "train" / "000000" / "rgb").iterdir())) == 8
