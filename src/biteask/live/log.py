"""The session log: every event of a live session, in SQLite, committed before the next step.

A live session is event-sourced: what the robot saw, what the models said,
what the rule decided, each question shown and each answer given, each robot
command and its outcome are appended as :class:`Event` rows, and the state of
a session is whatever those events say. :meth:`SessionLog.append` returns
only after its event is committed and on disk, so the robot never moves on a
decision the log does not hold, and a session killed at any moment (SIGKILL,
a power cut) resumes from its last committed event.

An event may carry an idempotency ``key`` (an answer is keyed by the id of
its question). Appending a key the log already holds writes nothing and
returns the event already there, so an engine that resumes and replays its
last step never duplicates an answer.

The file holds two tables: ``meta`` (``schema`` = :data:`LOG_SCHEMA`,
``created``, and ``meta``: the session settings given to
:meth:`SessionLog.create`, as JSON) and ``events`` (``seq INTEGER PRIMARY KEY, kind, at, key UNIQUE,
data``). ``seq`` counts 1, 2, 3, … in append order: events are never deleted
and a failed append rolls back, so there are no gaps. ``PRAGMA user_version``
is the version of this layout (:data:`LOG_FILE`, see :mod:`biteask.io.sqlite_store`).

Threading: a :class:`SessionLog` belongs to the thread that opened it (an
asyncio engine's event loop): only that thread appends and reads. Its commits
are made on a thread of its own (:mod:`biteask.live.log_commits`), which
holds the log's one writing connection, so one meal's ``fsync`` never holds
the loop that serves every other meal and every STOP. The caller still waits
for its commit, on purpose: the next step must not start before its event is
durable. An engine awaits :meth:`SessionLog.append_async` (the loop
runs meanwhile); :meth:`SessionLog.append` blocks its thread for the commit
(a terminal session, a script; on a loop it holds the loop, as before);
:meth:`SessionLog.append_later` hands one over without waiting (the robot's
"goal sent", which the robot calls synchronously): its commit comes before
any append handed over after it, and if it fails, every later one fails
saying so, so its loss surfaces at the meal's next step. Reads use the
opener's connection: a commit in progress does not block them (WAL) and they
see every commit acknowledged; :meth:`SessionLog.find` reads an index of the
keys in memory instead, which each commit adds to. One process writes a session at a time;
others may read it.

>>> import tempfile
>>> from pathlib import Path
>>> folder = tempfile.mkdtemp()
>>> with SessionLog.create(Path(folder) / "meal.db", {"rule": "rule2"}) as log:
...     shown = log.append("question_shown", {"question": "q1"})
...     first = log.append("answer", {"choice": 1}, key="q1")
...     again = log.append("answer", {"choice": 1}, key="q1")
>>> (shown.seq, first.seq, again == first)
(1, 2, True)
>>> log = SessionLog.open(Path(folder) / "meal.db")
>>> log.meta, [e.kind for e in log.events()], log.last("answer") == first
({'rule': 'rule2'}, ['question_shown', 'answer'], True)
>>> log.close()
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sqlite3
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.io.sqlite_store import migrate, refuse_newer
from biteask.live.log_commits import Committer
from biteask.live.log_file import (
    LOG_FILE,
    LOG_SCHEMA,
    build_and_link,
    check_log,
    dumps,
    set_pragmas,
)
from biteask.live.log_json import check_json_object

__all__ = ["LOG_FILE", "LOG_SCHEMA", "Event", "SessionLog"]
_SELECT = "SELECT seq, kind, at, key, data FROM events"


@dataclass(frozen=True)
class Event:
    """One committed event of a session log.

    ``seq`` counts 1, 2, 3, … in append order with no gaps; ``kind`` names
    what happened (``"answer"``, ``"robot_outcome"``, …); ``at`` is
    ``time.time()`` when it was appended; ``key`` is its idempotency key
    (unique in the log) or ``None``; ``data`` is its JSON object, as read
    back from the log.
    """

    seq: int
    kind: str
    at: float
    key: str | None
    data: dict[str, Any]


def _event(row: tuple[Any, ...]) -> Event:
    seq, kind, at, key, data = row
    return Event(seq=int(seq), kind=str(kind), at=float(at), key=key, data=json.loads(data))


class SessionLog:
    """An append-only, crash-safe log of one live session (see the module docstring).

    Make one with :meth:`create` (a new file) or :meth:`open` (resume an
    existing one); it is a context manager that closes the file.
    """

    def __init__(
        self,
        path: Path,
        db: sqlite3.Connection,
        writer: sqlite3.Connection,
        meta: dict[str, Any],
        inline: bool = False,
    ) -> None:
        """Wrap open, checked connections; use :meth:`create` or :meth:`open` instead.

        ``db`` is for reading, on this thread; ``writer`` goes to the log's commit
        thread (``inline``: commits run in the caller's thread, see :class:`Committer`).
        """
        self.path = path
        self._db: sqlite3.Connection | None = db
        self._commits = Committer(writer, f"log {path.name}", inline=inline)
        self._meta_text = dumps(meta)
        self._thread = threading.get_ident()
        #: A commit handed over without waiting that failed (read and set on the commit thread).
        self._lost: str | None = None
        #: Every event's row, in seq order, and by kind and by key: what the reads read, with
        #: no query (see :meth:`find`). Added to by the commit thread once a commit is on disk.
        self._rows: list[tuple[Any, ...]] = []
        self._kinds: dict[str, list[tuple[Any, ...]]] = {}
        self._keys: dict[str, tuple[Any, ...]] = {}
        for row in db.execute(f"{_SELECT} ORDER BY seq"):
            self._keep(row)

    @classmethod
    def create(cls, path: Path, meta: dict[str, Any], inline: bool = False) -> SessionLog:
        """Create a new session log at ``path`` holding the session settings ``meta``.

        The file appears whole or not at all: it is built under a temporary
        name next to ``path`` and linked into place, so a process killed
        while creating leaves no half-made log behind (at worst a hidden
        ``.NAME.*.creating`` file next to it, safe to delete). Raises
        :class:`BiteaskInputError` naming ``path`` when something already
        exists there, when its folder cannot be written, or when ``meta`` is
        not a JSON object.
        """
        check_json_object(meta, f"{path}: session settings")
        if path.exists() or path.is_symlink():
            raise BiteaskInputError(
                str(path), "already exists; a new session needs a new file (resume one with open)"
            )
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BiteaskInputError(str(path), f"cannot create its folder ({exc})") from None
        try:
            build_and_link(path, meta)
        except FileExistsError:
            # Another process created it between the check above and the link.
            raise BiteaskInputError(
                str(path), "already exists; a new session needs a new file (resume one with open)"
            ) from None
        except (OSError, sqlite3.Error) as exc:
            raise BiteaskInputError(
                str(path), f"cannot create a session log here ({exc})"
            ) from None
        return cls.open(path, inline=inline)

    @classmethod
    def open(cls, path: Path, inline: bool = False) -> SessionLog:
        """Open the session log at ``path`` to read it or to resume its session.

        Raises :class:`BiteaskInputError` naming ``path`` when there is no
        file there, when it is a folder, not an SQLite database, an SQLite
        database that is not a biteask session log, a log of another schema,
        or a damaged one. ``inline``: every commit runs at once in the
        caller's thread, not on the log's commit thread (a loop on virtual time).
        """
        if not path.exists():
            raise BiteaskInputError(
                str(path), f"no such file; expected a session log ({LOG_SCHEMA})"
            )
        if path.is_dir():
            raise BiteaskInputError(
                str(path), f"is a folder; expected a session log file ({LOG_SCHEMA})"
            )
        try:
            # mode=rw: opening must never create or convert a file that is not a log.
            # check_same_thread off: the log's own check (_connection) holds it to one
            # thread, in its own words, and :meth:`adopt` may hand it to another.
            db = sqlite3.connect(
                f"{path.resolve().as_uri()}?mode=rw",
                uri=True,
                timeout=10.0,
                isolation_level=None,
                check_same_thread=False,
            )
        except sqlite3.Error as exc:
            raise BiteaskInputError(str(path), f"cannot open as a session log ({exc})") from None
        writer: sqlite3.Connection | None = None
        try:
            # A log of a newer biteask is said so, not called damaged for its new columns.
            refuse_newer(db, str(path), str(path), LOG_FILE)
            meta = check_log(path, db)
            set_pragmas(db)
            migrate(db, str(path), str(path), LOG_FILE)
            # The commit thread's own connection (no other thread uses it; see the docstring).
            writer = sqlite3.connect(
                f"{path.resolve().as_uri()}?mode=rw",
                uri=True,
                timeout=10.0,
                isolation_level=None,
                check_same_thread=False,
            )
            set_pragmas(writer)
        except (BiteaskInputError, sqlite3.Error) as exc:
            db.close()
            if writer is not None:
                writer.close()
            if isinstance(exc, BiteaskInputError):
                raise
            raise BiteaskInputError(
                str(path), f"is not a usable session log ({LOG_SCHEMA}): {exc}"
            ) from None
        return cls(path, db, writer, meta, inline)

    def adopt(self) -> None:
        """Make the calling thread the log's one user (it was opened on another).

        A server opens a new meal on a worker thread, then hands it to its
        event loop: from this call on, only the loop may use the log. The
        hand-over must happen after the opening thread's last use (awaiting
        the thread's result is such a point).
        """
        self._thread = threading.get_ident()

    @property
    def meta(self) -> dict[str, Any]:
        """The session settings given to :meth:`create` (a fresh copy each time)."""
        value: dict[str, Any] = json.loads(self._meta_text)
        return value

    def append(self, kind: str, data: dict[str, Any], key: str | None = None) -> Event:
        """Append one event and return it once it is committed and durable.

        With a ``key`` the log already holds, nothing is written and the
        event already there is returned (a replayed answer is never
        duplicated); that event must be of the same ``kind``, since one key
        naming two kinds of event is a bug in the caller's keys. Raises
        :class:`BiteaskInputError` when ``kind`` is empty, ``key`` is an
        empty string, or ``data`` is not a JSON object (naming the field
        that is not JSON: ``data.quantities.g``).

        It blocks this thread until the commit is on disk: on an event loop,
        await :meth:`append_async` instead, which frees the loop meanwhile.
        """
        return self._submit(kind, data, key, waited=True).result()

    async def append_async(self, kind: str, data: dict[str, Any], key: str | None = None) -> Event:
        """:meth:`append`, awaited: it returns once the event is durable, and the loop runs on.

        The commit is the log's commit thread's; a bad event is refused at
        once, a failed commit raises here, as from :meth:`append`.
        """
        return await asyncio.wrap_future(self._submit(kind, data, key, waited=True))

    def append_later(
        self, kind: str, data: dict[str, Any], key: str | None = None
    ) -> Future[Event]:
        """Hand one event to the commit thread without waiting; the future of its commit.

        For a caller that cannot wait (a synchronous callback on the event
        loop). Every append handed over after it is committed after it; if
        its commit fails, each of them fails too, naming it, so the loss is
        never silent. A bad event is refused at once, as by :meth:`append`.
        """
        return self._submit(kind, data, key, waited=False)

    def _submit(
        self, kind: str, data: dict[str, Any], key: str | None, waited: bool
    ) -> Future[Event]:
        """Check the event here (errors at once), commit it on the commit thread."""
        self._connection()
        if not isinstance(kind, str) or not kind:
            raise BiteaskInputError(
                f"{self.path}: event kind", f"must be a non-empty string, not {kind!r}"
            )
        if key is not None and (not isinstance(key, str) or not key):
            raise BiteaskInputError(
                f"{self.path}: {kind} event key", f"must be a non-empty string or None, not {key!r}"
            )
        check_json_object(data, f"{self.path}: {kind} event data")
        text = dumps(data)

        def work(db: sqlite3.Connection) -> Event:
            if self._lost is not None:
                raise BiteaskInputError(
                    str(self.path), f"cannot write the {kind} event: {self._lost}"
                )
            try:
                return self._commit(db, kind, text, key)
            except BaseException as exc:
                if not waited:  # nobody waits for this one: the next append says it
                    self._lost = f"an earlier {kind} event was not written ({exc})"
                raise

        return self._commits.submit(work)

    def _commit(self, db: sqlite3.Connection, kind: str, text: str, key: str | None) -> Event:
        """Write one checked event (on the commit thread): the event, or the one its key names."""
        try:
            # IMMEDIATE takes the write lock first, so the key lookup and the
            # insert see the same log even if another process writes too.
            db.execute("BEGIN IMMEDIATE")
            try:
                existing = self._find(db, key) if key is not None else None
                if existing is None:
                    at = time.time()
                    cursor = db.execute(
                        "INSERT INTO events (kind, at, key, data) VALUES (?, ?, ?, ?)",
                        (kind, at, key, text),
                    )
                db.execute("COMMIT")
            except BaseException:
                # A failed or interrupted append leaves no trace (and no gap in seq).
                with contextlib.suppress(sqlite3.Error):
                    db.execute("ROLLBACK")
                raise
        except sqlite3.Error as exc:
            raise BiteaskInputError(
                str(self.path), f"cannot write the {kind} event ({exc})"
            ) from None
        if existing is not None:
            if existing.kind != kind:
                raise BiteaskInputError(
                    f"{self.path}: {kind} event key",
                    f"{key!r} already names event {existing.seq}, a {existing.kind!r} event",
                )
            return existing
        seq = cursor.lastrowid
        assert seq is not None
        self._keep((seq, kind, at, key, text))  # committed: the reads may say so
        return Event(seq=seq, kind=kind, at=at, key=key, data=json.loads(text))

    def _keep(self, row: tuple[Any, ...]) -> None:
        """Add one committed event's row to what the reads read."""
        self._rows.append(row)
        self._kinds.setdefault(row[1], []).append(row)
        if row[3] is not None:
            self._keys[row[3]] = row

    def find(self, key: str) -> Event | None:
        """The event with idempotency key ``key``, or ``None``.

        The reads (this, :meth:`events`, :meth:`last`) read the log's events
        as kept in memory (read on opening, added to by each commit once it
        is on disk), not by a query: an engine looks a key up before nearly
        every step and reads the bite's outcomes at every decision, and each
        query handed the GIL over to the other meals' commit threads. They
        hold because one log object writes a session at a time (``biteask
        serve`` locks it); each event is parsed afresh, as a query's would be.
        """
        self._connection()  # closed, or another thread's: the same errors as a query's
        row = self._keys.get(key)
        return None if row is None else _event(row)

    def events(self, kind: str | None = None, after: int = 0) -> list[Event]:
        """Events with ``seq > after`` in append order, only those of ``kind`` if given."""
        self._connection()
        if isinstance(after, bool) or not isinstance(after, int) or after < 0:
            raise BiteaskInputError(
                f"{self.path}: after", f"must be a seq (int >= 0), not {after!r}"
            )
        rows = self._rows if kind is None else self._kinds.get(kind, [])
        return [_event(row) for row in list(rows) if row[0] > after]

    def last(self, kind: str | None = None) -> Event | None:
        """The most recent event (of ``kind`` if given), or ``None`` when there is none."""
        self._connection()
        rows = self._rows if kind is None else self._kinds.get(kind, [])
        return _event(rows[-1]) if rows else None

    def close(self) -> None:
        """Close the file, once every append handed over is written; closing twice is harmless."""
        if self._db is not None:
            self._commits.close()
            self._db.close()
            self._db = None

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._db is None else "open"
        return f"SessionLog({str(self.path)!r}, {state})"

    def _connection(self) -> sqlite3.Connection:
        if self._db is None:
            raise BiteaskInputError(str(self.path), "the session log is closed")
        if threading.get_ident() != self._thread:
            # sqlite3 would refuse too (check_same_thread), but deep inside an
            # append and in its own words; this names the rule.
            raise RuntimeError(
                f"{self.path}: a session log is used only from the thread that opened it "
                "(the engine's event loop)"
            )
        return self._db

    @staticmethod
    def _find(db: sqlite3.Connection, key: str) -> Event | None:
        row = db.execute(f"{_SELECT} WHERE key = ?", (key,)).fetchone()
        return None if row is None else _event(row)
