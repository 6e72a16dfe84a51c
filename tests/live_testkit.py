"""What the live-session tests share: the ids of the questions a session process shows."""

from __future__ import annotations

import queue
import subprocess
import threading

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
