"""A rule's own knob (``RuleTags(knob=…, knob_grid=…)``) is swept like ε.

The protocol sweeps it over its grid on the calibration dishes, picks the best
by nMCC, then SR, then the tie-break, tests at it; the decision log, results.json
and the tables name the knob; ``biteask report`` rebuilds the report from the log.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli import app
from biteask.foods import default_catalog, load_dishes
from biteask.outputs import FloatArray
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.rules import (
    Rule,
    RuleTags,
    TimestepFeatures,
    Verdicts,
    build_rule,
    describe_rule,
    resolve_rule,
)
from biteask.rules.base import knob_value

HERE = Path(__file__)


class FromAttempt(Rule):
    """Asks iff attempt ≥ k (knob ``k``, grid 2, 3, 9: 9 never asks in T = 5)."""

    name = "knob_from_attempt"
    title = "FROM ATTEMPT"
    colour = "tab:cyan"
    tags = RuleTags(knob="k", knob_grid=(2, 3, 9))

    def __init__(self, k: int = 2) -> None:
        self.k = k

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert features.attempt is not None
        return Verdicts(features.attempt >= self.k, self.common(workload))


def test_tags_name_the_knob_and_its_grid() -> None:
    assert FromAttempt.tags.swept_knob == "k"
    assert RuleTags(takes_epsilon=True).swept_knob == "epsilon"
    assert RuleTags().swept_knob is None
    with pytest.raises(ValueError, match="needs a default grid"):
        RuleTags(knob="k")
    with pytest.raises(ValueError, match="has the knob 'epsilon'"):
        RuleTags(takes_epsilon=True, knob="k", knob_grid=(1,))


def test_build_rule_sets_the_knob_as_its_constructor_types_it() -> None:
    rule = build_rule(FromAttempt, 3.0)
    assert isinstance(rule, FromAttempt) and rule.k == 3 and isinstance(rule.k, int)
    assert knob_value(rule) == 3.0
    default = build_rule(FromAttempt, None)
    assert isinstance(default, FromAttempt) and default.k == 2  # no value: the default
    resolve_rule(FromAttempt)  # known to the reports by name from now on
    assert describe_rule(FromAttempt.name).format_knob(3.0) == "k 3"
    assert describe_rule("rule_2").format_knob(0.4) == "0.40"


def test_the_protocol_sweeps_the_knob_and_picks_by_nmcc_then_sr() -> None:
    catalog = default_catalog()
    config = ProtocolConfig(rules=("baseline", FromAttempt, "rule_2"), seed=1)
    assert config.grid("knob_from_attempt") == (2, 3, 9)
    assert config.knob("knob_from_attempt") == "k" and config.knob("rule_2") == "epsilon"
    result = run_protocol(SimulatedBackend(catalog, seed=1), load_dishes(catalog), catalog, config)
    for module in ("m1", "m2"):
        points = result.sweep_of(module, "knob_from_attempt")
        assert [p.value for p in points] == [2.0, 3.0, 9.0]
        # k = 9 never asks: no questions, the baseline's SR.
        never = result.confusion(module, "baseline", "calibration")
        assert points[2].confusion.n_queries == 0
        assert points[2].confusion.success_rate == never.success_rate
        # Asking from attempt 2 asks at least as often as from 3.
        assert points[0].confusion.n_queries >= points[1].confusion.n_queries
        best = max(
            points, key=lambda p: (round(p.confusion.nmcc, 10), round(p.confusion.success_rate, 10))
        )
        ties = [p for p in points if p.confusion == best.confusion]
        assert result.best(module, "knob_from_attempt") == min(p.value or 0 for p in ties)


def test_logs_results_and_tables_name_the_knob(tmp_path: Path) -> None:
    spec = f"{HERE}:FromAttempt"
    out = tmp_path / "report"
    args = ["reproduce", "--rules", f"baseline,rule_2,{spec}", "--no-plots", "--out", str(out)]
    done = CliRunner().invoke(app, [*args, "--seed", "2"])
    assert done.exit_code == 0, done.output
    lines = (out / "decisions.jsonl").read_text(encoding="utf-8").splitlines()
    run = json.loads(lines[0])
    assert run["knobs"] == {"knob_from_attempt": {"name": "k", "grid": [2.0, 3.0, 9.0]}}
    assert "knob_from_attempt" in run["swept"]
    rows = [json.loads(line) for line in lines[1:]]
    mine = [r for r in rows if r["rule"] == "knob_from_attempt"]
    assert {r["knob"] for r in mine} == {"k"} and {r["epsilon"] for r in mine} == {None}
    calibration = {r["knob_value"] for r in mine if r["split"] == "calibration"}
    assert calibration >= {2.0, 3.0, 9.0}
    for r in mine:
        assert r["queried"] == (r["timestep"] >= r["knob_value"])
    # ε rules' lines have no knob fields (their bytes as before).
    assert all("knob" not in r for r in rows if r["rule"] == "rule_2")
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    entry = results["modules"]["m1"]["knob_from_attempt"]
    assert entry["knob"] == "k" and entry["best_epsilon"] is None
    assert [p["k"] for p in entry["sweep"]] == [2.0, 3.0, 9.0]
    assert f"k {entry['best_knob']:g}" in (out / "tables.md").read_text(encoding="utf-8")
    # The report rebuilt from the log is the same, byte for byte.
    again = tmp_path / "again"
    rebuilt = CliRunner().invoke(
        app, ["report", str(out / "decisions.jsonl"), "--no-plots", "--out", str(again)]
    )
    assert rebuilt.exit_code == 0, rebuilt.output
    for name in ("results.json", "tables.md", "tables.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_a_study_counts_the_chosen_knob_values(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ["study", "--rules", f"baseline,{HERE}:FromAttempt", "--seeds", "2", "--no-plots"]
    done = CliRunner().invoke(app, [*args, "--out", str(out), "--executor", "serial"])
    assert done.exit_code == 0, done.output
    doc = json.loads((out / "study.json").read_text(encoding="utf-8"))
    counts = doc["best_epsilon"]["m1"]["knob_from_attempt"]["counts"]
    assert list(counts) == ["2.0", "3.0", "9.0"] and sum(counts.values()) == 2
    assert np.isclose(sum(counts.values()), 2)
