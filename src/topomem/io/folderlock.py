"""One writer per output folder: an advisory lock (flock) on a file `.topomem.lock` in the folder.

`folder_lock(folder)` holds the lock for the duration of a `with` block; a second process (or a
second, independent holder in this process) that asks for the same folder gets `FolderLocked`
at once instead of waiting. The operating system drops the lock when the holding process exits,
however it exits, so a killed run never leaves a folder locked; the lock file itself stays (it
holds the last holder's process id, for the message) and is harmless.

Within one process the lock is re-entrant: a command that holds it may call code that asks for it
again (`Lifelong.run` inside the `lifelong` command).
"""

from __future__ import annotations

import errno
import os
import threading
from contextlib import contextmanager
from pathlib import Path

LOCK_NAME = ".topomem.lock"

_held: dict[str, list] = {}  # real path of the folder -> [fd, depth, thread id]
_guard = threading.Lock()


class FolderLocked(RuntimeError):
    """The output folder is being written by another run."""


def _holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 32).decode("ascii", "replace").strip()
    except OSError:
        return ""
    return text if text.isdigit() else ""


@contextmanager
def folder_lock(folder: str | Path):
    """Hold the writer's lock of `folder` (which must exist) for the block; FolderLocked if
    another run holds it."""
    import fcntl

    key = os.path.realpath(folder)
    me = threading.get_ident()
    with _guard:
        entry = _held.get(key)
        if entry is not None:
            if entry[2] != me:
                raise FolderLocked(f"{folder} is being written by another thread of this process")
            entry[1] += 1
            reentered = True
        else:
            reentered = False
    if reentered:
        try:
            yield
        finally:
            with _guard:
                _held[key][1] -= 1
        return
    fd = os.open(os.path.join(key, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        who = _holder(fd)
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise FolderLocked(f"{folder} is being written by another topomem run"
                               + (f" (process {who})" if who else "") + ": wait for it, or choose another folder") from None
        raise
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    except OSError:
        pass
    with _guard:
        _held[key] = [fd, 1, me]
    try:
        yield
    finally:
        with _guard:
            _held.pop(key, None)
        os.close(fd)  # closing the descriptor releases the flock
