"""A recording on disk: its lock, its append-only writer and the repair of a torn tail.

Nothing here knows where answers come from: :class:`RecordingWriter` is what
``biteask record`` and :class:`~biteask.backends.recording.RecordingBackend`
both append to, one line per sample, fsynced per line or per :meth:`RecordingWriter.batch`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from biteask.errors import BiteaskInputError
from biteask.io.locking import FileBusy, FileLock
from biteask.record.lines import RecordedSample, SampleKey, iter_recording

#: Another recorder is writing the same recording (the lock's error).
RecordingBusy = FileBusy


def companion(recording: Path, suffix: str) -> Path:
    """A file that goes with a recording: ``rec.jsonl`` → ``rec.jsonl.lock``.

    The suffix is added, not swapped in, so that ``rec.jsonl`` and ``rec.json``
    in one folder never share a lock or a state file.
    """
    return recording.with_name(recording.name + suffix)


def real_recording(out: Path) -> Path:
    """The file ``out`` names, every symlink resolved: what its lock and state go with.

    Two recorders given two names of one file (``link.jsonl`` → ``rec.jsonl``)
    must meet at one lock, and share one state file, or both would write it.
    """
    return Path(os.path.realpath(out))


class RecordingLock(FileLock):
    """The lock of a recording (``REAL.lock``, next to the real file), held while one writes.

    Two recorders on one file would each ask and write every sample, and the
    file could not be repaired. The lock goes with the file, not with the
    name it was given: a symlink to the recording locks the recording.
    """

    def __init__(self, recording: Path) -> None:
        super().__init__(
            real_recording(recording),
            command="biteask record",
            what="recording",
            why="Two recorders on one file would each write every sample.",
        )
        self.target = recording  # messages name the file as it was given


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
