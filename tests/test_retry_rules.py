"""ask_at_retry, RULE+retry and expected_cost: check_rule, hand-worked meals, the protocol.

Each scripted case is small enough to work out by hand; the numbers in the
comments are the working.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import ModuleCalibration
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog, load_dishes
from biteask.outputs import Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.rules import (
    AskAtRetry,
    Conformal,
    ExpectedCost,
    ItemHistory,
    NotFittedError,
    Rule2,
    check_rule,
    resolve_rule,
    with_retry,
)
from biteask.spec import END_TO_END, Scope

EXAMPLE = Path(__file__).parents[1] / "examples" / "ask_at_retry_rule.py"


@pytest.mark.parametrize(
    "name",
    [
        "ask_at_retry",
        "expected_cost",
        "rule_2+retry",
        "rule_1a+retry",
        "conformal+retry",
        "conformal_joint+retry",
        "which_module+retry",
        f"{EXAMPLE}:AskAtRetry+retry",
    ],
)
@pytest.mark.parametrize("module", ["m1", "m2"])
def test_the_new_rules_pass_check_rule(name: str, module: str) -> None:
    assert "one_equals_many" in check_rule(name, module=module)


def test_ask_at_retry_asks_from_attempt_k() -> None:
    out = [ModuleOutput((Candidate("banana", 99.0),))]
    # An item missed three times: attempts 1..4. k = 2 asks at 2, 3, 4; k = 4 only at 4.
    for k, wanted in ((2, [False, True, True, True]), (4, [False, False, False, True])):
        rule = AskAtRetry(k=k)
        got = [rule.decide(out, 0.9, ItemHistory(a, a - 1)).queried for a in (1, 2, 3, 4)]
        assert got == wanted, k
    assert AskAtRetry.tags.knob == "k" and AskAtRetry.tags.knob_grid == (2, 3, 4, 5)
    with pytest.raises(BiteaskInputError, match="k must be an integer"):
        AskAtRetry(k=0)


def test_rule_2_plus_retry_decides_first_attempts_as_rule_2() -> None:
    # Eight trials agree, two disagree: G = (0.2 + 0.4) − (0.8 − 0.4) = 0.2.
    a = ModuleOutput((Candidate("skewer", 80.0), Candidate("scoop", 15.0)))
    b = ModuleOutput((Candidate("scoop", 55.0), Candidate("skewer", 40.0)))
    batch = [a] * 8 + [b] * 2
    retry = with_retry(Rule2)(epsilon=0.5)  # type: ignore[call-arg]
    assert retry.name == "rule_2+retry" and retry.epsilon == 0.5
    # First attempt: G = 0.2 > w·ε? w = 0.3: 0.15, asks; w = 0.5: 0.25, does not.
    assert retry.decide(batch, 0.3).queried is True
    assert retry.decide(batch, 0.5).queried is False
    # A retry asks whatever G and w (Rule 2 alone would not: 0.2 < 0.25).
    second = retry.decide(batch, 0.5, ItemHistory(2, 1))
    assert second.queried is True and second.quantities["retry"] == 1.0
    assert Rule2(epsilon=0.5).decide(batch, 0.5, ItemHistory(2, 1)).queried is False


def test_a_retry_class_is_one_class_found_by_name_and_by_pickle() -> None:
    cls = resolve_rule("conformal+retry")
    assert cls is with_retry(Conformal) is resolve_rule("conformal+retry")
    assert issubclass(cls, Conformal) and cls.tags == Conformal.tags
    # A study's workers unpickle the config's classes in another process.
    assert pickle.loads(pickle.dumps(cls)) is cls
    config = ProtocolConfig(rules=("baseline", "rule_2+retry"))
    assert pickle.loads(pickle.dumps(config)).rule_classes[1] is resolve_rule("rule_2+retry")
    with pytest.raises(BiteaskInputError, match="unknown rule 'nope'"):
        resolve_rule("nope+retry")


def _calibration(confidences: list[float], right: list[bool]) -> ModuleCalibration:
    vocab = Vocabulary()
    outputs = [ModuleOutput((Candidate("banana", c),)) for c in confidences]
    arrays = OutputArrays.from_outputs(outputs, vocab)
    ids = [f"i{k}" for k in range(len(confidences))]
    return ModuleCalibration.from_arrays(ids, arrays, ["banana"] * len(ids), np.array(right))


def test_expected_cost_with_no_failure_in_calibration_keeps_the_stated_confidence() -> None:
    # Four right answers, all at c* = 90 (stated log-odds x₀ = log(10/90) = −2.1972): the
    # MAP under a ~ N(0, 1), b ~ N(1, 1) has a = −4·σ(z), b = 1 + x₀·a where z = a + b·x₀
    # solves z = x₀ − 4·σ(z)·(1 + x₀²) (tests/test_expected_cost_grid.py): z = −3.1527,
    # p = σ(z) = 0.04099 at c* 90, a = −0.1639, b = 1.3602; at c* 60 (x = −0.4055)
    # p = σ(−0.1639 − 1.3602 · 0.4055) = 0.3284: a lower c* is still riskier, though
    # the calibration set had no failure to learn it from.
    rule = ExpectedCost(cost_ratio=0.03, persistence=0.8).fit(_calibration([90.0] * 4, [True] * 4))
    sure, unsure = ([ModuleOutput((Candidate("banana", c),))] for c in (90.0, 60.0))
    first = rule.decide(sure, 0.0)
    assert first.quantities["p_wrong"] == pytest.approx(0.04099, abs=1e-4)
    assert rule.decide(unsure, 0.0).quantities["p_wrong"] == pytest.approx(0.3284, abs=1e-4)
    # Asks iff p > cost_ratio·(1 + w): 0.041 > 0.03 at w = 0; not > 0.03·1.5 = 0.045 at w = 0.5.
    assert first.queried is True
    assert rule.decide(sure, 0.5).queried is False
    assert (
        rule.clone(cost_ratio=0.05)
        .fit(_calibration([90.0] * 4, [True] * 4))
        .decide(sure, 0.0)
        .queried
        is False
    )
    # A retry repeating the failed answer: p = 1 − (1 − 0.04099)(1 − 0.8) = 0.8082 >
    # 0.03·(1 + 1); a new answer after the failure is a new try (p = 0.041 < 0.06).
    retry = rule.decide(sure, 1.0, ItemHistory(2, 1, repeats_failure=True))
    assert retry.quantities["p_wrong"] == pytest.approx(0.8082, abs=1e-4)
    assert retry.queried is True
    assert rule.decide(sure, 1.0, ItemHistory(2, 1, repeats_failure=False)).queried is False


def test_expected_cost_learns_that_low_confidence_is_wrong() -> None:
    confidences = [95.0, 92.0, 90.0, 88.0, 40.0, 35.0, 30.0, 25.0]
    right = [True, True, True, True, False, False, False, False]
    rule = ExpectedCost(cost_ratio=0.3).fit(_calibration(confidences, right))
    low, high = (rule.decide([ModuleOutput((Candidate("x", c),))], 0.0) for c in (30.0, 95.0))
    assert low.quantities["p_wrong"] > 0.5 > high.quantities["p_wrong"]
    assert (low.queried, high.queried) == (True, False)
    with pytest.raises(NotFittedError):
        ExpectedCost().decide([ModuleOutput((Candidate("x", 50.0),))], 0.0)
    with pytest.raises(BiteaskInputError, match="persistence"):
        ExpectedCost(persistence=1.0)


def _protocol(rules: tuple[str, ...], seed: int, **options: object) -> object:
    catalog = default_catalog()
    config = ProtocolConfig(rules=rules, seed=seed, **options)  # type: ignore[arg-type]
    return run_protocol(SimulatedBackend(catalog, seed=seed), load_dishes(catalog), catalog, config)


def test_conformal_plus_retry_keeps_conformal_first_attempts_on_holdout() -> None:
    result = _protocol(("conformal", "conformal+retry"), seed=3, holdout=True)
    firsts = result.first_step  # type: ignore[attr-defined]
    for module in (Scope.of("m1"), Scope.of("m2"), END_TO_END):
        for split in ("holdout", "test"):
            mine, theirs = (
                firsts[(module, "conformal+retry", split)],
                firsts[(module, "conformal", split)],
            )
            # Repeat questions count every timestep; the rest is first attempts only.
            assert replace(mine, repeats=0) == replace(theirs, repeats=0), (module, split)
    # Later attempts ask more: every retry asks.
    tests = result.results  # type: ignore[attr-defined]
    assert (
        tests[("m2", "conformal+retry", "test")].n_queries
        >= tests[("m2", "conformal", "test")].n_queries
    )


def test_the_retry_rules_run_in_reproduce_with_their_knobs(tmp_path: Path) -> None:
    out = tmp_path / "r"
    rules = "baseline,ask_at_retry,rule_2+retry,expected_cost"
    done = CliRunner().invoke(app, ["reproduce", "--rules", rules, "--no-plots", "--out", str(out)])
    assert done.exit_code == 0, done.output
    rows = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()[1:]]
    for row in rows:
        if row["rule"] == "ask_at_retry":
            assert row["knob"] == "k" and row["queried"] == (row["timestep"] >= row["knob_value"])
        if row["rule"] == "rule_2+retry" and row["timestep"] >= 2:
            assert row["queried"] and row["epsilon"] is not None
        if row["rule"] == "expected_cost":
            q = row["quantities"]
            assert row["queried"] == (q["p_wrong"] > q["cost_ask"])
    results = json.loads((out / "results.json").read_text())
    assert results["modules"]["m1"]["expected_cost"]["knob"] == "cost_ratio"


def test_a_study_adds_the_all_attempts_autonomous_error_of_conformal_retry(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ["study", "--rules", "baseline,conformal,conformal+retry", "--seeds", "2"]
    done = CliRunner().invoke(app, [*args, "--no-plots", "--out", str(out), "--executor", "serial"])
    assert done.exit_code == 0, done.output
    doc = json.loads((out / "study.json").read_text(encoding="utf-8"))
    mine = doc["conformal"]["modules"]["m2"]["conformal+retry"]["test"]
    # The share of every decision that acted alone and wrong: the asking section's overstep.
    overstep = doc["asking"]["modules"]["m2"]["conformal+retry"]["test"]["overstep"]
    assert mine["autonomous_error_all_attempts"] == overstep
    assert (
        "autonomous_error_all_attempts"
        not in doc["conformal"]["modules"]["m2"]["conformal"]["test"]
    )
