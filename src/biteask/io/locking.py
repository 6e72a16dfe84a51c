"""One writer per file: an exclusive lock next to it (``FILE.lock``), held while one process writes.

A recording (``biteask record``) and a session log (``biteask session``) each
have one writer: two recorders would each ask and write every sample, two
sessions would both ask the person and both move the robot. The lock is
``flock`` on the lock file, so the kernel releases it when its process ends,
however it ends (a crash, a kill); the file stays behind, empty of meaning,
and the next run takes it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Self

from biteask.errors import BiteaskInputError


class FileBusy(BiteaskInputError):
    """Another process holds the lock of the file."""


class FileLock:
    """The exclusive lock of ``target`` (``TARGET.lock``).

    ``command``, ``what`` and ``why`` make the message a second process gets:
    which command holds it, what the file is, and why only one may write it.
    """

    def __init__(self, target: Path, command: str, what: str, why: str) -> None:
        self.target = target
        # The suffix is added, not swapped in: rec.jsonl and rec.json never share a lock.
        self.path = target.with_name(target.name + ".lock")
        self.command, self.what, self.why = command, what, why
        self._handle: Any = None

    def acquire(self) -> Self:
        """Take the lock, or raise :class:`FileBusy` naming the process that holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = self.path.open("a+", encoding="utf-8")
        try:
            _lock_exclusive(handle.fileno())
        except OSError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise FileBusy(
                str(self.target),
                f"another `{self.command}` ({holder}) is writing this {self.what} (lock "
                f"{self.path}); wait for it to finish or stop it. {self.why}",
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}\n")
        handle.flush()
        self._handle = handle
        return self

    def release(self) -> None:
        """Let go of the lock (closing the file releases it)."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> Self:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _lock_exclusive(fd: int) -> None:
    # Non-blocking: a second writer must say so at once, not wait for hours.
    if sys.platform == "win32":
        import msvcrt

        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
    else:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
