"""The simulation engine: many runs and every dish in lockstep, item by item, step by step.

For every dish, item by item, for up to T timesteps: each module of the run
decides in order (its rule reads the module's features at that timestep and
the predicted workload), and

* a query always succeeds (the person answers correctly);
* not asking and being right is a success (for batch rules: the majority top
  token matches the ground truth);
* not asking and being wrong is a failure, and the module is rerun on the same
  item at the next timestep; after T timesteps the item fails.

Every decision can be kept in a :class:`DecisionTable` (one row per module,
item and timestep), which is what metrics and reports read.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from biteask.metrics import (
    Confusion,
    EndToEndOutcome,
    FirstRows,
    FirstStep,
    first_steps,
    run_counts,
)
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.rules import QueryRule, TimestepFeatures, Verdicts
from biteask.rules.memory import AnswerMemory
from biteask.samples import ModuleFeatures
from biteask.spec import Module, module_named
from biteask.workload import WorkloadModel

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

    def __len__(self) -> int:
        return len(self.queried)

    def confusion(self) -> Confusion:
        """TP, TN, FP, FN over the table's decisions."""
        return Confusion.from_arrays(self.queried, self.correct)


@dataclass(frozen=True)
class Stage:
    """One module's step within a timestep: its rule and what it sees.

    ``after_query`` are the features (and correctness) the module has where
    the previous stage of the same timestep asked the person — for m2, its
    answers about the true label.
    """

    module: Module | str
    rule: QueryRule
    features: ModuleFeatures
    after_query: ModuleFeatures | None = None

    def __post_init__(self) -> None:
        # A module's name ("m1") stands for its spec; an unknown name fails here,
        # not as a silent "m2" later.
        object.__setattr__(self, "module", module_named(self.module))

    @property
    def spec(self) -> Module:
        """The module this stage runs."""
        return module_named(self.module)


@dataclass(frozen=True)
class RunOutcome:
    """What one run of :func:`simulate_runs` gave.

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


# A rule class whose decide_many reads ε only as ``self.epsilon`` in elementwise
# comparisons (w < ε, G > w·ε) says so with ``epsilon_elementwise = True``: runs
# of it that differ only in ε decide in one call with a per-lane ε array.
# tests/test_study_engine.py holds such merged runs equal, bit for bit, to
# separate runs.
def _merge_key(stage: Stage) -> tuple[object, ...] | None:
    """Stages with the same key may share one decide call (None: never merged)."""
    rule = stage.rule
    if not getattr(type(rule), "epsilon_elementwise", False) or rule.epsilon is None:
        return None
    intervals = getattr(rule, "intervals_", None)
    return (type(rule), intervals, id(stage.features), id(stage.after_query))


@dataclass
class _Block:
    """Consecutive runs that decide together in one stage: runs ``start`` … ``stop − 1``."""

    start: int
    stop: int
    stages: list[Stage]
    #: A copy of the first rule that is given the ε of each lane (merged blocks only).
    lane_rule: QueryRule | None = None
    epsilons: FloatArray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def group(cls, stages: Sequence[Stage]) -> list[_Block]:
        """Split one stage of every run into blocks of mergeable consecutive runs."""
        blocks: list[_Block] = []
        for r, stage in enumerate(stages):
            key = _merge_key(stage)
            last = blocks[-1] if blocks else None
            if last is not None and key is not None and _merge_key(last.stages[0]) == key:
                last.stop = r + 1
                last.stages.append(stage)
            else:
                blocks.append(cls(r, r + 1, [stage]))
        for block in blocks:
            if len(block.stages) > 1:
                block.lane_rule = copy.copy(block.stages[0].rule)
                block.epsilons = np.array([s.rule.epsilon for s in block.stages], dtype=np.float64)
        return blocks

    @property
    def uses_batch(self) -> bool:
        return self.stages[0].rule.uses_batch

    def decide(self, features: TimestepFeatures, workload: FloatArray, runs: IntArray) -> Verdicts:
        """Verdicts of this block's lanes (``runs``: the run index of each lane)."""
        if self.lane_rule is None:
            return self.stages[0].rule.decide_many(features, workload)
        # The copy's ε becomes an array with each lane's own ε; the rule's
        # arithmetic is elementwise, so every lane decides as its run's rule would.
        self.lane_rule.__dict__["epsilon"] = self.epsilons[runs - self.start]
        return self.lane_rule.decide_many(features, workload)


def simulate_runs(
    layout: IntArray,
    runs: Sequence[Sequence[Stage]],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
    mode: str,
    keep_tables: bool = True,
    memory: bool = False,
) -> list[RunOutcome]:
    """The simulation engine: many runs and every dish in lockstep, item by item, step by step.

    A run is a sequence of stages (one per module, in the order they decide);
    every run has the same modules in the same order. At each timestep the
    stages decide in order; the item succeeds when every stage asked or was
    right, else it is retried, up to ``max_timesteps``. All questions of one
    dish in one run share one workload session.

    Runs are independent: lane ``r · n_dishes + d`` is dish d of run r, and
    a run's outcome is exactly what it would be alone. Doing them together
    saves the per-step overhead (a sweep of ten ε is one pass, not ten), and
    consecutive runs of one rule that differ only in ε decide in one call.

    With ``keep_tables=False`` only the counts are kept (no decision tables),
    which is what a study of many seeds or a very large split needs. With
    ``memory`` a question answered before in the meal is not asked again
    (:mod:`biteask.rules.memory`); repeat questions are counted either way.
    """
    if not runs:
        return []
    modules = [stage.module for stage in runs[0]]
    for run in runs:
        if [stage.module for stage in run] != modules:
            raise ValueError("every run must have the same modules in the same order")
    lockstep = _Lockstep(layout, runs, workload_model, keep_tables, memory)
    for position in range(layout.shape[1]):
        lockstep.advance_position(position, max_timesteps)
    counted = run_counts(
        lockstep.row_lanes, lockstep.row_queried, lockstep.row_correct, len(runs), layout.shape[0]
    )
    firsts = lockstep.memory.with_repeats(first_steps(lockstep.first, len(runs), layout.shape[0]))
    tables = lockstep.tables(split, mode) if keep_tables else [[] for _ in runs]
    return [
        RunOutcome(confusions, together, tuple(t), f)
        for (confusions, together), t, f in zip(counted, tables, firsts, strict=True)
    ]


class _Lockstep:
    """The state of :func:`simulate_runs`: lanes, workload sessions, and what was decided."""

    def __init__(
        self,
        layout: IntArray,
        runs: Sequence[Sequence[Stage]],
        workload_model: WorkloadModel,
        keep_tables: bool,
        memory: bool = False,
    ) -> None:
        self.layout, self.runs, self.keep_tables = layout, runs, keep_tables
        self.n_runs, self.n_dishes = len(runs), layout.shape[0]
        self.n_stages = len(runs[0])
        self.tracker = workload_model.tracker(self.n_runs * self.n_dishes)
        self.clock = np.zeros(self.n_runs * self.n_dishes, dtype=np.int64)
        self.blocks = [_Block.group([run[k] for run in runs]) for k in range(self.n_stages)]
        # Where every run of a stage reads the same features, gather them once per step.
        self.shared = [
            len({(id(run[k].features), id(run[k].after_query)) for run in runs}) == 1
            for k in range(self.n_stages)
        ]
        self.edges = [
            np.array([b.start for b in bl] + [self.n_runs], dtype=np.int64) * self.n_dishes
            for bl in self.blocks
        ]
        self.row_lanes: list[IntArray] = []
        self.row_queried: list[list[BoolArray]] = [[] for _ in range(self.n_stages)]
        self.row_correct: list[list[BoolArray]] = [[] for _ in range(self.n_stages)]
        self.first = FirstRows(self.n_stages)
        #: m2's question as planned at m1's turn, per lane (rules with ``plans_bite``).
        self.planned = np.zeros(self.n_runs * self.n_dishes, dtype=bool)
        n_instances = int(layout.max()) + 1 if layout.size else 0
        self.memory = AnswerMemory(self.n_stages, self.n_runs, n_instances, memory)
        self.columns: list[list[dict[str, list[np.ndarray]]]] = [
            [{} for _ in bl] for bl in self.blocks
        ]
        self.quantities: list[list[dict[str, list[FloatArray]]]] = [
            [{} for _ in bl] for bl in self.blocks
        ]

    def advance_position(self, p: int, max_timesteps: int) -> None:
        """Item position ``p`` of every dish, timestep by timestep, until done or T."""
        lanes = np.flatnonzero(np.tile(self.layout[:, p] >= 0, self.n_runs))
        for t in range(max_timesteps):
            if lanes.size == 0:
                break
            step = _Step(p, t, lanes, self.layout[lanes % self.n_dishes, p], lanes // self.n_dishes)
            done = np.ones(lanes.size, dtype=bool)
            asked_before = np.zeros(lanes.size, dtype=bool)
            self.row_lanes.append(lanes)
            for k in range(self.n_stages):
                query_type = self.runs[0][k].spec.query_type
                w = self.tracker.predict(lanes, query_type)
                first: dict[str, FloatArray] | None = {} if t == 0 else None
                queried, correct = self._decide_stage(k, step, w, asked_before, first)
                if first is not None:
                    self.first.add(k, lanes, queried, correct, first)
                self.memory.note(k, step.run_of, step.inst, queried)
                self.tracker.observe(lanes, query_type, queried)
                self.row_queried[k].append(queried)
                self.row_correct[k].append(correct)
                done &= queried | correct
                asked_before = queried
            self.tracker.tick(lanes)
            self.clock[lanes] += 1
            lanes = lanes[~done]

    def _decide_stage(
        self,
        k: int,
        step: _Step,
        w: FloatArray,
        asked_before: BoolArray,
        first: dict[str, FloatArray] | None = None,
    ) -> tuple[BoolArray, BoolArray]:
        """Stage ``k``'s decisions and correctness on every lane of ``step``.

        ``first`` (first timestep only) receives, per lane, the quantities the
        rules name in ``first_step_metrics`` (NaN for lanes of other rules).
        """
        n = step.lanes.size
        queried, correct = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        common = (
            _gather(self.runs[0][k], step.inst, step.t, asked_before) if self.shared[k] else None
        )
        bounds = np.searchsorted(step.lanes, self.edges[k])
        for b, block in enumerate(self.blocks[k]):
            lo, hi = int(bounds[b]), int(bounds[b + 1])
            if lo == hi:
                continue
            if common is None:
                gathered = _gather(block.stages[0], step.inst[lo:hi], step.t, asked_before[lo:hi])
            elif hi - lo == n:
                gathered = common
            else:
                gathered = (_slice(common[0], lo, hi), common[1][lo:hi], common[2][lo:hi])
            feats, ok = gathered[0], gathered[2] if block.uses_batch else gathered[1]
            rule = block.stages[0].rule
            # A rule that learns from answers as the meal goes (learns_online) sees its lanes.
            learns = getattr(rule, "learns_online", False)
            if learns:
                rule.lanes_ = step.lanes[lo:hi]  # type: ignore[attr-defined]
            if self.n_stages == 2 and getattr(rule, "plans_bite", False):
                verdicts = self._planned(k, block, step, slice(lo, hi), feats, w)
            else:
                verdicts = block.decide(feats, w[lo:hi], step.run_of[lo:hi])
            if learns:
                rule.learn(feats, verdicts.queried)  # type: ignore[attr-defined]
            if self.memory.enabled:
                verdicts, ok = self._recalled(k, step, slice(lo, hi), verdicts, ok)
            queried[lo:hi], correct[lo:hi] = verdicts.queried, ok
            if first is not None:
                for key in getattr(block.stages[0].rule, "first_step_metrics", ()):
                    first.setdefault(key, np.full(n, np.nan))[lo:hi] = verdicts.quantities[key]
            if self.keep_tables:
                self._keep(k, b, step, slice(lo, hi), feats, verdicts, ok, w)
        return queried, correct

    def _recalled(
        self, k: int, step: _Step, rows: slice, verdicts: Verdicts, ok: BoolArray
    ) -> tuple[Verdicts, BoolArray]:
        """With memory: a question answered before is not asked, and the module is right."""
        known = self.memory.recall(k, step.run_of[rows], step.inst[rows])
        quantities = {**verdicts.quantities, "remembered": known.astype(np.float64)}
        return Verdicts(verdicts.queried & ~known, quantities), ok | known

    def _planned(
        self,
        k: int,
        block: _Block,
        step: _Step,
        rows: slice,
        feats: TimestepFeatures,
        w: FloatArray,
    ) -> Verdicts:
        """A bite-planning rule: both questions chosen at m1's turn; m2 follows the plan."""
        lanes = step.lanes[rows]
        if k == 1:
            told = block.decide(feats, w[rows], step.run_of[rows])
            return Verdicts(self.planned[lanes], told.quantities)
        peer = self.runs[block.start][1]
        at = (step.inst[rows], np.full(lanes.size, step.t))
        after = peer.after_query if peer.after_query is not None else peer.features
        plan = getattr(block.stages[0].rule, "plan")  # noqa: B009 (not in QueryRule)
        ask1, ask2, quantities = plan(
            feats, peer.features.features.take(at), after.features.take(at), w[rows]
        )
        self.planned[lanes] = ask2
        return Verdicts(ask1, quantities)

    def _keep(
        self,
        k: int,
        b: int,
        step: _Step,
        rows: slice,
        feats: TimestepFeatures,
        verdicts: Verdicts,
        ok: BoolArray,
        w: FloatArray,
    ) -> None:
        """Record block ``b`` of stage ``k``'s decisions for its decision tables."""
        answer = feats.majority_id if self.blocks[k][b].uses_batch else feats.top_id
        part = step.lanes[rows]
        for key, value in (
            ("lane", part),
            ("position", np.full_like(part, step.p)),
            ("instance", step.inst[rows]),
            ("timestep", np.full_like(part, step.t + 1)),
            ("clock", self.clock[part]),
            ("queried", verdicts.queried),
            ("correct", ok),
            ("workload", w[rows]),
            ("answer", answer),
        ):
            self.columns[k][b].setdefault(key, []).append(value)
        for key, value in verdicts.quantities.items():
            self.quantities[k][b].setdefault(key, []).append(value)

    def tables(self, split: str, mode: str) -> list[list[DecisionTable]]:
        """Every run's decision tables, one per stage."""
        tables: list[list[DecisionTable]] = [[] for _ in self.runs]
        for k in range(self.n_stages):
            for b, block in enumerate(self.blocks[k]):
                for r, stage in zip(range(block.start, block.stop), block.stages, strict=True):
                    columns, quantities = self.columns[k][b], self.quantities[k][b]
                    tables[r].append(
                        _table(stage, columns, quantities, r, self.n_dishes, split, mode)
                    )
        return tables


@dataclass(frozen=True)
class _Step:
    """One timestep ``t`` at item position ``p``: its lanes, their instances and runs."""

    p: int
    t: int
    lanes: IntArray
    inst: IntArray
    run_of: IntArray


def _gather(
    stage: Stage, inst: IntArray, t: int, asked_before: BoolArray
) -> tuple[TimestepFeatures, BoolArray, BoolArray]:
    """Features, trial-0 correctness and majority correctness of ``stage`` at timestep t.

    Where the previous stage asked, the stage sees its ``after_query`` features.
    """
    at = (inst, np.full_like(inst, t))
    source = stage.features
    feats = source.features.take(at)
    single, majority = source.correct_single[at], source.correct_majority[at]
    told = stage.after_query
    if told is not None:
        feats = told.features.take(at).select(asked_before, feats)
        single = np.where(asked_before, told.correct_single[at], single)
        majority = np.where(asked_before, told.correct_majority[at], majority)
    return feats, single, majority


def _slice(features: TimestepFeatures, lo: int, hi: int) -> TimestepFeatures:
    """Lanes ``lo`` … ``hi − 1`` of ``features`` (views, no copies)."""
    return features.map(lambda array: array[lo:hi])


def _table(
    stage: Stage,
    parts: dict[str, list[np.ndarray]],
    quantity_parts: dict[str, list[FloatArray]],
    run: int,
    n_dishes: int,
    split: str,
    mode: str,
) -> DecisionTable:
    """The decision table of run ``run`` from its block's recorded columns."""
    lane = np.concatenate(parts["lane"]) if parts.get("lane") else np.zeros(0, dtype=np.int64)
    mine = np.flatnonzero(lane // n_dishes == run)
    cols = {
        k: np.concatenate(parts[k])[mine] if parts.get(k) else np.zeros(0, dtype=np.int64)
        for k in DECISION_COLUMNS
        if k != "dish"
    }
    cols["dish"] = lane[mine] % n_dishes
    order = np.lexsort((cols["timestep"], cols["position"], cols["dish"]))
    return DecisionTable(
        module=stage.spec.name,
        rule=stage.rule.name,
        epsilon=stage.rule.epsilon,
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
