"""What the live-session tests share: dishes, the questions a session shows, a missed bite."""

from __future__ import annotations

import queue
import subprocess
import threading
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.log import SessionLog

#: A dishes file of one test dish with two items (banana, then strawberry).
TINY = """schema = "biteask.dishes/1"

[[dishes]]
name = "tiny"
split = "test"
description = "Two items."
items = ["banana", "strawberry"]
"""
#: Every module asks, and the person reports the outcome: a meal driven by answers alone.
ALWAYS = ["--rule-m1", "always", "--rule-m2", "always", "--outcome", "person"]


def question_ids(proc: subprocess.Popen[str]) -> queue.Queue[str | None]:
    """The ids of the questions ``proc`` shows, as they appear (None: its output ended).

    A session prints ``question ID`` under each question when its output is
    not a terminal; a reader thread hands them over as they come.
    """
    shown: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("question "):
                shown.put(line.split()[1])
        shown.put(None)

    threading.Thread(target=read, daemon=True).start()
    return shown


def missed_once(tmp_path: Path, rule: str) -> dict[str, dict[str, Any]]:
    """A terminal session of the default dishes with ``rule`` on m1 and m2: "No, try
    again" to the first "Did I get it?", then the first choice to every question.
    Its decisions, by key."""
    db = tmp_path / "s.db"
    args = ["session", "--db", str(db), "--rule-m1", rule, "--rule-m2", rule]
    done = CliRunner().invoke(app, [*args, "--outcome", "person"], input="2\n" + "1\n" * 60)
    assert done.exit_code == 0, done.output
    with SessionLog.open(db) as log:
        return {str(e.key): e.data for e in log.events("decision")}
