"""The live session engine: one person, one meal, every step on disk before the next.

Per bite, as the paper's pipeline runs it: a plate image; m1 names the food
(N_batch trials when its rule uses a batch); m1's rule decides to act or
ask; m2 picks the action for that food (the person's answer when m1 asked);
m2's rule decides the same way (and so does each later module of a
``--modules`` pipeline, told its upstream's answer: m3 the action); the
robot attempts, its command carrying every module's answer; the outcome comes from
the robot (or the person, "Did I get it?"); a failed attempt is retried, up
to T timesteps. The workload model sees this person's real questions (their
type, the meal's timestep they were asked at, and how many).

What the plate and its foods are (dishes or a folder of images) is said in
:mod:`biteask.live.session_data`. The rules are fitted before the meal (see
:func:`biteask.live.session_setup.fit_rules`).

**Nothing is lost.** Each step is an event in the :class:`~biteask.live.log.SessionLog`
under a deterministic key (``bite-1/t-2/m1/decision``) and is looked up there
before it is computed, so a session restarted from its log walks the same
path: model answers come from the log (not asked again), answers already
given are not asked again, and the first step not on disk is where it goes
on, at the same question. The robot command is on disk before the robot
moves and is marked sent once its goal is out; a resumed command without an
outcome first settles the robot (every goal cancelled until it reports none),
then a sent one is not sent again (the person is asked whether the bite was
got) and one never sent is sent (:mod:`biteask.live.robot_steps`).

The engine knows no screen: a :class:`FrontEnd` shows questions and messages.
Model calls run in a worker thread, so the front end is never blocked.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import itertools
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from biteask.backends.base import Answer, Backend, Query
from biteask.foods import FoodCatalog
from biteask.live.camera import CameraBites
from biteask.live.decisions import ModuleDecisions
from biteask.live.history import ask_reason
from biteask.live.log import SessionLog
from biteask.live.memory import LiveMemory, bite_question
from biteask.live.operating import (
    LiveOperating,
    draw_item,
    observe_attempt,
    restore,
    set_target,
)
from biteask.live.questions import (
    MORE_FOODS,
    SOMETHING_ELSE,
    Control,
    Question,
    Reply,
    because,
    continue_question,
    farewell_words,
    food_page_id,
    food_pages,
    gave_up_words,
    label_question,
    module_question,
    other_food_question,
    plate_first,
    question_id,
    retry_question,
    skip_words,
)
from biteask.live.robot_steps import RobotSteps, last_food, where
from biteask.live.session_data import (
    Bite,
    SessionSettings,
    decode_answers,
    encode_answers,
    later_truths,
)
from biteask.robot.base import Robot, RobotDisconnected
from biteask.rules import Rule, tags_of
from biteask.spec import M1, M2, MODULES, Module, QueryType
from biteask.workload import PastQuery, WorkloadModel


class FrontEnd(Protocol):
    """Where the person is: a question gets a :class:`Reply`, a message is shown."""

    async def ask(self, question: Question) -> Reply:
        """Show ``question`` and wait for a valid reply (an unknown one is asked again)."""
        ...

    async def tell(self, message: str) -> None:
        """Show ``message`` (it does not wait)."""
        ...


def _may_still_move(log: SessionLog) -> bool:
    """Whether the robot was last logged out of reach (no settle after it): it may move."""
    last = {"robot_unreachable": -1, "robot_settled": -1}
    for index, event in enumerate(log.events()):
        if event.kind in last:
            last[event.kind] = index
    return last["robot_unreachable"] > last["robot_settled"]


class _Stopped(Exception):
    """The person said stop, skip this food, or the meal is done."""

    def __init__(self, control: Control) -> None:
        super().__init__(control.value)
        self.control = control


@dataclass
class Session:
    """One meal with one person: run it (or resume it) with :meth:`run`.

    ``rules`` maps a module name to its fitted rule. ``on_decision`` and
    ``on_question`` (optional) are told when a rule has decided and when a
    question is handed to the front end (the latency benchmark listens).
    ``memory`` (with ``--memory``) holds the person's answers by question
    (:mod:`biteask.live.memory`). ``modules`` is the pipeline, m1 then m2
    first (a ``--modules`` file may add more, each told the one before).
    A timestep's robot attempts are a :class:`~biteask.live.robot_steps.RobotSteps`
    the session hands its log, robot and ways to ask and tell.
    """

    log: SessionLog
    backend: Backend
    robot: Robot
    front: FrontEnd
    bites: Sequence[Bite] | CameraBites
    rules: Mapping[str, Rule]
    catalog: FoodCatalog
    settings: SessionSettings
    workload: WorkloadModel
    on_decision: Callable[[str], None] | None = None
    on_question: Callable[[str], None] | None = None
    #: Told each question's id once its answer is committed (a web request waits for it).
    on_answer: Callable[[str], None] | None = None
    memory: LiveMemory | None = None
    modules: tuple[Module, ...] = MODULES
    #: The scopes ``--target-sr`` steers (:mod:`biteask.live.operating`), none by default.
    operating: tuple[LiveOperating, ...] = ()
    #: Told after each controller update (the web hub keeps it in the person's settings).
    on_knob: Callable[[LiveOperating], Awaitable[None]] | None = None
    history: list[PastQuery] = field(default_factory=list)
    clock: int = 0

    async def run(self) -> str:
        """Run the meal to its end; returns how it ended (finished, stop, done)."""
        ended = self.log.find("end")
        if ended is not None:
            if _may_still_move(self.log):
                # It ended with the robot out of reach: a page keeps STOP (its own
                # unreachable screen); the robot's own emergency stop is the way.
                unreachable = getattr(self.front, "robot_unreachable", None)
                if unreachable is not None:
                    unreachable()
            await self.front.tell(f"This meal has already ended ({ended.data['reason']}).")
            return str(ended.data["reason"])
        await self.log.append_async(
            "start",
            {
                "backend": self.backend.name,
                "model": self.backend.model,
                "simulated": self.backend.simulated,
                "robot": self.robot.name,
                "bites": None if isinstance(self.bites, CameraBites) else len(self.bites),
                # A pipeline beyond the paper's is named (the export reads its rows).
                **({} if self.modules == MODULES else {"modules": self._names()}),
            },
            key="start",
        )
        # A resumed meal's controllers go on from the log's last state of each.
        restore(self.log, self.operating)
        reason = "finished"
        try:
            async for number, bite in self._each_bite():
                await self._bite(number, bite)
        except _Stopped as stop:
            reason = stop.control.value
            await self._cancel_robot()
        await self.log.append_async(
            "stop", {"reason": reason, "questions": len(self.history)}, key="end"
        )
        await self.front.tell(farewell_words(reason))
        return reason

    @functools.cached_property
    def decisions(self) -> ModuleDecisions:
        """The meal's module decisions (its log, rules, settings, workload model, memory)."""
        return ModuleDecisions(self.log, self.rules, self.settings, self.workload, self.memory)

    def _names(self) -> list[str]:
        return [module.name for module in self.modules]

    async def _each_bite(self) -> AsyncIterator[tuple[int, Bite]]:
        """The meal's bites in order; from a camera, until the person ends the meal."""
        if not isinstance(self.bites, CameraBites):
            for number, bite in enumerate(self.bites, start=1):
                yield number, bite
            return
        for number in itertools.count(1):
            yield number, await self._camera_bite(self.bites, number)

    async def _camera_bite(self, camera: CameraBites, number: int) -> Bite:
        """The bite's frame: the one in the log (a resumed bite), else a fresh one."""
        logged = self.log.find(f"bite-{number}/image")
        if logged is not None:
            return camera.saved(number, logged.data)
        for attempt in itertools.count(1):
            try:
                return await camera.take(number)
            except RobotDisconnected as exc:
                key = f"bite-{number}/frame/error-{attempt}"
                await self._trouble(key, str(exc), "The robot is not connected.")
        raise AssertionError("unreachable")

    async def _cancel_robot(self) -> None:
        # A robot that is gone has no goal in flight to cancel.
        with contextlib.suppress(RobotDisconnected):
            await self.robot.cancel()

    async def _bite(self, number: int, bite: Bite) -> None:
        image = bite.image
        await self.log.append_async(
            "image",
            {
                "bite": number,
                "image_id": image.image_id,
                "dish": image.dish,
                "sha256": image.sha256,
                "path": None if image.path is None else str(image.path),
                "plate": list(image.labels) if bite.truth_known else None,
                "target": bite.target_label,
                "target_action": bite.image.target.action if bite.truth_known else None,
                **later_truths(bite, self.modules),
            },
            key=f"bite-{number}/image",
        )
        last_bite = not isinstance(self.bites, CameraBites) and number == len(self.bites)
        for op in self.operating:
            await draw_item(self.log, op, number, bite, self.settings)
        for timestep in range(1, self.settings.max_timesteps + 1):
            try:
                got = await self._timestep(number, timestep, bite)
                # The pace is the person's: before the next bite, or before a retry.
                retry = not got and timestep < self.settings.max_timesteps
                if retry and self.settings.confirm_next:
                    await self._pace(question_id(number, timestep, "continue"), "missed")
                if got:
                    if not last_bite and self.settings.confirm_next:
                        await self._pace(f"bite-{number}/continue", "got")
                    return
            except _Stopped as stop:
                if stop.control is not Control.SKIP:
                    raise
                await self.log.append_async("skip", {"bite": number}, key=f"bite-{number}/skip")
                food = last_food(self.log, number)
                await self.front.tell(skip_words(food, where(self.log, number)))
                return
        await self.log.append_async("give_up", {"bite": number}, key=f"bite-{number}/give-up")
        food, tries = last_food(self.log, number), self.settings.max_timesteps
        await self.front.tell(gave_up_words(food, where(self.log, number), tries))
        if not last_bite and self.settings.confirm_next:
            # "Skip this food" here only says go on: the food is already given up.
            try:
                await self._pace(f"bite-{number}/continue", "gave_up")
            except _Stopped as stop:
                if stop.control is not Control.SKIP:
                    raise

    async def _timestep(self, number: int, timestep: int, bite: Bite) -> bool:
        food = await self._module(number, timestep, bite, M1, None, None)
        answers = {M1.name: food}
        chain: tuple[tuple[Module, str], ...] = ((M1, food),)
        told = food
        for module in self.modules[1:]:
            # Each module is told its upstream's answer (the person's, if it asked).
            told = await self._module(number, timestep, bite, module, told, food, chain)
            answers[module.name] = told
            chain += ((module, told),)
        action = answers.pop(M2.name)
        del answers[M1.name]
        got = await self._robot_steps().attempt(number, timestep, food, action, answers)
        self.clock += 1
        for op in self.operating:
            changed = await observe_attempt(self.log, op, number, timestep, got)
            if changed and self.on_knob is not None:
                await self.on_knob(op)
        return got

    async def set_target(self, scope: str, target: float, why: str = "person") -> None:
        """A new target SR for the steered ``scope`` (logged as ``knob_target``)."""
        for op in self.operating:
            if op.scope == scope:
                await set_target(self.log, op, target, why)
                if self.on_knob is not None:
                    await self.on_knob(op)
                return
        raise KeyError(scope)

    # ---------------------------------------------------------- a module ---

    async def _module(
        self,
        number: int,
        timestep: int,
        bite: Bite,
        module: Module,
        upstream: str | None,
        food: str | None,
        chain: tuple[tuple[Module, str], ...] = (),
    ) -> str:
        """One module's step: its answers, its rule's decision, the person's answer if asked.

        ``upstream`` is what the module is told; ``food`` the food the bite is
        believed to be (None for m1, which names it); ``chain`` the answers
        the robot will act on from the modules upstream (the person's where
        one asked).
        """
        rule = self.rules[module.name]
        n = self.settings.n_batch if tags_of(rule).uses_batch else 1
        # Fresh trial numbers per timestep: a rerun is a new sample, as offline.
        trials = tuple(range((timestep - 1) * n, timestep * n))
        base = question_id(number, timestep, module.name)
        query = Query(bite.image, module, "simulation", trials, upstream)
        answers = await self._answers(f"{base}/model", query)
        now = (self.clock, self.history)
        decision = await self._logged(
            f"{base}/decision",
            "decision",
            lambda: self.decisions.decide(
                number, timestep, bite, module, answers, (upstream, food), chain, now
            ),
        )
        if self.on_decision is not None:
            self.on_decision(base)
        if not decision["queried"]:
            return str(decision["answer"])
        self._note(module.query_type)
        guess = decision["answer"] or ""
        # At a retry the question says why it is asked ("I missed it once.").
        food_failed = bool(decision["quantities"].get("food_failed"))
        reason = ask_reason(self.log, number, timestep, module, food_failed)
        if module is M1:
            value = await self._ask_food(base, guess, decision["plate"], reason)
        else:
            question = module_question(
                base, module, self.catalog, upstream or "", food or "", guess
            )
            value = (await self._ask(because(question, reason))).value
        await self._remember(base, bite, module, upstream, value)
        return value

    async def _remember(
        self, base: str, bite: Bite, module: Module, upstream: str | None, answer: str
    ) -> None:
        """With memory, the person's answer as a ``remember`` event, and in the memory."""
        if self.memory is None:
            return
        question = bite_question(bite, module, upstream)
        key = f"{base}/remember"
        # A resumed walk finds the event again: the memory grows as it first did.
        event = self.log.find(key) or await self.log.append_async(
            "remember", {**question.as_dict(), "answer": answer}, key=key
        )
        self.memory.note(event.data, event.at)

    async def _pace(self, qid: str, after: str) -> None:
        """The person says when to go on (``confirm_next``): after a bite, or before a retry."""
        await self._ask(continue_question(qid, after))

    def _robot_steps(self) -> RobotSteps:
        """The robot's part of a timestep, given what it needs from this session.

        Made for each timestep's attempts, so a robot put in after the session
        was built (the web hub wraps it in the page's guard) is the one used.
        """
        return RobotSteps(
            log=self.log,
            robot=self.robot,
            catalog=self.catalog,
            settings=self.settings,
            ask=self._ask,
            ask_food=self._ask_food,
            tell=self.front.tell,
            note=self._note,
        )

    def _note(self, query_type: QueryType) -> None:
        """A question of ``query_type`` asked now, in the history the workload model sees."""
        self.history.append(PastQuery(query_type, self.clock))

    async def _ask_food(self, base: str, guess: str, plate: Sequence[str], reason: str = "") -> str:
        if not guess:
            return await self._which_food(base, plate, reason)
        value = (await self._ask(because(label_question(base, guess, plate), reason))).value
        if value != SOMETHING_ELSE:
            return value
        return await self._which_food(f"{base}/which", plate)

    async def _which_food(self, qid: str, plate: Sequence[str], reason: str = "") -> str:
        """ "Which food is it?", the plate's foods first, page after page until one is picked."""
        labels = plate_first(plate, self.catalog.labels)
        for shown in itertools.count(1):
            page = (shown - 1) % food_pages(labels) + 1
            question = other_food_question(food_page_id(qid, shown), labels, page)
            question = because(question, reason if shown == 1 else "")
            value = (await self._ask(question)).value
            if value != MORE_FOODS:
                return value
        raise AssertionError("unreachable")

    async def _answers(self, key: str, query: Query) -> list[Answer]:
        """The module's answers: from the log, else from the backend (in a thread)."""
        found = self.log.find(key)
        if found is not None:
            return decode_answers(found.data["answers"])
        for attempt in range(1, 1_000_000):
            try:
                answers = await asyncio.to_thread(self.backend.ask, query)
                break
            except Exception as exc:  # any backend failure (a server gone) must reach the person
                await self._trouble(
                    f"{key}/error-{attempt}",
                    f"{type(exc).__name__}: {exc}",
                    "I cannot reach the model.",
                )
        await self.log.append_async(
            "model",
            {
                "module": query.module.name,
                "trials": list(query.trials),
                "upstream": query.upstream,
                "answers": encode_answers(answers),
            },
            key=key,
        )
        return answers

    async def _trouble(self, key: str, error: str, words: str) -> None:
        """Log a failure, tell the person, and wait until they say try again (or stop)."""
        await self.log.append_async("error", {"error": error}, key=key)
        await self._ask(retry_question(f"{key}/retry", words))

    # ----------------------------------------------------- the person ---

    async def _ask(self, question: Question) -> Reply:
        """Ask (unless the log has the answer); a control ends the step."""
        answered = self.log.find(f"{question.id}/answer")
        if answered is not None:
            reply = Reply(
                answered.data["value"], answered.data["latency_s"], answered.data["modality"]
            )
        else:
            await self.log.append_async("question", question.as_dict(), key=question.id)
            if self.on_question is not None:
                self.on_question(question.id)
            reply = await self.front.ask(question)
            await self.log.append_async(
                "answer",
                {
                    "question": question.id,
                    "kind": question.kind.value,
                    "value": reply.value,
                    "latency_s": reply.latency_s,
                    "modality": reply.modality,
                },
                key=f"{question.id}/answer",
            )
            if self.on_answer is not None:
                self.on_answer(question.id)
        if reply.control is not None:
            raise _Stopped(reply.control)
        return reply

    async def _logged(
        self, key: str, kind: str, compute: Callable[[], dict[str, Any]]
    ) -> dict[str, Any]:
        found = self.log.find(key)
        if found is not None:
            return dict(found.data)
        return dict((await self.log.append_async(kind, compute(), key=key)).data)
