"""A terminal meal run whole, and the same meal SIGKILLed and resumed: their decision exports.

Shared by ``test_live_session_same_meal.py`` (a few kills) and
``benchmarks/kill_same_meal.py`` (20 kills, measured). The meal is ``biteask
session`` on the dish "six" with the rules "always" (so there are questions to
kill at) and everything else default, among it ``--outcome robot``: the
simulated robot says whether each bite was got. Every question is answered
"1".
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
from pathlib import Path

from biteask.live.export import export_sessions
from live_testkit import question_ids

SIX = """schema = "biteask.dishes/1"

[[dishes]]
name = "six"
split = "test"
description = "Six items."
items = ["banana", "strawberry", "broccoli", "chicken", "spaghetti", "oatmeal"]
"""
TIMEOUT_S = 60.0
ANSWERS = "1\n" * 400


def _start(db: Path, dishes: Path, seed: int, resume: bool) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "biteask.cli", "session", "--db", str(db)]
    args += ["--dishes", str(dishes), "--rule-m1", "always", "--rule-m2", "always"]
    args += ["--seed", str(seed)]
    args += ["--resume"] if resume else []
    return subprocess.Popen(
        args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def dishes_file(folder: Path) -> Path:
    """The dish file of the meal, written into ``folder``."""
    path = folder / "six.toml"
    path.write_text(SIX, encoding="utf-8")
    return path


def run_whole(db: Path, dishes: Path, seed: int) -> None:
    """The meal from start to end, never killed."""
    proc = _start(db, dishes, seed, resume=False)
    out, _ = proc.communicate(ANSWERS, timeout=TIMEOUT_S)
    assert proc.returncode == 0, out


def run_killed(
    db: Path, dishes: Path, seed: int, kills: int, rng: random.Random, anywhere: bool
) -> int:
    """The meal killed ``kills`` times (fewer if it ends first), then run to its end; the kills.

    Each process answers 0 to 2 questions (mostly none), then is killed: at the next question
    (the process waits for input) or, with ``anywhere``, 0-50 ms after its last
    answer, wherever the meal is then (its model call, its log, the robot).
    """
    done = 0
    while done < kills:
        proc = _start(db, dishes, seed, resume=done > 0)
        shown = question_ids(proc)
        assert proc.stdin is not None
        ended = shown.get(timeout=TIMEOUT_S) is None
        for _ in range(rng.choice((0, 0, 1, 2))):
            if ended:
                break
            proc.stdin.write("1\n")
            proc.stdin.flush()
            if not anywhere:
                ended = shown.get(timeout=TIMEOUT_S) is None
        if ended:
            assert proc.wait(timeout=TIMEOUT_S) == 0
            return done
        if anywhere:
            threading.Event().wait(rng.uniform(0.0, 0.05))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=TIMEOUT_S)
        done += 1
    proc = _start(db, dishes, seed, resume=True)
    out, _ = proc.communicate(ANSWERS, timeout=TIMEOUT_S)
    assert proc.returncode == 0, out
    return done


def exported(db: Path) -> bytes:
    """The ``decisions.jsonl`` that ``biteask export`` writes for the session ``db``."""
    out = db.parent / "export"
    export_sessions([db], out)
    return (out / "decisions.jsonl").read_bytes()
