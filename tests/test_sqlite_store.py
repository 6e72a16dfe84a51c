"""``PRAGMA user_version`` and migrations: the base, and the three stores opening old files.

The "old" files are built here with the exact statements biteask wrote before
it kept versions (no ``user_version``, so 0); each store must open one,
stamp it with its current version and keep every row.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import pytest

from biteask.backends.cache import CACHE_FILE, ResponseCache
from biteask.errors import BiteaskInputError
from biteask.io.sqlite_store import Schema, connect, migrate, user_version
from biteask.live.log import LOG_FILE, SessionLog
from biteask.live.memory import MEMORY_FILE, LiveMemory, Recall

TWO = Schema(
    "a test file",
    (
        ("CREATE TABLE IF NOT EXISTS notes (text TEXT NOT NULL)",),
        ("ALTER TABLE notes ADD COLUMN at REAL NOT NULL DEFAULT 0",),
    ),
)


def _version(path: Path) -> int:
    db = sqlite3.connect(path)
    try:
        return int(db.execute("PRAGMA user_version").fetchone()[0])
    finally:
        db.close()


def test_a_new_file_gets_every_migration_in_order(tmp_path: Path) -> None:
    db = connect(tmp_path / "n.db", "n.db", TWO)
    columns = [row[1] for row in db.execute("PRAGMA table_info(notes)")]
    assert (user_version(db), columns) == (2, ["text", "at"])
    db.close()


def test_a_file_at_version_1_gets_only_migration_2_and_keeps_its_rows(tmp_path: Path) -> None:
    path = tmp_path / "n.db"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE notes (text TEXT NOT NULL)")
    db.execute("INSERT INTO notes VALUES ('kept')")
    db.execute("PRAGMA user_version = 1")
    db.commit()
    db.close()
    db = connect(path, str(path), TWO)
    assert db.execute("SELECT text, at FROM notes").fetchall() == [("kept", 0.0)]
    assert migrate(db, str(path), str(path), TWO) == 2  # current now: nothing more to do
    db.close()


def test_a_failing_migration_leaves_the_file_as_it_was(tmp_path: Path) -> None:
    path = tmp_path / "n.db"
    connect(path, str(path), Schema("a test file", TWO.migrations[:1])).close()
    broken = Schema("a test file", (*TWO.migrations, ("CREATE TABLE notes (x)",)))
    with pytest.raises(sqlite3.OperationalError, match="already exists"):
        connect(path, str(path), broken)
    # Migration 2 ran inside the same transaction as the failing 3: rolled back too.
    db = sqlite3.connect(path)
    assert [row[1] for row in db.execute("PRAGMA table_info(notes)")] == ["text"]
    db.close()
    assert _version(path) == 1


def test_a_file_of_a_newer_version_is_refused_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "n.db"
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 3")
    db.close()
    with pytest.raises(BiteaskInputError) as caught:
        connect(path, "--notes", TWO)
    assert str(caught.value) == (
        f"--notes: {path}: is a test file of schema version 3, newer than this biteask reads "
        "(up to 2); open it with a newer biteask"
    )
    assert _version(path) == 3


# ---- the three stores, on files as biteask wrote them before versions ----------------


def _old_log(path: Path) -> None:
    """A session log exactly as biteask.live.log wrote it before ``user_version``."""
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("BEGIN")
    db.execute("CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)")
    db.execute(
        "CREATE TABLE events ( seq INTEGER PRIMARY KEY, kind TEXT NOT NULL CHECK (kind <> ''),"
        " at REAL NOT NULL, key TEXT UNIQUE, data TEXT NOT NULL)"
    )
    db.execute("CREATE INDEX events_kind ON events (kind, seq)")
    db.executemany(
        "INSERT INTO meta (name, value) VALUES (?, ?)",
        [
            ("schema", "biteask.session-log/1"),
            ("created", repr(time.time())),
            ("meta", json.dumps({"rule": "rule_2"})),
        ],
    )
    db.execute(
        "INSERT INTO events (kind, at, key, data) VALUES ('answer', 1.5, 'q1', '{\"choice\": 1}')"
    )
    db.execute("COMMIT")
    db.close()


def test_an_old_session_log_opens_is_stamped_and_keeps_its_events(tmp_path: Path) -> None:
    path = tmp_path / "meal.db"
    _old_log(path)
    assert _version(path) == 0
    with SessionLog.open(path) as log:
        assert log.meta == {"rule": "rule_2"}
        assert [(e.seq, e.kind, e.key, e.data) for e in log.events()] == [
            (1, "answer", "q1", {"choice": 1})
        ]
        again = log.append("answer", {"choice": 2}, key="q1")  # the key is still unique
        assert again.seq == 1 and again.data == {"choice": 1}
        assert log.append("question_shown", {"question": "q2"}).seq == 2
    assert _version(path) == LOG_FILE.version == 1


def test_a_new_session_log_is_at_the_current_version(tmp_path: Path) -> None:
    SessionLog.create(tmp_path / "meal.db", {}).close()
    assert _version(tmp_path / "meal.db") == LOG_FILE.version


def test_a_session_log_of_a_newer_version_is_refused_not_called_damaged(tmp_path: Path) -> None:
    path = tmp_path / "meal.db"
    _old_log(path)
    db = sqlite3.connect(path)
    db.execute("ALTER TABLE events ADD COLUMN robot TEXT")  # what a later version might do
    db.execute("PRAGMA user_version = 7")
    db.commit()
    db.close()
    with pytest.raises(BiteaskInputError, match=r"is a session log of schema version 7") as got:
        SessionLog.open(path)
    assert got.value.where == str(path)


def test_an_old_answer_cache_opens_is_stamped_and_keeps_its_answers(tmp_path: Path) -> None:
    path = tmp_path / "cache.sqlite"
    db = sqlite3.connect(path)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute(
        "CREATE TABLE IF NOT EXISTS answers ("
        " key TEXT PRIMARY KEY, value TEXT NOT NULL, created REAL NOT NULL)"
    )
    db.execute("CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT)")
    db.execute("INSERT OR IGNORE INTO meta VALUES ('schema', 'biteask.cache/1')")
    db.execute("INSERT INTO answers VALUES ('k1', '{\"a\": 1}', 2.0)")
    db.commit()
    db.close()
    with ResponseCache(path) as cache:
        assert (cache.get("k1"), len(cache)) == ({"a": 1}, 1)
        cache.put("k2", {"b": 2})
    assert _version(path) == CACHE_FILE.version == 1
    with ResponseCache(path) as cache:
        assert (cache.get("k1"), cache.get("k2")) == ({"a": 1}, {"b": 2})


def test_an_answer_cache_of_a_newer_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "cache.sqlite"
    ResponseCache(path).close()
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 2")
    db.close()
    with pytest.raises(BiteaskInputError, match=r"is an answer cache of schema version 2") as got:
        ResponseCache(path)
    assert got.value.where == str(path)


_OLD_MEMORY = """
CREATE TABLE IF NOT EXISTS answers (
    sha256 TEXT, dish TEXT, plate TEXT, position INTEGER, module TEXT NOT NULL,
    upstream TEXT, answer TEXT NOT NULL, at REAL NOT NULL
);
CREATE UNIQUE INDEX IF NOT EXISTS answers_once ON answers (
    IFNULL(sha256, ''), IFNULL(dish, ''), IFNULL(plate, ''), IFNULL(position, -1), module,
    IFNULL(upstream, ''), answer, at
);
"""


def test_an_old_memory_file_opens_is_stamped_and_keeps_its_answers(tmp_path: Path) -> None:
    path = tmp_path / "memory.db"
    db = sqlite3.connect(path)
    db.executescript(_OLD_MEMORY)
    db.execute(
        "INSERT INTO answers VALUES ('abc', 'fruit_salad', 'banana,grape', 0, 'm1', NULL,"
        " 'banana', 10.0)"
    )
    db.commit()
    db.close()
    memory = LiveMemory(path)
    question = Recall(
        module="m1",
        sha256="abc",
        dish="fruit_salad",
        plate="banana,grape",
        position=0,
        upstream=None,
    )
    assert memory.recall(question) == "banana"
    assert _version(path) == MEMORY_FILE.version == 1


def test_a_memory_file_of_a_newer_version_is_refused_naming_the_option(tmp_path: Path) -> None:
    path = tmp_path / "memory.db"
    LiveMemory(path)
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 5")
    db.close()
    with pytest.raises(BiteaskInputError) as got:
        LiveMemory(path)
    assert got.value.where == "--memory-file"
    assert f"{path}: is a memory file of schema version 5" in str(got.value)
