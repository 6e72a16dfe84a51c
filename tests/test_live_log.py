"""The session log: its contract (append, keys, events, last, meta, reopen) and every bad input."""

from __future__ import annotations

import asyncio
import itertools
import json
import sqlite3
import threading
from pathlib import Path
from typing import Any

import pytest

from biteask.backends.cache import ResponseCache
from biteask.errors import BiteaskInputError
from biteask.live import LOG_SCHEMA, Event, SessionLog

META: dict[str, Any] = {"rule": "rule2", "epsilon": 0.05, "modules": ["m1", "m2"]}


@pytest.fixture
def log(tmp_path: Path) -> SessionLog:
    return SessionLog.create(tmp_path / "meal.db", META)


def _meal(log: SessionLog) -> list[Event]:
    return [
        log.append("image", {"path": "plate1.jpg"}),
        log.append("question_shown", {"question": "q1", "text": "Is this the strawberry?"}),
        log.append("answer", {"choice": 0, "latency_s": 2.5}, key="q1"),
        log.append("robot_command", {"food": "strawberry", "action": "skewer"}),
        log.append("question_shown", {"question": "q2", "text": "Did I get it?"}),
        log.append("answer", {"choice": 1, "latency_s": 1.0}, key="q2"),
    ]


def test_append_numbers_events_from_one_and_returns_what_is_read_back(log: SessionLog) -> None:
    events = _meal(log)
    assert [e.seq for e in events] == [1, 2, 3, 4, 5, 6]
    assert log.events() == events
    assert events[2] == Event(
        events[2].seq, "answer", events[2].at, "q1", {"choice": 0, "latency_s": 2.5}
    )
    assert all(a.at <= b.at for a, b in itertools.pairwise(events))


def test_tuples_come_back_as_lists_both_from_append_and_from_the_file(log: SessionLog) -> None:
    event = log.append("model_output", {"top": ("banana", 62.0)})
    assert event.data == {"top": ["banana", 62.0]} == log.events()[0].data


def test_an_existing_key_writes_nothing_and_returns_the_first_event(log: SessionLog) -> None:
    _meal(log)
    again = log.append("answer", {"choice": 2, "latency_s": 9.0}, key="q1")
    assert again.seq == 3 and again.data == {"choice": 0, "latency_s": 2.5}
    assert len(log.events()) == 6 and log.last() is not None and log.last().seq == 6  # type: ignore[union-attr]
    assert log.find("q1") == again and log.find("q3") is None


def test_a_key_reused_for_another_kind_of_event_is_refused(log: SessionLog) -> None:
    _meal(log)
    with pytest.raises(BiteaskInputError, match=r"'q1' already names event 3, a 'answer' event"):
        log.append("robot_outcome", {"success": True}, key="q1")
    assert len(log.events()) == 6


def test_events_filter_by_kind_and_after(log: SessionLog) -> None:
    _meal(log)
    assert [e.seq for e in log.events("answer")] == [3, 6]
    assert [e.seq for e in log.events(after=4)] == [5, 6]
    assert [e.seq for e in log.events("question_shown", after=2)] == [5]
    assert log.events(after=6) == [] and log.events("stop") == []


def test_last_is_the_newest_event_or_none(log: SessionLog) -> None:
    assert log.last() is None and log.last("answer") is None
    _meal(log)
    assert log.last() is not None and log.last().seq == 6  # type: ignore[union-attr]
    assert log.last("robot_command") is not None and log.last("robot_command").seq == 4  # type: ignore[union-attr]
    assert log.last("stop") is None


def test_reopen_after_close_resumes_numbering_and_keys(tmp_path: Path) -> None:
    path = tmp_path / "meal.db"
    with SessionLog.create(path, META) as log:
        written = _meal(log)
    with SessionLog.open(path) as log:
        assert log.meta == META
        assert log.events() == written
        assert log.append("answer", {"choice": 5}, key="q2").seq == 6
        assert log.append("stop", {"by": "person"}).seq == 7
    with SessionLog.open(path) as log:
        assert [e.kind for e in log.events()][-1] == "stop" and len(log.events()) == 7


def test_meta_is_a_copy(log: SessionLog) -> None:
    log.meta["rule"] = "changed"
    assert log.meta == META


def test_the_file_is_wal_and_its_tables_are_the_documented_ones(log: SessionLog) -> None:
    _meal(log)
    db = sqlite3.connect(log.path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    meta = dict(db.execute("SELECT name, value FROM meta").fetchall())
    assert meta["schema"] == LOG_SCHEMA == "biteask.session-log/1"
    assert json.loads(meta["meta"]) == META and float(meta["created"]) > 0
    row = db.execute("SELECT seq, kind, key, data FROM events WHERE seq = 3").fetchone()
    assert row == (3, "answer", "q1", '{"choice": 0, "latency_s": 2.5}')
    db.close()


def test_the_connection_is_durable_on_every_commit(log: SessionLog) -> None:
    # synchronous=FULL (2): each commit fsyncs the WAL, so an event survives a power cut.
    # The commits are the commit thread's, on its own connection: that one is asked.
    asked = log._commits.submit(lambda db: db.execute("PRAGMA synchronous").fetchone()[0])
    assert asked.result(timeout=10) == 2


def test_commits_are_made_on_a_thread_of_their_own_and_awaited(log: SessionLog) -> None:
    async def meal() -> tuple[Event, Event]:
        first = await log.append_async("answer", {"choice": 1}, key="q1")
        again = await log.append_async("answer", {"choice": 2}, key="q1")
        return first, again

    committer = log._commits.submit(lambda db: threading.get_ident()).result(timeout=10)
    assert committer != threading.get_ident()
    first, again = asyncio.run(meal())
    assert first.seq == 1 and again == first and log.events() == [first]


def test_inline_commits_run_in_the_callers_thread_and_are_done_on_return(tmp_path: Path) -> None:
    # For a loop on virtual time: no commit may finish behind the loop's back.
    with SessionLog.create(tmp_path / "meal.db", META, inline=True) as log:
        committer = log._commits.submit(lambda db: threading.get_ident()).result(timeout=0)
        assert committer == threading.get_ident()
        sent = log.append_later("robot_sent", {}, key="bite-1/t-1/robot/sent")
        assert sent.done() and sent.result().seq == 1
        later = log.append_later("robot_sent", {}, key="bite-1/t-1/robot/sent")
        assert later.result() == sent.result()  # its key names it: nothing written twice
    with SessionLog.open(tmp_path / "meal.db", inline=True) as again:
        assert [e.kind for e in again.events()] == ["robot_sent"]


def test_an_append_handed_over_comes_before_the_next_and_its_failure_is_the_nexts(
    log: SessionLog,
) -> None:
    # The robot's "goal sent" is handed over without waiting: it is in the log before
    # whatever is appended after it, and a commit of it that fails is never silent.
    log.append("robot_command", {"food": "kiwi"}, key="bite-1/t-1/robot")
    sent = log.append_later("robot_sent", {}, key="bite-1/t-1/robot/sent")
    outcome = log.append("robot_outcome", {"code": 4}, key="bite-1/t-1/robot/robot")
    assert sent.result(timeout=10).seq == 2 and outcome.seq == 3
    # The same key for another kind: that commit fails, and so does every later one.
    failed = log.append_later("robot_sent", {}, key="bite-1/t-1/robot")
    with pytest.raises(BiteaskInputError, match=r"already names event 1"):
        failed.result(timeout=10)
    with pytest.raises(
        BiteaskInputError,
        match=r"cannot write the outcome event: an earlier robot_sent event was not written",
    ):
        log.append("outcome", {"succeeded": True})
    assert [e.kind for e in log.events()] == ["robot_command", "robot_sent", "robot_outcome"]


def test_a_bad_event_is_refused_at_once_not_by_the_commit_thread(log: SessionLog) -> None:
    with pytest.raises(BiteaskInputError, match=r"event kind"):
        log.append_later("", {})
    with pytest.raises(BiteaskInputError, match=r"event data"):
        asyncio.run(log.append_async("image", {"size": float("nan")}))
    assert log.events() == []


def test_closing_writes_every_append_handed_over_first(tmp_path: Path) -> None:
    log = SessionLog.create(tmp_path / "meal.db", META)
    handed = [log.append_later("step", {"n": n}) for n in range(20)]
    log.close()
    assert all(future.done() for future in handed)
    with SessionLog.open(tmp_path / "meal.db") as again:
        assert [e.data["n"] for e in again.events()] == list(range(20))


def test_a_closed_log_says_so(log: SessionLog) -> None:
    log.close()
    log.close()
    with pytest.raises(BiteaskInputError, match=r"meal.db: the session log is closed"):
        log.append("stop", {})
    with pytest.raises(BiteaskInputError, match=r"closed"):
        log.events()
    assert "closed" in repr(log)


def test_another_thread_cannot_use_the_log(log: SessionLog) -> None:
    # check_same_thread: the log belongs to the thread (the event loop) that opened it.
    errors: list[BaseException] = []

    def append() -> None:
        try:
            log.append("stop", {})
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=append)
    thread.start()
    thread.join()
    assert len(errors) == 1 and isinstance(errors[0], RuntimeError)
    assert "used only from the thread that opened it" in str(errors[0])
    assert log.events() == []


# Bad input: creating


def test_create_refuses_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "meal.db"
    SessionLog.create(path, META).close()
    with pytest.raises(BiteaskInputError, match=r"meal\.db: already exists; a new session"):
        SessionLog.create(path, META)
    (tmp_path / "folder.db").mkdir()
    with pytest.raises(BiteaskInputError, match=r"already exists"):
        SessionLog.create(tmp_path / "folder.db", META)


def test_create_makes_missing_folders_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / "sessions" / "2025" / "meal.db"
    SessionLog.create(path, META).close()
    assert sorted(p.name for p in path.parent.iterdir() if not p.name.startswith("meal.db")) == []


def test_create_refuses_a_folder_it_cannot_make(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(BiteaskInputError, match=r"file/meal.db: cannot create its folder"):
        SessionLog.create(tmp_path / "file" / "meal.db", META)


@pytest.mark.parametrize(
    ("meta", "problem"),
    [
        (["not", "a", "dict"], "must be a JSON object \\(a dict\\), not list"),
        ({"seed": object()}, "field 'seed' is a object"),
        ({"epsilon": float("inf")}, "field 'epsilon' is inf, not a JSON number"),
        ({1: "one"}, "has the key 1; JSON keys are strings"),
    ],
)
def test_create_refuses_meta_that_is_not_json(tmp_path: Path, meta: Any, problem: str) -> None:
    with pytest.raises(BiteaskInputError, match=rf"meal.db: session settings: {problem}"):
        SessionLog.create(tmp_path / "meal.db", meta)
    assert not (tmp_path / "meal.db").exists()


# Bad input: opening


def test_open_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(BiteaskInputError, match=r"none\.db: no such file; expected a session log"):
        SessionLog.open(tmp_path / "none.db")
    assert not (tmp_path / "none.db").exists()


def test_open_a_folder(tmp_path: Path) -> None:
    with pytest.raises(
        BiteaskInputError, match=rf"{tmp_path.name}: is a folder; expected a session"
    ):
        SessionLog.open(tmp_path)


def test_open_a_file_that_is_not_sqlite(tmp_path: Path) -> None:
    path = tmp_path / "notes.db"
    path.write_text("these are my meal notes\n" * 20)
    with pytest.raises(
        BiteaskInputError, match=r"notes\.db: is not a usable session log .*not a database"
    ):
        SessionLog.open(path)
    assert path.read_text() == "these are my meal notes\n" * 20


def test_open_an_empty_file_or_another_sqlite_database(tmp_path: Path) -> None:
    empty = tmp_path / "empty.db"
    empty.touch()
    with pytest.raises(
        BiteaskInputError, match=r"empty.db: is an SQLite database but not a session log"
    ):
        SessionLog.open(empty)
    other = tmp_path / "other.db"
    db = sqlite3.connect(other)
    db.execute("CREATE TABLE plates (id INTEGER)")
    db.commit()
    db.close()
    with pytest.raises(BiteaskInputError, match=r"no meta table"):
        SessionLog.open(other)
    # Not converted to WAL: a file that is not a log is left as it was.
    assert sqlite3.connect(other).execute("PRAGMA journal_mode").fetchone()[0] == "delete"


def test_open_a_biteask_cache_is_another_schema(tmp_path: Path) -> None:
    path = tmp_path / "answers.sqlite"
    ResponseCache(path).close()
    with pytest.raises(
        BiteaskInputError,
        match=r"has schema 'biteask.cache/1'; expected a session log of schema "
        r"'biteask.session-log/1'",
    ):
        SessionLog.open(path)


def test_open_a_log_of_a_later_schema(log: SessionLog) -> None:
    log.close()
    db = sqlite3.connect(log.path)
    db.execute("UPDATE meta SET value = 'biteask.session-log/2' WHERE name = 'schema'")
    db.commit()
    db.close()
    with pytest.raises(BiteaskInputError, match=r"has schema 'biteask.session-log/2'"):
        SessionLog.open(log.path)


def test_open_a_log_with_its_settings_or_events_table_damaged(tmp_path: Path) -> None:
    for name, statement, problem in [
        ("a.db", "DELETE FROM meta WHERE name = 'meta'", "session settings are missing"),
        ("b.db", "UPDATE meta SET value = '[1]' WHERE name = 'meta'", "settings are not an object"),
        ("c.db", "ALTER TABLE events DROP COLUMN data", "events table has columns"),
    ]:
        SessionLog.create(tmp_path / name, META).close()
        db = sqlite3.connect(tmp_path / name)
        db.execute(statement)
        db.commit()
        db.close()
        with pytest.raises(BiteaskInputError, match=rf"{name}: is damaged: .*{problem}"):
            SessionLog.open(tmp_path / name)


# Bad input: appending


@pytest.mark.parametrize(
    ("kind", "data", "key", "message"),
    [
        ("", {}, None, "meal.db: event kind: must be a non-empty string, not ''"),
        (None, {}, None, "event kind: must be a non-empty string, not None"),
        ("answer", {}, "", "meal.db: answer event key: must be a non-empty string or None, not ''"),
        ("answer", {}, 7, "answer event key: must be a non-empty string or None, not 7"),
        ("answer", "yes", "q1", "answer event data: must be a JSON object \\(a dict\\), not str"),
        ("decision", {"quantities": {"g": float("nan")}}, None, "field 'quantities.g' is nan"),
        ("image", {"path": Path("plate.jpg")}, None, "field 'path' is a PosixPath"),
        ("model_output", {"top": [["banana", {1.5}]]}, None, r"field 'top\[0\]\[1\]' is a set"),
        ("decision", {"by_module": {"m1": {2: True}}}, None, "field 'by_module.m1' has the key 2"),
    ],
)
def test_append_refuses_bad_events_and_writes_nothing(
    log: SessionLog, kind: Any, data: Any, key: Any, message: str
) -> None:
    with pytest.raises(BiteaskInputError, match=message):
        log.append(kind, data, key=key)
    assert log.events() == []
    assert log.append("stop", {}).seq == 1  # no gap left by the refused event


def test_append_refuses_a_cycle_with_a_message_not_a_recursion_error(log: SessionLog) -> None:
    data: dict[str, Any] = {}
    data["self"] = data
    with pytest.raises(BiteaskInputError, match=r"nests deeper than 64 levels"):
        log.append("decision", data)


def test_events_refuses_a_bad_after(log: SessionLog) -> None:
    for after in (-1, 1.5, "3", True):
        with pytest.raises(BiteaskInputError, match=r"meal.db: after: must be a seq"):
            log.events(after=after)  # type: ignore[arg-type]


def test_a_file_name_with_uri_characters_opens(tmp_path: Path) -> None:
    # open() goes through an SQLite URI (mode=rw); '#', '?' and '%' must not cut the name.
    path = tmp_path / "meal #1 ?50%.db"
    with SessionLog.create(path, META) as log:
        log.append("stop", {})
    with SessionLog.open(path) as log:
        assert [e.kind for e in log.events()] == ["stop"]
    assert sorted(p.name for p in tmp_path.glob("meal*")) == [path.name]
