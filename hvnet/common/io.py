"""Atomic file writes: a temp file in the target's folder, fsync, then ``os.replace``,
so a reader (or a crash) never sees a half-written file.  Used for meshes, JSON and
checkpoints.

A full disk (``ENOSPC``, or a quota's ``EDQUOT``) during such a write is a :class:`NoSpaceError`: one
line naming the file, the free space left in its folder (``shutil.disk_usage``) and, when the
caller knows it, the size the file needs; the temp file is gone and the earlier file is intact."""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["NoSpaceError", "atomic_write", "no_space_error"]

#: The error numbers of a full disk or an exhausted quota.
_NO_SPACE = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})


class NoSpaceError(OSError):
    """A write that ran out of disk space: ``errno`` ENOSPC, ``filename`` the file, ``strerror`` the
    free space left and that the earlier file is kept."""


def _megabytes(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def no_space_error(path, needed: int | None = None) -> NoSpaceError:
    """The :class:`NoSpaceError` of a write of ``path`` that ran out of space (``needed``: its size in
    bytes, when known): the free space of its folder now, and that ``path`` is left as it was."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        free = f"{_megabytes(shutil.disk_usage(parent).free)} free"
    except OSError:
        free = "free space unknown"
    need = "" if needed is None else f", {_megabytes(int(needed))} needed"
    kept = "the earlier file is left as it was" if path.exists() else "nothing was written"
    return NoSpaceError(
        errno.ENOSPC,
        f"no space left on the device of {parent} ({free}{need}; {kept}; free space, then rerun)",
        str(path),
    )


def atomic_write(path, write: Callable, binary: bool = True, *, size: int | None = None) -> None:
    """Call ``write(f)`` on a temp file beside ``path``, then move it over ``path``.

    The parent folder must exist (``FileNotFoundError`` otherwise); on any error the
    temp file is removed and ``path`` is left as it was.  A full disk is a :class:`NoSpaceError`
    naming ``path`` and the free space (``size``: the bytes the file needs, named too)."""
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
        if isinstance(exc, OSError) and not isinstance(exc, NoSpaceError) and exc.errno in _NO_SPACE:
            raise no_space_error(path, size) from None
        raise
