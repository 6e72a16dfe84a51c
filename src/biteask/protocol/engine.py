"""The simulation engine: many runs and every dish in lockstep, item by item, step by step.

For every dish, item by item, for up to T timesteps: each module of the run
decides in order (its rule reads the module's features at that timestep and
the predicted workload), and

* a query always succeeds (the person answers correctly);
* not asking and being right is a success (for batch rules: the majority top
  token matches the ground truth);
* not asking and being wrong is a failure, and the module is rerun on the same
  item at the next timestep; after T timesteps the item fails;
* with ``slips`` (an execution table, :mod:`biteask.protocol.slips`), a
  timestep where every stage asked or was right may still fail: the robot
  fumbled the right bite, and the item is retried as after a wrong one;
* with ``fork`` (a report table, :mod:`biteask.protocol.fork_reports`), each
  failed timestep leaves a food-on-fork report the item's next attempt sees.

Every decision can be kept in a :class:`DecisionTable` (one row per module,
item and timestep), which is what metrics and reports read.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from biteask.metrics import (
    FirstRows,
    first_steps,
    run_counts,
)
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.protocol.answer_memory import NO_FOOD, AnswerMemory, FoodMemory, meal_verdicts
from biteask.protocol.bite_plan import BitePlan
from biteask.protocol.blocks import Block, tell_steered
from biteask.protocol.decision_table import DecisionTable, RunOutcome, table_of
from biteask.protocol.fork_reports import ForkDraws, ForkLog
from biteask.protocol.gather import Gathered, gather, history, meal_features, true_tokens
from biteask.protocol.samples import ModuleFeatures
from biteask.protocol.slips import SlipLog
from biteask.protocol.tried import KeyArray, TriedAnswers, chain, roots
from biteask.rules import QueryRule, TimestepFeatures, Verdicts, check_verdicts
from biteask.rules.base import tags_of
from biteask.rules.history import HistoryArrays
from biteask.rules.reference import blame_questions, oracle_questions
from biteask.spec import Module, module_named
from biteask.workload import WorkloadModel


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


def simulate_runs(
    layout: IntArray,
    runs: Sequence[Sequence[Stage]],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
    mode: str,
    keep_tables: bool = True,
    memory: bool = False,
    slips: BoolArray | None = None,
    fork: ForkDraws | None = None,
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
    (:mod:`biteask.protocol.answer_memory`); repeat questions are counted either way.
    ``slips[instance, t]`` (optional) says where a right bite slips; ``fork``
    (optional) draws the report after each failed timestep (``fork_report``).
    """
    if not runs:
        return []
    modules = [stage.module for stage in runs[0]]
    for run in runs:
        if [stage.module for stage in run] != modules:
            raise ValueError("every run must have the same modules in the same order")
    lockstep = _Lockstep(layout, runs, workload_model, keep_tables, memory)
    lockstep.slipped = SlipLog(slips, keep_tables)
    lockstep.fork = ForkLog(fork, lockstep.n_runs * lockstep.n_dishes, keep_tables)
    for position in range(layout.shape[1]):
        lockstep.advance_position(position, max_timesteps)
    rows = (lockstep.row_lanes, lockstep.row_queried, lockstep.row_correct)
    slipped = lockstep.slipped.rows if lockstep.slipped.enabled else None
    counted = run_counts(*rows, len(runs), layout.shape[0], slipped)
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
        self.blocks = [Block.group([run[k] for run in runs]) for k in range(self.n_stages)]
        # Where every run of a stage reads the same features, gather them once per step.
        self.shared = [
            len({(id(run[k].features), id(run[k].after_query)) for run in runs}) == 1
            for k in range(self.n_stages)
        ]
        self.edges = [
            np.array([b.start for b in bl] + [self.n_runs], dtype=np.int64) * self.n_dishes
            for bl in self.blocks
        ]
        #: Per stage and lane, whether the lane's rule acts on the batch's majority.
        self.batch_lanes = [
            np.repeat(
                np.array([b.uses_batch for b in bl], dtype=bool),
                [(b.stop - b.start) * self.n_dishes for b in bl],
            )
            for bl in self.blocks
        ]
        self.row_lanes: list[IntArray] = []
        self.slipped = SlipLog(None, keep_tables)
        self.fork = ForkLog(None, 0)
        self.row_queried: list[list[BoolArray]] = [[] for _ in range(self.n_stages)]
        self.row_correct: list[list[BoolArray]] = [[] for _ in range(self.n_stages)]
        self.first = FirstRows(self.n_stages)
        n_instances = int(layout.max()) + 1 if layout.size else 0
        self.memory = AnswerMemory(self.n_stages, self.n_runs, n_instances, memory)
        #: Where a bite rule decides the first module and the one after it (rules with
        #: ``plans_bite``), it does so here.
        self.plan = BitePlan(runs, self.memory, self.n_runs * self.n_dishes)
        #: Whether any rule is steered online (told each timestep's outcomes).
        self.steered = any(tags_of(stage.rule).steered for run in runs for stage in run)
        # The first stage names the food if it sees only the image (m1; not m2 alone).
        self.food = FoodMemory(self.n_stages, runs[0][0].spec.upstream is None)
        #: What each stage acted on at the current item's failed attempts (sized at the first item).
        self.tried: TriedAnswers | None = None
        #: Per stage and lane: its answer, acted on at the item's last timestep, was wrong.
        self.at_fault = np.zeros((self.n_stages, self.n_runs * self.n_dishes), dtype=bool)
        self.columns: list[list[dict[str, list[np.ndarray]]]] = [
            [{} for _ in bl] for bl in self.blocks
        ]
        self.quantities: list[list[dict[str, list[FloatArray]]]] = [
            [{} for _ in bl] for bl in self.blocks
        ]

    def advance_position(self, p: int, max_timesteps: int) -> None:
        """Item position ``p`` of every dish, timestep by timestep, until done or T."""
        lanes = np.flatnonzero(np.tile(self.layout[:, p] >= 0, self.n_runs))
        if self.tried is None:
            self.tried = TriedAnswers(self.n_stages, self.n_runs * self.n_dishes, max_timesteps)
        tried = self.tried
        self.at_fault[:, lanes] = False
        self.fork.start(lanes)
        for t in range(max_timesteps):
            if lanes.size == 0:
                break
            step = _Step(p, t, lanes, self.layout[lanes % self.n_dishes, p], lanes // self.n_dishes)
            done = np.ones(lanes.size, dtype=bool)
            asked_before = np.zeros(lanes.size, dtype=bool)
            # Whether the upstream module's label is the person's (asked now, or a
            # remembered answer): the next stage is then told the truth.
            informed = asked_before
            # The food each item is believed to be: stage 0's answer, or the person's label.
            food = np.full(lanes.size, NO_FOOD, dtype=np.int64)
            # The answers acted on upstream, chained (tried.py): what a repeat is told.
            prefix = roots(lanes.size)
            self.row_lanes.append(lanes)
            for k in range(self.n_stages):
                query_type = self.runs[0][k].spec.query_type
                w = self.tracker.predict(lanes, query_type)
                first: dict[str, FloatArray] | None = {} if t == 0 else None
                upstream = (asked_before, informed, food, prefix)
                queried, correct, answer = self._decide_stage(k, step, w, upstream, first)
                if first is not None:
                    self.first.add(k, lanes, queried, correct, first)
                remembered = self.memory.recall(k, step.run_of, step.inst)
                informed = queried | remembered if self.memory.enabled else queried
                truth = true_tokens(self.runs[0][k].features, step.inst)
                tried.note(k, lanes, t, chain(prefix, answer), ~informed)
                prefix = chain(prefix, np.where(informed, truth, answer))
                if self.food.names(k):
                    food = np.where(informed, truth, food)
                self.food.note_answers(k, lanes, food, queried, truth)
                self.memory.note(k, step.run_of, step.inst, queried)
                self.tracker.observe(lanes, query_type, queried)
                self.row_queried[k].append(queried)
                self.row_correct[k].append(correct)
                self.at_fault[k, lanes] = ~(queried | correct)
                done &= queried | correct
                asked_before = queried
            lanes = self._bite_outcome(step, done, food)
        self.food.next_item()

    def _bite_outcome(self, step: _Step, done: BoolArray, food: IntArray) -> IntArray:
        """The bite's outcome, after every module of ``step`` decided: the lanes to retry."""
        lanes, failed = step.lanes, ~self.slipped.apply(done, step.lanes, step.inst, step.p, step.t)
        self.fork.note(lanes, step.inst, (step.p, step.t), failed, self.at_fault[0, lanes])
        if self.steered:
            tell_steered(self.blocks, self.edges, lanes, failed)
        self.tracker.tick(lanes)
        self.clock[lanes] += 1
        self.food.note_failures(lanes[failed], food[failed])
        retried: IntArray = lanes[failed]
        return retried

    def _decide_stage(
        self,
        k: int,
        step: _Step,
        w: FloatArray,
        upstream: tuple[BoolArray, BoolArray, IntArray, KeyArray],
        first: dict[str, FloatArray] | None = None,
    ) -> tuple[BoolArray, BoolArray, IntArray]:
        """Stage ``k``'s decisions, correctness and answers on every lane of ``step``.

        ``upstream`` is, per lane, whether the previous stage asked, whether
        its label is the person's (asked, or remembered with memory on), the
        food the item is believed to be (stage 0 writes its own answers there),
        and the chain of answers acted on upstream (:mod:`biteask.protocol.tried`).
        ``first`` (first timestep only) receives, per lane, the quantities the
        rules name in ``first_step_metrics`` (NaN for lanes of other rules).
        """
        asked_before, informed, food, prefix = upstream
        n = step.lanes.size
        queried, correct = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        answer = np.empty(n, dtype=np.int64)
        # What this module asked before about each item, read before this step notes its own.
        past = history(
            step.t, self.memory.recall(k, step.run_of, step.inst), asked_before, step.lanes
        )
        common, recalled_all = (
            self._shared_step(k, step, informed, past, food, prefix, answer)
            if self.shared[k]
            else (None, None)
        )
        bounds = np.searchsorted(step.lanes, self.edges[k])
        for b, block in enumerate(self.blocks[k]):
            lo, hi = int(bounds[b]), int(bounds[b + 1])
            if lo == hi:
                continue
            rows = slice(lo, hi)
            got = self._gathered(block, step, rows, common, informed, past)
            if common is not None:
                feats = got.features
                recalled = None if recalled_all is None else recalled_all[rows]
            else:
                mine = got.features.majority_id if block.uses_batch else got.features.top_id
                feats, recalled = meal_features(
                    self.food, k, got, (step.lanes[rows], food[rows]), mine
                )
                answer[rows] = mine
                feats = self._with_repeats(k, step, rows, feats, prefix[rows], answer[rows])
            ok = got.correct(block.uses_batch)
            verdicts = self._verdicts(k, block, step, rows, feats, w, got, informed)
            if self.memory.enabled:
                verdicts, ok = meal_verdicts(feats, verdicts, ok, recalled)
                verdicts, ok = self._recalled(k, step, rows, verdicts, ok)
            queried[rows], correct[rows] = verdicts.queried, ok
            if first is not None:
                for key in tags_of(block.stages[0].rule).first_step_metrics:
                    first.setdefault(key, np.full(n, np.nan))[rows] = verdicts.quantities[key]
            if self.keep_tables:
                self._keep(k, b, step, rows, feats, verdicts, ok, w)
        return queried, correct, answer

    def _shared_step(
        self,
        k: int,
        step: _Step,
        informed: BoolArray,
        past: HistoryArrays,
        food: IntArray,
        prefix: KeyArray,
        answer: IntArray,
    ) -> tuple[Gathered, BoolArray | None]:
        """Stage ``k``'s features for every lane of ``step`` when every run reads the same.

        What the meal taught and the repeats are elementwise lookups per lane,
        made once for the whole step, not per block (each lane acts on its own
        rule's answer, written into ``answer``).
        """
        stage0 = self.runs[0][k]
        common = gather(stage0.features, stage0.after_query, step.inst, step.t, informed, past)
        answer[:] = np.where(
            self.batch_lanes[k][step.lanes], common.features.majority_id, common.features.top_id
        )
        taught, recalled = meal_features(self.food, k, common, (step.lanes, food), answer)
        taught = self._with_repeats(k, step, slice(0, step.lanes.size), taught, prefix, answer)
        return replace(common, features=taught), recalled

    def _gathered(
        self,
        block: Block,
        step: _Step,
        rows: slice,
        common: Gathered | None,
        informed: BoolArray,
        past: HistoryArrays,
    ) -> Gathered:
        """What block's lanes ``rows`` see: a part of ``common``, or their own stage's."""
        if common is not None:
            return (
                common
                if rows.stop - rows.start == step.lanes.size
                else common.part(rows.start, rows.stop)
            )
        stage = block.stages[0]
        return gather(
            stage.features,
            stage.after_query,
            step.inst[rows],
            step.t,
            informed[rows],
            past.part(rows.start, rows.stop),
        )

    def _with_repeats(
        self,
        k: int,
        step: _Step,
        rows: slice,
        feats: TimestepFeatures,
        prefix: KeyArray,
        answer: IntArray,
    ) -> TimestepFeatures:
        """``feats`` with ``repeats_failure`` (stage ``k`` would act on what failed before)
        and ``fork_report`` (the robot's report after the item's last failed attempt)."""
        assert self.tried is not None
        key, part = chain(prefix, answer), step.lanes[rows]
        return feats.with_values(
            repeats_failure=self.tried.repeats(k, part, step.t, key), fork_report=self.fork.at(part)
        )

    def _verdicts(
        self,
        k: int,
        block: Block,
        step: _Step,
        rows: slice,
        feats: TimestepFeatures,
        w: FloatArray,
        got: Gathered,
        informed: BoolArray,
    ) -> Verdicts:
        """The block's verdicts, with what needs the truth (``covered``) added by the engine.

        A bite rule decides the first module and the one after it through
        :class:`~biteask.protocol.bite_plan.BitePlan` (``informed``: per lane of
        ``step``, whether the upstream label is the person's).
        """
        rule = block.stages[0].rule
        tags = tags_of(rule)
        planned = self.plan.verdicts(k, block, step, rows, feats, w, informed)
        if planned is not None:
            verdicts = check_verdicts(rule, planned, rows.stop - rows.start)
        else:
            verdicts = block.decide(feats, w[rows], step.run_of[rows])
        if tags.learns_online:
            # A rule that learns as the meal goes is told the answers of those it asked.
            learner: Any = rule
            learner.learn(feats, verdicts.queried, got.answer_confidence(verdicts.queried))
        if tags.oracle:
            # The oracle's questions are the engine's: where the module is wrong.
            verdicts = replace(
                verdicts, queried=oracle_questions(verdicts.queried, got.correct(block.uses_batch))
            )
        if tags.blame:  # perfect blame: where this module was wrong at the last attempt
            fault = self.at_fault[k, step.lanes[rows]]
            verdicts = replace(verdicts, queried=blame_questions(verdicts.queried, fault))
        covered = got.coverage(verdicts.prediction_set)
        if covered is None:
            return verdicts
        return Verdicts(
            verdicts.queried, {**verdicts.quantities, "covered": covered}, verdicts.prediction_set
        )

    def _recalled(
        self, k: int, step: _Step, rows: slice, verdicts: Verdicts, ok: BoolArray
    ) -> tuple[Verdicts, BoolArray]:
        """With memory: a question answered before is not asked, and the module is right."""
        known = self.memory.recall(k, step.run_of[rows], step.inst[rows])
        quantities = {**verdicts.quantities, "remembered": known.astype(np.float64)}
        return Verdicts(verdicts.queried & ~known, quantities), ok | known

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
                    table = table_of(
                        stage.spec.name,
                        stage.rule,
                        columns,
                        quantities,
                        r,
                        self.n_dishes,
                        split,
                        mode,
                    )
                    lane = r * self.n_dishes + table.dish
                    table.slipped = self.slipped.marks(lane, table.position, table.timestep)
                    table.fork_report = self.fork.marks(lane, table.position, table.timestep)
                    tables[r].append(table)
        return tables


@dataclass(frozen=True)
class _Step:
    """One timestep ``t`` at item position ``p``: its lanes, their instances and runs."""

    p: int
    t: int
    lanes: IntArray
    inst: IntArray
    run_of: IntArray
