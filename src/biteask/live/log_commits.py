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

``inline=True`` runs each commit at once in the caller's thread, with no
thread at all: for an event loop on virtual time (the safety state machine's
tests), where a commit finishing behind the loop's back would let the clock
jump ahead of it. The order and the errors are the same.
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

    def __init__(self, db: sqlite3.Connection, name: str, inline: bool = False) -> None:
        """Start the thread; from now ``db`` (``check_same_thread=False``) is the thread's alone.

        With ``inline`` there is no thread: each job runs in :meth:`submit`'s caller.
        """
        self._db = db
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        if not inline:
            # A daemon: a log its program never closed must not keep the program from exiting.
            # A commit cut off so was never acknowledged: a kill, which the log survives.
            self._thread = threading.Thread(target=self._run, name=name, daemon=True)
            self._thread.start()

    def submit(self, work: Callable[[sqlite3.Connection], Any]) -> Future[Any]:
        """Run ``work(db)`` after every job handed over before it; its result or its error."""
        done: Future[Any] = Future()
        self._jobs.put(_Job(work, done))
        if self._thread is None:
            self._run_ready()
        return done

    def close(self) -> None:
        """Run the jobs handed over so far, then close the connection and end the thread."""
        self._jobs.put(None)
        if self._thread is None:
            self._run_ready()
            self._db.close()
        else:
            self._thread.join()

    def _run(self) -> None:
        try:
            while (job := self._jobs.get()) is not None:
                self._do(job)
        finally:
            self._db.close()

    def _run_ready(self) -> None:
        """Inline: run every job queued so far, up to the end mark if there is one."""
        while not self._jobs.empty() and (job := self._jobs.get()) is not None:
            self._do(job)

    def _do(self, job: _Job) -> None:
        if not job.done.set_running_or_notify_cancel():
            return  # its caller gave up before it began: nothing written
        try:
            job.done.set_result(job.work(self._db))
        except BaseException as exc:  # every error reaches the caller waiting for it
            job.done.set_exception(exc)
