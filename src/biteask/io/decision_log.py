"""Decision logs: JSON Lines, one decision per line, and reading them back.

Each line records one decision of one rule on one module at one timestep::

    {"schema": "biteask.decisions/2", "module": "m1", "rule": "rule_1a",
     "epsilon": 0.4, "split": "test", "mode": "module", "dish": "fruit_salad",
     "item": 1, "instance": "fruit_salad/step-1#watermelon", "target": "watermelon",
     "timestep": 1, "clock": 0, "queried": true, "correct": false,
     "answer": "cherry tomato", "workload": 0.35,
     "quantities": {"c_star": 62.1, "w": 0.35, "epsilon": 0.4},
     "backend": "simulated", "model": "biteask-simulator/1 (…)", "simulated": true}

``item`` counts from 1 within the dish, ``timestep`` from 1 within the item,
``clock`` from 0 within the dish (the workload session). ``mode`` is
``module`` (each module simulated on its own, as Tables I and II) or
``end_to_end``. Metrics are computed from these lines alone. An end-to-end
line of a run whose simulator profile has an ``[execution]`` table also holds
``"slipped"``: whether the robot fumbled that timestep's right bite (the
item is then retried; :mod:`biteask.protocol.slips`). Without a table the key
is left out, so such logs keep their bytes.

A log of ``biteask.decisions/2`` written by ``biteask reproduce`` starts with
one *run line* (``"kind": "run"``, :class:`RunRecord`): how the run was made
and what its report shows besides the decisions (the seed, T, N_batch, the
sample sharing, the tie-break, the ε grid, the calibration intervals, the
items per split, the rules in table order, and beyond the paper α, memory and
the conformal terms). From it and the decisions, ``biteask report`` rebuilds
the report byte for byte. A log without a run line (a ``biteask.decisions/1``
log, or one exported from live sessions, which are no protocol run) still
reads: its report says what it lacks.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from biteask.errors import BiteaskInputError
from biteask.io.jsonl import iter_jsonl, validate
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.protocol.simulation import DecisionTable, SplitSamples
from biteask.spec import Mode, module_named

DECISIONS_SCHEMA = "biteask.decisions/2"
#: The schemas a decision line may have (a /1 line is a /2 line of the old name).
DecisionSchema = Literal["biteask.decisions/1", "biteask.decisions/2"]


class DecisionRecord(BaseModel):
    """One line of a decision log."""

    # allow_inf_nan=False: json.loads reads the non-standard NaN and Infinity;
    # a NaN ε or workload would make groups unsortable and metrics meaningless.
    model_config = ConfigDict(
        extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False
    )
    schema_name: DecisionSchema = Field(alias="schema")
    module: str = Field(min_length=1)
    rule: str = Field(min_length=1)
    epsilon: float | None
    split: str = Field(min_length=1)
    mode: Literal["module", "end_to_end"]
    dish: str
    item: int = Field(ge=1)
    instance: str
    target: str
    timestep: int = Field(ge=1)
    clock: int = Field(ge=0)
    queried: bool
    correct: bool
    answer: str | None
    workload: float = Field(ge=0.0, le=1.0)
    quantities: dict[str, float]
    backend: str
    model: str
    simulated: bool
    #: A rule with its own knob (not ε): its name and value (``epsilon`` is then null).
    knob: str | None = None
    knob_value: float | None = None
    #: End to end under an execution table: whether the right bite slipped (else absent).
    slipped: bool | None = None

    @property
    def swept_value(self) -> float | None:
        """The value of the rule's swept knob: ε, or its own knob's."""
        return self.epsilon if self.knob is None else self.knob_value


class IntervalsRecord(BaseModel):
    """One module's calibration intervals, unrounded (the report rounds them itself)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    top_mean: float
    top_std: float
    second_mean: float
    second_std: float
    n_entries: int = Field(ge=0)


class RunRecord(BaseModel):
    """The first line of a ``biteask.decisions/2`` log: the run, besides its decisions."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False
    )
    schema_name: Literal["biteask.decisions/2"] = Field(alias="schema")
    kind: Literal["run"]
    backend: str
    model: str
    simulated: bool
    seed: int | None
    max_timesteps: int | None = Field(ge=1)
    n_batch: int | None = Field(ge=1)
    samples: str | None
    tie_break: Literal["smallest", "largest"]
    #: The ε grid of the sweep.
    epsilons: list[float] | None
    #: Rules in the order of the tables, and those swept over the ε grid.
    rules: list[str] = Field(min_length=1)
    swept: list[str]
    #: Instances per split, in the order results.json lists them.
    items: dict[str, int]
    calibration_intervals: dict[str, IntervalsRecord] | None
    alpha: str | None = None
    memory: bool | None = None
    conformal: dict[str, Any] | None = None
    #: Rules with their own knob (not ε): rule → {"name": knob, "grid": values swept}.
    #: Left out of the line when no rule has one (so ε-only logs keep their bytes).
    knobs: dict[str, dict[str, Any]] | None = None
    #: The pipeline's modules, upstream first, as {"name", "title"}; left out of
    #: the line for the paper's m1, m2 (so their logs keep their bytes).
    modules: list[dict[str, str]] | None = None


def run_line(run: RunRecord) -> str:
    """The run line of a log (fields in the model's order; ``knobs`` only when set)."""
    fields = run.model_dump(by_alias=True)
    for optional in ("knobs", "modules"):
        if fields.get(optional) is None:
            fields.pop(optional, None)
    return json.dumps(fields, ensure_ascii=False) + "\n"


def _number(value: float) -> float | None:
    return None if math.isnan(value) else round(float(value), 6)


def table_lines(
    table: DecisionTable, samples: SplitSamples, backend: str, model: str, simulated: bool
) -> Iterator[str]:
    """The JSON lines of one decision table (keys in a fixed order)."""
    module = module_named(table.module, samples.modules)
    vocab = samples.vocabulary(module)
    for r in range(len(table)):
        instance = samples.instances[int(table.instance[r])]
        answer_id = int(table.answer[r])
        record = {
            "schema": DECISIONS_SCHEMA,
            "module": table.module,
            "rule": table.rule,
            "epsilon": table.epsilon,
            "split": table.split,
            "mode": table.mode,
            "dish": samples.dishes[int(table.dish[r])].name,
            "item": int(table.position[r]) + 1,
            "instance": instance.instance_id,
            "target": module.truth(instance.target),
            "timestep": int(table.timestep[r]),
            "clock": int(table.clock[r]),
            "queried": bool(table.queried[r]),
            "correct": bool(table.correct[r]),
            "answer": vocab.token(answer_id) if answer_id >= 0 else None,
            "workload": _number(table.workload[r]),
            "quantities": {k: _number(v[r]) for k, v in sorted(table.quantities.items())},
            "backend": backend,
            "model": model,
            "simulated": simulated,
        }
        if table.knob is not None:  # a rule's own knob is named; ε rules' lines stay as they were
            record["epsilon"] = None
            record["knob"] = table.knob
            record["knob_value"] = table.epsilon
        if table.slipped is not None:  # only under an execution table: old logs keep their bytes
            record["slipped"] = bool(table.slipped[r])
        yield json.dumps(record, ensure_ascii=False) + "\n"


def write_tables(
    handle: IO[str],
    tables: Iterable[tuple[DecisionTable, SplitSamples]],
    backend: str,
    model: str,
    simulated: bool,
) -> int:
    """Write decision tables as JSON lines; returns the number of lines."""
    count = 0
    for table, samples in tables:
        for line in table_lines(table, samples, backend, model, simulated):
            handle.write(line)
            count += 1
    return count


class _Line(BaseModel):
    """Any JSON object: which record a line is, its ``kind`` says."""

    model_config = ConfigDict(extra="allow")


def read_decision_lines(path: Path) -> tuple[RunRecord | None, list[tuple[int, DecisionRecord]]]:
    """The run line (None: the log has none) and (line number, decision) of every decision.

    Errors name the file, line and column or field; a run line anywhere but
    first is an error.
    """
    run: RunRecord | None = None
    records: list[tuple[int, DecisionRecord]] = []
    for number, line in iter_jsonl(path, _Line, "the decision log"):
        raw = line.model_extra or {}
        where = f"{path}:{number}"
        if raw.get("kind") == "run":
            if run is not None or records:
                raise BiteaskInputError(where, "a run line (kind run) may only be the first line")
            run = validate(RunRecord, raw, where)
        else:
            records.append((number, validate(DecisionRecord, raw, where)))
    return run, records


def read_decision_log(path: Path) -> list[DecisionRecord]:
    """The decisions of a log, with errors that name the file, line and column or field."""
    records = [record for _, record in read_decision_lines(path)[1]]
    if not records:
        raise BiteaskInputError(str(path), "the decision log holds no decisions")
    return records


@dataclass(frozen=True, order=True)
class GroupKey:
    """How metrics group a decision log: one row per key."""

    mode: str
    module: str
    rule: str
    split: str
    epsilon: float


def group_confusions(records: Iterable[DecisionRecord]) -> dict[GroupKey, Confusion]:
    """Confusion per (mode, module, rule, split, ε); ε is -1 for rules without one."""
    counts: dict[GroupKey, list[tuple[bool, bool]]] = {}
    for rec in records:
        key = GroupKey(
            rec.mode,
            rec.module,
            rec.rule,
            rec.split,
            -1.0 if rec.swept_value is None else rec.swept_value,
        )
        counts.setdefault(key, []).append((rec.queried, rec.correct))
    return {key: Confusion.from_decisions(pairs) for key, pairs in sorted(counts.items())}


def group_end_to_end(
    records: Iterable[DecisionRecord], where: str = "decision log"
) -> dict[tuple[str, str], EndToEndOutcome]:
    """End-to-end outcome per (rule, split), from a log's ``end_to_end`` lines.

    The modules' lines pair up by (dish, item, timestep); a timestep succeeds
    iff every module asked or was right (see :class:`EndToEndOutcome`). A
    timestep that lacks some module's line is an error naming ``where`` (the
    log's file): the log is incomplete.
    """
    steps: dict[tuple[str, str], dict[tuple[str, int, int], dict[str, DecisionRecord]]] = {}
    modules: dict[tuple[str, str], set[str]] = {}
    for rec in records:
        if rec.mode != Mode.END_TO_END.value:
            continue
        group = (rec.rule, rec.split)
        modules.setdefault(group, set()).add(rec.module)
        steps.setdefault(group, {}).setdefault((rec.dish, rec.item, rec.timestep), {})[
            rec.module
        ] = rec
    outcomes: dict[tuple[str, str], EndToEndOutcome] = {}
    for group in sorted(steps):
        names = sorted(modules[group])
        rows = list(steps[group].items())
        for (dish, item, timestep), by_module in rows:
            missing = [m for m in names if m not in by_module]
            if missing:
                raise BiteaskInputError(
                    where,
                    f"end-to-end rule {group[0]!r}, split {group[1]!r}: dish {dish!r} item "
                    f"{item} timestep {timestep} has no line for {', '.join(missing)}",
                )
        queried = [np.array([r[m].queried for _, r in rows], dtype=bool) for m in names]
        correct = [np.array([r[m].correct for _, r in rows], dtype=bool) for m in names]
        slipped = np.array([any(x.slipped for x in r.values()) for _, r in rows], dtype=bool)
        outcomes[group] = EndToEndOutcome.from_arrays(queried, correct, slipped)
    return outcomes
