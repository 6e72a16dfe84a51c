"""An answer's request returns only once the engine has committed the answer to the log."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace
from typing import Any

import pytest

pytest.importorskip("fastapi")

from fastapi import HTTPException

from biteask.live.questions import confirm_question
from biteask.web import routes_person
from biteask.web.front import WebFrontEnd
from biteask.web.routes_person import apply_answer


class SlowLog:
    """A log whose answer events appear only when the fake engine commits them."""

    def __init__(self) -> None:
        self.committed: set[str] = set()

    def find(self, key: str) -> object | None:
        return key if key in self.committed else None


def test_the_request_waits_for_the_commit() -> None:
    async def scenario() -> tuple[bool, bool]:
        front, log = WebFrontEnd(), SlowLog()
        question = confirm_question("bite-1/t-1/outcome", "kiwi")
        asking = asyncio.ensure_future(front.ask(question))
        await asyncio.sleep(0)  # the question is on screen now

        async def engine() -> None:
            await asking
            await asyncio.sleep(0.05)  # a slow fsync
            log.committed.add(f"{question.id}/answer")

        committing = asyncio.ensure_future(engine())
        live: Any = SimpleNamespace(front=front, engine=SimpleNamespace(log=log))
        await apply_answer(live, question.id, "yes", "keyboard")
        on_disk_at_return = f"{question.id}/answer" in log.committed
        await committing
        return on_disk_at_return, asking.result().value == "yes"

    assert asyncio.run(scenario()) == (True, True)


def test_an_answer_never_committed_is_a_503(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(routes_person, "COMMIT_WAIT_S", 0.05)

    async def scenario() -> int:
        front = WebFrontEnd()
        question = confirm_question("bite-1/t-1/outcome", "kiwi")
        asking = asyncio.ensure_future(front.ask(question))
        await asyncio.sleep(0)
        live: Any = SimpleNamespace(front=front, engine=SimpleNamespace(log=SlowLog()))
        try:
            await apply_answer(live, question.id, "yes", "keyboard")
        except HTTPException as exc:
            return exc.status_code
        finally:
            await asking
        return 200

    assert asyncio.run(scenario()) == 503


def test_the_request_is_woken_by_the_commit_not_by_reading_the_log(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The log is looked at again only every 30 s here: the request answers at once all the
    # same, because the engine says so when its commit is done (Session.on_answer).
    monkeypatch.setattr(routes_person, "COMMIT_RECHECK_S", 30.0)

    async def scenario() -> float:
        front, log = WebFrontEnd(), SlowLog()
        question = confirm_question("bite-1/t-1/outcome", "kiwi")
        asking = asyncio.ensure_future(front.ask(question))
        await asyncio.sleep(0)

        async def engine() -> None:
            await asking
            await asyncio.sleep(0.05)  # a slow fsync
            log.committed.add(f"{question.id}/answer")
            front.answer_committed(question.id)

        committing = asyncio.ensure_future(engine())
        live: Any = SimpleNamespace(front=front, engine=SimpleNamespace(log=log))
        started = asyncio.get_running_loop().time()
        await apply_answer(live, question.id, "yes", "keyboard")
        await committing
        return asyncio.get_running_loop().time() - started

    assert asyncio.run(scenario()) < 1.0
