"""The onnxruntime session of an exported model, with errors that name the file (no torch).

:func:`open_session` is what :class:`hvnet.runtime.PoseEstimator`,
:func:`hvnet.runtime.read_metadata` and the export's parity check open a ``.onnx`` file with;
:func:`execution_providers` is how it picks the execution providers (accelerators) and their
options; :func:`cpu_int8_advice` reads whether this CPU gains from an int8 file
(docs/ONNX.md, "Accelerators").
"""

from __future__ import annotations

import contextlib
import errno
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "open_session",
    "execution_providers",
    "parse_providers",
    "AUTO_PROVIDERS",
    "PROVIDER_ALIASES",
    "Int8Advice",
    "cpu_int8_advice",
]

#: The order tried when no providers are given: each where this onnxruntime has it, CPU always last.
AUTO_PROVIDERS = (
    "TensorrtExecutionProvider",
    "CUDAExecutionProvider",
    "OpenVINOExecutionProvider",
    "CPUExecutionProvider",
)
#: Short names accepted for the providers of :data:`AUTO_PROVIDERS`.
PROVIDER_ALIASES = {
    "tensorrt": "TensorrtExecutionProvider",
    "trt": "TensorrtExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "cpu": "CPUExecutionProvider",
}


def _entry(item, index: int) -> tuple[str, dict]:
    """One provider entry (a name, or a ``(name, options)`` pair) → ``(full name, options)``."""
    where = f"providers[{index}]"
    if isinstance(item, str):
        name, options = item, {}
    elif isinstance(item, (list, tuple)) and len(item) == 2 and isinstance(item[0], str):
        name, options = item
        if not isinstance(options, dict) or not all(isinstance(k, str) for k in options):
            raise ValueError(
                f"{where}: the options of {name!r} must be a mapping of option names to values, got {options!r}"
            )
        bad = {k: v for k, v in options.items() if isinstance(v, (dict, list, tuple)) or v is None}
        if bad:
            raise ValueError(f"{where}: options of {name!r} take strings, numbers or booleans, got {bad}")
    else:
        raise ValueError(
            f"{where}: expected a provider name or a [name, {{options}}] pair, got {item!r} "
            '(e.g. [["CUDAExecutionProvider", {"device_id": 0}], "CPUExecutionProvider"])'
        )
    name = PROVIDER_ALIASES.get(name.strip().lower(), name.strip())
    return name, dict(options)


def execution_providers(providers=None) -> list:
    """The onnxruntime execution providers to open a session with, as ``InferenceSession(providers=)``
    takes them: a name, or a ``(name, options)`` pair where options were given.

    providers: None — :data:`AUTO_PROVIDERS`, each only where ``onnxruntime.get_available_providers()``
    lists it; else a name, or a list of names and ``(name, options)`` pairs (options: a dict of the
    provider's settings, e.g. ``{"trt_fp16_enable": True}``), tried in that order; a short name of
    :data:`PROVIDER_ALIASES` stands for its full name.  A provider this onnxruntime does not have is
    a ``ValueError`` naming the ones it has."""
    import onnxruntime as ort

    available = list(ort.get_available_providers())
    if providers is None:
        return [p for p in AUTO_PROVIDERS if p in available or p == "CPUExecutionProvider"]
    items = [providers] if isinstance(providers, str) else list(providers)
    if not items:
        raise ValueError(
            f"providers: an empty list; give at least one of {available} (or none for the automatic order)"
        )
    entries = [_entry(item, i) for i, item in enumerate(items)]
    names = [n for n, _ in entries]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"providers: {twice} given more than once")
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(
            f"providers: {unknown} not available in this onnxruntime; available: {available} "
            "(an accelerator needs its onnxruntime build: docs/ONNX.md, 'Accelerators')"
        )
    return [(n, o) if o else n for n, o in entries]


def parse_providers(text: str | list[str] | None):
    """``hvnet infer --providers``: names (``CUDAExecutionProvider CPUExecutionProvider``, or ``cuda cpu``)
    or one JSON list of names and ``[name, {options}]`` pairs → :func:`execution_providers`'s argument."""
    import json

    if text is None:
        return None
    words = [text] if isinstance(text, str) else list(text)
    joined = " ".join(words).strip()
    if not joined.startswith(("[", "{", '"')):
        return words
    try:
        value = json.loads(joined)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"--providers: not valid JSON ({exc.msg} at character {exc.pos}); e.g. "
            '\'[["CUDAExecutionProvider", {"device_id": 0}], "CPUExecutionProvider"]\''
        ) from None
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list):
        raise ValueError(f"--providers: expected a JSON list of names and [name, {{options}}] pairs, got {joined}")
    return value


def open_session(path, providers=None, threads: int | None = None, memory_pattern: bool = False, spinning: bool = True):
    """``(onnxruntime.InferenceSession, names of the providers it runs on)`` for ``path``.

    providers: :func:`execution_providers`'s (None: the automatic order).  threads: intra-op
    threads (None: onnxruntime's default, all cores).  memory_pattern: onnxruntime's memory-pattern
    planner (one pre-planned block per input shape); off by default: it raises the peak memory of
    the default HVNet graph and gains no speed (docs/BENCHMARKS.md, "Inference").  spinning:
    onnxruntime's intra-op threads busy-wait for the next run after each one (its own default); False
    lets them sleep, which hands the cores back to whatever runs between two network calls — the
    pipeline's PnP and mask fit, other processes (``session.intra_op.allow_spinning``).  Raises
    ``FileNotFoundError`` for a missing file, ``IsADirectoryError`` for a directory, ``ValueError``
    for a file onnxruntime cannot load (corrupt, truncated, not ONNX) — the message names the file —
    and for providers this onnxruntime does not have.  A listed provider that fails to start (TensorRT
    without its libraries) is onnxruntime's to drop: the names returned are those the session runs on."""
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
    if not isinstance(spinning, bool):
        raise ValueError(f"spinning: expected true or false, got {spinning!r}")
    if not spinning:
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    provs = execution_providers(providers)
    try:
        # onnxruntime prints a provider it could not start (TensorRT without its libraries) and the
        # fallback it takes on stdout, where `hvnet infer` writes its JSON: sent to stderr instead
        with contextlib.redirect_stdout(sys.stderr):
            sess = ort.InferenceSession(str(path), sess_options=opts, providers=provs)
    except Exception as exc:  # onnxruntime raises its own pybind exception types (InvalidProtobuf, Fail, …)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"model: {path} cannot be loaded by onnxruntime ({first})") from None
    return sess, list(sess.get_providers())


@dataclass(frozen=True)
class Int8Advice:
    """Whether an int8 (QDQ) file should run faster than fp32 on this CPU.

    verdict: ``"int8"`` (the CPU has an int8 dot-product instruction: int8 pays), ``"fp32"`` (it has
    none: int8 about as fast as fp32, only a smaller file) or ``"unknown"`` (no flags to read).
    feature: the flag the verdict rests on (``avx512_vnni``, ``avx_vnni``, ``amx_int8``, ``asimddp``), or None.
    """

    verdict: str
    feature: str | None
    reason: str


#: int8 dot-product flags of /proc/cpuinfo, best first: x86 (``flags``) and ARM (``Features``).
INT8_FLAGS = {
    "amx_int8": "AMX int8 tiles",
    "avx512_vnni": "AVX-512 VNNI",
    "avx_vnni": "AVX-VNNI",
    "i8mm": "ARM int8 matrix multiply (ARMv8.6 i8mm)",
    "asimddp": "ARM dot product (ARMv8.2 dotprod)",
}


def cpu_int8_advice(cpuinfo: str | None = None) -> Int8Advice:
    """:class:`Int8Advice` for the CPU described by ``cpuinfo`` (the text of ``/proc/cpuinfo``;
    None: this machine's, where it has one)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text(errors="replace")
        except OSError:
            cpuinfo = ""
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip().lower() in ("flags", "features"):
            flags.update(value.split())
    if not flags:
        return Int8Advice("unknown", None, "no CPU flags found (/proc/cpuinfo 'flags' or 'Features')")
    for flag, what in INT8_FLAGS.items():
        if flag in flags:
            return Int8Advice("int8", flag, f"{what} ({flag}): int8 QDQ files run faster than fp32")
    arm = "asimd" in flags or "fp" in flags and "avx2" not in flags
    if arm:
        return Int8Advice("fp32", None, "ARM without dotprod (asimddp): int8 about as fast as fp32; use fp32")
    base = "avx2" if "avx2" in flags else None
    what = "AVX2 without VNNI" if base else "no VNNI"
    return Int8Advice("fp32", base, f"{what}: int8 about as fast as fp32 (a smaller file only); use fp32")
