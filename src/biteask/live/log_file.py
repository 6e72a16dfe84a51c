"""The session log's file: its layout, its checks on opening, its pragmas, its creation.

:data:`LOG_SCHEMA` and :data:`LOG_FILE` name and build the layout that
:mod:`biteask.live.log` describes; :func:`check_log` refuses a file that is
not one (naming the file and what is wrong); :func:`build_and_link` makes a
new log so that it is never seen half-built.
"""

from __future__ import annotations

import json
import os
import sqlite3
import tempfile
import time
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.io.sqlite_store import Schema

LOG_SCHEMA = "biteask.session-log/1"

EVENT_COLUMNS = ("seq", "kind", "at", "key", "data")
#: The log file's migrations (see :mod:`biteask.io.sqlite_store`); 1: as before versions.
LOG_FILE = Schema(
    "a session log",
    (
        (
            "CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)",
            "CREATE TABLE IF NOT EXISTS events ("
            " seq INTEGER PRIMARY KEY,"
            " kind TEXT NOT NULL CHECK (kind <> ''),"
            " at REAL NOT NULL,"
            " key TEXT UNIQUE,"
            " data TEXT NOT NULL)",
            "CREATE INDEX IF NOT EXISTS events_kind ON events (kind, seq)",
        ),
    ),
)


def set_pragmas(db: sqlite3.Connection) -> None:
    # WAL: an append is one small sequential write, readers (an export while
    # the meal runs) do not block it, and a torn last write is ignored on
    # recovery. synchronous=FULL: each commit fsyncs the WAL, so a committed
    # event survives a power cut or an OS crash too, not only a killed
    # process (NORMAL would keep it only against the latter).
    mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
    if str(mode).lower() != "wal":
        raise sqlite3.OperationalError(f"the file system does not allow WAL mode ({mode})")
    db.execute("PRAGMA synchronous=FULL")


def check_log(path: Path, db: sqlite3.Connection) -> dict[str, Any]:
    """The session settings of a biteask session log; errors say what the file is instead."""
    tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    if "meta" not in tables:
        raise BiteaskInputError(
            str(path), f"is an SQLite database but not a session log ({LOG_SCHEMA}): no meta table"
        )
    rows = dict(db.execute("SELECT name, value FROM meta").fetchall())
    schema = rows.get("schema")
    if schema != LOG_SCHEMA:
        found = "no schema" if schema is None else f"schema {schema!r}"
        raise BiteaskInputError(
            str(path), f"has {found}; expected a session log of schema {LOG_SCHEMA!r}"
        )
    columns = tuple(row[1] for row in db.execute("PRAGMA table_info(events)"))
    if columns != EVENT_COLUMNS:
        raise BiteaskInputError(
            str(path), f"is damaged: its events table has columns {columns}, not {EVENT_COLUMNS}"
        )
    check = db.execute("PRAGMA quick_check").fetchone()[0]
    if check != "ok":
        raise BiteaskInputError(str(path), f"is damaged (SQLite quick_check: {check})")
    try:
        meta = json.loads(rows["meta"])
    except (KeyError, TypeError, ValueError):
        raise BiteaskInputError(str(path), "is damaged: its session settings are missing") from None
    if not isinstance(meta, dict):
        raise BiteaskInputError(str(path), "is damaged: its session settings are not an object")
    return meta


def build_and_link(path: Path, meta: dict[str, Any]) -> None:
    """Write a complete new log under a temporary name, then link it to ``path``.

    ``os.link`` fails if ``path`` exists, so two sessions racing for one
    file cannot both create it, and ``path`` is never seen half-built.
    """
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".creating", dir=path.parent)
    os.close(fd)
    temporary = Path(name)
    try:
        db = sqlite3.connect(str(temporary), isolation_level=None)
        try:
            db.execute("PRAGMA synchronous=FULL")
            db.execute("BEGIN")
            for statement in LOG_FILE.statements():
                db.execute(statement)
            db.executemany(
                "INSERT INTO meta (name, value) VALUES (?, ?)",
                [("schema", LOG_SCHEMA), ("created", repr(time.time())), ("meta", dumps(meta))],
            )
            db.execute("COMMIT")
        finally:
            db.close()
        fsync(temporary)
        os.link(temporary, path)
        fsync(path.parent)
    finally:
        temporary.unlink(missing_ok=True)


def fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def dumps(value: dict[str, Any]) -> str:
    """``value`` as the log stores it (JSON)."""
    # Sorted keys: the same data is the same bytes in every log and export.
    return json.dumps(value, sort_keys=True, ensure_ascii=False, allow_nan=False)
