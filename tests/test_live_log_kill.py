"""The kill test of issue 8 for the log layer: SIGKILL a writer 20 times, lose and repeat nothing.

A writer subprocess (``live_log_writer.py``) appends a scripted meal to one
session log and reports each append after it returned; the test kills it at
seeded random moments (during start-up, while opening or creating the log,
inside an append, between a commit and its report), checks that the log opens
cleanly after each kill, and restarts it. The writer resumes from the log as an
engine would and appends the last answer again, which the log must not
duplicate.
"""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from biteask.live.log import SessionLog
from live_log_writer import META, script

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
WRITER = Path(__file__).with_name("live_log_writer.py")
KILLS = 20
QUESTIONS = 100  # 600 events: 20 short runs append about 220, so every kill lands mid-meal


def _start(path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(WRITER), str(path), str(QUESTIONS)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _run_and_kill(path: Path, rng: random.Random) -> list[str]:
    """Start the writer, kill it after a seeded number of appends and delay; its report lines."""
    proc = _start(path)
    assert proc.stdout is not None
    lines: list[str] = []
    first = proc.stdout.readline().strip()
    assert first == "ready", proc.communicate()[1]
    # 0 appends kills it while it opens, creates or replays; the delay lands
    # the kill anywhere inside the next append, its commit and its report.
    for _ in range(rng.randint(0, 12)):
        line = proc.stdout.readline().strip()
        assert line, proc.communicate()[1]
        lines.append(line)
    time.sleep(rng.uniform(0.0, 0.006))
    proc.send_signal(signal.SIGKILL)
    rest, errors = proc.communicate()
    assert proc.returncode == -signal.SIGKILL, errors
    # Lines still in the pipe were printed before the kill: their appends returned too.
    return lines + [line for line in rest.splitlines() if line.strip()]


def _check_prefix(path: Path) -> int:
    """The log opens cleanly and holds exactly the script's first n events as seq 1..n; n."""
    if not path.exists():
        return 0  # killed before the log was created: no half-made file is left either
    with SessionLog.open(path) as log:
        assert log.meta == META
        events = log.events()
    expected = script(QUESTIONS)[: len(events)]
    assert [e.seq for e in events] == list(range(1, len(events) + 1))
    assert [(e.kind, e.key, e.data) for e in events] == expected
    return len(events)


def _parse(lines: list[str]) -> list[tuple[bool, int, str, str]]:
    parsed = []
    for line in lines:
        words = line.split()
        replayed = words[0] == "replayed"
        seq, kind, key = words[1:] if replayed else words
        parsed.append((replayed, int(seq), kind, key))
    return parsed


def test_twenty_kills_lose_no_answer_and_duplicate_none(tmp_path: Path) -> None:
    rng = random.Random(8)
    path = tmp_path / "meal.db"
    reported: list[tuple[bool, int, str, str]] = []
    committed_unreported = 0
    no_log_yet = 0
    started = time.perf_counter()
    for _ in range(KILLS):
        before = _check_prefix(path)
        run = _parse(_run_and_kill(path, rng))
        after = _check_prefix(path)
        no_log_yet += not path.exists()
        fresh = [seq for replayed, seq, _, _ in run if not replayed]
        assert after >= max(fresh, default=before) >= before  # nothing reported is lost
        committed_unreported += after - max(fresh, default=before)
        reported += run
    killed_at = _check_prefix(path)
    proc = _start(path)
    out, errors = proc.communicate(timeout=60)
    assert proc.returncode == 0, errors
    reported += _parse([line for line in out.splitlines()[1:] if line.strip()])
    elapsed = time.perf_counter() - started

    assert _check_prefix(path) == len(script(QUESTIONS))
    with SessionLog.open(path) as log:
        events = {e.seq: e for e in log.events()}
        answers = log.events("answer")
    # Every line a writer reported names the event the log holds at that seq.
    for _, seq, kind, key in reported:
        assert (events[seq].kind, events[seq].key or "-") == (kind, key)
    # Every answer reported as appended is in the log exactly once; no key twice.
    reported_answers = {key for _, _, kind, key in reported if kind == "answer"}
    logged = Counter(e.key for e in answers)
    assert reported_answers <= set(logged)
    assert set(logged.values()) == {1} and len(logged) == QUESTIONS
    keys = [e.key for e in events.values() if e.key is not None]
    assert len(keys) == len(set(keys))
    # The replay path ran: restarts appended a logged answer again and got it back.
    replays = [(seq, key) for replayed, seq, _, key in reported if replayed]
    assert replays and all(events[seq].key == key for seq, key in replays)
    print(
        f"\nkill test: {KILLS} kills over {killed_at} events, {len(events)} events in all, "
        f"{len(answers)} answers, "
        f"{len(replays)} replayed answers deduplicated, {committed_unreported} events committed "
        f"but killed before their report, {no_log_yet} kills before the log existed, "
        f"{elapsed:.1f} s"
    )


def test_a_kill_while_creating_leaves_whole_logs_or_none(tmp_path: Path) -> None:
    rng = random.Random(80)
    for run in range(5):
        folder = tmp_path / f"run{run}"
        folder.mkdir()
        proc = subprocess.Popen(
            [sys.executable, str(WRITER), "--create-many", str(folder)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready", proc.communicate()[1]
        # Wait for the first whole log before the random delay: on a loaded machine the
        # first create can take longer than any fixed delay, and a kill before it proves
        # nothing about a log cut short.
        first = proc.stdout.readline().strip()
        assert first.endswith(".db"), proc.communicate()[1]
        time.sleep(rng.uniform(0.02, 0.2))
        proc.send_signal(signal.SIGKILL)
        out, errors = proc.communicate()
        out = f"{first}\n{out}"
        assert proc.returncode == -signal.SIGKILL, errors
        reported = set(out.split())
        logs = {p.name for p in folder.glob("*.db")}
        # Every reported log is there; at most the one being made when killed is extra.
        assert reported <= logs and len(logs - reported) <= 1 and len(reported) >= 1
        for name in logs:
            # A file under a log's name is a whole log: its settings are there, it opens.
            with SessionLog.open(folder / name) as log:
                assert log.meta["person"] == META["person"]
                assert [e.kind for e in log.events()] in ([], ["session_started"])
        # Besides, a kill may leave one temporary file, never under a log's name.
        assert len([p for p in folder.iterdir() if p.name.endswith(".creating")]) <= 1
