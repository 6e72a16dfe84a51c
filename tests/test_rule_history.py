"""Rules see the item's history (attempt, failures, asked, upstream asked), never its truth.

The history is filled the same way by the offline engine (with and without
tables) and the live session; ``examples/ask_at_retry_rule.py`` (ask iff
attempt ≥ 2) runs in ``reproduce``, ``study`` and ``session``.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli import app
from biteask.foods import default_catalog, load_dishes
from biteask.live.history import item_history
from biteask.live.log import SessionLog
from biteask.outputs import FloatArray
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.rules import ItemHistory, Rule, RuleTags, TimestepFeatures, Verdicts
from biteask.spec import M1, M2

EXAMPLE = Path(__file__).parents[1] / "examples" / "ask_at_retry_rule.py"
RETRY = f"{EXAMPLE}:AskAtRetry"


class PeekTruth(Rule):
    """Asks iff the model's confidence in the truth is low: it would need the truth to decide."""

    name = "peek_truth"
    title = "PEEK"
    colour = "tab:red"
    tags = RuleTags(uses_candidates=True)

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        truth = features.c_truth  # type: ignore[attr-defined]
        return Verdicts(truth < 50.0, self.common(workload))


class History(Rule):
    """Asks iff c* < 95; logs the history it was given."""

    name = "history_spy"
    title = "HISTORY"
    colour = "tab:olive"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert features.attempt is not None and features.failures is not None
        assert features.asked is not None and features.upstream_asked is not None
        logged = {
            "attempt": features.attempt.astype(np.float64),
            "failures": features.failures.astype(np.float64),
            "asked": features.asked.astype(np.float64),
            "upstream_asked": features.upstream_asked.astype(np.float64),
        }
        return Verdicts(features.c_star < 95.0, {**logged, **self.common(workload)})


def protocol(rule: object, keep_tables: bool = True, seed: int = 2) -> object:
    catalog = default_catalog()
    config = ProtocolConfig(rules=("baseline", rule))  # type: ignore[arg-type]
    backend = SimulatedBackend(catalog, seed=seed)
    return run_protocol(backend, load_dishes(catalog), catalog, config, keep_tables=keep_tables)


def test_no_feature_holds_the_truth() -> None:
    names = {f.name for f in fields(TimestepFeatures)}
    assert not {n for n in names if "truth" in n}
    assert {"attempt", "failures", "asked", "upstream_asked"} <= names


def test_a_truth_peeking_user_rule_cannot_see_the_truth() -> None:
    # On the old features it read c_truth and reached m1 SR 1.000.
    with pytest.raises(AttributeError, match="never sees the truth"):
        protocol(PeekTruth)


@pytest.fixture(scope="module")
def spied() -> object:
    return protocol(History)


def test_the_engine_fills_attempt_failures_asked_and_upstream(spied: object) -> None:
    tables = [t for t in spied.tables if t.rule == "history_spy"]  # type: ignore[attr-defined]
    assert tables
    for table in tables:
        q = table.quantities
        assert (q["attempt"] == table.timestep).all()
        assert (q["failures"] == table.timestep - 1).all()
        # asked: this module asked about this item at an earlier timestep (same dish, item).
        seen: set[tuple[int, int]] = set()
        for d, p, asked, queried in zip(
            table.dish, table.position, q["asked"], table.queried, strict=True
        ):
            assert bool(asked) == ((d, p) in seen)
            if queried:
                seen.add((d, p))
    ends = [t for t in tables if t.mode == "end_to_end"]
    for m1, m2 in zip(ends[0::2], ends[1::2], strict=True):
        assert (m1.module, m2.module) == ("m1", "m2") and len(m1) == len(m2)
        assert (m1.quantities["upstream_asked"] == 0).all()
        assert (m2.quantities["upstream_asked"] == m1.queried).all()
        assert m1.queried.any()
    # The checks above are not empty: some item was asked about and came back.
    assert any(t.quantities["asked"].any() for t in tables)


def test_metrics_only_runs_see_the_same_history(spied: object) -> None:
    lean = protocol(History, keep_tables=False)
    assert lean.results == spied.results  # type: ignore[attr-defined]
    assert lean.end_to_end == spied.end_to_end  # type: ignore[attr-defined]


def test_decide_takes_the_items_history() -> None:
    from biteask.outputs import Candidate, ModuleOutput

    rule = load_retry()()
    out = [ModuleOutput((Candidate("banana", 99.0),))]
    assert rule.decide(out, 0.3).queried is False  # a first attempt by default
    assert rule.decide(out, 0.3, ItemHistory(attempt=2, failures=1)).queried is True
    with pytest.raises(ValueError, match="failures"):
        ItemHistory(attempt=1, failures=1)


def load_retry() -> type[Rule]:
    from biteask.rules import resolve_rule

    return resolve_rule(RETRY)


def test_ask_at_retry_runs_in_reproduce(tmp_path: Path) -> None:
    out = tmp_path / "report"
    args = ["reproduce", "--rules", f"baseline,{RETRY}", "--no-plots", "--out", str(out)]
    done = CliRunner().invoke(app, args)
    assert done.exit_code == 0, done.output
    rows = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    # The first line of a biteask.decisions/2 log is the run line, not a decision.
    assert rows[0]["kind"] == "run"
    mine = [r for r in rows[1:] if r["rule"] == "example_ask_at_retry"]
    assert mine and {r["queried"] for r in mine} == {True, False}
    for row in mine:
        assert row["queried"] == (row["timestep"] >= 2)
        assert row["quantities"]["attempt"] == row["timestep"]


def test_ask_at_retry_runs_in_study(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ["study", "--rules", f"baseline,{RETRY}", "--seeds", "2", "--no-plots"]
    done = CliRunner().invoke(app, [*args, "--out", str(out), "--executor", "serial"])
    assert done.exit_code == 0, done.output
    doc = json.loads((out / "study.json").read_text(encoding="utf-8"))
    test = doc["modules"]["m1"]["example_ask_at_retry"]["test"]
    # Every question it asks is at a retry, so it asks no more often than it fails first.
    assert test["Nq"]["mean"] > 0


def test_ask_at_retry_runs_in_a_session(tmp_path: Path) -> None:
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(
        'schema = "biteask.dishes/1"\n\n[[dishes]]\nname = "tiny"\nsplit = "test"\n'
        'description = "One item."\nitems = ["banana"]\n',
        encoding="utf-8",
    )
    db = tmp_path / "s.db"
    args = ["session", "--db", str(db), "--dishes", str(dishes), "--rule-m1", RETRY]
    args += ["--rule-m2", "baseline", "--outcome", "person"]
    # "2": no, you missed it; then "1" for the m1 question at the retry and "1": got it.
    done = CliRunner().invoke(app, args, input="2\n1\n1\n1\n")
    assert done.exit_code == 0, done.output
    with SessionLog.open(db) as log:
        decided = {e.key: e.data for e in log.events("decision")}
    assert decided["bite-1/t-1/m1/decision"]["queried"] is False
    assert decided["bite-1/t-2/m1/decision"]["queried"] is True
    assert decided["bite-1/t-2/m1/decision"]["quantities"]["attempt"] == 2
    # m2 at the retry: one failure reported by the person, m1 asked just before it.
    with SessionLog.open(db) as log:
        assert item_history(log, 1, 2, M2) == ItemHistory(2, 1, False, True)
        assert item_history(log, 1, 2, M1) == ItemHistory(2, 1, False, False)
