"""The terminal front end: questions with numbered answers, read from the keyboard or stdin.

A question is printed with its numbered answers and the controls (``s``
skip this food, ``d`` the meal is done, ``q`` stop); the person types a
number or a letter and Enter. Anything else is answered with what the keys
are, and the question is asked again. When stdin is not a terminal (a test,
a script) the replies are read from it line by line, one per question, and
the modality is logged as ``stdin``; at the end of stdin the command logs
``input_ended`` (not an answer: the person did not say stop) and exits, and
``--resume`` continues at the same question. ``q`` asks "End the meal now?"
first: ``y`` ends it, anything else shows the question again.

Reading a line runs in a worker thread, so the engine's event loop is never
blocked while the person thinks.
"""

from __future__ import annotations

import asyncio
import time
from typing import TextIO

from rich.console import Console
from rich.markup import escape

from biteask.live.questions import CONTROL_KEYS, Control, Question, Reply, parse_reply


class InputEnded(Exception):
    """Standard input ended at a question: nobody answered it (``--resume`` asks it again)."""

    def __init__(self, question: str) -> None:
        super().__init__(f"input ended at question {question}")
        self.question = question


class TerminalFrontEnd:
    """Questions on a rich console, replies from ``stream`` (stdin)."""

    def __init__(self, console: Console, stream: TextIO) -> None:
        self.console = console
        self.stream = stream
        self.modality = "keyboard" if stream.isatty() else "stdin"

    def _show(self, question: Question) -> None:
        self.console.print()
        self.console.print(f"[bold]{escape(question.text)}[/]")
        for number, choice in enumerate(question.choices, start=1):
            self.console.print(f"  [bold cyan]{number}[/]  {escape(choice.text)}")
        controls = "   ".join(f"[bold cyan]{k}[/] {CONTROL_KEYS[k][1]}" for k in question.controls)
        self.console.print(f"  {controls}")
        # The id lets a researcher (and the resume test) see which question this is.
        self.console.print(f"[dim]question {escape(question.id)}[/]")

    async def ask(self, question: Question) -> Reply:
        """Show ``question``; read lines until one is a valid key (``q`` is confirmed first).

        Raises :class:`InputEnded` when stdin ends: that is not the person's answer.
        """
        self._show(question)
        started = time.perf_counter()
        while True:
            line = await self._line(question)
            value = parse_reply(question, line)
            if value == Control.STOP.value and not await self._confirm_stop(question):
                self._show(question)
                continue
            if value is not None:
                return Reply(value, round(time.perf_counter() - started, 3), self.modality)
            keys = f"a number from 1 to {len(question.choices)}"
            self.console.print(
                f"I did not understand {escape(repr(line.strip()))}. "
                f"Please type {keys} or {', '.join(question.controls)}, then Enter."
            )

    async def _line(self, question: Question) -> str:
        line = await asyncio.to_thread(self.stream.readline)
        if not line:
            raise InputEnded(question.id)
        return line

    async def _confirm_stop(self, question: Question) -> bool:
        """``q`` ends the meal: a slip of a finger must not, so the person says so twice."""
        self.console.print(
            "End the meal now? Type [bold cyan]y[/] and Enter to end it, Enter to go on."
        )
        return (await self._line(question)).strip().lower() in ("y", "yes")

    async def tell(self, message: str) -> None:
        """Print ``message``."""
        self.console.print(escape(message))
