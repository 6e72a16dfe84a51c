"""The terminal after a stopped motion: keys typed with the stop or just after it are not taken.

A real pseudo-terminal (``os.openpty``): what the test writes to its master
side is what a person types at the keyboard, read by the terminal front end
from the slave side as from a tty.
"""

from __future__ import annotations

import asyncio
import io
import os
from collections.abc import Callable, Iterator

import pytest
from rich.console import Console

from biteask.live.questions import BACK, RESUME, Reply, stopped_question
from biteask.live.terminal import TerminalFrontEnd

#: A short window keeps the test quick; the default is 3 s.
GUARD_S = 1.0


@pytest.fixture
def tty() -> Iterator[tuple[int, io.TextIOWrapper]]:
    """(master fd, the slave side as a text stream): a keyboard the test types on."""
    master, slave = os.openpty()
    stream = os.fdopen(slave, "r", encoding="utf-8")
    try:
        yield master, stream
    finally:
        stream.close()
        os.close(master)


async def _until(seen: Callable[[], bool], task: asyncio.Task[Reply]) -> None:
    """Until ``seen()`` (or the task ended: then the caller's assertions say what it got)."""
    for _ in range(400):
        if seen() or task.done():
            return
        await asyncio.sleep(0.025)
    raise AssertionError("the terminal never printed what was awaited")


def test_keys_typed_with_the_stop_or_within_the_window_do_not_resume(
    tty: tuple[int, io.TextIOWrapper],
) -> None:
    master, stream = tty
    out = io.StringIO()
    front = TerminalFrontEnd(Console(file=out, width=100), stream, stop_guard_s=GUARD_S)
    assert front.modality == "keyboard"
    question = stopped_question("bite-1/t-1/robot/stopped", "banana", "skewer")
    # Back first: a "1" typed in a panic with the stop cannot be Resume.
    assert [c.value for c in question.choices] == [BACK, RESUME]

    async def person() -> Reply:
        # "1" then Enter, typed as the robot stopped: in the terminal's buffer before the question.
        os.write(master, b"1\n")
        task = asyncio.create_task(front.ask(question))
        await _until(lambda: "keys typed now are not taken" in out.getvalue(), task)
        os.write(master, b"2\n")  # Resume's key, pressed within the window
        await _until(lambda: "Now type your answer" in out.getvalue(), task)
        os.write(master, b"1\n")  # the person's own answer, after the window: Back
        return await asyncio.wait_for(task, timeout=10)

    reply = asyncio.run(person())
    assert reply.value == BACK
    assert reply.modality == "keyboard"
    # Nothing was taken before the window had passed.
    assert reply.latency_s >= GUARD_S


def test_a_piped_script_is_read_as_it_comes() -> None:
    # Not a keyboard: a script's lines are its answers in order, with no wait.
    front = TerminalFrontEnd(Console(file=io.StringIO()), io.StringIO("2\n"), stop_guard_s=30)
    question = stopped_question("bite-1/t-1/robot/stopped", "banana", "skewer")
    reply = asyncio.run(asyncio.wait_for(front.ask(question), timeout=10))
    assert (reply.value, reply.modality) == (RESUME, "stdin")
