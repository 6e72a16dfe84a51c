"""Checks on the files and folders a command is given, made before any work starts.

A protocol run takes seconds to minutes (far longer with a real model); a
report folder that cannot be written should fail at once, not after the run
has been thrown away. Every command that writes a folder (``biteask
reproduce --out``, and later ``biteask study --out``) calls
:func:`check_output_dir` in its setup.
"""

from __future__ import annotations

import codecs
import json
import os
import tempfile
from pathlib import Path

from biteask.errors import BiteaskInputError


def check_output_dir(path: Path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can become, a folder this process may write into.

    Nothing is left behind: the check creates and removes a hidden probe
    folder but not ``path`` itself, so a run that fails later (bad dishes, an
    interrupted recording) leaves no empty report folder. Returns ``path``.

    Raises :class:`BiteaskInputError` naming ``option`` and the path when
    ``path`` exists but is not a folder (a file, a broken symbolic link),
    when the folder is not writable, or when the nearest existing ancestor is
    a file or not writable, so the folder could not be created.
    """
    if path.is_symlink() and not path.exists():
        raise BiteaskInputError(
            option, f"{path} is a broken symbolic link; name a folder to write the report into"
        )
    if path.exists():
        if not path.is_dir():
            raise BiteaskInputError(
                option,
                f"{path} exists and is a file, not a folder; "
                "name a new or existing folder to write the report into",
            )
        problem = _cannot_write_in(path)
        if problem:
            raise BiteaskInputError(option, f"cannot write into the folder {path} ({problem})")
        return path
    ancestor = _nearest_existing(path)
    if not ancestor.is_dir():
        raise BiteaskInputError(
            option, f"cannot create the folder {path}: {ancestor} is a file, not a folder"
        )
    problem = _cannot_write_in(ancestor)
    if problem:
        raise BiteaskInputError(
            option, f"cannot create the folder {path}: cannot write into {ancestor} ({problem})"
        )
    return path


def _nearest_existing(path: Path) -> Path:
    """The closest ancestor of ``path`` that exists (the current folder at worst).

    Walks ``path.parents`` as typed, so a relative ``--out`` is reported
    relative (``afile``, not ``/home/…/afile``).
    """
    for parent in path.parents:
        if parent.exists():
            return parent
    return Path(".")  # pragma: no cover - "." or "/" ends every parents list


def _cannot_write_in(folder: Path) -> str | None:
    """Why nothing can be created in ``folder`` (the OS's reason), or ``None`` if it can.

    This tries: it creates an empty, hidden folder and removes it at once.
    Permission bits alone (os.access) do not tell: root passes them on a
    read-only or virtual file system (/sys, /proc) where mkdir still fails.
    """
    try:
        probe = tempfile.mkdtemp(prefix=".biteask-check-", dir=folder)
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    os.rmdir(probe)
    return None


def decode_utf8(data: bytes, where: str, expected: str) -> str:
    """Decode ``data`` read from ``where`` as UTF-8 (a leading BOM is dropped).

    ``expected`` says what the file should be ("a TOML file"). A file in
    another encoding (Latin-1, UTF-16) raises :class:`BiteaskInputError`
    naming the file, the first bad byte, its byte offset and line, so the
    user can find it in an editor.
    """
    # Editors on Windows often start UTF-8 files with a byte-order mark; it is
    # not part of the content, and the TOML and JSON parsers reject it. It is
    # cut off by hand (not with "utf-8-sig") so that byte offsets stay those
    # of the file.
    start = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[start:].decode("utf-8")
    except UnicodeDecodeError as exc:
        offset = start + exc.start
        line = data.count(b"\n", 0, offset) + 1
        raise BiteaskInputError(
            where,
            f"is not UTF-8 text (byte 0x{data[offset]:02x} at byte offset {offset}, "
            f"line {line}); expected {expected} saved as UTF-8",
        ) from None


def load_json_line(line: str, where: str) -> object:
    """Parse one line of a JSON Lines file; a bad line names ``where`` and the column.

    Each line is its own document, so the decoder's column is the column in
    this line (its message alone would not say where).
    """
    try:
        return json.loads(line)
    except json.JSONDecodeError as exc:
        raise BiteaskInputError(
            where, f"is not valid JSON at column {exc.colno}: {exc.msg}"
        ) from None


def write_durably(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all: a temporary file, fsynced, renamed.

    A process killed at any moment leaves either the old file or the new one
    (and perhaps ``NAME.partial``), never half of one; the folder is fsynced
    too, so the rename survives a power cut.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with partial.open("wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)
