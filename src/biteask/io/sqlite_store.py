"""What every SQLite file of biteask shares: ``PRAGMA user_version`` and ordered migrations.

Three stores keep SQLite files: the session log (:mod:`biteask.live.log`),
the answer cache (:mod:`biteask.backends.cache`) and the memory file
(:mod:`biteask.live.memory`). Each declares a :class:`Schema`: the
migrations that bring a file from version 0 (empty, or written before
biteask kept versions) to its current version, in order. Migration ``i``
(counting from 1) leaves the file at ``user_version = i``.

:func:`migrate` reads the file's ``user_version``; a file already current is
not written at all; an older one gets its missing migrations in one
``BEGIN IMMEDIATE`` transaction (with the new ``user_version``), so a crash
leaves it at its old version, and two processes migrating one file do it
once. A file of a newer version than the code knows is refused with a
:class:`~biteask.errors.BiteaskInputError` naming it, before anything is
written.

Migration 1 of every store is its schema as biteask wrote it before versions
(``CREATE … IF NOT EXISTS``), so an old file, whose tables are there already,
is only stamped ``user_version = 1``, its rows untouched.

>>> import tempfile
>>> from pathlib import Path
>>> schema = Schema("a notes file", (("CREATE TABLE IF NOT EXISTS notes (text TEXT)",),))
>>> db = connect(Path(tempfile.mkdtemp()) / "notes.db", "notes.db", schema)
>>> db.execute("PRAGMA user_version").fetchone()[0]
1
>>> db.close()
"""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from biteask.errors import BiteaskInputError

Synchronous = Literal["OFF", "NORMAL", "FULL"]
IsolationLevel = Literal["DEFERRED", "IMMEDIATE", "EXCLUSIVE"]


@dataclass(frozen=True)
class Schema:
    """A store's file: what it is called in errors, and its migrations in order."""

    #: What the file is, in errors: "a session log", "an answer cache", …
    what: str
    #: Migration i+1 is ``migrations[i]``: SQL statements run in order.
    migrations: tuple[Sequence[str], ...]

    @property
    def version(self) -> int:
        """The ``user_version`` of a file this code writes."""
        return len(self.migrations)

    def statements(self) -> list[str]:
        """Every migration's statements and the final ``user_version``: a new file, whole.

        For a store that builds a new file in a transaction of its own.
        """
        every = [statement for statements in self.migrations for statement in statements]
        # A pragma takes no parameters; the version is an int of our own.
        return [*every, f"PRAGMA user_version = {self.version:d}"]


def user_version(db: sqlite3.Connection) -> int:
    """The file's ``PRAGMA user_version`` (0: new, or written before biteask kept versions)."""
    return int(db.execute("PRAGMA user_version").fetchone()[0])


def refuse_newer(db: sqlite3.Connection, path: str, where: str, schema: Schema) -> int:
    """The file's version; :class:`BiteaskInputError` if it is newer than ``schema`` knows."""
    found = user_version(db)
    if found > schema.version:
        named = "" if where == path else f"{path}: "
        raise BiteaskInputError(
            where,
            f"{named}is {schema.what} of schema version {found}, newer than this biteask "
            f"reads (up to {schema.version}); open it with a newer biteask",
        )
    return found


def migrate(db: sqlite3.Connection, path: str, where: str, schema: Schema) -> int:
    """Bring the file of ``db`` to ``schema.version``; returns the version it was at.

    ``path`` names the file and ``where`` the error's place (the file
    itself, or the option that named it). Raises :class:`BiteaskInputError`
    for a file of a newer version. sqlite3 errors propagate: the store says
    what a broken file is in its own words.
    """
    found = refuse_newer(db, path, where, schema)
    if found == schema.version:
        return found  # nothing written: a current file is only read
    db.execute("BEGIN IMMEDIATE")
    try:
        # Again under the write lock: another process may have migrated meanwhile.
        found = refuse_newer(db, path, where, schema)
        for statements in schema.migrations[found:]:
            for statement in statements:
                db.execute(statement)
        db.execute(f"PRAGMA user_version = {schema.version:d}")
        db.execute("COMMIT")
    except BaseException:
        with contextlib.suppress(sqlite3.Error):
            db.execute("ROLLBACK")
        raise
    return found


def set_journal(db: sqlite3.Connection, wal: bool, synchronous: Synchronous | None = None) -> None:
    """WAL mode (if the file system allows it: a store that needs it checks) and ``synchronous``."""
    if wal:
        db.execute("PRAGMA journal_mode=WAL")
    if synchronous is not None:
        db.execute(f"PRAGMA synchronous={synchronous}")


def connect(
    path: Path,
    where: str,
    schema: Schema,
    *,
    wal: bool = False,
    synchronous: Synchronous | None = None,
    timeout: float = 10.0,
    check_same_thread: bool = True,
    isolation_level: IsolationLevel | None = "DEFERRED",
) -> sqlite3.Connection:
    """Open (or create) ``path`` with the settings given, and migrate it.

    ``isolation_level`` is sqlite3's (``"DEFERRED"``, as its default: a
    transaction begins before each write and ends at ``commit``; ``None``:
    autocommit, the store says ``BEGIN`` itself). On an error the connection is closed; the
    store turns sqlite3 errors into its own words.
    """
    db = sqlite3.connect(
        str(path),
        timeout=timeout,
        check_same_thread=check_same_thread,
        isolation_level=isolation_level,
    )
    try:
        set_journal(db, wal, synchronous)
        migrate(db, str(path), where, schema)
    except BaseException:
        db.close()
        raise
    return db
