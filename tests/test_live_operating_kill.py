"""A steered meal SIGKILLed and resumed keeps its controller: the same knob path as unkilled.

``biteask session --target-sr m1=0.6`` on the dish "six" (m1's rule_2 steered, m2 always
asks, so there are questions to kill at; the simulated robot misses some bites). Killed at a
question several times and resumed each time, the meal's ``knob_change`` and
``operating_item`` events are those of the same meal run whole: each resumed process took
up the controller's last logged state, and each item kept the rung it drew.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from biteask.live.log import SessionLog
from kill_meal import ANSWERS, TIMEOUT_S, dishes_file
from live_testkit import question_ids

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

STEERED = ("--rule-m1", "rule_2", "--rule-m2", "always", "--target-sr", "m1=0.6")


def _start(db: Path, dishes: Path, resume: bool) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "biteask.cli", "session", "--db", str(db)]
    args += ["--dishes", str(dishes), "--seed", "0"]
    args += ["--resume"] if resume else list(STEERED)
    return subprocess.Popen(
        args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _knob_events(db: Path) -> list[tuple[str, str | None, dict[str, Any]]]:
    with SessionLog.open(db) as log:
        return [
            (e.kind, e.key, e.data)
            for e in log.events()
            if e.kind in ("knob_start", "knob_change", "operating_item")
        ]


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_killed_steered_meal_resumes_with_the_controllers_state(tmp_path: Path) -> None:
    dishes = dishes_file(tmp_path)
    whole, killed = tmp_path / "whole.db", tmp_path / "killed.db"
    proc = _start(whole, dishes, resume=False)
    out, _ = proc.communicate(ANSWERS, timeout=TIMEOUT_S)
    assert proc.returncode == 0, out

    rng = random.Random(26)
    kills, changes_at_kill = 0, []
    while True:
        proc = _start(killed, dishes, resume=kills > 0)
        shown = question_ids(proc)
        assert proc.stdin is not None
        ended = shown.get(timeout=TIMEOUT_S) is None
        for _ in range(rng.choice((1, 2))):
            if ended:
                break
            proc.stdin.write("1\n")
            proc.stdin.flush()
            ended = shown.get(timeout=TIMEOUT_S) is None
        if ended:
            assert proc.wait(timeout=TIMEOUT_S) == 0
            break
        proc.send_signal(signal.SIGKILL)  # waiting at a question
        proc.wait(timeout=TIMEOUT_S)
        kills += 1
        changes_at_kill.append(sum(k == "knob_change" for k, _, _ in _knob_events(killed)))

    path = _knob_events(whole)
    assert sum(kind == "knob_change" for kind, _, _ in path) >= 6
    assert any(data.get("failures") for _, _, data in path)  # a miss moved it up
    # Killed after the controller had moved, more than once: the state had to be restored.
    assert kills >= 3 and sum(n >= 1 for n in changes_at_kill) >= 2, changes_at_kill
    assert _knob_events(killed) == path
