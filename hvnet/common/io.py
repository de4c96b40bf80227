"""Atomic file writes, output folders, and exclusive locks.

* :func:`atomic_write`: a temp file in the target's folder, fsync, then ``os.replace``, so a
  reader (or a crash) never sees a half-written file.  Used for meshes, JSON and checkpoints.  A full
  disk (``ENOSPC``, or a quota's ``EDQUOT``) during such a write is a :class:`NoSpaceError`: one line
  naming the file, the free space left in its folder (``shutil.disk_usage``) and, when the caller knows
  it, the size the file needs; the temp file is gone and the earlier file is intact.
* :func:`make_writable_dir`: an output folder created and tried with a file before any work, so
  a read-only disk or a folder without permission is one ``ValueError`` naming the setting.
* :func:`file_lock`: an exclusive ``fcntl.flock`` on a lock file (one writer of a folder at a time).
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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
    naming ``path`` and the free space (``size``: the bytes the file needs, named too); any other
    refused write without a file name (a read-only disk's) is raised again naming ``path``."""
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
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
            # a refused write (a full or read-only disk) says which file it was
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise


def make_writable_dir(path, key: str) -> list[Path]:
    """Create the folder ``path`` (parents too) and check that a file can be created in it.

    Returns the folders this call created, outermost first (a caller failing later removes
    them).  ``ValueError`` naming ``key``, the folder and the system's reason (a read-only
    disk, no permission, a full disk) otherwise, with nothing left behind.  The trial file is
    unnamed (``tempfile.TemporaryFile``) and gone when the call returns."""
    path = Path(path)
    missing = [p for p in (path, *path.parents) if not p.exists()][::-1]
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        for p in reversed(missing):
            try:
                p.rmdir()
            except OSError:
                break
        reason = exc.strerror or type(exc).__name__
        raise ValueError(
            f"{key}: cannot write in {path} ({reason}); nothing was written: give a folder on a writable disk"
        ) from None
    return missing


@contextmanager
def file_lock(path, *, wait: bool = True, remove: bool = False) -> Iterator[Path]:
    """Hold an exclusive ``fcntl.flock`` on the file ``path`` (created) while the block runs.

    wait: block until the holder lets go; ``False``: ``BlockingIOError`` (``EWOULDBLOCK``, its
    ``filename`` the lock file) when another process holds it.  remove: delete the lock file on
    exit, while still holding it; a process that meanwhile opened the deleted file finds, once
    it has the lock, that the path no longer names its file and locks the new one instead, so
    two holders never overlap.  Yields ``path``.  The lock goes with the process: a killed
    holder leaves at most the file, never a held lock."""
    path = Path(path)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            raise BlockingIOError(errno.EWOULDBLOCK, "held by another process", str(path)) from None
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder before us removed this file: lock the one the path names now
    try:
        yield path
    finally:
        try:
            if remove:
                path.unlink(missing_ok=True)
        finally:
            os.close(fd)  # closing releases the lock
