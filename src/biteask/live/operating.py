"""Operating points live: a rule steered on the person's own bites (``--target-sr``).

With ``--target-sr SCOPE=S`` the rule of that module (or of every module, for
``end_to_end``) runs *steered* (:mod:`biteask.operating.steered`): its knob's
grid (the ε grid of the protocol for a rule that takes ε, the rule's own
``knob_grid`` otherwise) is a :class:`~biteask.operating.ladder.KnobLadder`,
one fitted rule runs per rung, and a
:class:`~biteask.operating.controller.KnobController` (adaptive conformal
inference) moves the position after every attempt, from what the robot saw.

**Where it starts.** At the rung of the knob value the meal would run
unsteered (``--epsilon-m1``/``--epsilon-m2`` for an ε rule, the rule's
default knob otherwise), so a target changes nothing until the bites say
so; a value off the grid starts at the top rung (ask most), the safe side.
A person's state carried from an earlier meal (the web page's settings)
starts where that meal ended instead.

**The failure signal.** Per steered decision of a module (its rule was
consulted, not a remembered answer): *failed* when the module acted without
asking and the bite then failed (the robot's report, or the person's "I
missed it"); a question, or an attempt that succeeded, is a success. For
``end_to_end`` one decision per attempt: failed iff the attempt failed.
An attempt cut short (skip, stop) has no outcome and moves nothing.

**The log.** ``knob_start`` (the first state, and where it came from),
``knob_change`` (each update: old and new position and knob value, the
outcome and counts that moved it, the whole state) and ``knob_target`` (the
person changed the target) events; each holds the controller's exact state,
so a resumed meal goes on from the last one. Each item's rung is an
``operating_item`` event (the position, its coin and rung), so a resumed
retry runs at the rung its item drew.

**The coins.** Each decision's draw is a stable hash of (the session's
seed, module, dish, bite and image) and the timestep
(:func:`~biteask.rules.reference.item_key`,
:func:`~biteask.rules.reference.decision_draws`): a resumed meal draws the
same coins.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from biteask.errors import BiteaskInputError
from biteask.live.log import SessionLog
from biteask.live.questions import question_id
from biteask.live.session_data import Bite, SessionSettings
from biteask.operating.controller import KnobController
from biteask.operating.ladder import KnobLadder, item_coins
from biteask.operating.steered import Steering, steered
from biteask.outputs import ModuleOutput
from biteask.protocol.config import EPSILON_GRID
from biteask.rules import Decision, ItemHistory, Rule, build_rule
from biteask.rules.base import knob_value, tags_of
from biteask.rules.conformal import AlphaSchedule
from biteask.rules.reference import decision_draws, item_key
from biteask.rules.runtime import decide_checked
from biteask.spec import Module

__all__ = [
    "ASK_STEP",
    "END_TO_END",
    "STATE_KINDS",
    "TARGET_RANGE",
    "LiveOperating",
    "OperatingPlan",
    "asking_words",
    "decide_steered",
    "draw_item",
    "nudge",
    "observe_attempt",
    "plan_operating",
    "restore",
    "rung_rules",
    "set_target",
    "start_events",
    "steer_rules",
]

END_TO_END = "end_to_end"
#: How far one "Ask me less" / "Ask me more" press moves a target SR.
ASK_STEP = 0.05
#: The targets a press may reach: never below 0.05, never above 0.95.
TARGET_RANGE = (0.05, 0.95)
#: The events that hold a controller's state, latest last.
STATE_KINDS = ("knob_start", "knob_change", "knob_target")


@dataclass(frozen=True)
class OperatingPlan:
    """What one target steers, checked before the log is made: the rule, its modules
    (the first leads: it draws each item's rung and learns the outcome), its ladder,
    the start position and the target."""

    scope: str
    rule: type[Rule]
    modules: tuple[str, ...]
    ladder: KnobLadder
    start: float
    target: float


@dataclass
class LiveOperating:
    """One steered scope of a running meal: its plan and the shared steering."""

    plan: OperatingPlan
    steering: Steering

    @property
    def scope(self) -> str:
        """``m1``, ``m2``, … or ``end_to_end``."""
        return self.plan.scope

    @property
    def controller(self) -> KnobController:
        """The controller that moves the position."""
        source = self.steering.source
        assert isinstance(source, KnobController)
        return source

    def record(self) -> dict[str, Any]:
        """What a person's settings carry to the next meal: the rule, its ladder, the state."""
        return {
            "rule": self.plan.rule.name,
            "knob": self.plan.ladder.knob,
            "values": list(self.plan.ladder.values),
            "state": self.controller.state(),
        }

    def value(self, position: float | None = None) -> float:
        """The knob value at ``position`` (default: now); a mix reads as the weighted mean."""
        at = self.controller.position if position is None else position
        return round(self.plan.ladder.value_at(at), 10)


def _ladder(cls: type[Rule], scope: str, option: str) -> KnobLadder:
    tags = tags_of(cls)
    knob = tags.swept_knob
    if knob is None:
        raise BiteaskInputError(
            "--target-sr",
            f"{scope}'s rule {cls.name} ({option}) has no knob to steer; give it a rule with "
            "ε or a knob of its own (rule_1a, rule_1b, rule_2, expected_cost)",
        )
    if tags.plans_bite or tags.learns_online or tags.oracle or tags.blame:
        raise BiteaskInputError(
            "--target-sr",
            f"{scope}'s rule {cls.name} ({option}) cannot run at an operating point: it plans "
            "the bite or learns online",
        )
    grid = EPSILON_GRID if tags.takes_epsilon else tags.knob_grid
    return KnobLadder.of(cls, knob, grid)


def _start(ladder: KnobLadder, value: float | None) -> float:
    """The rung of ``value`` on the ladder, else the top (ask most)."""
    if value is not None:
        for rung, on in enumerate(ladder.values):
            if math.isclose(on, value, rel_tol=0.0, abs_tol=1e-9):
                return float(rung)
    return ladder.top


def plan_operating(
    settings: SessionSettings, modules: Sequence[Module], rules: Mapping[str, Rule]
) -> tuple[OperatingPlan, ...]:
    """The plan of each target in ``settings`` (unfitted ``rules``: one per module), checked.

    A clear error names ``--target-sr`` for an unknown scope, ``end_to_end``
    beside a module's own target, modules of one ``end_to_end`` with
    different rules, or a rule without a knob.
    """
    names = [m.name for m in modules]
    scopes = {scope for scope, _ in settings.targets}
    for scope in scopes:
        if scope != END_TO_END and scope not in names:
            raise BiteaskInputError(
                "--target-sr",
                f"unknown scope {scope!r}; expected one of {', '.join([*names, END_TO_END])}",
            )
    if END_TO_END in scopes and len(scopes) > 1:
        raise BiteaskInputError(
            "--target-sr", "end_to_end steers every module; give it alone, not beside a module's"
        )
    plans = []
    for scope, target in settings.targets:
        steers = tuple(names) if scope == END_TO_END else (scope,)
        classes = {type(rules[m]) for m in steers}
        if len(classes) > 1:
            found = ", ".join(f"{m} runs {rules[m].name}" for m in steers)
            raise BiteaskInputError(
                "--target-sr", f"end_to_end steers one rule on every module; {found}"
            )
        cls = type(rules[steers[0]])
        option = settings.rule_of(steers[0], steers[0] == names[0])[1]
        ladder = _ladder(cls, scope, option)
        start = _start(ladder, knob_value(rules[steers[0]]))
        plans.append(OperatingPlan(scope, cls, steers, ladder, start, target))
    return tuple(plans)


def rung_rules(plans: Sequence[OperatingPlan], alpha: float) -> dict[str, list[Rule]]:
    """One unfitted rule per rung of each steered module's ladder."""
    out: dict[str, list[Rule]] = {}
    for plan in plans:
        for module in plan.modules:
            out[module] = [
                build_rule(plan.rule, value, AlphaSchedule(alpha)) for value in plan.ladder.values
            ]
    return out


def _carried(plan: OperatingPlan, record: Mapping[str, Any] | None) -> KnobController | None:
    """The controller an earlier meal left, if it steered the same rule on the same ladder."""
    if not record or record.get("rule") != plan.rule.name:
        return None
    if [float(v) for v in record.get("values", ())] != list(plan.ladder.values):
        return None
    carried = KnobController.from_state(dict(record["state"]))
    return KnobController(
        target=plan.target,
        gamma=carried.gamma,
        position=min(carried.position, plan.ladder.top),
        top=plan.ladder.top,
    )


def steer_rules(
    plans: Sequence[OperatingPlan],
    rules: Mapping[str, Rule],
    rungs: Mapping[str, Sequence[Rule]],
    gamma: float,
    carried: Mapping[str, Mapping[str, Any]] | None = None,
) -> tuple[dict[str, Rule], tuple[LiveOperating, ...], dict[str, str]]:
    """The meal's rules with each steered module's fitted ``rungs`` wrapped as one rule.

    ``carried``: per scope, a person's record (:meth:`LiveOperating.record`) from an
    earlier meal. Returns the rules, the steered scopes and where each start came from.
    """
    out = dict(rules)
    live = []
    origin: dict[str, str] = {}
    for plan in plans:
        controller = _carried(plan, (carried or {}).get(plan.scope))
        origin[plan.scope] = "carried" if controller is not None else "default"
        if controller is None:
            controller = KnobController(plan.target, gamma, plan.start, top=plan.ladder.top)
        steering = Steering(plan.ladder, controller)
        for k, module in enumerate(plan.modules):
            out[module] = steered(list(rungs[module]), steering, leader=k == 0)
        live.append(LiveOperating(plan, steering))
    return out, tuple(live), origin


def start_events(log: SessionLog, live: Sequence[LiveOperating], origin: Mapping[str, str]) -> None:
    """A new meal's ``knob_start`` events: each controller's first state, and its origin."""
    for op in live:
        log.append(
            "knob_start",
            {
                "scope": op.scope,
                "rule": op.plan.rule.name,
                "knob": op.plan.ladder.knob,
                "values": list(op.plan.ladder.values),
                "from": origin.get(op.scope, "default"),
                "position": op.controller.position,
                "value": op.value(),
                "state": op.controller.state(),
            },
            key=f"operating/{op.scope}/start",
        )


def restore(log: SessionLog, live: Sequence[LiveOperating]) -> None:
    """Each controller as the log's latest state event of its scope left it (a resumed meal)."""
    latest: dict[str, tuple[int, dict[str, Any]]] = {}
    for kind in STATE_KINDS:
        for event in log.events(kind):
            scope = str(event.data.get("scope"))
            if scope not in latest or event.seq > latest[scope][0]:
                latest[scope] = (event.seq, dict(event.data["state"]))
    for op in live:
        if op.scope in latest:
            op.steering.source = KnobController.from_state(latest[op.scope][1])


def _draw(seed: int, module: str, number: int, bite: Bite, timestep: int, timesteps: int) -> float:
    """The decision draw of ``module`` at ``timestep`` of bite ``number`` (stable)."""
    image = bite.image
    key = item_key(seed, module, image.dish, f"bite-{number}:{image.image_id}")
    draws = decision_draws(np.array([key], dtype=np.uint64), timesteps)
    return float(draws[0, timestep - 1])


async def draw_item(
    log: SessionLog, op: LiveOperating, number: int, bite: Bite, settings: SessionSettings
) -> None:
    """Bite ``number``'s rung at the position now (logged; a resumed bite reads it back)."""
    key = f"bite-{number}/operating/{op.scope}"
    event = log.find(key)
    if event is None:
        leader = op.plan.modules[0]
        draw = _draw(settings.seed, leader, number, bite, 1, settings.max_timesteps)
        coin = float(item_coins(np.array([draw]))[0])
        position = op.controller.position
        rung = int(op.plan.ladder.rungs(position, np.array([coin]))[0])
        # Awaited: the commit is the log's thread's, the event loop (every meal) runs on.
        event = await log.append_async(
            "operating_item",
            {
                "scope": op.scope,
                "bite": number,
                "position": position,
                "coin": coin,
                "rung": rung,
                "knob_value": op.plan.ladder.values[rung],
            },
            key=key,
        )
    op.steering.rung_of_meal[number] = int(event.data["rung"])


def decide_steered(
    rule: Rule,
    outputs: Sequence[ModuleOutput],
    workload: float,
    history: ItemHistory,
    live: tuple[int, Bite, str, SessionSettings],
) -> Decision:
    """A steered rule's decision: the meal (the bite), the attempt and the draw filled."""
    number, bite, module, settings = live
    draw = _draw(settings.seed, module, number, bite, history.attempt, settings.max_timesteps)
    features = rule.features_of(outputs, history).with_values(
        meal=np.array([number], dtype=np.int64), draw=np.array([draw], dtype=np.float64)
    )
    return rule.decision(decide_checked(rule, features, np.array([workload])))


async def observe_attempt(
    log: SessionLog, op: LiveOperating, number: int, timestep: int, got: bool
) -> dict[str, Any] | None:
    """The controller told one attempt's outcome; its ``knob_change`` event (None: nothing
    to tell, or told already, which a resumed meal finds in the log)."""
    key = f"{question_id(number, timestep, 'operating')}/{op.scope}"
    if log.find(key) is not None:
        return None
    if op.scope == END_TO_END:
        failed = [not got]
    else:
        decided = log.find(f"{question_id(number, timestep, op.scope)}/decision")
        steered_here = decided is not None and "knob_value" in decided.data["quantities"]
        failed = [not decided.data["queried"] and not got] if steered_here and decided else []
    if not failed:
        return None
    controller = op.controller
    old = controller.position
    controller.observe(np.array(failed, dtype=bool))
    data = {
        "scope": op.scope,
        "bite": number,
        "timestep": timestep,
        "rule": op.plan.rule.name,
        "knob": op.plan.ladder.knob,
        "got": got,
        "decisions": len(failed),
        "failures": int(sum(failed)),
        "old_position": old,
        "new_position": controller.position,
        "old_value": op.value(old),
        "new_value": op.value(),
        "state": controller.state(),
    }
    return (await log.append_async("knob_change", data, key=key)).data


def nudge(target: float, direction: str) -> float:
    """``target`` one press of "Ask me less" (``less``) or "Ask me more" (``more``) on.

    >>> nudge(0.64, "less"), nudge(0.64, "more"), nudge(0.95, "more"), nudge(0.07, "less")
    (0.59, 0.69, 0.95, 0.05)
    """
    if direction not in ("less", "more"):
        raise BiteaskInputError("direction", f"expected less or more, got {direction!r}")
    step = ASK_STEP if direction == "more" else -ASK_STEP
    low, high = TARGET_RANGE
    return round(min(max(target + step, low), high), 2)


async def set_target(log: SessionLog, op: LiveOperating, target: float, why: str) -> dict[str, Any]:
    """A new target for ``op`` (the person pressed); the position goes on from where it is.

    The counts start afresh (the long-run bound is of one target): a
    ``knob_target`` event holds the old and new target and the new state.
    """
    old = op.controller
    new = KnobController(target=target, gamma=old.gamma, position=old.position, top=old.top)
    op.steering.source = new
    event = await log.append_async(
        "knob_target",
        {
            "scope": op.scope,
            "why": why,
            "old_target": old.target,
            "new_target": target,
            "position": new.position,
            "value": op.value(),
            "state": new.state(),
        },
    )
    return event.data


#: What each scope's target is about, in the person's words.
_ABOUT = {"m1": "which food it is", "m2": "how to pick it up", END_TO_END: "the whole bite"}


def asking_words(scope: str, target: float) -> str:
    """The level of one target in plain words.

    >>> asking_words("m1", 0.64)[:62]
    'Which food it is: the robot aims for at most 36 wrong guesses '
    """
    about = _ABOUT.get(scope, f"step {scope}")
    wrong = round((1.0 - target) * 100)
    what = "missed bites" if scope == END_TO_END else "wrong guesses"
    return (
        f"{about[0].upper()}{about[1:]}: the robot aims for at most {wrong} {what} "
        "in 100, and asks you when unsure."
    )
