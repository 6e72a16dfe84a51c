"""One list of result rows: what every renderer of a report draws from.

A report (console tables, ``tables.md``, ``tables.csv``, ``tables.tex``,
``results.json``, the plots) shows the results of one protocol run. They are
built once, as :class:`Results`, either from a
:class:`~biteask.protocol.run.ProtocolResult` (:func:`from_protocol`) or from a
decision log (:func:`biteask.results_log.from_decision_log`), and every
renderer reads the same rows; no renderer walks the protocol's dicts.

Each :class:`ResultRow` is one rule's decisions on one split:

* mode ``module``, split ``calibration``: one row per ε of the sweep, the
  chosen ε marked ``best``;
* mode ``module``, split ``test``: one row, at the chosen ε (``best``);
* mode ``end_to_end``: one row per rule and split, both modules at their own
  best ε (``epsilon`` is None, ``module`` is :data:`END_TO_END_MODULE`).

What a decision log without a run line does not hold (the seed, T, N_batch,
the sample sharing, the calibration intervals) is None in :class:`RunInfo`
and :class:`Results`, and every renderer says so instead of showing a number;
a ``biteask.decisions/2`` log's run line holds them all.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from biteask.calibration import ConfidenceIntervals
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.protocol.run import ProtocolResult
from biteask.rules import RuleInfo, describe_rule
from biteask.spec import MODULES, Mode, Module, Split

#: The paper's modules' names, upstream first.
MODULE_NAMES: tuple[str, ...] = tuple(m.name for m in MODULES)


def end_to_end_module(modules: Sequence[str] = MODULE_NAMES) -> str:
    """The ``module`` of an end-to-end row: every module of the pipeline (``m1+m2``)."""
    return "+".join(modules)


#: The ``module`` of an end-to-end row of the paper's pipeline.
END_TO_END_MODULE = end_to_end_module()


@dataclass(frozen=True)
class ResultRow:
    """One rule's decisions on one split of one module (or end to end) at one ε."""

    mode: Mode
    module: str
    rule: str
    split: Split
    epsilon: float | None
    #: The chosen ε of the sweep (calibration), or the run at it (test, end to end).
    best: bool
    confusion: Confusion
    #: End to end only: the timestep-level outcome of the pipeline.
    outcome: EndToEndOutcome | None = None


@dataclass(frozen=True)
class RunInfo:
    """How the results were made; None where the source does not say."""

    backend: str
    model: str
    simulated: bool
    tie_break: str
    seed: int | None = None
    max_timesteps: int | None = None
    n_batch: int | None = None
    #: The ε grid of the sweep (None when no rule takes an ε and the source is a log).
    epsilons: tuple[float, ...] | None = None
    samples: str | None = None
    #: The file name of the decision log the results were rebuilt from (None: a run).
    rebuilt_from: str | None = None
    #: Beyond the paper: α of the conformal rules (None: none ran, or a log),
    #: whether answers were remembered (None: not said), and the first-timestep
    #: terms of the rules with prediction sets, as results.json's ``conformal``.
    alpha: str | None = None
    memory: bool | None = None
    conformal: dict[str, Any] | None = field(default=None, hash=False)


#: What the end-to-end sentence of a report adds when an execution table was in force.
SLIPS_CLAUSE = " and the robot did not fumble the bite (the profile's execution table)"


@dataclass(frozen=True)
class Results:
    """The rows of one protocol run, with what the report says about the run."""

    run: RunInfo
    #: Rule names in the order of the tables.
    rules: tuple[str, ...]
    rows: tuple[ResultRow, ...]
    #: Rules whose sweep runs over the ε grid or their own knob's grid.
    swept: frozenset[str]
    #: Instances per split, in split order (empty when the run kept no samples).
    items: dict[str, int]
    #: module name → μ*, σ*, μ+, σ+ (None: the source does not hold them).
    intervals: dict[str, ConfidenceIntervals] | None
    #: The pipeline's modules' names, upstream first, and their titles.
    modules: tuple[str, ...] = MODULE_NAMES
    titles: tuple[str, ...] = tuple(m.title for m in MODULES)
    #: Whether an execution table was in force: a right bite end to end could slip.
    slips: bool = False
    #: End-to-end rows of one rule per module (``--rule MODULE=NAME``), after the rules'.
    pipelines: tuple[str, ...] = ()
    _index: dict[tuple[str, str, str, str], ResultRow] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        index = {
            (row.mode.value, row.module, row.rule, row.split.value): row
            for row in self.rows
            if row.best
        }
        object.__setattr__(self, "_index", index)

    def rule_info(self, rule: str) -> RuleInfo:
        """How the reports show ``rule`` (:func:`biteask.rules.describe_rule`); a pipeline
        row (``m1=A+m2=B``) by its name."""
        if rule in self.pipelines:
            return RuleInfo(rule, rule, "black", ".", False)
        return describe_rule(rule)

    def takes_epsilon(self, rule: str) -> bool:
        """Whether ``rule`` was swept (over the ε grid, or its own knob's)."""
        return rule in self.swept

    def best(self, module: str | Module, rule: str, split: Split | str) -> ResultRow:
        """The row of ``module`` and ``rule`` on ``split`` at the chosen ε."""
        name = self.module_name(module)
        return self._index[(Mode.MODULE.value, name, rule, Split(split).value)]

    def best_epsilon(self, module: str | Module, rule: str) -> float | None:
        """The ε chosen on the calibration dishes (None for a rule without ε)."""
        return self.best(module, rule, Split.CALIBRATION).epsilon

    def sweep(self, module: str | Module, rule: str) -> list[ResultRow]:
        """The calibration rows of ``module`` and ``rule``, one per ε, in sweep order."""
        name = self.module_name(module)
        return [
            row
            for row in self.rows
            if row.mode is Mode.MODULE
            and row.split is Split.CALIBRATION
            and row.module == name
            and row.rule == rule
        ]

    def module_name(self, module: str | Module) -> str:
        """The name of ``module``, one of this pipeline's (else a ValueError naming them)."""
        name = module if isinstance(module, str) else module.name
        if name not in self.modules:
            raise ValueError(f"unknown module {name!r}; expected one of {', '.join(self.modules)}")
        return name

    def title(self, module: str | Module) -> str:
        """The title of ``module`` ("food item detector m1")."""
        return self.titles[self.modules.index(self.module_name(module))]

    @property
    def end_to_end_module(self) -> str:
        """The ``module`` of this pipeline's end-to-end rows (``m1+m2``)."""
        return end_to_end_module(self.modules)

    def end_to_end(self, rule: str, split: Split | str) -> ResultRow | None:
        """The end-to-end row of ``rule`` on ``split`` (None when not run)."""
        key = (Mode.END_TO_END.value, self.end_to_end_module, rule, Split(split).value)
        return self._index.get(key)

    @property
    def end_to_end_rules(self) -> tuple[str, ...]:
        """Rules with end-to-end rows on the test dishes, in table order (then the pipeline's)."""
        named = (*self.rules, *self.pipelines)
        return tuple(r for r in named if self.end_to_end(r, Split.TEST) is not None)

    def module_rows(self) -> Iterator[ResultRow]:
        """Module, rule and split at the chosen ε, in module, rule, split order."""
        for module in self.modules:
            for rule in self.rules:
                for split in Split:
                    yield self.best(module, rule, split)


def from_protocol(result: ProtocolResult) -> Results:
    """The rows of a protocol run (every number as the protocol computed it)."""
    rules = tuple(result.config.rules)
    rows: list[ResultRow] = []
    modules = result.config.modules
    names = tuple(m.name for m in modules)
    for module in modules:
        for rule in rules:
            best = result.best(module, rule)
            rows += [
                ResultRow(
                    Mode.MODULE,
                    module.name,
                    rule,
                    Split.CALIBRATION,
                    p.epsilon,
                    p.epsilon == best,
                    p.confusion,
                )
                for p in result.sweep_of(module, rule)
            ]
            test = result.confusion(module, rule, Split.TEST)
            rows.append(ResultRow(Mode.MODULE, module.name, rule, Split.TEST, best, True, test))
    pipelines = result.config.pipeline_names
    for rule in (*rules, *pipelines):
        for split in Split:
            if (rule, split) in result.end_to_end:
                outcome = result.end_to_end_of(rule, split)
                rows.append(end_to_end_row(rule, split, outcome, names))
    config = result.config
    run = RunInfo(
        backend=result.backend_name,
        model=result.backend_model,
        simulated=result.simulated,
        tie_break=config.tie_break,
        seed=config.seed,
        max_timesteps=config.settings.max_timesteps,
        n_batch=config.settings.n_batch,
        epsilons=tuple(config.epsilons),
        samples=config.samples,
        alpha=config.alpha.describe() if config.needs_candidates else None,
        memory=True if config.memory else None,
        conformal=conformal_terms(result) if config.needs_candidates else None,
    )
    return Results(
        run=run,
        rules=rules,
        rows=tuple(rows),
        swept=frozenset(r for r in rules if describe_rule(r).swept),
        items={Split(split).value: len(s.instances) for split, s in result.samples.items()},
        intervals={m.name: result.calibration.intervals(m) for m in modules},
        modules=names,
        titles=tuple(m.title for m in modules),
        slips=any(t.slipped is not None for t in result.tables),
        pipelines=pipelines,
    )


def end_to_end_row(
    rule: str, split: Split, outcome: EndToEndOutcome, modules: Sequence[str] = MODULE_NAMES
) -> ResultRow:
    """The end-to-end row of ``rule`` on ``split`` (of the pipeline ``modules``)."""
    return ResultRow(
        Mode.END_TO_END,
        end_to_end_module(modules),
        rule,
        split,
        None,
        True,
        outcome.confusion,
        outcome,
    )


def as_results(source: ProtocolResult | Results) -> Results:
    """``source`` as rows (a :class:`Results` passes through)."""
    return source if isinstance(source, Results) else from_protocol(source)


def outcome_of(row: ResultRow | None) -> EndToEndOutcome:
    """The end-to-end outcome of ``row`` (which must be an end-to-end row)."""
    if row is None or row.outcome is None:
        raise ValueError("not an end-to-end row")
    return row.outcome


def rows_of(rows: Sequence[ResultRow], mode: Mode) -> list[ResultRow]:
    """The rows of one mode, in order."""
    return [row for row in rows if row.mode is mode]


def conformal_terms(result: ProtocolResult) -> dict[str, Any]:
    """``{module or "end_to_end": {rule: {split: {coverage, autonomous_error, …}}}}``.

    First-timestep decisions of the rules that report prediction sets (see
    :class:`~biteask.metrics.FirstStep`), rounded to 4 decimals.
    """
    out: dict[str, Any] = {}
    # Scopes sort by their word, so the keys come out in the order they always had.
    for (scope, rule, split), first in sorted(result.first_step.items()):
        if first.coverage is None:
            continue
        terms = {
            "decisions": first.decisions,
            "coverage": round(first.coverage, 4),
            "autonomous_error": round(first.autonomous_error, 4),
            "help_rate": round(first.help_rate, 4),
        }
        if first.mean_set_size is not None:
            terms["set_size"] = round(first.mean_set_size, 4)
        out.setdefault(scope.name, {}).setdefault(rule, {})[split] = terms
    return out
