"""The result rows of a decision log: what ``biteask report`` rebuilds a report from.

A decision log (``decisions.jsonl``) holds every decision of a run: the
calibration sweep at every ε, the test dishes at the chosen ε, and, if run,
end to end. From it the rows are rebuilt exactly as the run made them: the
best ε by the same selection (:func:`biteask.protocol.run.select_best`),
checked against the ε the log's test decisions were made at.

A ``biteask.decisions/2`` log of ``biteask reproduce`` starts with a run line
(:class:`~biteask.io.decision_log.RunRecord`, written by :func:`run_record`): the
seed, T, N_batch, the sample sharing, the tie-break, the ε grid, the
calibration intervals, the items and the rules' order. With it the
:class:`~biteask.report.results.Results` are those of the run, and every
file of the report comes out the same bytes. A log without one (a
``biteask.decisions/1`` log, an export of live sessions) lacks those: they
are None in the results, the tie-break is the caller's, and the report says
so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from biteask.calibration import ConfidenceIntervals
from biteask.errors import BiteaskInputError
from biteask.io.decision_log import (
    DECISIONS_SCHEMA,
    DecisionRecord,
    IntervalsRecord,
    RunRecord,
    group_end_to_end,
    read_decision_lines,
)
from biteask.metrics import Confusion
from biteask.protocol.run import TIE_BREAKS, SweepPoint, TieBreak, select_best
from biteask.report.results import MODULE_NAMES, ResultRow, Results, RunInfo, end_to_end_row
from biteask.rules import describe_rule
from biteask.spec import MODULES, Mode, Split

_PAPER_TITLES = tuple(m.title for m in MODULES)


@dataclass
class _Groups:
    """The module-mode decisions of a log, grouped (in order of first appearance)."""

    #: (module, rule, split) → ε → (queried, correct) of every decision.
    decisions: dict[tuple[str, str, str], dict[float | None, list[tuple[bool, bool]]]] = field(
        default_factory=dict
    )
    rules: dict[str, None] = field(default_factory=dict)
    instances: dict[str, set[str]] = field(default_factory=lambda: {s.value: set() for s in Split})
    #: The pipeline's modules' names (the run line's, else the paper's m1, m2).
    modules: tuple[str, ...] = MODULE_NAMES

    def add(self, where: str, record: DecisionRecord) -> None:
        if record.module not in self.modules:
            raise BiteaskInputError(
                where,
                f"field `module`: {record.module!r} is not a module of the pipeline "
                f"({', '.join(self.modules)})",
            )
        if record.split not in self.instances:
            raise BiteaskInputError(
                where,
                f"field `split`: {record.split!r} is not a split "
                f"({', '.join(s.value for s in Split)})",
            )
        self.rules.setdefault(record.rule, None)
        self.instances[record.split].add(record.instance)
        if record.mode == Mode.MODULE.value:
            by_eps = self.decisions.setdefault((record.module, record.rule, record.split), {})
            by_eps.setdefault(record.swept_value, []).append((record.queried, record.correct))


def read_log(path: Path) -> tuple[RunInfo, _Groups, list[DecisionRecord], RunRecord | None]:
    """Every line of the log, checked to come from one run, and grouped; and its run line."""
    header, lines = read_decision_lines(path)
    groups = _Groups(modules=_pipeline(header)[0])
    records: list[DecisionRecord] = []
    first = None if header is None else (header.backend, header.model, header.simulated)
    for number, record in lines:
        where = f"{path}:{number}"
        source = (record.backend, record.model, record.simulated)
        if first is None:
            first = source
        elif source != first:
            said = "the run line has" if header is not None else "the first line has"
            raise BiteaskInputError(
                where,
                f"backend {record.backend!r}, model {record.model!r}: {said} "
                f"backend {first[0]!r}, model {first[1]!r}; a report is of one run",
            )
        groups.add(where, record)
        records.append(record)
    if first is None or not records:
        raise BiteaskInputError(str(path), "the decision log holds no decisions")
    if not groups.instances[Split.TEST.value]:
        raise BiteaskInputError(
            str(path),
            "no decisions on the test dishes (split = test): Tables I and II need them; "
            "a log of a whole `biteask reproduce` run has them",
        )
    run = RunInfo(backend=first[0], model=first[1], simulated=first[2], tie_break="smallest")
    return run, groups, records, header


def _sweep_and_test(
    path: Path, groups: _Groups, module: str, rule: str, tie_break: TieBreak
) -> list[ResultRow]:
    """The calibration rows at every ε (best marked) and the test row of one module and rule."""
    what = f"{module} {rule}"
    calibration = groups.decisions.get((module, rule, Split.CALIBRATION.value))
    test = groups.decisions.get((module, rule, Split.TEST.value))
    if not calibration or not test:
        missing = "calibration" if not calibration else "test"
        raise BiteaskInputError(
            str(path), f"no {missing} decisions of {what} (mode module): the log is incomplete"
        )
    if len(test) != 1:
        found = ", ".join("-" if e is None else f"{e:g}" for e in test)
        raise BiteaskInputError(
            str(path), f"the test decisions of {what} are at several ε ({found}); expected one"
        )
    points = [
        SweepPoint(eps, Confusion.from_decisions(pairs)) for eps, pairs in calibration.items()
    ]
    best = select_best(points, tie_break).epsilon
    (tested,) = test
    if tested != best:
        _explain_mismatch(path, what, points, tested, best, tie_break)
    rows = [
        ResultRow(
            Mode.MODULE, module, rule, Split.CALIBRATION, p.epsilon, p.epsilon == best, p.confusion
        )
        for p in points
    ]
    confusion = Confusion.from_decisions(test[tested])
    rows.append(ResultRow(Mode.MODULE, module, rule, Split.TEST, best, True, confusion))
    return rows


def _explain_mismatch(
    path: Path,
    what: str,
    points: Sequence[SweepPoint],
    tested: float | None,
    best: float | None,
    tie_break: TieBreak,
) -> None:
    """Raise: the test ε is not the one the selection picks (wrong --tie-break, or not one run)."""

    def eps(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    other = next(t for t in TIE_BREAKS if t != tie_break)
    if select_best(points, other).epsilon == tested:  # type: ignore[arg-type]
        raise BiteaskInputError(
            "--tie-break",
            f"the log's test decisions of {what} are at ε {eps(tested)}, which the {other} "
            f"tie-break picks ({tie_break} picks {eps(best)}): pass --tie-break {other}",
        )
    raise BiteaskInputError(
        str(path),
        f"the test decisions of {what} are at ε {eps(tested)}, but its calibration sweep's "
        f"best ε is {eps(best)} with either tie-break: the log is not one protocol run",
    )


def _pipeline(header: RunRecord | None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The modules' names and titles the run line gives (else the paper's m1, m2)."""
    if header is None or header.modules is None:
        return MODULE_NAMES, _PAPER_TITLES
    names = tuple(m.get("name", "") for m in header.modules)
    return names, tuple(m.get("title", name) for m, name in zip(header.modules, names, strict=True))


def _end_to_end_rows(
    path: Path, records: list[DecisionRecord], rules: Sequence[str], modules: Sequence[str]
) -> list[ResultRow]:
    outcomes = group_end_to_end(records, where=str(path))
    rows = []
    for rule in rules:
        have = [s for s in Split if (rule, s.value) in outcomes]
        if not have:
            continue
        if len(have) != len(Split):
            raise BiteaskInputError(
                str(path),
                f"end-to-end decisions of {rule} on the {have[0].value} dishes only: "
                "the log is incomplete",
            )
        rows += [end_to_end_row(rule, s, outcomes[(rule, s.value)], modules) for s in Split]
    return rows


def run_record(rows: Results) -> RunRecord:
    """The run line of ``rows``' decision log: everything a report shows besides the decisions."""
    run = rows.run
    intervals = rows.intervals
    return RunRecord.model_validate(
        {
            "schema": DECISIONS_SCHEMA,
            "kind": "run",
            "backend": run.backend,
            "model": run.model,
            "simulated": run.simulated,
            "seed": run.seed,
            "max_timesteps": run.max_timesteps,
            "n_batch": run.n_batch,
            "samples": run.samples,
            "tie_break": run.tie_break,
            "epsilons": None if run.epsilons is None else list(run.epsilons),
            "rules": list(rows.rules),
            "swept": [r for r in rows.rules if r in rows.swept],
            "items": dict(rows.items),
            "calibration_intervals": None
            if intervals is None
            else {name: IntervalsRecord(**asdict(ci)) for name, ci in intervals.items()},
            "alpha": run.alpha,
            "memory": run.memory,
            "conformal": run.conformal,
            "knobs": _own_knobs(rows),
            "modules": None
            if rows.modules == MODULE_NAMES
            else [
                {"name": name, "title": title}
                for name, title in zip(rows.modules, rows.titles, strict=True)
            ],
        }
    )


def _own_knobs(rows: Results) -> dict[str, dict[str, Any]] | None:
    """Rules swept over their own knob (not ε): its name and grid (None: no such rule)."""
    knobs = {
        rule: {"name": knob, "grid": [row.epsilon for row in rows.sweep(rows.modules[0], rule)]}
        for rule in rows.rules
        if rule in rows.swept and (knob := describe_rule(rule).knob) not in (None, "epsilon")
    }
    return knobs or None


def _tie_break(header: RunRecord | None, given: str | None) -> TieBreak:
    """The run line's tie-break (``given`` must agree), else ``given`` or smallest."""
    if given is not None and given not in TIE_BREAKS:
        raise BiteaskInputError(
            "--tie-break", f"expected one of {', '.join(TIE_BREAKS)}, got {given!r}"
        )
    if header is not None:
        if given is not None and given != header.tie_break:
            raise BiteaskInputError(
                "--tie-break",
                f"the log's run line says the run used the {header.tie_break} tie-break, "
                f"not {given}: leave --tie-break out",
            )
        return header.tie_break
    chosen: TieBreak = given or "smallest"  # type: ignore[assignment]
    return chosen


def _from_header(header: RunRecord, rows: list[ResultRow]) -> Results:
    """The results of the run, its settings from the run line (the report as the run wrote it)."""
    run = RunInfo(
        backend=header.backend,
        model=header.model,
        simulated=header.simulated,
        tie_break=header.tie_break,
        seed=header.seed,
        max_timesteps=header.max_timesteps,
        n_batch=header.n_batch,
        epsilons=None if header.epsilons is None else tuple(header.epsilons),
        samples=header.samples,
        alpha=header.alpha,
        memory=header.memory,
        conformal=header.conformal,
    )
    intervals = header.calibration_intervals
    names, titles = _pipeline(header)
    return Results(
        run=run,
        rules=tuple(header.rules),
        rows=tuple(rows),
        swept=frozenset(header.swept),
        items=dict(header.items),
        intervals=None
        if intervals is None
        else {name: ConfidenceIntervals(**ci.model_dump()) for name, ci in intervals.items()},
        modules=names,
        titles=titles,
    )


def from_decision_log(path: Path, tie_break: str | None = None) -> Results:
    """The rows of the run that wrote the decision log ``path``.

    A log with a run line (``biteask.decisions/2``) gives the run's results
    whole, and says its tie-break itself (``tie_break``, if given, must
    agree). Without one, ``tie_break`` is the run's (default smallest); a
    log whose test decisions were made at another ε than it picks is an
    error that says which tie-break would fit.
    """
    _tie_break(None, tie_break)  # a bad option is refused before the log is read
    run, groups, records, header = read_log(path)
    chosen = _tie_break(header, tie_break)
    rules = tuple(groups.rules)
    if header is not None:
        if set(header.rules) != set(rules):
            raise BiteaskInputError(
                str(path),
                f"the run line names the rules {', '.join(header.rules)}, the decisions "
                f"{', '.join(rules)}: the log is not one protocol run",
            )
        rules = tuple(header.rules)  # the tables' order, as the run had it
    rows = [
        row
        for module in groups.modules
        for rule in rules
        for row in _sweep_and_test(path, groups, module, rule, chosen)
    ]
    rows += _end_to_end_rows(path, records, rules, groups.modules)
    if header is not None:
        slips = any(rec.slipped is not None for rec in records)
        return replace(_from_header(header, rows), slips=slips)
    swept = frozenset(
        r.rule for r in rows if r.split is Split.CALIBRATION and r.epsilon is not None
    )
    grid = {
        r.epsilon: None
        for r in rows
        if r.split is Split.CALIBRATION
        and r.epsilon is not None
        and describe_rule(r.rule).knob in (None, "epsilon")
    }
    run = RunInfo(
        backend=run.backend,
        model=run.model,
        simulated=run.simulated,
        tie_break=chosen,
        epsilons=tuple(e for e in grid if e is not None) or None,
        rebuilt_from=path.name,
    )
    return Results(
        run=run,
        rules=rules,
        rows=tuple(rows),
        swept=swept,
        items={s.value: len(groups.instances[s.value]) for s in Split},
        intervals=None,
        slips=any(rec.slipped is not None for rec in records),
    )
