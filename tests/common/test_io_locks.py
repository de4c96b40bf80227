"""hvnet.common.io: make_writable_dir (an output folder made and tried first) and file_lock (one writer)."""

from __future__ import annotations

import fcntl
import re
import subprocess
import sys
import threading

import pytest

from hvnet.common.io import file_lock, make_writable_dir

_HOLD = """
import fcntl, sys
f = open(sys.argv[1], "w")
fcntl.flock(f, fcntl.LOCK_EX)
print("locked", flush=True)
sys.stdin.read()
"""


def test_make_writable_dir_makes_the_folder_or_names_it(tmp_path, read_only):
    made = make_writable_dir(tmp_path / "a" / "b", "out_dir")
    assert made == [tmp_path / "a", tmp_path / "a" / "b"] and (tmp_path / "a" / "b").is_dir()
    assert make_writable_dir(tmp_path / "a", "out_dir") == [] and list((tmp_path / "a").iterdir()) == [
        tmp_path / "a" / "b"
    ]
    ro = read_only(tmp_path / "ro")
    for target in (ro, ro / "x" / "y"):
        with pytest.raises(
            ValueError, match=rf"^out_dir: cannot write in {re.escape(str(target))} \(Read-only file system\)"
        ):
            make_writable_dir(target, "out_dir")
    assert list(ro.iterdir()) == []


def test_file_lock_refuses_a_second_holder_of_another_process(tmp_path):
    lock = tmp_path / "x.lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(lock)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(BlockingIOError) as err:
            with file_lock(lock, wait=False):
                pass
        assert err.value.filename == str(lock)
    finally:
        holder.communicate("", timeout=60)
    with file_lock(lock, wait=False, remove=True) as path:
        assert path == lock and lock.exists()
    assert not lock.exists()


def test_a_waiter_on_a_removed_lock_file_locks_the_new_one(tmp_path):
    """The first holder removes the file while a second one waits on it: the second must not hold the deleted
    file while a third locks a new one under the same name."""
    lock = tmp_path / "x.lock"
    first_in, second_in, release = threading.Event(), threading.Event(), threading.Event()

    def second():
        with file_lock(lock, wait=True, remove=True):
            second_in.set()
            release.wait(30)

    with file_lock(lock, wait=False, remove=True):
        first_in.set()
        t = threading.Thread(target=second)
        t.start()
        assert not second_in.wait(0.3)  # it waits for us
    assert second_in.wait(30)
    try:
        assert lock.exists()
        with open(lock) as f, pytest.raises(BlockingIOError):  # the file the path names is the one it holds
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        release.set()
        t.join(30)
    assert not lock.exists()
