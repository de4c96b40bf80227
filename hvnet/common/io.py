"""Atomic file writes: a temp file in the target's folder, fsync, then ``os.replace``,
so a reader (or a crash) never sees a half-written file.  Used for meshes, JSON and
(later) checkpoints."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def atomic_write(path, write: Callable, binary: bool = True) -> None:
    """Call ``write(f)`` on a temp file beside ``path``, then move it over ``path``.

    The parent folder must exist (``FileNotFoundError`` otherwise); on any error the
    temp file is removed and ``path`` is left as it was (an ``OSError`` without a file name, such
    as a full disk's, is raised again naming ``path``)."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(2, "directory does not exist", str(parent))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
            # a refused write (a full or read-only disk) says which file it was
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
