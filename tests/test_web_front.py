"""The web front end alone (no server): the screen shown, its version, and which answers it takes.

:class:`~biteask.web.front.WebFrontEnd` is driven as the engine drives it
(``ask`` awaited in a task) and answered as the page answers it, in one
event loop: an answer for another question than the one shown is refused
(:class:`StaleAnswer`), so is a second answer to it, and a value it does not
offer (:class:`NotOffered`), and any answer within the guard window after
STOP (:class:`Held`). Auto-continue answers a CONTINUE question, and
only that kind, after its time, and only when it is on.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

import pytest

from biteask.live.questions import (
    CONTROL_KEYS,
    Question,
    Reply,
    continue_question,
    label_question,
    stopped_question,
    unreachable_question,
)
from biteask.web.front import Held, NotOffered, StaleAnswer, WebFrontEnd

T = TypeVar("T")
LABEL = label_question("bite-1/t-1/m1", "banana", ("banana", "strawberry"))


def run(test: Callable[[], Coroutine[Any, Any, T]]) -> T:
    return asyncio.run(test())


async def shown(front: WebFrontEnd, question: Question) -> asyncio.Task[Reply]:
    """The engine's ``ask`` running in a task, once the question is on screen."""
    task = asyncio.ensure_future(front.ask(question))
    await asyncio.sleep(0)
    assert front.screen.question is question
    return task


def test_an_answer_to_the_question_shown_is_handed_to_the_engine_once() -> None:
    async def go() -> None:
        front = WebFrontEnd()
        assert (front.screen.kind, front.screen.version) == ("working", 1)
        task = await shown(front, LABEL)
        assert (front.screen.kind, front.screen.version, front.screen.bite) == ("question", 2, 1)
        reply = front.answer(LABEL.id, "strawberry", "keyboard")
        assert (reply.value, reply.modality) == ("strawberry", "keyboard")
        assert reply.latency_s >= 0
        assert await task == reply
        # Answered: the screen is "working" again, one version on.
        assert (front.screen.kind, front.screen.version, front.screen.question) == (
            "working",
            3,
            None,
        )
        with pytest.raises(StaleAnswer, match="none"):
            front.answer(LABEL.id, "banana", "keyboard")  # the double press

    run(go)


def test_an_answer_for_another_question_is_refused_and_the_question_stays() -> None:
    async def go() -> None:
        front = WebFrontEnd()
        task = await shown(front, LABEL)
        with pytest.raises(StaleAnswer, match="bite-1/t-1/m2"):
            front.answer("bite-1/t-1/m2", "banana", "pointer")
        with pytest.raises(StaleAnswer):
            front.answer("", "banana", "pointer")
        assert front.screen.question is LABEL and front.screen.version == 2
        assert not task.done()
        front.answer(LABEL.id, "banana", "pointer")
        await task

    run(go)


def test_a_value_or_modality_not_offered_is_refused() -> None:
    async def go() -> None:
        front = WebFrontEnd()
        task = await shown(front, LABEL)
        # "continue" and "resume" are other questions' values; "Banana" is not "banana".
        for value in ("pizza", "continue", "resume", "Banana", "", "1"):
            with pytest.raises(NotOffered, match=repr(value)):
                front.answer(LABEL.id, value, "keyboard")
        with pytest.raises(NotOffered, match="modality"):
            front.answer(LABEL.id, "banana", "telepathy")
        assert not task.done() and front.screen.version == 2
        # The controls are always offered.
        assert front.answer(LABEL.id, "stop", "switch-step").control is not None
        assert (await task).value == "stop"

    run(go)


def test_no_answer_is_taken_when_no_question_is_shown() -> None:
    async def go() -> None:
        front = WebFrontEnd()
        with pytest.raises(StaleAnswer, match="none"):
            front.answer(LABEL.id, "banana", "keyboard")
        front.motion_started("banana", "skewer", 1)
        with pytest.raises(StaleAnswer):
            front.answer(LABEL.id, "banana", "keyboard")

    run(go)


def test_every_change_of_the_screen_grows_the_version_by_one() -> None:
    async def go() -> None:
        front = WebFrontEnd()
        await front.tell("Got it.")
        assert (front.screen.version, front.screen.message) == (2, "Got it.")
        front.motion_started("banana", "skewer", 1)
        screen = front.screen
        assert (screen.kind, screen.version, screen.motion) == ("motion", 3, ("banana", "skewer"))
        front.motion_ended()
        assert (front.screen.kind, front.screen.version) == ("working", 4)
        front.motion_ended()  # not moving: nothing changes
        assert front.screen.version == 4
        front.working()
        assert front.screen.version == 5
        front.ended("The plate is done. Enjoy!")
        assert (front.screen.kind, front.screen.version) == ("ended", 6)
        assert front.screen.message == "The plate is done. Enjoy!"

    run(go)


def test_changed_wakes_a_waiting_page_at_the_next_version() -> None:
    async def go() -> None:
        front = WebFrontEnd()
        waiting = asyncio.ensure_future(front.changed(1, timeout=5.0))
        await asyncio.sleep(0.01)
        assert not waiting.done()
        front.motion_started("banana", "skewer", 1)
        screen = await asyncio.wait_for(waiting, 1.0)
        assert (screen.kind, screen.version) == ("motion", 2)
        # Nothing newer: it gives back the screen as it is after its timeout.
        assert (await front.changed(2, timeout=0.02)).version == 2

    run(go)


def test_auto_continue_answers_a_continue_question_after_its_time() -> None:
    async def go() -> None:
        front = WebFrontEnd(lambda: 0.05)
        question = continue_question("bite-1/continue", "got")
        task = await shown(front, question)
        assert front.screen.auto_continue_s == 0.05
        await asyncio.sleep(0.02)
        assert not task.done()  # not before its time
        reply = await asyncio.wait_for(task, 2.0)
        assert (reply.value, reply.modality) == ("continue", "auto-continue")
        assert reply.latency_s >= 0.05

    run(go)


def test_auto_continue_answers_no_other_kind_of_question() -> None:
    async def go() -> None:
        front = WebFrontEnd(lambda: 0.01)
        for question in (LABEL, stopped_question("bite-1/t-1/stopped", "banana", "skewer")):
            task = await shown(front, question)
            assert front.screen.auto_continue_s is None
            await asyncio.sleep(0.05)
            assert not task.done(), question.kind
            front.answer(question.id, question.choices[0].value, "keyboard")
            await task

    run(go)


def test_auto_continue_off_waits_for_the_person() -> None:
    async def go() -> None:
        # Off, as by default (no callable) and as the person's setting says (None).
        for front in (WebFrontEnd(), WebFrontEnd(lambda: None)):
            question = continue_question("bite-1/continue", "got")
            task = await shown(front, question)
            assert front.screen.auto_continue_s is None
            await asyncio.sleep(0.05)
            assert not task.done()
            front.answer(question.id, "continue", "switch-auto")
            assert (await task).modality == "switch-auto"

    run(go)


def test_a_person_answering_first_beats_auto_continue() -> None:
    async def go() -> None:
        front = WebFrontEnd(lambda: 0.03)
        question = continue_question("bite-1/continue", "got")
        task = await shown(front, question)
        front.answer(question.id, "continue", "keyboard")
        assert (await task).modality == "keyboard"
        version = front.screen.version
        await asyncio.sleep(0.06)  # the timer was cancelled: no second answer, no change
        assert front.screen.version == version

    run(go)


class Clock:
    """A clock the test moves by hand (seconds)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_no_answer_is_taken_within_the_window_after_stop() -> None:
    async def go() -> None:
        clock = Clock()
        front = WebFrontEnd(stop_guard_s=lambda: 3.0, clock=clock)
        assert front.held_for() == 0.0  # no STOP yet: nothing held
        question = stopped_question("bite-1/t-1/robot/stopped", "banana", "skewer")
        front.stop_pressed()
        task = await shown(front, question)
        clock.now += 0.4  # the double press, 0.4 s after STOP, on Resume
        with pytest.raises(Held, match=r"2\.6 s left"):
            front.answer(question.id, "resume", "pointer")
        clock.now += 0.4
        front.stop_pressed()  # STOP again: the window starts again
        clock.now += 2.9
        with pytest.raises(Held):
            front.answer(question.id, "back", "keyboard")
        assert not task.done() and front.screen.question is question
        clock.now += 0.1  # 3 s after the last STOP: the person's own press is taken
        assert front.held_for() == 0.0
        front.answer(question.id, "resume", "keyboard")
        assert (await task).value == "resume"

    run(go)


def test_auto_continue_waits_out_the_window_after_stop() -> None:
    async def go() -> None:
        front = WebFrontEnd(lambda: 0.01, stop_guard_s=lambda: 0.2)
        front.stop_pressed()
        task = await shown(front, continue_question("bite-1/continue", "got"))
        await asyncio.sleep(0.1)
        assert not task.done()  # its 10 ms are up, but the window after STOP is not
        reply = await asyncio.wait_for(task, 2.0)
        assert reply.modality == "auto-continue" and reply.latency_s >= 0.2

    run(go)


def kind_of(front: WebFrontEnd) -> str:
    """The screen's kind, read anew (not narrowed by an earlier assert)."""
    return front.screen.kind


def test_ending_the_meal_while_the_robot_is_out_of_reach_keeps_stop_on_screen() -> None:
    # The safety state machine's find: link down, the settle gave up, "End the meal". The
    # robot may still move: the page keeps its unreachable screen (STOP), also once ended.
    async def go() -> None:
        front = WebFrontEnd()
        front.robot_unreachable()
        question = unreachable_question("bite-1/attempt-1/unreachable-1")
        task = await shown(front, question)
        assert front.screen.kind == "unreachable"
        end = question.controls[0]
        front.answer(question.id, CONTROL_KEYS[end][0].value, "pointer")
        await task
        assert (front.screen.kind, front.screen.question) == ("unreachable", None)
        front.ended("Stopped. Everything so far is saved.")
        assert front.screen.kind == "unreachable"
        assert front.screen.message == "Stopped. Everything so far is saved."
        # Found again (the settle's motion screen, then done): the end is an ordinary one.
        front.motion_started("banana", "skewer", 1)
        front.motion_ended()
        front.ended("The meal has ended.")
        assert kind_of(front) == "ended"

    run(go)
