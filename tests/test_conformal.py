"""The conformal rules (issue 10), by hand: scores, q̂, sets and the ask/act verdicts.

Nine calibration instances whose truths had confidence c = 95, 90, 88, 80,
75, 60, 50, 30 and 0 (the last: truth not among the candidates) give the
scores 1 − c/100 = 0.05, 0.10, 0.12, 0.20, 0.25, 0.40, 0.50, 0.70, 1.00.
With n = 9, k = ⌈(n+1)(1−α)⌉ = ⌈10(1−α)⌉ and q̂ is the k-th smallest score:

* α = 0.30: k = ⌈7.0⌉ = 7 → q̂ = 0.50 → the set is every candidate with c ≥ 50;
* α = 0.20: k = ⌈8.0⌉ = 8 → q̂ = 0.70 → c ≥ 30;
* α = 0.10: k = ⌈9.0⌉ = 9 → q̂ = 1.00 → every label (ask always);
* α = 0.05: k = ⌈9.5⌉ = 10 > n → q̂ = 1 (every label).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import CalibrationData, ModuleCalibration
from biteask.cli.commands import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog, load_dishes
from biteask.outputs import NO_TOKEN, Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.gather import Gathered
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.rules import AlphaSchedule, Conformal, ConformalJoint, TimestepFeatures, Verdicts
from biteask.rules.conformal import conformal_quantile
from biteask.spec import Scope

LABELS = ["apple", "banana", "carrot", "date"]
TRUTH_CONFIDENCES = [95.0, 90.0, 88.0, 80.0, 75.0, 60.0, 50.0, 30.0, 0.0]


def calibration() -> ModuleCalibration:
    """The nine instances above: truth "apple", with confidence c; "banana" takes the rest.

    The last one never names apple (confidence 0: score 1).
    """
    vocabulary = Vocabulary(list(LABELS))
    ids, confs = [], []
    for c in TRUTH_CONFIDENCES:
        if c > 0:
            pair = [(0, c), (1, 100.0 - c)] if c >= 50 else [(1, 100.0 - c), (0, c)]
        else:
            pair = [(1, 70.0), (2, 30.0)]
        ids.append([t for t, _ in pair])
        confs.append([v for _, v in pair])
    outputs = OutputArrays(vocabulary, np.array(ids), np.array(confs))
    truth = ["apple"] * len(TRUTH_CONFIDENCES)
    return ModuleCalibration.from_arrays(
        [f"i{k}" for k in range(9)], outputs, truth, outputs.top_ids == 0
    )


def test_scores_are_one_minus_the_truth_confidence() -> None:
    scores = calibration().truth_scores
    expected = [0.05, 0.10, 0.12, 0.20, 0.25, 0.40, 0.50, 0.70, 1.00]
    assert np.allclose(scores, expected)


@pytest.mark.parametrize(
    ("alpha", "q_hat"), [(0.30, 0.50), (0.20, 0.70), (0.10, 1.00), (0.05, 1.00)]
)
def test_q_hat_is_the_kth_smallest_score(alpha: float, q_hat: float) -> None:
    assert conformal_quantile(calibration().truth_scores, alpha)[()] == pytest.approx(q_hat)
    assert Conformal(alpha).fit(calibration()).q_hat(alpha)[()] == pytest.approx(q_hat)


def features(rows: list[list[float]], meal: list[int] | None = None) -> TimestepFeatures:
    """Features of instances whose first trial has the ranked ``rows`` of confidences."""
    width = max(len(r) for r in rows)
    candidates = np.array([r + [np.nan] * (width - len(r)) for r in rows])
    zeros = np.zeros(len(rows))
    ids = np.zeros(len(rows), dtype=np.int64)
    return TimestepFeatures(
        candidates[:, 0],
        zeros,
        zeros,
        zeros,
        zeros,
        zeros,
        ids,
        ids,
        candidates=candidates,
        meal=None if meal is None else np.array(meal),
    )


#: Three answers: A (92, 5, 3), B (55, 40, 5), C (45, 30, 25). Their truths
#: are candidates 0, 1 and 2 (confidence 92, 40 and 25).
ROWS = [[92.0, 5.0, 3.0], [55.0, 40.0, 5.0], [45.0, 30.0, 25.0]]
TRUTH_RANKS = [0, 1, 2]


def covered(verdicts: Verdicts, ranks: list[int]) -> list[float]:
    """Whether each prediction set holds the truth, as the engine (which alone knows it) says."""
    n = len(ranks)
    known = Gathered(
        features(ROWS[:1] * n), np.zeros(n, bool), np.zeros(n, bool), np.array(ranks), None
    )
    result = known.coverage(verdicts.prediction_set)
    assert result is not None
    return [float(x) for x in result]


def test_sets_and_verdicts_at_alpha_030() -> None:
    # q̂ = 0.50, c ≥ 50: A → {92} (act), B → {55} (act), C → {} (ask).
    # Covered: A yes (score 0.08 ≤ 0.5), B no (0.60), C no (0.75).
    rule = Conformal(0.30).fit(calibration())
    verdicts = rule.decide_many(features(ROWS), np.full(3, 0.2))
    assert verdicts.quantities["set_size"].tolist() == [1.0, 1.0, 0.0]
    assert verdicts.queried.tolist() == [False, False, True]
    assert covered(verdicts, TRUTH_RANKS) == [1.0, 0.0, 0.0]
    assert verdicts.quantities["q_hat"].tolist() == pytest.approx([0.5, 0.5, 0.5])


def test_sets_and_verdicts_at_alpha_020() -> None:
    # q̂ = 0.70, c ≥ 30: A → {92} (act), B → {55, 40} (ask), C → {45, 30} (ask).
    # Covered: A (0.08), B (0.60 ≤ 0.70), C no (0.75 > 0.70).
    rule = Conformal(0.20).fit(calibration())
    verdicts = rule.decide_many(features(ROWS), np.full(3, 0.2))
    assert verdicts.quantities["set_size"].tolist() == [1.0, 2.0, 2.0]
    assert verdicts.queried.tolist() == [False, True, True]
    assert covered(verdicts, TRUTH_RANKS) == [1.0, 1.0, 0.0]


def test_q_hat_one_is_every_label_and_always_asks() -> None:
    # α = 0.10: q̂ = 1, every label of the four is in the set, even A's.
    rule = Conformal(0.10).fit(calibration())
    verdicts = rule.decide_many(features(ROWS), np.full(3, 0.2))
    assert verdicts.quantities["set_size"].tolist() == [4.0, 4.0, 4.0]
    assert verdicts.queried.all()
    assert covered(verdicts, TRUTH_RANKS) == [1.0, 1.0, 1.0]


def test_one_instance_through_decide_without_the_truth() -> None:
    rule = Conformal(0.30).fit(calibration())
    out = ModuleOutput((Candidate("apple", 55.0), Candidate("banana", 40.0)))
    decision = rule.decide([out], workload=0.2)
    assert decision.queried is False
    assert decision.quantities["set_size"] == 1.0
    assert "covered" not in decision.quantities  # the truth is not known here


def test_the_alpha_schedule_rises_with_the_workload() -> None:
    # α = 0.2 below w = 0.5, 0.3 from w = 0.5 on: B is asked about when w = 0.3
    # (q̂ = 0.70, set {55, 40}) and acted on when w = 0.6 (q̂ = 0.50, set {55}).
    schedule = AlphaSchedule.parse("0.2", "0.5:0.3")
    rule = Conformal(schedule).fit(calibration())
    verdicts = rule.decide_many(features([ROWS[1], ROWS[1]]), np.array([0.3, 0.6]))
    assert verdicts.quantities["alpha"].tolist() == [0.2, 0.3]
    assert verdicts.queried.tolist() == [True, False]
    assert schedule.max_alpha == 0.3


@pytest.mark.parametrize(
    ("alpha", "schedule", "where"),
    [
        ("0", None, "--alpha"),
        ("1.5", None, "--alpha"),
        ("x", None, "--alpha"),
        ("0.2", "0.5:0.1", "--alpha-schedule"),  # falls below --alpha
        ("0.1", "0.5:0.2,0.4:0.3", "--alpha-schedule"),  # workloads must rise
        ("0.1", "0.5=0.2", "--alpha-schedule"),
    ],
)
def test_bad_alphas_name_their_option(alpha: str, schedule: str | None, where: str) -> None:
    with pytest.raises(BiteaskInputError) as info:
        AlphaSchedule.parse(alpha, schedule)
    assert info.value.where == where


def test_the_joint_score_is_the_larger_of_the_two_modules() -> None:
    # m2's truth confidences are those of m1 in reverse order: per instance
    # the joint score is max(s1, s2) = 0.70, 0.50, 0.40, 0.25, 0.25, 0.40,
    # 0.50, 0.70, 1.00 (the ninth: 1.00 and 0.05); sorted
    # 0.25, 0.25, 0.40, 0.40, 0.50, 0.50, 0.70, 0.70, 1.00. At α = 0.3, k = 7:
    # q̂ = 0.70.
    m1 = calibration()
    reversed_truths = np.array(TRUTH_CONFIDENCES[::-1])
    m2 = ModuleCalibration(
        m1.instance_ids, m1.outputs, m1.ground_truth, m1.identified, m1.intervals, reversed_truths
    )
    rule = ConformalJoint(0.3).fit_bite(CalibrationData(m1, m2), "m2")
    assert rule.q_hat(0.3)[()] == pytest.approx(0.70)
    with pytest.raises(ValueError, match="fit_bite"):
        ConformalJoint(0.3).fit(m1)


def test_unanswered_calibration_rows_count_with_score_one() -> None:
    vocabulary = Vocabulary(list(LABELS))
    outputs = OutputArrays(
        vocabulary, np.array([[0, 1], [NO_TOKEN, NO_TOKEN]]), np.array([[80.0, 20.0], [np.nan] * 2])
    )
    data = ModuleCalibration.from_arrays(["a", "b"], outputs, ["apple", "apple"], np.ones(2, bool))
    assert len(data.instance_ids) == 1  # the intervals drop the unanswered row
    assert data.truth_scores.tolist() == pytest.approx([0.2, 1.0])  # the conformal scores do not


@pytest.mark.parametrize("keep_tables", [True, False])
def test_protocol_first_steps_agree_with_and_without_tables(keep_tables: bool) -> None:
    catalog = default_catalog()
    config = ProtocolConfig(rules=("baseline", "conformal", "conformal_joint"), alpha=0.2)
    kept = run_protocol(SimulatedBackend(catalog, seed=3), load_dishes(catalog), catalog, config)
    other = run_protocol(
        SimulatedBackend(catalog, seed=3),
        load_dishes(catalog),
        catalog,
        config,
        keep_tables=keep_tables,
    )
    assert other.first_step == kept.first_step
    assert other.results == kept.results
    first = kept.first_step[(Scope.of("m1"), "conformal", "test")]
    # One first decision per test item, and each conformal decision reports a set.
    assert first.decisions == kept.n_items["test"]
    assert first.coverage is not None and first.mean_set_size is not None
    assert kept.first_step[(Scope.of("m1"), "baseline", "test")].coverage is None


def test_first_step_counts_match_the_decision_table() -> None:
    catalog = default_catalog()
    config = ProtocolConfig(rules=("conformal",), alpha=0.2, end_to_end=False)
    result = run_protocol(SimulatedBackend(catalog, seed=1), load_dishes(catalog), catalog, config)
    (table,) = [
        t for t in result.tables if t.split == "test" and t.module == "m2" and t.mode == "module"
    ]
    first = table.timestep == 1
    step = result.first_step[(Scope.of("m2"), "conformal", "test")]
    assert step.confusion.n_queries == int(table.queried[first].sum())
    assert step.confusion.fn == int((~table.queried[first] & ~table.correct[first]).sum())
    assert step.covered == pytest.approx(float(table.quantities["covered"][first].sum()))


def test_cli_alpha_is_checked_before_the_run() -> None:
    result = CliRunner().invoke(app, ["reproduce", "--rules", "conformal", "--alpha", "2"])
    assert result.exit_code == 2
    assert "--alpha" in result.output


def test_results_json_names_alpha_only_when_a_conformal_rule_ran() -> None:
    from biteask.report.folder import results_json

    catalog = default_catalog()
    dishes = load_dishes(catalog)
    paper = run_protocol(SimulatedBackend(catalog, seed=0), dishes, catalog, ProtocolConfig())
    assert not {"alpha", "memory", "conformal"} & set(results_json(paper))
    config = ProtocolConfig(rules=("baseline", "conformal"), alpha=0.2, memory=True)
    ours = results_json(run_protocol(SimulatedBackend(catalog, seed=0), dishes, catalog, config))
    assert (ours["alpha"], ours["memory"]) == ("0.2", True)
    test = ours["conformal"]["m1"]["conformal"]["test"]
    assert test["decisions"] == 16 and 0.0 <= test["coverage"] <= 1.0
    assert "baseline" not in ours["conformal"]["m1"]  # no prediction sets


def test_holdout_is_refused_on_a_recording(tmp_path: Path) -> None:
    # A replay of a simulator's recording calls itself "simulated", but it
    # cannot draw fresh plate images: --holdout names the problem; by default
    # the holdout split is simply not run on it.
    runner = CliRunner()
    recording = tmp_path / "sim.jsonl"
    made = runner.invoke(app, ["record", "--backend", "simulated", "--out", str(recording)])
    assert made.exit_code == 0, made.output
    args = ["study", "--backend", f"replay:{recording}", "--rules", "conformal", "--seeds", "1"]
    refused = runner.invoke(app, [*args, "--holdout", "--out", str(tmp_path / "s")])
    assert refused.exit_code == 2
    assert "--holdout" in refused.output


def test_online_answers_join_a_rolling_window_by_hand() -> None:
    # The window starts as the nine scores above; at α = 0.3, k = 7: q̂ = 0.50.
    # Two answers whose truth had confidence 10 (score 0.90) replace the two
    # oldest scores, 0.05 and 0.10: the window sorted is 0.12, 0.20, 0.25,
    # 0.40, 0.50, 0.70, 0.90, 0.90, 1.00 and its 7th smallest is 0.90. The
    # other lane keeps the calibration set.
    from biteask.rules import ConformalOnline

    rule = ConformalOnline(0.3).fit(calibration())
    asked = features([[55.0, 40.0], [55.0, 40.0]], meal=[0, 1])
    for _ in range(2):
        rule.decide_many(asked, np.full(2, 0.2))
        rule.learn(asked, np.array([True, False]), np.array([10.0, np.nan]))
    assert rule.lane_q_hat(np.full(2, 0.3), asked).tolist() == pytest.approx([0.90, 0.50])
    # Without meals (one instance through decide) it is the plain conformal rule.
    alone = features([[55.0, 40.0]])
    assert rule.lane_q_hat(np.full(1, 0.3), alone).tolist() == pytest.approx([0.50])


def test_online_rule_runs_and_starts_every_meal_from_the_calibration_set() -> None:
    catalog = default_catalog()
    config = ProtocolConfig(rules=("conformal", "conformal_online"), alpha=0.2)
    result = run_protocol(SimulatedBackend(catalog, seed=4), load_dishes(catalog), catalog, config)
    lean = run_protocol(
        SimulatedBackend(catalog, seed=4), load_dishes(catalog), catalog, config, keep_tables=False
    )
    assert lean.results == result.results and lean.first_step == result.first_step
    plain, online = (
        t for t in result.tables if t.split == "test" and t.module == "m2" and t.mode == "module"
    )
    # The first decision of each meal is made before any answer joined the window.
    first = (plain.position == 0) & (plain.timestep == 1)
    assert (plain.quantities["q_hat"][first] == online.quantities["q_hat"][first]).all()
