"""The kill test's writer: appends a scripted meal to a session log, resuming where the log ends.

Run as ``python live_log_writer.py DB QUESTIONS``. It prints ``ready`` once
imported, opens ``DB`` (or creates it), and resumes as a session engine
would: the next step is the one after the log's last event, and first it
appends the last answer again under its question's key, since an engine that
was killed cannot know whether that answer reached the disk. Every append is
reported on stdout (``SEQ KIND KEY``, ``KEY`` ``-`` when none; a replayed
answer as ``replayed SEQ answer KEY``) only after it returned, so every line
the test reads is an event the log promised to keep.

``python live_log_writer.py --create-many FOLDER`` creates logs
``0000.db``, ``0001.db``, … in ``FOLDER`` until it is killed, printing each
name once :meth:`SessionLog.create` returned: the test of a kill while a log
is being created.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from biteask.live.log import SessionLog

# One question of a meal, as the engine logs it; only the answer has a key.
KINDS = ("image", "model_output", "decision", "question_shown", "answer", "robot_command")
META = {"rule": "rule2", "epsilon": 0.05, "person": "kill-test"}


def script(questions: int) -> list[tuple[str, str | None, dict[str, Any]]]:
    """The events of a meal of ``questions`` questions, in order: (kind, key, data)."""
    steps: list[tuple[str, str | None, dict[str, Any]]] = []
    for number in range(1, questions + 1):
        question = f"q{number:03d}"
        for kind in KINDS:
            data: dict[str, Any] = {"step": len(steps), "question": question}
            if kind == "answer":
                data["choice"] = number % 3
            steps.append((kind, question if kind == "answer" else None, data))
    return steps


def main(path: Path, questions: int) -> None:
    """Create or resume the log at ``path`` and append the rest of the script."""
    print("ready", flush=True)
    steps = script(questions)
    log = SessionLog.open(path) if path.exists() else SessionLog.create(path, META)
    with log:
        last = log.last()
        answer = log.last("answer")
        if answer is not None:
            kind, key, data = steps[answer.data["step"]]
            again = log.append(kind, data, key=key)
            print(f"replayed {again.seq} {again.kind} {again.key}", flush=True)
        for kind, key, data in steps[0 if last is None else last.data["step"] + 1 :]:
            event = log.append(kind, data, key=key)
            print(f"{event.seq} {event.kind} {event.key or '-'}", flush=True)


def create_many(folder: Path) -> None:
    """Create one small log after another in ``folder`` (until killed)."""
    print("ready", flush=True)
    for number in range(100_000):
        path = folder / f"{number:04d}.db"
        with SessionLog.create(path, {**META, "number": number}) as log:
            log.append("session_started", {"number": number})
        print(path.name, flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "--create-many":
        create_many(Path(sys.argv[2]))
    else:
        main(Path(sys.argv[1]), int(sys.argv[2]))
