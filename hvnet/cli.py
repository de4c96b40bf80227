"""`hvnet <command> [hydra overrides]`: one console script, lazy imports (the top layer).

``hvnet --help`` must not import torch (or hydra): each command's module is
imported only when that command runs.  Every Hydra command is an adapter in
:mod:`hvnet.apps` (docs/ARCHITECTURE.md §2); the two plain commands parse their own
``argv``.  Hydra commands take ``key=value``
overrides (and Hydra's own flags such as ``--cfg job`` or ``-m``); their
configs ship inside the package as ``hvnet.configs`` and are found through
``pkg://hvnet.configs``, so they work from a regular (non-editable) install.
A command refused for its input (a ``ValueError`` naming the argument, a file that is not
there, a run folder that cannot be written) or stopped by a full disk
(:class:`hvnet.common.io.NoSpaceError`: the file and the free space) prints ``hvnet <command>: <message>``
on stderr and exits with code 2 (:data:`EXIT_USAGE`); ``HYDRA_FULL_ERROR=1`` shows the full traceback
instead.  Every command's config (``hydra.callbacks.output_folder``) runs the callback
:class:`hvnet.apps.hydra_output.OutputFolderCheck`: Hydra's run folder checked before Hydra
writes into it.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass

from hvnet.common.io import NoSpaceError

__all__ = [
    "COMMANDS",
    "CONFIG_PATH",
    "EXIT_USAGE",
    "USAGE_ERRORS",
    "Command",
    "error_line",
    "main",
    "resolve_target",
    "run_hydra",
]

CONFIG_PATH = "pkg://hvnet.configs"
#: Exit code of a command refused for its input (``hvnet infer``'s too).
EXIT_USAGE = 2
#: Exceptions a Hydra command raises for bad input (and a full disk, which names its file and the free
#: space): one line on stderr and :data:`EXIT_USAGE`.
USAGE_ERRORS = (ValueError, FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, NoSpaceError)


@dataclass(frozen=True)
class Command:
    kind: str  # "hydra": target(cfg) under hydra.main; "plain": target(argv) -> int
    target: str  # "module:function"
    config: str | None
    help: str


COMMANDS: dict[str, Command] = {
    "synth": Command(
        "hydra",
        "hvnet.apps.synth:run_synth",
        "synth",
        "render a synthetic BOP dataset of the docking ring, the shore plug or any PLY "
        "(sequence=true: the HVNet paper's approach)",
    ),
    "check-dataset": Command(
        "plain",
        "hvnet.data.io.check:main",
        None,
        "check a BOP or LINEMOD dataset folder: one line per problem, exit code 1 if any",
    ),
    "import-labels": Command(
        "hydra",
        "hvnet.apps.import_labels:run_import_labels",
        "import_labels",
        "photos + clicked 2D points of known 3D keypoints -> PnP poses, rendered masks, overlays: a BOP dataset",
    ),
    "train": Command(
        "hydra",
        "hvnet.apps.train:run_train",
        "train",
        "train HVNet or PVNet on a BOP / LINEMOD dataset (checkpoints, TensorBoard; debug=smoke: a tiny self-made run)",
    ),
    "eval": Command(
        "hydra",
        "hvnet.apps.eval:run_eval",
        "eval",
        "evaluate HVNet (Hough voting) against the PVNet baseline (RANSAC voting): ADD(-S), 2D proj, "
        "the HVNet paper's tables",
    ),
    "export": Command(
        "hydra",
        "hvnet.apps.export:run_export",
        "export",
        "checkpoint -> one self-contained ONNX file with metadata and a parity check (int8 / fp16 options)",
    ),
    "infer": Command(
        "plain",
        "hvnet.runtime.cli:main",
        None,
        "onboard inference with an exported .onnx (no torch): pose JSON on stdout "
        "(one line per frame for --images / --video), optional overlays",
    ),
    "beacon": Command(
        "hydra",
        "hvnet.apps.beacon:run_beacon",
        "beacon",
        "the L-V paper's (Sensors 2021) beacon solver vs C-H / C-IPPE / C-EPnP on rendered shore-plug "
        "sequences (Tables 1-5)",
    ),
    "demo": Command(
        "hydra",
        "hvnet.apps.demo:run_demo",
        "demo",
        "synthesise a docking-ring set, train HVNet + PVNet briefly, evaluate, export ONNX, run the onboard runtime",
    ),
    "bench": Command(
        "hydra",
        "hvnet.apps.bench:run_bench",
        "bench",
        "benchmarks: ADD-S and EPnP speed, PnP accuracy vs keypoint noise (tables, JSON, plot)",
    ),
}


def resolve_target(target: str):
    """The function a ``"module:function"`` target names (its module imported now)."""
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"target: expected 'module:function', got {target!r}")
    return getattr(importlib.import_module(module), attr)


def _usage() -> str:
    from hvnet import __version__

    width = max(len(n) for n in COMMANDS)
    lines = [
        f"hvnet {__version__}: keypoint pose networks (HVNet, PVNet) for 6D pose estimation",
        "",
        "usage: hvnet <command> [key=value ...]      (Hydra overrides; `hvnet <command> --help` for its config)",
        "       hvnet --version",
        "",
        "commands:",
    ]
    lines += [f"  {name.ljust(width)}  {cmd.help}" for name, cmd in COMMANDS.items()]
    return "\n".join(lines)


def error_line(command: str, exc: BaseException) -> str:
    """``hvnet <command>: <message>`` of a bad-input error (a file error names its file)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        message = f"{exc.strerror}: {exc.filename}"
    else:
        message = str(exc) or type(exc).__name__
    return f"hvnet {command}: {message}"


def _usage_error(exc: BaseException) -> BaseException | None:
    """``exc`` when it is one of :data:`USAGE_ERRORS`, or the one a Hydra ``instantiate`` error
    wraps (a constructor refusing its argument); else None."""
    from hydra.errors import HydraException

    while isinstance(exc, HydraException) and exc.__cause__ is not None:
        exc = exc.__cause__
    return exc if isinstance(exc, USAGE_ERRORS) else None


def _full_error() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0")


def run_hydra(command: str, argv: list[str], *, raise_errors: bool = False) -> int:
    """Run a Hydra command exactly as the console script does (used by tests too); the exit code.

    A bad-input error of the command (:data:`USAGE_ERRORS`: a ``ValueError`` — an argument
    refused —, a file not found, …) prints one line ``hvnet <command>: <message>`` on stderr
    and returns :data:`EXIT_USAGE`; ``raise_errors=True`` raises it instead (tests).  With
    ``HYDRA_FULL_ERROR=1``, and for any other exception, Hydra reports it as it does (the full
    traceback, or Hydra's shortened one and exit code 1).  Errors in Hydra's own arguments
    (an unknown config key, a malformed override) are Hydra's one-line messages, exit code 1.
    A run folder that cannot be written (``hydra.run.dir`` on a read-only disk) is a usage
    error too, found before Hydra writes anything (:mod:`hvnet.apps.hydra_output`)."""
    import hydra

    from hvnet.apps.hydra_output import OutputFolderRefused

    cmd = COMMANDS[command]
    fn = resolve_target(cmd.target)
    failures: list[BaseException] = []
    catch = raise_errors or not _full_error()

    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name=cmd.config)
    def _main(cfg):
        if not catch:
            return fn(cfg)
        try:
            return fn(cfg)
        except Exception as exc:  # a usage error is reported after Hydra has finished the job (all of a sweep's)
            usage = _usage_error(exc)
            if usage is None:
                raise
            failures.append(usage)
            return None

    saved = sys.argv
    sys.argv = [f"hvnet {command}", *argv]
    try:
        _main()
    except OutputFolderRefused as stop:
        if not catch:
            raise stop.args[0] from None
        failures.append(stop.args[0])
    finally:
        sys.argv = saved
    if failures and raise_errors:
        raise failures[0]
    for exc in failures:
        print(error_line(command, exc), file=sys.stderr)
    return EXIT_USAGE if failures else 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        from hvnet import __version__

        print(__version__)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"hvnet: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return EXIT_USAGE
    cmd = COMMANDS[name]
    if cmd.kind == "hydra":
        return run_hydra(name, rest)
    return int(resolve_target(cmd.target)(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
