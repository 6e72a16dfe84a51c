"""A session log's writing connection, on a thread of its own: no commit holds the event loop.

Every meal of a ``biteask serve`` runs on one event loop, and so does every
STOP. A commit of the log waits for an ``fsync`` (a few milliseconds, far
more on a busy disk); made on the loop, it would hold every other meal and
every STOP for that long. So each :class:`~biteask.live.log.SessionLog` hands
its commits to a :class:`Committer`: one thread that owns the log's only
writing connection and runs the commits handed to it one at a time, in the
order they were handed over. The caller waits for its commit all the same
(an engine awaits it; a synchronous caller blocks), so a meal's next
step still starts only once its event is on disk; only the loop is free
meanwhile.

One thread per connection: the writing connection is opened by the log's
opener and then used (and closed) by this thread alone; the log's reads use
the opener's own connection, which a commit in progress never blocks (WAL).
"""

from __future__ import annotations

import queue
import sqlite3
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class _Job:
    work: Callable[[sqlite3.Connection], Any]
    done: Future[Any]


class Committer:
    """The thread that runs a log's writes on its writing connection, in order."""

    def __init__(self, db: sqlite3.Connection, name: str) -> None:
        """Start the thread; from now ``db`` (``check_same_thread=False``) is the thread's alone."""
        self._db = db
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        # A daemon: a log its program never closed must not keep the program from exiting.
        # A commit cut off so was never acknowledged: a kill, which the log survives.
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, work: Callable[[sqlite3.Connection], Any]) -> Future[Any]:
        """Run ``work(db)`` after every job handed over before it; its result or its error."""
        done: Future[Any] = Future()
        self._jobs.put(_Job(work, done))
        return done

    def close(self) -> None:
        """Run the jobs handed over so far, then close the connection and end the thread."""
        self._jobs.put(None)
        self._thread.join()

    def _run(self) -> None:
        try:
            while (job := self._jobs.get()) is not None:
                if not job.done.set_running_or_notify_cancel():
                    continue  # its caller gave up before it began: nothing written
                try:
                    job.done.set_result(job.work(self._db))
                except BaseException as exc:  # every error reaches the caller waiting for it
                    job.done.set_exception(exc)
        finally:
            self._db.close()
