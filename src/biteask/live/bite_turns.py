"""A bite rule that decides in turn, live: m1 with ``first``, m2 with ``second``.

Offline the engine hands such a rule (``expected_cost_bite``) m1's features
at m1's turn, with whether m2 asked about the item before, and at m2's turn
m1's features and question of the same attempt beside m2's own. A live
session gives it the same: m1's turn reads m2's earlier questions of the bite
from the log, and m2's turn rebuilds m1's features from the model answers
and decision m1 logged at this attempt, so a resumed session decides as the
first walk did.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from biteask.live.history import item_history
from biteask.live.log import SessionLog
from biteask.live.questions import question_id
from biteask.outputs import ModuleOutput
from biteask.rules import Decision, ItemHistory, QueryRule
from biteask.rules.base import tags_of
from biteask.spec import M1


def decides_in_turn(rule: QueryRule) -> bool:
    """Whether ``rule`` is a bite rule with ``first`` and ``second`` (the engine's test too)."""
    return tags_of(rule).plans_bite and hasattr(rule, "first") and hasattr(rule, "second")


@dataclass(frozen=True)
class FirstTurn:
    """What m1 decided on at this attempt: its outputs and history, and whether the
    label the robot acts on is the person's (m1 asked, or reused their answer)."""

    outputs: Sequence[ModuleOutput]
    history: ItemHistory
    informed: bool


def logged_first_turn(
    log: SessionLog, bite: int, timestep: int, outputs: Sequence[ModuleOutput]
) -> FirstTurn | None:
    """m1's turn at this attempt as the log holds it (``outputs``: its logged answers read
    as the session reads them); None where m1 named nothing the rule could weigh."""
    decided = log.find(f"{question_id(bite, timestep, M1.name)}/decision")
    if decided is None or not outputs or decided.data.get("answer") is None:
        return None
    answer = str(decided.data["answer"])
    history = item_history(log, bite, timestep, M1, answer, ((M1, answer),))
    informed = bool(decided.data.get("queried") or decided.data.get("remembered"))
    return FirstTurn(outputs, history, informed)


def first_turn(
    rule: QueryRule,
    outputs: Sequence[ModuleOutput],
    workload: float,
    history: ItemHistory,
    m2_asked: bool,
) -> Decision:
    """m1's decision: ``rule.first`` on its features, told whether m2 asked before."""
    planner: Any = rule
    features = planner.features_of(outputs, history)
    verdicts = planner.first(features, np.array([workload]), np.array([m2_asked]))
    decision: Decision = planner.decision(verdicts)
    return decision


def second_turn(
    rule: QueryRule,
    m1: FirstTurn,
    outputs: Sequence[ModuleOutput],
    workload: float,
    history: ItemHistory,
) -> Decision:
    """m2's decision: ``rule.second`` on m1's features and question beside m2's own."""
    planner: Any = rule
    m1_features = planner.features_of(m1.outputs, m1.history)
    m2_features = planner.features_of(outputs, history)
    verdicts = planner.second(
        m1_features, np.array([m1.informed]), m2_features, np.array([workload])
    )
    decision: Decision = planner.decision(verdicts)
    return decision
