"""The robot's own calibration trials beside a recording: ``REC.jsonl.execution.json``.

A recording holds the model's answers; a run on a simulated profile with an
``[execution]`` table also carries out right bites of its own, the robot's
calibration (:mod:`biteask.robot.execution_trials`), which no model answer
shows. ``biteask record --backend simulated`` writes them beside the
recording, and ``biteask fit-simulator`` fits the profile's ``[execution]``
table from them. A recording of a real model has no such file unless one is
made from a real robot's trials, and then the fit fits no execution table.
One JSON document::

    {"schema": "biteask.execution-trials/1",
     "seed": 3,                         # the run's seed (null where not a simulated run)
     "trials": [{"action": "skewer", "food": "banana", "landed": true, "report": 0.83}, …]}

``report`` is the robot's food-on-fork report after the bite (in [0, 1]), or
null where the robot gives none (every trial has one, or none has). A file
that is not this is one line, ``error: FILE: field `trials.3.landed`: …``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from biteask.calibration import ExecutionTrials
from biteask.errors import BiteaskInputError
from biteask.io.jsonl import validate
from biteask.paths import decode_utf8, write_durably
from biteask.record.store import companion

__all__ = [
    "EXECUTION_SCHEMA",
    "EXECUTION_SUFFIX",
    "execution_trials_path",
    "read_execution_trials",
    "write_execution_trials",
]

EXECUTION_SCHEMA = "biteask.execution-trials/1"
#: Added to the recording's name (``rec.jsonl`` → ``rec.jsonl.execution.json``).
EXECUTION_SUFFIX = ".execution.json"


class _Trial(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    action: str = Field(min_length=1)
    food: str = Field(min_length=1)
    landed: bool
    report: float | None = Field(default=None, ge=0.0, le=1.0, allow_inf_nan=False)


class _TrialsFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)
    schema_name: str = Field(alias="schema")
    seed: int | None = None
    trials: list[_Trial] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> _TrialsFile:
        if self.schema_name != EXECUTION_SCHEMA:
            raise ValueError(f"`schema` must be {EXECUTION_SCHEMA!r}, got {self.schema_name!r}")
        with_report = {t.report is not None for t in self.trials}
        if len(with_report) > 1:
            raise ValueError("`report`: every trial has one, or none has (some are null)")
        return self


def execution_trials_path(recording: Path) -> Path:
    """Where the robot trials of ``recording`` are kept (beside it)."""
    return companion(recording, EXECUTION_SUFFIX)


def write_execution_trials(path: Path, trials: ExecutionTrials, seed: int | None) -> None:
    """Write ``trials`` to ``path`` whole or not at all (a rerun writes the same bytes)."""
    reports = trials.reports
    rows = [
        {
            "action": action,
            "food": food,
            "landed": bool(landed),
            "report": None if reports is None else round(float(reports[i]), 6),
        }
        for i, (action, food, landed) in enumerate(
            zip(trials.actions, trials.foods, trials.succeeded.tolist(), strict=True)
        )
    ]
    document = {"schema": EXECUTION_SCHEMA, "seed": seed, "trials": rows}
    write_durably(path, (json.dumps(document, ensure_ascii=False, indent=1) + "\n").encode())


def read_execution_trials(path: Path) -> ExecutionTrials:
    """The trials in ``path``; a bad file is a BiteaskInputError naming it and the field."""
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BiteaskInputError(where, f"cannot read the robot trials ({exc.strerror})") from None
    text = decode_utf8(data, where, "robot trials")
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BiteaskInputError(
            where, f"is not valid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    file = validate(_TrialsFile, raw, where)
    trials = file.trials
    reports = None
    if trials[0].report is not None:
        reports = np.array([float(t.report or 0.0) for t in trials])
    return ExecutionTrials(
        tuple(t.action for t in trials),
        tuple(t.food for t in trials),
        np.array([t.landed for t in trials], dtype=bool),
        reports,
    )
