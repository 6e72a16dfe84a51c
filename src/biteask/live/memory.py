"""Learning from answers in live sessions: a person's answer is not asked for twice.

With ``--memory`` a person's answer to a module's question about a bite is
remembered for the rest of the meal. A *question* is the module, the plate
image and, for m2, the food it is asked about (its upstream): "is this the
strawberry?" about this image, "skewer, scoop or twirl the strawberry?"
about it. When the same question comes again (a retry after a miss, the same
plate photo again), the rule is not consulted and the person is not asked:
the remembered answer is used.

The lookup is by the image's exact SHA-256 first; else, for a dish bite, by
the same dish, the same foods on the plate and the same item position (the
bite's target index on its plate): another photo of the same plate. The
plate's foods are part of the key because a position alone names different
items on different plates: a dish eaten one item per image has its target
at index 0 of every image, and the position alone would answer bite 2 with
bite 1's food. A folder image or camera frame has no known position, so
only its exact image is looked up.

Each answer remembered is an event of the session's log (``…/remember``),
so a resumed session, walking its log again, remembers the same answers in
the same order and decides the same way. With ``--memory-file FILE`` the
answers are also kept across meals in one SQLite table, read when the
session starts and appended to on every answer; lookups then also search it
(this meal's answers first).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.io.sqlite_store import Schema, connect
from biteask.live.session_data import Bite
from biteask.spec import Module

#: The one table of a memory file; a row is one answer. ``at`` is the time
#: of the answer's ``remember`` event in its session's log (seconds since
#: the epoch), so a resumed session appending it again adds nothing.
#: Migration 1 (see :mod:`biteask.io.sqlite_store`) is the schema as before versions.
MEMORY_FILE = Schema(
    "a memory file",
    (
        (
            """CREATE TABLE IF NOT EXISTS answers (
    sha256 TEXT,
    dish TEXT,
    plate TEXT,
    position INTEGER,
    module TEXT NOT NULL,
    upstream TEXT,
    answer TEXT NOT NULL,
    at REAL NOT NULL
)""",
            """CREATE UNIQUE INDEX IF NOT EXISTS answers_once ON answers (
    IFNULL(sha256, ''), IFNULL(dish, ''), IFNULL(plate, ''), IFNULL(position, -1), module,
    IFNULL(upstream, ''), answer, at
)""",
        ),
    ),
)
#: How long an append waits for another session writing the same file.
BUSY_SECONDS = 10.0


@dataclass(frozen=True)
class Recall:
    """Which question an answer is about: the module, the image, the upstream food.

    ``plate`` is the plate's foods in order, joined by commas (a dish bite).
    """

    module: str
    sha256: str | None
    dish: str | None
    plate: str | None
    position: int | None
    upstream: str | None

    def exact(self) -> tuple[str, str, str | None] | None:
        """The key of the exact image (None: the image has no hash)."""
        return None if self.sha256 is None else (self.module, self.sha256, self.upstream)

    def place(self) -> tuple[str, str, str, int, str | None] | None:
        """The key of the dish, plate and item position (None: one is unknown)."""
        if self.dish is None or self.plate is None or self.position is None:
            return None
        return (self.module, self.dish, self.plate, self.position, self.upstream)

    def as_dict(self) -> dict[str, Any]:
        """The question as the log's ``remember`` event keeps it (the answer is added)."""
        return asdict(self)


class _Answers:
    """Answers by exact image and by place; a later answer to a question replaces it."""

    def __init__(self) -> None:
        self.exact: dict[tuple[str, str, str | None], str] = {}
        self.place: dict[tuple[str, str, str, int, str | None], str] = {}

    def note(self, question: Recall, answer: str) -> None:
        exact, place = question.exact(), question.place()
        if exact is not None:
            self.exact[exact] = answer
        if place is not None:
            self.place[place] = answer


class LiveMemory:
    """The answers of this meal (and, with a file, of earlier meals) by question."""

    def __init__(self, file: Path | None = None) -> None:
        self.file = file
        self.meal = _Answers()
        self.earlier = _Answers()
        if file is not None:
            for row in _read(file):
                self.earlier.note(_question(dict(row)), str(row["answer"]))

    def recall(self, question: Recall) -> str | None:
        """The answer to ``question``: by exact image (this meal, then the file), then by place."""
        exact, place = question.exact(), question.place()
        for key, table in ((exact, "exact"), (place, "place")):
            if key is None:
                continue
            for answers in (self.meal, self.earlier):
                found = getattr(answers, table).get(key)
                if found is not None:
                    return str(found)
        return None

    def note(self, event: Mapping[str, Any], at: float) -> None:
        """Remember the answer of a ``remember`` event (and append it to the file, once)."""
        question = _question(event)
        self.meal.note(question, str(event["answer"]))
        if self.file is not None:
            _append(self.file, [(*_row(question), str(event["answer"]), at)])


def _question(data: Mapping[str, Any]) -> Recall:
    position = data.get("position")
    return Recall(
        module=str(data["module"]),
        sha256=data.get("sha256"),
        dish=data.get("dish"),
        plate=data.get("plate"),
        position=None if position is None else int(position),
        upstream=data.get("upstream"),
    )


def _row(question: Recall) -> tuple[Any, ...]:
    q = question
    return (q.sha256, q.dish, q.plate, q.position, q.module, q.upstream)


def _connect(file: Path) -> sqlite3.Connection:
    """The memory file, its table made if new; a file that is not one is a clear error."""
    try:
        db = connect(file, "--memory-file", MEMORY_FILE, timeout=BUSY_SECONDS)
        db.row_factory = sqlite3.Row
    except sqlite3.Error as exc:
        raise BiteaskInputError("--memory-file", f"{file} is not a memory file: {exc}") from None
    return db


def _read(file: Path) -> list[sqlite3.Row]:
    db = _connect(file)
    try:
        rows: list[sqlite3.Row] = db.execute("SELECT * FROM answers ORDER BY at").fetchall()
        return rows
    except sqlite3.Error as exc:
        raise BiteaskInputError("--memory-file", f"{file}: {exc}") from None
    finally:
        db.close()


def _append(file: Path, rows: Iterable[tuple[Any, ...]]) -> None:
    db = _connect(file)
    try:
        with db:
            db.executemany("INSERT OR IGNORE INTO answers VALUES (?, ?, ?, ?, ?, ?, ?, ?)", rows)
    finally:
        db.close()


def bite_question(bite: Bite, module: Module, upstream: str | None) -> Recall:
    """The question a module asks about ``bite`` (for m2, about the food ``upstream``)."""
    image = bite.image
    # Only a dish says which item the bite is; a folder image or frame has no position.
    position = image.items.index(image.target) if bite.truth_known else None
    return Recall(
        module=module.name,
        sha256=image.sha256,
        dish=image.dish if bite.truth_known else None,
        plate=",".join(image.labels) if bite.truth_known else None,
        position=position,
        upstream=upstream if module.name != "m1" else None,
    )
