"""The model snapshot a server says it served (a response's ``model``), held to one.

An alias (``gpt-4o``) moves to a new snapshot (``gpt-4o-2024-08-06`` →
``gpt-4o-2024-11-20``) when the provider says so, also in the middle of a
recording; answers of two snapshots in one recording describe neither. So
the first answer that names its snapshot (or the lines of a resumed
recording) sets it, and an answer from another one stops the run before it
is used (:class:`ServedModelChanged`, exit code 2 in ``biteask record``).
"""

from __future__ import annotations

import threading

from biteask.errors import BiteaskInputError


class ServedModelChanged(BiteaskInputError):
    """The server answers from another snapshot than the answers before."""


class ServedModel:
    """The one snapshot a backend's answers come from (``None`` until one names it)."""

    def __init__(self, where: str) -> None:
        self.where = where
        self.snapshot: str | None = None
        self._source = "this run's first answer"
        self._lock = threading.Lock()

    def expect(self, snapshot: str, source: str) -> None:
        """Hold answers to ``snapshot``, which ``source`` came from (a recording's lines)."""
        with self._lock:
            self.snapshot, self._source = snapshot, source

    def check(self, served: object) -> None:
        """Take one answer's ``model``: the first sets the snapshot, another one stops."""
        if not isinstance(served, str) or not served:
            return  # the server does not say (nothing to hold it to)
        with self._lock:
            if self.snapshot is None:
                self.snapshot = served
                return
            if served == self.snapshot:
                return
            expected, source = self.snapshot, self._source
        raise ServedModelChanged(
            self.where,
            f"now serves model {served!r}, but {source} came from {expected!r} (the alias "
            "moved to a new snapshot?); one recording holds the answers of one snapshot: "
            "record the new one into another file (--out)",
        )
