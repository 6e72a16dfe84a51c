"""The item's history a live rule sees, read from the session's log.

The same history the offline engine gives its rules
(:class:`~biteask.rules.ItemHistory`): the attempt at this bite (1, 2, …),
the earlier attempts the robot or the person reported failed, whether this
module already asked about the bite, and whether the module upstream asked
at this attempt. It is read from the log, so a resumed session sees what the
first walk saw.

Whether the module's answer repeats what the robot acted on at a failed
attempt of this bite (``repeats_failure``) is read from the robot commands
of its earlier attempts: the food, action and extras each carried, and
whether the module asked then (:mod:`biteask.protocol.tried` says why it
matters). What the meal taught, by food (``food_failures``, ``food_asked``),
is read from the earlier bites' attempts: each robot command names the food and
action the robot acted on (its module's answer, or the person's), and its
outcome whether it failed. The food is the one the robot believed, never
the plate's truth.

The robot's own food-on-fork report after the bite's last failed attempt
(``fork_report``) is read from that attempt's logged ``robot_outcome``
(:func:`fork_report`): NaN at a first attempt, or where that attempt carries
no report; None while no robot outcome of the meal carries one (a robot that
reports nothing, or none yet: the meal's first attempt).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from biteask.live.log import SessionLog
from biteask.live.questions import missed_reason, question_id
from biteask.rules import ItemHistory
from biteask.spec import M1, M2, Module

#: Why a first attempt asks, with memory on, when its food failed at an earlier bite.
FOOD_FAILED_REASON = "This food failed earlier in this meal."


def _asked(log: SessionLog, bite: int, timestep: int, module: str) -> bool:
    decided = log.find(f"{question_id(bite, timestep, module)}/decision")
    return decided is not None and bool(decided.data.get("queried"))


def _acted(log: SessionLog, bite: int, timestep: int, module: str) -> bool:
    """The module acted on its own answer then: it neither asked nor reused the person's."""
    decided = log.find(f"{question_id(bite, timestep, module)}/decision")
    return (
        decided is not None
        and not decided.data.get("queried")
        and not decided.data.get("remembered")
    )


@dataclass(frozen=True)
class MealStep:
    """One attempt at an earlier bite of the meal, as the log holds it."""

    bite: int
    timestep: int
    food: str
    action: str
    failed: bool
    #: The answers of the modules after m2 the command carried (``{"m3": "small"}``).
    extras: dict[str, str] = field(default_factory=dict)

    def answer_of(self, module: Module) -> str:
        """The answer ``module`` gave (or the person gave it) at this attempt.

        m1's is the food, m2's the action, a later module's its command's
        extra; a module the command does not name is an error, never another's answer.
        """
        answers = {M1.name: self.food, M2.name: self.action, **self.extras}
        if module.name not in answers:
            raise ValueError(
                f"unknown module {module.name!r}: the robot command of bite {self.bite} "
                f"names {', '.join(answers)}"
            )
        return answers[module.name]


def meal_steps(log: SessionLog, before: int, first: int = 1) -> list[MealStep]:
    """The attempts at bites ``first`` … ``before − 1``, in order: the food and action acted on."""
    steps = []
    for event in log.events("outcome"):
        bite = int(event.data.get("bite", before))
        if not first <= bite < before or event.key is None:
            continue
        # An outcome's key is its robot command's key and "/outcome".
        command = log.find(event.key.removesuffix("/outcome"))
        if command is None:
            continue
        steps.append(
            MealStep(
                bite,
                int(event.data["timestep"]),
                str(command.data["food"]),
                str(command.data["action"]),
                not event.data.get("succeeded"),
                dict(command.data.get("extras", {})),
            )
        )
    return steps


def food_answer(log: SessionLog, bite: int, module: Module, food: str) -> str | None:
    """The person's latest answer to ``module`` about ``food`` at an earlier bite (None: none).

    For m1 the answer is the food itself (the person named it); for m2 the
    action the robot then took as the person said; for a later module its
    answer the robot command carried (:meth:`MealStep.answer_of`).
    """
    answer = None
    for step in meal_steps(log, bite):
        if step.food == food and _asked(log, step.bite, step.timestep, module.name):
            answer = step.answer_of(module)
    return answer


def repeats_failure(
    log: SessionLog, bite: int, timestep: int, module: Module, tried: Sequence[tuple[Module, str]]
) -> bool:
    """Whether ``tried`` repeats a failed attempt of this bite that ``module`` acted at.

    ``tried`` holds the answers the robot would act on, from m1 to ``module``
    (the person's label where a module upstream asked, and ``module``'s own
    answer last): an earlier attempt of the bite that failed repeats it when
    its robot command carried every one of them and ``module`` acted then.
    """
    return any(
        step.failed
        and step.timestep < timestep
        and _acted(log, bite, step.timestep, module.name)
        and all(step.answer_of(m) == answer for m, answer in tried)
        for step in meal_steps(log, bite + 1, first=bite)
    )


def fork_report(log: SessionLog, bite: int, timestep: int) -> float | None:
    """The robot's food-on-fork report after the bite's last failed attempt before ``timestep``.

    NaN where there is none (a first attempt, or an attempt without a report);
    None while no robot outcome in the log carries a report at all.
    """
    if not any("food_on_fork" in e.data for e in log.events("robot_outcome")):
        return None
    last: str | None = None
    for event in log.events("outcome"):
        if (
            event.data.get("bite") == bite
            and int(event.data.get("timestep", timestep)) < timestep
            and not event.data.get("succeeded")
            and event.key is not None
        ):
            last = event.key
    # An outcome's key is its robot command's key and "/outcome"; the robot's report "/robot".
    robot = None if last is None else log.find(f"{last.removesuffix('/outcome')}/robot")
    value = None if robot is None else robot.data.get("food_on_fork")
    return float("nan") if value is None else float(value)


def item_history(
    log: SessionLog,
    bite: int,
    timestep: int,
    module: Module,
    food: str | None = None,
    tried: Sequence[tuple[Module, str]] | None = None,
) -> ItemHistory:
    """The history of bite ``bite`` as ``module`` decides at timestep ``timestep`` (from 1).

    ``food`` is the food the robot believes the bite is (m1: its answer; m2:
    the food it is told); without it the meal's food history is empty.
    ``tried``: the answers the robot would act on, m1's to this module's
    (:func:`repeats_failure`); without them ``repeats_failure`` is None.
    """
    failures = sum(
        1
        for event in log.events("outcome")
        if event.data.get("bite") == bite
        and int(event.data.get("timestep", timestep)) < timestep
        and not event.data.get("succeeded")
    )
    upstream = None if module.upstream is None else module.upstream.name
    earlier = [] if food is None else [s for s in meal_steps(log, bite) if s.food == food]
    return ItemHistory(
        attempt=timestep,
        failures=min(failures, timestep - 1),
        asked=any(_asked(log, bite, t, module.name) for t in range(1, timestep)),
        upstream_asked=upstream is not None and _asked(log, bite, timestep, upstream),
        food_failures=sum(s.failed for s in earlier),
        food_asked=any(_asked(log, s.bite, s.timestep, module.name) for s in earlier),
        repeats_failure=(
            None
            if tried is None
            else bool(failures) and repeats_failure(log, bite, timestep, module, tried)
        ),
        fork_report=fork_report(log, bite, timestep),
    )


def ask_reason(log: SessionLog, bite: int, timestep: int, module: Module, food_failed: bool) -> str:
    """Why the question is asked: the misses at this bite, else a food that failed before."""
    missed = missed_reason(item_history(log, bite, timestep, module).failures)
    return missed or (FOOD_FAILED_REASON if food_failed else "")


def meal_recall(
    log: SessionLog, bite: int, timestep: int, module: Module, food: str | None
) -> str | None:
    """With memory: the person's earlier answer about ``food`` to a module after m1.

    Used at a bite's first try only, and only while the food has not failed
    at an earlier bite (then the module asks). m1 reuses nothing: its question
    is which food the bite is, which an earlier bite's label does not say.
    """
    if module is M1 or food is None:
        return None
    history = item_history(log, bite, timestep, module, food)
    if history.failures or history.food_failures or not history.food_asked:
        return None
    return food_answer(log, bite, module, food)
