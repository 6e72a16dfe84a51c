"""The adaptive operating point: a knob position that follows a success target online.

Adaptive conformal inference (Gibbs and Candès, *Adaptive conformal
inference under distribution shift*, NeurIPS 2021) moves a miscoverage
level by γ(err − α) after every prediction. :class:`KnobController` moves a
position on a rule's :class:`~biteask.operating.ladder.KnobLadder` the same
way, with err the outcome the robot sees: a decision *fails* where the module
acted and was wrong (end to end: where the bite failed, a fumble included).
After a batch of decisions with f failures among d,

    u ← max(0, u + γ · (f − α · d)),     α = 1 − target SR,

so a failure moves u up the ladder (ask more) by γ(1 − α) and a success down
by γα. Positions above the top rung run the top rung.

**Long-run bound.** Summing the updates (the clip at 0 only raises u) gives,
for any stream of D decisions, whatever the data,

    failures / D − α ≤ (u_end − u_start) / (γ · D),

so the stream's SR is at least the target minus (u_end − u_start)/(γD).
Started at the top rung (``start="top"``), u_end − u_start exceeds 0 only by
the last batch's climb, at most γ(1 − α)·B: the SR is then at least the
target minus B/D on *every* stream where the top rung meets it, at the price
of asking the most at first. When
the top rung meets the target, u stays below top + γ·B (B: the largest
batch), and the shortfall is at most (top + γB − u_start)/(γD): it vanishes
as the stream grows, at rate 1/D. The position is never capped at the top
rung (a cap would break the sum); updates that end above it are counted
(``above_top``): many of them mean the top rung cannot hold the target. Nothing
here assumes the decisions are exchangeable, so the bound holds under the
calibration→test shift; it says nothing about a short stream, nor about the
questions asked.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray

__all__ = ["DEFAULT_GAMMA", "BudgetPacer", "FixedPosition", "KnobController"]

#: γ in ladder rungs per unit of error: one failure at α = 0.36 climbs 0.64 of a rung.
DEFAULT_GAMMA = 1.0


@dataclass
class FixedPosition:
    """A position that never moves (a Learn-then-Test choice): ``observe`` does nothing."""

    position: float

    def observe(self, failed: BoolArray) -> None:
        """Nothing: a fixed operating point does not learn."""

    @property
    def decisions(self) -> int:
        """Decisions seen: none counted."""
        return 0


@dataclass
class KnobController:
    """ACI on a knob position: ``target`` SR, step ``gamma``, starting at ``position``.

    >>> c = KnobController(target=0.75, gamma=1.0, position=2.0)
    >>> c.observe(np.array([True])); c.position  # a failure: up by γ(1 − α)
    2.75
    >>> c.observe(np.array([False, False, False])); c.position  # three successes
    2.0
    """

    target: float
    gamma: float = DEFAULT_GAMMA
    position: float = 0.0
    decisions: int = 0
    failures: int = 0
    start: float = field(default=-1.0)
    #: The top rung (None: unknown). The position is not capped there (a cap would
    #: break the bound); above it the top rung runs.
    top: float | None = None
    #: Updates that ended above the top rung: where the top rung itself fails more
    #: often than the target allows, they keep coming (the target is out of reach).
    above_top: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.target < 1.0:
            raise BiteaskInputError("target SR", f"must be in (0, 1), got {self.target!r}")
        if not self.gamma > 0.0:
            raise BiteaskInputError("gamma", f"must be > 0, got {self.gamma!r}")
        if self.position < 0.0:
            raise BiteaskInputError("position", f"must be >= 0, got {self.position!r}")
        if self.start < 0.0:
            self.start = self.position

    @property
    def alpha(self) -> float:
        """The failure rate the controller aims at, 1 − target."""
        return 1.0 - self.target

    def observe(self, failed: BoolArray) -> None:
        """One batch of decisions' outcomes (True: the decision failed)."""
        outcomes = np.asarray(failed, dtype=bool)
        if outcomes.size == 0:
            return
        f, d = int(outcomes.sum()), int(outcomes.size)
        self.position = max(0.0, round(self.position + self.gamma * (f - self.alpha * d), 12))
        if self.top is not None and self.position > self.top:
            self.above_top += 1
        self.decisions += d
        self.failures += f

    def shortfall_bound(self) -> float | None:
        """(u_end − u_start)/(γD): how far below the target the stream's SR may be (None: D = 0)."""
        if self.decisions == 0:
            return None
        return (self.position - self.start) / (self.gamma * self.decisions)

    def state(self) -> dict[str, Any]:
        """What a log keeps to resume the controller exactly (JSON-ready)."""
        return {
            "target": self.target,
            "gamma": self.gamma,
            "position": self.position,
            "decisions": self.decisions,
            "failures": self.failures,
            "start": self.start,
            "top": self.top,
            "above_top": self.above_top,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> KnobController:
        """The controller :meth:`state` describes."""
        try:
            return cls(
                target=float(state["target"]),
                gamma=float(state["gamma"]),
                position=float(state["position"]),
                decisions=int(state["decisions"]),
                failures=int(state["failures"]),
                start=float(state["start"]),
                top=None if state.get("top") is None else float(state["top"]),
                above_top=int(state.get("above_top", 0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BiteaskInputError(
                "controller state",
                f"expected target, gamma, position, decisions, failures, start; got {state!r}",
            ) from exc


@dataclass
class BudgetPacer:
    """A knob position that spends ``budget`` questions per meal, paced item by item.

    The same update as :class:`KnobController`, on questions instead of
    failures: after a timestep that began i items and wanted q questions,

        u ← max(0, u + γ · (ρ·i − q)),   ρ = budget / items per meal,

    so the questions the rule *wants* average ρ per item, the budget per
    meal (the same telescoping sum as the controller's). Items per meal are
    the plate's, known before the meal (not shifted, unlike retries). q
    counts questions before the cap: the pacer sets the knob where the rule,
    left alone, would ask the budget on average; the steered rule's cap
    (:class:`~biteask.operating.steered.Steering` ``budget``) keeps every
    meal within it, so a meal that wanted more asks no more once it has
    spent it.

    >>> pacer = BudgetPacer(budget=2.0, items_per_meal=4.0, gamma=1.0, position=1.0)
    >>> pacer.spend(items=2, questions=2); pacer.position  # 1 + (0.5·2 − 2)
    0.0
    """

    budget: float
    items_per_meal: float
    gamma: float = DEFAULT_GAMMA
    position: float = 0.0
    items: int = 0
    questions: int = 0

    def __post_init__(self) -> None:
        if not self.budget > 0.0:
            raise BiteaskInputError("--question-budget", f"must be > 0, got {self.budget!r}")
        if not self.items_per_meal > 0.0:
            raise ValueError(f"items per meal must be > 0, got {self.items_per_meal}")

    @property
    def rate(self) -> float:
        """ρ, the questions per item the pacer aims at."""
        return self.budget / self.items_per_meal

    def observe(self, failed: BoolArray) -> None:
        """Nothing: a budget follows questions, not failures (see :meth:`spend`)."""

    def spend(self, items: int, questions: int) -> None:
        """One timestep: ``items`` begun, ``questions`` wanted (before the cap)."""
        self.items += items
        self.questions += questions
        moved = self.position + self.gamma * (self.rate * items - questions)
        self.position = max(0.0, round(moved, 12))
