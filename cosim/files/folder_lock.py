"""One run at a time per results folder: an advisory ``fcntl.flock`` lock file in the folder.

A run (``lasersteer run``, ``lasersteer study``) holds ``DIR/.lasersteer.lock`` while it writes
``DIR``; a second run into the same folder meanwhile is refused with ``FolderInUseError``,
which names the holder's process id. The lock is the kernel's: it is released when the holder
exits, however it exits (``kill -9`` included), so a stale lock file never blocks a later run.
On a clean exit the lock file is removed. POSIX only (Linux, macOS), as the FMUs' binaries.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

from lasersteer.errors import LasersteerError

__all__ = ["LOCK_NAME", "FolderInUseError", "folder_lock"]

LOCK_NAME = ".lasersteer.lock"


class FolderInUseError(LasersteerError, OSError):
    """Another run holds the results folder's lock."""


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block (the folder is created if needed, and removed again
    at the end if this run created it and left it empty).

    Raises
    ------
    FolderInUseError
        Another process holds the lock: ``results/x is in use by another run (pid 4242, since
        2025-01-01T10:00:00+00:00); wait for it to end or choose another folder``.
    """
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    descriptor = _acquire(path, folder)
    try:
        yield folder
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # while still holding it: a waiting run then retries on a new file
        os.close(descriptor)
        if created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only if empty: nothing was written


def _acquire(path: Path, folder: Path) -> int:
    """Open and lock the lock file; the descriptor that holds the lock."""
    while True:
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(descriptor)
            os.close(descriptor)
            raise FolderInUseError(f"{folder} is in use by another run ({holder}); wait for "
                                   f"it to end or choose another folder") from None
        if _still_linked(descriptor, path):
            _describe_holder(descriptor)
            return descriptor
        os.close(descriptor)  # the previous holder removed the file as we opened it: again


def _still_linked(descriptor: int, path: Path) -> bool:
    try:
        return os.fstat(descriptor).st_ino == os.stat(path).st_ino
    except FileNotFoundError:
        return False


def _describe_holder(descriptor: int) -> None:
    since = datetime.now(UTC).isoformat(timespec="seconds")
    os.ftruncate(descriptor, 0)
    os.pwrite(descriptor, f"pid {os.getpid()}, since {since}\n".encode(), 0)


def _holder(descriptor: int) -> str:
    text = os.pread(descriptor, 200, 0).decode(errors="replace").strip()
    return text or "pid unknown"
