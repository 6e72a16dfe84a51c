"""A recording on disk: its lock, its append-only writer and the repair of a torn tail.

Nothing here knows where answers come from: :class:`RecordingWriter` is what
``biteask record`` and :class:`~biteask.backends.recording.RecordingBackend`
both append to, one line per sample, fsynced per line or per :meth:`RecordingWriter.batch`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Self

from biteask.errors import BiteaskInputError
from biteask.io.locking import FileBusy, FileLock
from biteask.record.lines import RecordedSample, SampleKey, iter_recording

#: Another recorder is writing the same recording (the lock's error).
RecordingBusy = FileBusy


def companion(recording: Path, suffix: str) -> Path:
    """A file that goes with a recording: ``rec.jsonl`` → ``rec.jsonl.state.json``.

    The suffix is added, not swapped in, so that ``rec.jsonl`` and ``rec.json``
    in one folder never share a state file.
    """
    return recording.with_name(recording.name + suffix)


def real_recording(out: Path) -> Path:
    """The file ``out`` names, every symlink resolved: what its state and cache go with.

    Two names of one file (``link.jsonl`` → ``rec.jsonl``) share one state
    file. (A hard link has no name more real than another: its recorders meet
    at the lock, on the file itself, but each name keeps its own state file.)
    """
    return Path(os.path.realpath(out))


class RecordingLock:
    """The lock of a recording, held while one process writes it: ``flock`` on the file itself.

    Two recorders on one file would each ask and write every sample, and the
    file could not be repaired. The lock is taken on the recording's own inode
    (created, empty, when there is none yet), so every name of the file meets
    at it: the name given, a symlink, a hard link. The kernel releases it when
    its process ends, however it ends. Where ``flock`` is missing (Windows) a
    lock file next to the real file (``REAL.lock``) stands in, which a hard link
    gets round.

    A run refused before it records anything calls :meth:`discard` so that it
    leaves no file behind: the empty recording and the folders the lock made.
    """

    def __init__(self, recording: Path) -> None:
        self.target = recording  # messages name the file as it was given
        self.real = real_recording(recording)
        #: Whether the recording was made by this lock (it did not exist before).
        self.created = False
        self._made_dirs: list[Path] = []
        self._fd: int | None = None
        self._fallback: FileLock | None = None

    def acquire(self) -> Self:
        """Take the lock, or raise :class:`RecordingBusy` naming the process that holds it."""
        self._make_parents()
        if not _HAS_FLOCK:
            self._fallback = FileLock(
                self.real, command="biteask record", what="recording", why=_WHY
            )
            self._fallback.target = self.target
            try:
                self._fallback.acquire()
            except BaseException:
                self._fallback = None
                self._remove_made_dirs()
                raise
            return self
        for _ in range(10):
            fd, created = _open_or_create(self.real)
            try:
                _flock(fd)
            except OSError:
                holder = _holder(fd)
                os.close(fd)
                self._remove_made_dirs()
                raise RecordingBusy(
                    str(self.target),
                    f"another `biteask record` ({holder}) is writing this recording (the lock "
                    "is on the file itself, so every name of it, a symlink or a hard link, "
                    f"meets it); wait for it to finish or stop it. {_WHY}",
                ) from None
            if _same_file(fd, self.real):
                self._fd, self.created = fd, created
                return self
            # A refused run removed the file between our open and our lock: open it again.
            os.close(fd)
        raise RecordingBusy(
            str(self.target), "the recording keeps vanishing; is another run removing it?"
        )

    def discard(self) -> None:
        """Remove what taking the lock created (an empty new recording, new folders)."""
        if self.created and self._fd is not None:
            try:
                if os.fstat(self._fd).st_size == 0 and _same_file(self._fd, self.real):
                    self.real.unlink()
            except OSError:
                pass  # what cannot be removed stays; nothing was written to it
            self.created = False
        if self._fallback is not None and self._made_dirs:
            # The lock file is this run's only when its folder was made for it.
            self._fallback.path.unlink(missing_ok=True)
        self._remove_made_dirs()

    def release(self) -> None:
        """Let go of the lock (closing the file releases it)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._fallback is not None:
            self._fallback.release()
            self._fallback = None

    def __enter__(self) -> Self:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def _make_parents(self) -> None:
        missing = [p for p in reversed(self.real.parents) if not p.exists()]
        for folder in missing:
            folder.mkdir(exist_ok=True)
            self._made_dirs.append(folder)

    def _remove_made_dirs(self) -> None:
        for folder in reversed(self._made_dirs):
            try:
                folder.rmdir()  # only when empty: another run may have put files there
            except OSError:
                break
        self._made_dirs = []


_WHY = "Two recorders on one file would each write every sample."
_HAS_FLOCK = sys.platform != "win32"


def _open_or_create(path: Path) -> tuple[int, bool]:
    """A descriptor of ``path`` to lock, and whether this call created the file."""
    try:
        return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), True
    except FileExistsError:
        return os.open(path, os.O_RDONLY), False


def _flock(fd: int) -> None:
    import fcntl

    # Non-blocking: a second writer must say so at once, not wait for hours.
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _same_file(fd: int, path: Path) -> bool:
    try:
        now = path.stat()
    except OSError:
        return False
    held = os.fstat(fd)
    return (held.st_dev, held.st_ino) == (now.st_dev, now.st_ino)


def _holder(fd: int) -> str:
    """``pid N`` of the process holding the flock on ``fd``'s file (Linux: /proc/locks)."""
    held = os.fstat(fd)
    try:
        lines = Path("/proc/locks").read_text(encoding="ascii", errors="replace").splitlines()
    except OSError:
        return "another process"
    pids: list[tuple[bool, str]] = []
    for line in lines:
        fields = line.split()
        # "1: FLOCK  ADVISORY  WRITE 4942 fe:00:2148022 0 EOF"; waiters have "->".
        if len(fields) < 6 or fields[1] != "FLOCK" or fields[3] != "WRITE":
            continue
        dev_ino = fields[5].split(":")
        if len(dev_ino) != 3 or dev_ino[2] != str(held.st_ino):
            continue
        try:
            same_dev = (int(dev_ino[0], 16), int(dev_ino[1], 16)) == (
                os.major(held.st_dev),
                os.minor(held.st_dev),
            )
        except ValueError:
            continue
        pids.append((same_dev, fields[4]))
    # Some file systems (btrfs) stat with another device number than /proc/locks shows.
    best = [pid for same, pid in pids if same] or [pid for _, pid in pids]
    return f"pid {best[0]}" if len(set(best)) == 1 else "another process"


class RecordingWriter:
    """Appends samples to a recording, one fsynced line at a time, and knows what is there."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.repaired_bytes = repair_torn_tail(path)
        self.samples: dict[SampleKey, RecordedSample] = {}
        if path.exists():
            for number, sample in iter_recording(path):
                if sample.key in self.samples:
                    raise BiteaskInputError(
                        f"{path}:{number}", f"repeats sample {sample.key}; the file is damaged"
                    )
                self.samples[sample.key] = sample
        self.existing = len(self.samples)
        self.written = 0
        self._deferred = 0  # depth of open batch() blocks: their lines sync once, at the end
        path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = path.open("a", encoding="utf-8")

    def __contains__(self, key: SampleKey) -> bool:
        return key in self.samples

    def write(self, sample: RecordedSample) -> None:
        """Append one sample (skipped, not repeated, if its key is already there)."""
        if sample.key in self.samples:
            return
        self._handle.write(sample.to_line())
        if not self._deferred:
            self._sync()
        self.samples[sample.key] = sample
        self.written += 1

    @contextmanager
    def batch(self) -> Iterator[None]:
        """Lines written inside are flushed and fsynced once, when the block ends.

        For answers that came together (one response's trials, one call of a
        vectorised fast path): a crash inside loses only answers that arrived
        in that one piece, and a torn last line is cut on the next open. One
        fsync per line made recording the simulator 86 % fsync.
        """
        self._deferred += 1
        try:
            yield
        finally:
            self._deferred -= 1
            if not self._deferred:
                self._sync()

    def _sync(self) -> None:
        self._handle.flush()
        os.fsync(self._handle.fileno())

    def close(self) -> None:
        """Close the file."""
        self._handle.close()


def repair_torn_tail(path: Path) -> int:
    """Cut a last line that lacks its newline (a write killed midway); return bytes removed."""
    if not path.exists():
        return 0
    with path.open("rb+") as handle:
        size = handle.seek(0, os.SEEK_END)
        if size == 0:
            return 0
        handle.seek(size - 1)
        if handle.read(1) == b"\n":
            return 0
        # Walk back to the last newline in blocks.
        pos = size
        keep = 0
        while pos > 0:
            step = min(65536, pos)
            pos -= step
            handle.seek(pos)
            block = handle.read(step)
            nl = block.rfind(b"\n")
            if nl >= 0:
                keep = pos + nl + 1
                break
        handle.truncate(keep)
        handle.flush()
        os.fsync(handle.fileno())
        return size - keep


def check_recording_path(out: Path) -> None:
    """``--out`` must name a file whose folder is (or can become) a folder."""
    if out.is_dir():
        raise BiteaskInputError(
            "option --out",
            f"{out} is a folder; name the recording file, e.g. {out / 'recording.jsonl'}",
        )
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise BiteaskInputError(
                    "option --out", f"cannot create {out}: {parent} is a file, not a folder"
                )
            break
