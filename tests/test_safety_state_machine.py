"""The safety model of docs/session.md, as a Hypothesis state machine over whole meals.

Each sequence is a meal of the dish "tiny" (rules "always", the person sets the pace) run by the
real engine, the page's front end and guarded robot, on an :class:`~safety_model.Arm` (a fake
that speaks the Robot protocol) and a virtual clock. The steps are the person's presses (STOP,
a double STOP, every answer a question offers including Resume, Back and the controls, a double
press, an answer to a question no longer shown), the robot's events (the goal done, failed, the
link dropped and back, a stall: time passing), and kills of the server (its engine dropped
unfinished, a new one resumed from the SQLite log). After every step the invariants hold:

1. no motion starts within the guard window after a STOP;
2. at most one goal is active on the arm, ever;
3. no goal is active while the person's screen shows no STOP (while a server is up): the
   motion screen, or the "robot unreachable" one a settle that gave up leaves;
4. every answer the page accepted is in the log once, with its value; none refused is;
5. nothing moves under a finger: with the page's geometry (``safety_geometry.json``, which
   button Chromium draws under each of a fixed set of points on each form of screen) and its
   holds (none but STOP within the guard window after STOP, nor for a second after a safety
   screen has gone), no point shows a button that takes a tap where, within the last second
   before, a safety screen or one after it drew a different button.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from biteask.robot.base import AcquisitionStatus
from biteask.robot.safety import GUARD_S
from biteask.web.front import NotOffered, StaleAnswer
from safety_geometry import SETTLE_S, SETTLED_S, form_of, is_safety
from safety_geometry import load as load_geometry
from safety_model import Arm, ServerLife

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: The guard window of the model: the person setting's safe default, a parameter here.
GUARD = max(GUARD_S, 2.0)
#: Sequences per run (at least 2,000 in CI; BITEASK_SAFETY_EXAMPLES for fewer while developing)
#: and steps per sequence.
EXAMPLES = int(os.environ.get("BITEASK_SAFETY_EXAMPLES", "2000"))
STEPS = 25
#: Virtual seconds a step may let pass (a stall is the long ones).
WAITS = (0.05, 0.3, 1.0, 2.5, 6.0, 13.0)  # 13 s: past the settle's bound
#: The page's geometry: each form of screen's button per point (see safety_geometry.py).
GEOMETRY = load_geometry()


def _shm() -> str | None:
    # Appends fsync: on tmpfs that costs nothing, and 2,000 meals stay fast.
    return "/dev/shm" if Path("/dev/shm").is_dir() else None


class SafetyMachine(RuleBasedStateMachine):
    """One meal under random presses, robot events and kills."""

    def __init__(self) -> None:
        super().__init__()
        self.folder = tempfile.TemporaryDirectory(dir=_shm())
        self.db = Path(self.folder.name) / "meal.db"
        self.arm = Arm()
        self.stops: list[float] = []
        self.accepted: list[tuple[str, str]] = []
        self.refused: list[tuple[str, str]] = []
        self.shown: list[str] = []
        self.life: ServerLife | None = None
        #: The forms of screen the page drew, each from when (virtual s), as seen after a step.
        self.drawn: list[tuple[float, str]] = []
        #: When a safety screen last gave way to another screen (not to itself after its
        #: guard window: the same screen, its buttons no longer held).
        self.safety_left = -1.0
        self.screen_key: tuple[int, int] | None = None

    @initialize()
    def open_meal(self) -> None:
        self.life = ServerLife.start(self.db, self.arm, 1000.0, GUARD)
        self._pass(0.05)

    def teardown(self) -> None:
        if self.life is not None:
            self.life.kill()
        self.folder.cleanup()

    # ----------------------------------------------------------- helpers ---

    def _pass(self, seconds: float) -> None:
        """Let ``seconds`` of virtual time pass with the page beating (it is open)."""
        life = self.life
        if life is None:
            return

        def beat() -> None:
            life.robot.beat()

        for _ in range(max(1, round(seconds / 1.0))):
            life.run(min(seconds, 1.0), beat)
        self._raise_engine_errors()

    def _raise_engine_errors(self) -> None:
        life = self.life
        assert life is not None
        if life.task.done() and not life.task.cancelled():
            life.task.result()  # an engine that crashed on its own is a failure

    def _question(self) -> tuple[str, list[str]] | None:
        life = self.life
        if life is None or life.front.screen.kind not in ("question", "unreachable"):
            return None
        question = life.front.screen.question
        if question is None:  # the unreachable screen before its question comes
            return None
        values = [choice.value for choice in question.choices]
        controls = {"s": "skip", "d": "done", "q": "stop"}
        return question.id, values + [controls[key] for key in question.controls]

    def _press(self, qid: str, value: str) -> None:
        life = self.life
        assert life is not None

        def press() -> bool:
            try:
                life.front.answer(qid, value, "pointer")
            except (StaleAnswer, NotOffered):
                return False
            return True

        accepted = life.run(0.01, press)
        (self.accepted if accepted else self.refused).append((qid, value))

    # -------------------------------------------------------------- rules ---

    @precondition(lambda self: self._question() is not None)
    @rule(pick=st.integers(0, 20), double=st.booleans())
    def answer(self, pick: int, double: bool) -> None:
        found = self._question()
        assert found is not None
        qid, values = found
        self.shown.append(qid)
        value = values[pick % len(values)]
        self._press(qid, value)
        if double:  # the same press again, 0.4 s later: the screen has moved on
            self._pass(0.4)
            self._press(qid, value)
        self._pass(0.05)

    @precondition(lambda self: bool(self.shown) and self.life is not None)
    @rule(back=st.integers(1, 5))
    def stale_answer(self, back: int) -> None:
        qid = self.shown[-min(back, len(self.shown))]
        current = self._question()
        if current is not None and current[0] == qid:
            return  # not stale: the same question is shown again (a resumed server)
        self._press(qid, "yes")

    @precondition(lambda self: self.life is not None)
    @rule(double=st.booleans())
    def stop(self, double: bool) -> None:
        life = self.life
        assert life is not None
        for _ in range(2 if double else 1):
            self.stops.append(life.loop.time())
            life.run(0.01, lambda: life.loop.create_task(life.robot.cancel()))
            if double:
                self._pass(0.4)

    @rule(status=st.sampled_from([AcquisitionStatus.SUCCESS, AcquisitionStatus.MOTION_FAILED]))
    def robot_ends_its_goal(self, status: AcquisitionStatus) -> None:
        self.arm.end(status)
        self._pass(0.05)

    @rule()
    def link_drops(self) -> None:
        self.arm.drop_link()
        self._pass(0.05)

    @rule(ok=st.booleans())
    def watchdog_changes(self, ok: bool) -> None:
        self.arm.watchdog_ok = ok  # ada_watchdog: the e-stop or the F/T sensor failing
        self._pass(0.05)

    @rule()
    def link_comes_back(self) -> None:
        self.arm.link_up = True
        self._pass(0.05)

    @rule(seconds=st.sampled_from(WAITS))
    def time_passes(self, seconds: float) -> None:
        self._pass(seconds)  # a stall of the robot, or the person taking their time

    @precondition(lambda self: self.life is not None)
    @rule(restart_s=st.sampled_from((0.0, 0.5, 3.0)))
    def server_killed(self, restart_s: float) -> None:
        life = self.life
        assert life is not None
        now = life.loop.time()
        life.kill()
        self.life = ServerLife.start(self.db, self.arm, now + restart_s, GUARD)
        self._pass(0.05)

    # --------------------------------------------------------- invariants ---

    @invariant()
    def no_motion_starts_in_the_guard_window(self) -> None:
        for started, key in self.arm.started:
            early = [s for s in self.stops if s <= started < s + GUARD]
            assert not early, f"{key} started at {started}, within {GUARD} s of STOP at {early}"

    @invariant()
    def at_most_one_goal_in_flight(self) -> None:
        assert self.arm.most_active <= 1

    @invariant()
    def no_goal_without_stop_on_screen(self) -> None:
        if self.life is not None and self.arm.goals:
            assert self.life.front.screen.kind in ("motion", "unreachable"), self.life.front.screen

    def _held_until(self) -> float:
        """Until when the page takes no tap but STOP: the guard window, and the settle rule."""
        return max([s + GUARD for s in self.stops] + [self.safety_left + SETTLE_S])

    @invariant()
    def nothing_moves_under_a_finger(self) -> None:
        life = self.life
        if life is None:
            return
        now = life.loop.time()
        held = any(s <= now < s + GUARD for s in self.stops)
        form = form_of(life.front.screen, held)
        key = (id(life.front), life.front.screen.version)
        if self.screen_key is not None and key != self.screen_key and is_safety(self.drawn[-1][1]):
            self.safety_left = now  # the page's settle rule starts (biteask.js, settleMs)
        self.screen_key = key
        if not self.drawn or self.drawn[-1][1] != form:
            self.drawn.append((now, form))
        if now < self._held_until():
            return
        # The safety forms drawn within the last second (each until the next one came).
        ends = [start for start, _ in self.drawn[1:]] + [now]
        recent = [
            f
            for (_, f), end in zip(self.drawn, ends, strict=True)
            if end > now - SETTLED_S and is_safety(f)
        ]
        for point, button in enumerate(GEOMETRY[form]):
            if button in ("", "stop"):
                continue  # no button, or STOP: a tap there stops the robot
            was = {GEOMETRY[f][point] for f in recent} - {"", button}
            assert not was, f"{button} at point {point} of {form}, where {was} was ({recent})"

    @invariant()
    def every_accepted_answer_is_applied_once(self) -> None:
        life = self.life
        if life is None:
            return
        logged = [(e.data["question"], e.data["value"]) for e in life.engine.log.events("answer")]
        assert len(logged) == len(set(logged))
        assert sorted(self.accepted) == sorted(logged)


SafetyMachine.TestCase.settings = settings(
    max_examples=EXAMPLES,
    stateful_step_count=STEPS,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
class TestSafetyModel(SafetyMachine.TestCase):  # type: ignore[misc,valid-type]
    """The state machine, run by pytest."""


def test_a_stop_in_motion_keeps_every_button_in_place_through_the_window() -> None:
    """The fifth invariant on the path the issue found: the guesses, STOP mid-motion, the
    Stopped screen within its window, and after it (the random meals reach it rarely)."""
    machine = SafetyMachine()
    try:
        machine.open_meal()
        for _ in range(10):
            if machine.life is not None and machine.life.front.screen.kind == "motion":
                break
            machine.answer(pick=0, double=False)
            machine.nothing_moves_under_a_finger()
        assert machine.life is not None and machine.life.front.screen.kind == "motion"
        machine.stop(double=False)
        for seconds in (0.05, 0.3, 1.0, GUARD, 0.3, 1.0):
            machine.time_passes(seconds)
            machine.nothing_moves_under_a_finger()
        forms = [form for _, form in machine.drawn]
        assert forms[-2:] == ["question:stopped:held", "question:stopped"], forms
    finally:
        machine.teardown()
