"""What a run of the engine decided, as columns: :class:`DecisionTable`, one per module and run.

Metrics and reports read these; :mod:`biteask.protocol.engine` fills them and
returns them, with a run's counts, as a :class:`RunOutcome`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from biteask.metrics import Confusion, EndToEndOutcome, FirstStep
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.rules import QueryRule
from biteask.rules.base import knob_value, tags_of

#: The per-decision columns of a :class:`DecisionTable` (besides its quantities).
DECISION_COLUMNS: tuple[str, ...] = (
    "dish",
    "position",
    "instance",
    "timestep",
    "clock",
    "queried",
    "correct",
    "workload",
    "answer",
)


@dataclass
class DecisionTable:
    """Decisions of one run (one module, rule, ε, split and mode), as columns.

    Row order is dish, item position, timestep. ``instance`` indexes the
    split's instances; ``answer`` is the module's answer token id (trial 0, or
    the batch's majority for batch rules).
    """

    module: str
    rule: str
    epsilon: float | None
    split: str
    mode: str
    dish: IntArray
    position: IntArray
    instance: IntArray
    timestep: IntArray
    clock: IntArray
    queried: BoolArray
    correct: BoolArray
    workload: FloatArray
    answer: IntArray
    quantities: dict[str, FloatArray] = field(default_factory=dict)
    #: The name of the rule's own swept knob (``k``, ``p``, …) whose value ``epsilon``
    #: holds; None for a rule that takes ε or has no knob.
    knob: str | None = None
    #: Per row, whether the bite slipped (end to end with an execution table; None: no
    #: table in force, :mod:`biteask.protocol.slips`). The same on every module's row.
    slipped: BoolArray | None = None
    #: Per row, the robot's food-on-fork report after the row's timestep: NaN where the
    #: bite landed; None: no report table in force (:mod:`biteask.protocol.fork_reports`).
    #: The same on every module's row; the decision log does not write it.
    fork_report: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.queried)

    def confusion(self) -> Confusion:
        """TP, TN, FP, FN over the table's decisions."""
        return Confusion.from_arrays(self.queried, self.correct)


def table_of(
    module: str,
    rule: QueryRule,
    parts: dict[str, list[np.ndarray]],
    quantity_parts: dict[str, list[FloatArray]],
    run: int,
    n_dishes: int,
    split: str,
    mode: str,
) -> DecisionTable:
    """The decision table of run ``run`` of ``module`` (``rule``) from its block's columns."""
    lane = np.concatenate(parts["lane"]) if parts.get("lane") else np.zeros(0, dtype=np.int64)
    mine = np.flatnonzero(lane // n_dishes == run)
    cols = {
        k: np.concatenate(parts[k])[mine] if parts.get(k) else np.zeros(0, dtype=np.int64)
        for k in DECISION_COLUMNS
        if k != "dish"
    }
    cols["dish"] = lane[mine] % n_dishes
    order = np.lexsort((cols["timestep"], cols["position"], cols["dish"]))
    tags = tags_of(rule)
    own_knob = None if tags.takes_epsilon else tags.knob
    return DecisionTable(
        module=module,
        rule=rule.name,
        epsilon=rule.epsilon if own_knob is None else knob_value(rule),
        knob=own_knob,
        split=split,
        mode=mode,
        dish=cols["dish"][order],
        position=cols["position"][order],
        instance=cols["instance"][order],
        timestep=cols["timestep"][order],
        clock=cols["clock"][order],
        queried=cols["queried"][order].astype(bool),
        correct=cols["correct"][order].astype(bool),
        workload=cols["workload"][order].astype(np.float64),
        answer=cols["answer"][order],
        quantities={k: np.concatenate(v)[mine][order] for k, v in quantity_parts.items()},
    )


@dataclass(frozen=True)
class RunOutcome:
    """What one run of :func:`~biteask.protocol.engine.simulate_runs` gave.

    ``confusions`` has one entry per stage (module); ``end_to_end`` is the
    timestep-level outcome of all stages together (with one stage, that
    stage's own outcome); ``tables`` holds one decision table per stage, or
    nothing when tables were not kept. ``first_step`` holds each stage's
    first-timestep decisions, then those of all stages together.
    """

    confusions: tuple[Confusion, ...]
    end_to_end: EndToEndOutcome
    tables: tuple[DecisionTable, ...] = ()
    first_step: tuple[FirstStep, ...] = ()
