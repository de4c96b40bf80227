"""The onnxruntime session of an exported model, with errors that name the file (no torch).

:func:`open_session` is what :class:`hvnet.runtime.PoseEstimator`,
:func:`hvnet.runtime.read_metadata` and the export's parity check open a ``.onnx`` file with.
"""

from __future__ import annotations

import errno
from pathlib import Path

__all__ = ["open_session", "execution_providers"]


def execution_providers(providers=None) -> list[str]:
    """The onnxruntime execution providers to use: ``providers`` (a name or a list), checked
    against those this onnxruntime has, or (None) CUDA when available, then CPU."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    if providers is None:
        return [p for p in ("CUDAExecutionProvider",) if p in available] + ["CPUExecutionProvider"]
    providers = [providers] if isinstance(providers, str) else list(providers)
    unknown = [p for p in providers if p not in available]
    if unknown or not providers:
        raise ValueError(f"providers: {unknown or providers} not available in this onnxruntime; available: {available}")
    return providers


def open_session(path, providers=None, threads: int | None = None, memory_pattern: bool = False):
    """``(onnxruntime.InferenceSession, providers used)`` for ``path``.

    threads: intra-op threads (None: onnxruntime's default, all cores).  memory_pattern:
    onnxruntime's memory-pattern planner (one pre-planned block per input shape); off by
    default: it raises the peak memory of the default HVNet graph and gains no speed
    (docs/BENCHMARKS.md, "Inference").  Raises ``FileNotFoundError`` for a missing file,
    ``IsADirectoryError`` for a directory, ``ValueError`` for a file onnxruntime cannot load
    (corrupt, truncated, not ONNX) — the message names the file."""
    import onnxruntime as ort

    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "ONNX model is a directory, not a .onnx file", str(path))
    if not path.is_file():
        raise FileNotFoundError(errno.ENOENT, "ONNX model not found", str(path))
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.enable_mem_pattern = bool(memory_pattern)
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads: expected a positive integer or None, got {threads!r}")
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    provs = execution_providers(providers)
    try:
        sess = ort.InferenceSession(str(path), sess_options=opts, providers=provs)
    except Exception as exc:  # onnxruntime raises its own pybind exception types (InvalidProtobuf, Fail, …)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"model: {path} cannot be loaded by onnxruntime ({first})") from None
    return sess, provs
