"""The web front end of a live session: the screen the person's page shows, and their answers.

The engine (:class:`~biteask.live.session.Session`) calls :meth:`WebFrontEnd.ask`
and waits; the page shows the question and posts an answer, which
:meth:`WebFrontEnd.answer` checks against the question shown **now**: an
answer for another question (a stale page, a double press that arrives after
the screen moved on) is refused with :class:`StaleAnswer`, a value the
question does not offer with :class:`NotOffered`. Nothing is applied twice.

After STOP (:meth:`WebFrontEnd.stop_pressed`) no answer is taken for the
person's guard window (``stop_guard_s``, a callable reading their settings):
one that arrives within it is refused with :class:`Held` and not applied, so a
panicked second press, a tremor's or one buffered behind STOP cannot move the
robot again, whatever the page's script did or did not hold back.

Every change of the screen bumps its ``version`` and wakes the pages waiting
in :meth:`WebFrontEnd.changed` (the server-sent events stream).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

from biteask.live.questions import (
    CONTROL_KEYS,
    STOP_GUARD_S,
    Question,
    QuestionKind,
    Reply,
)

ScreenKind = Literal["working", "question", "motion", "unreachable", "ended"]
#: How a person's answer may arrive (the page or a script says which).
MODALITIES = ("keyboard", "pointer", "switch-auto", "switch-step", "api")
#: The server's own answer to a CONTINUE question when the person turned auto-continue on;
#: no client may claim it, or the log would say nobody answered when someone did.
AUTO_CONTINUE = "auto-continue"


class StaleAnswer(Exception):
    """The answer is for a question that is not the one shown now."""


class NotOffered(Exception):
    """The answer is not one of the question's choices or controls."""


class Held(Exception):
    """The answer came within the guard window after STOP: it is not taken."""


@dataclass(frozen=True)
class Screen:
    """What the page shows now; ``version`` grows by one with every change."""

    kind: ScreenKind
    version: int
    question: Question | None = None
    message: str | None = None
    #: During motion: (food, action).
    motion: tuple[str, str] | None = None
    #: The bite the screen is about (from 1), when it is about one.
    bite: int | None = None
    #: Seconds until auto-continue answers the question (a CONTINUE question, when on).
    auto_continue_s: float | None = None
    #: During motion: the robot may still move on a goal (its link dropped, or the server
    #: restarted mid-motion) while the session cancels every goal until it reports none.
    may_move: bool = False


def bite_of(question_id: str) -> int | None:
    """The bite number a question id names (``bite-3/t-1/m1`` → 3).

    >>> bite_of("bite-3/t-1/m1"), bite_of("other")
    (3, None)
    """
    head = question_id.split("/", 1)[0]
    number = head.removeprefix("bite-")
    return int(number) if head.startswith("bite-") and number.isdigit() else None


class WebFrontEnd:
    """The engine's :class:`~biteask.live.session.FrontEnd` for the web page.

    ``auto_continue_s`` (a callable, so it reads the person's settings of the
    moment) says how long a CONTINUE question waits before the server answers
    it for the person, or None for never (the default).
    """

    def __init__(
        self,
        auto_continue_s: Callable[[], float | None] | None = None,
        stop_guard_s: Callable[[], float] = lambda: STOP_GUARD_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._screen = Screen("working", 1)
        self._pending: asyncio.Future[Reply] | None = None
        self._shown_at = 0.0
        self._changed = asyncio.Condition()
        self.auto_continue_s = auto_continue_s
        self.stop_guard_s = stop_guard_s
        self._clock = clock
        self._stopped_at: float | None = None
        #: The answers whose requests wait for their commit, by question id.
        self._commits: dict[str, asyncio.Event] = {}

    @property
    def screen(self) -> Screen:
        """The screen shown now."""
        return self._screen

    def _show(self, **changes: object) -> None:
        self._screen = replace(self._screen, version=self._screen.version + 1, **changes)  # type: ignore[arg-type]
        asyncio.get_running_loop().create_task(self._notify())

    async def _notify(self) -> None:
        async with self._changed:
            self._changed.notify_all()

    async def changed(self, after: int, timeout: float) -> Screen:
        """The screen once its version is past ``after`` (or as it is after ``timeout`` s)."""
        async with self._changed:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    self._changed.wait_for(lambda: self._screen.version > after), timeout
                )
        return self._screen

    # ------------------------------------------------ the engine's side ---

    async def ask(self, question: Question) -> Reply:
        """Show ``question`` and wait for the person's answer (or auto-continue's)."""
        loop = asyncio.get_running_loop()
        self._pending = loop.create_future()
        self._shown_at = time.perf_counter()
        wait = self._auto_wait(question)
        self._show(
            # The robot out of reach is its own screen (STOP stays on it), with its question.
            kind="unreachable" if question.kind is QuestionKind.UNREACHABLE else "question",
            question=question,
            motion=None,
            bite=bite_of(question.id),
            auto_continue_s=wait,
        )
        timer = None if wait is None else loop.call_later(wait, self._auto_answer, question)
        try:
            return await self._pending
        finally:
            if timer is not None:
                timer.cancel()
            self._pending = None

    def _auto_wait(self, question: Question) -> float | None:
        if question.kind is not QuestionKind.CONTINUE or self.auto_continue_s is None:
            return None
        return self.auto_continue_s()

    def _auto_answer(self, question: Question) -> None:
        if self._screen.question is not question or self._pending is None:
            return
        left = self.held_for()
        if left > 0:
            # Not even the server's own answer goes on within the window after STOP.
            asyncio.get_running_loop().call_later(left, self._auto_answer, question)
            return
        self._apply(question.id, question.choices[0].value, AUTO_CONTINUE)

    async def tell(self, message: str) -> None:
        """Show ``message`` above whatever comes next (it does not wait)."""
        self._show(message=message)

    def working(self) -> None:
        """The engine is busy (the models think, the robot waits for the page)."""
        self._show(kind="working", question=None, motion=None, auto_continue_s=None, may_move=False)

    def motion_started(self, food: str, action: str, bite: int | None) -> None:
        """The robot moves: the page shows STOP."""
        self._show(
            kind="motion",
            question=None,
            motion=(food, action),
            bite=bite,
            auto_continue_s=None,
            may_move=False,
        )

    def robot_may_move(self) -> None:
        """The robot may still move (its link dropped): STOP stays, the page says so."""
        if self._screen.kind == "motion":
            self._show(may_move=True)

    def robot_unreachable(self) -> None:
        """The robot stayed out of reach while it may move: the page says so, STOP stays."""
        self._show(kind="unreachable", question=None, auto_continue_s=None, may_move=True)

    def motion_ended(self) -> None:
        """The robot stopped moving."""
        if self._screen.kind == "motion":
            self.working()

    def ended(self, text: str) -> None:
        """The meal is over; ``text`` says how. A robot out of reach may still move: its
        screen (STOP, and what to do) stays, with ``text``."""
        if self._screen.kind == "unreachable":
            self._show(question=None, message=text, auto_continue_s=None)
            return
        self._show(kind="ended", question=None, motion=None, message=text, auto_continue_s=None)

    def answer_committed(self, question_id: str) -> None:
        """The engine has the answer to ``question_id`` on disk: its request may answer."""
        waiting = self._commits.pop(question_id, None)
        if waiting is not None:
            waiting.set()

    # ------------------------------------------------ the person's side ---

    async def wait_committed(self, question_id: str, timeout: float) -> None:
        """Wait until :meth:`answer_committed` names ``question_id``, or ``timeout`` s."""
        waiting = self._commits.setdefault(question_id, asyncio.Event())
        try:
            async with asyncio.timeout(timeout):
                await waiting.wait()
        except TimeoutError:
            if self._commits.get(question_id) is waiting:
                del self._commits[question_id]

    def stop_pressed(self) -> None:
        """STOP was pressed: the guard window starts (again) now. Memory only, no disk."""
        self._stopped_at = self._clock()

    def held_for(self) -> float:
        """Seconds left of the guard window after the last STOP (0.0 when none is open)."""
        if self._stopped_at is None:
            return 0.0
        return max(0.0, self._stopped_at + self.stop_guard_s() - self._clock())

    def answer(self, question_id: str, value: str, modality: str) -> Reply:
        """Apply the person's answer to the question shown now; refuse a stale or unknown one.

        Within the guard window after STOP every answer is refused (:class:`Held`).
        """
        if modality not in MODALITIES:
            raise NotOffered(f"unknown modality {modality!r}; expected one of {MODALITIES}")
        left = self.held_for()
        if left > 0:
            raise Held(
                f"STOP was pressed {self.stop_guard_s() - left:.1f} s ago: no answer is taken "
                f"for {self.stop_guard_s():g} s after STOP ({left:.1f} s left)"
            )
        return self._apply(question_id, value, modality)

    def _apply(self, question_id: str, value: str, modality: str) -> Reply:
        question = self._screen.question
        pending = self._pending
        if question is None or pending is None or pending.done() or question.id != question_id:
            shown = question.id if question is not None else "none"
            raise StaleAnswer(f"question {question_id!r} is not the one shown now ({shown})")
        offered = {c.value for c in question.choices}
        offered |= {CONTROL_KEYS[key][0].value for key in question.controls}
        if value not in offered:
            raise NotOffered(f"{value!r} is not an answer to {question_id!r}")
        reply = Reply(value, round(time.perf_counter() - self._shown_at, 3), modality)
        pending.set_result(reply)
        # The message was said with this question: the next screen starts without it. After
        # the unreachable question the robot may still move: STOP stays (its bare screen)
        # until the robot is found (motion_started) or not.
        after = "unreachable" if self._screen.kind == "unreachable" else "working"
        self._show(kind=after, question=None, motion=None, auto_continue_s=None, message=None)
        return reply
