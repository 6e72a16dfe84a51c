"""A hand-worked oracle: a scripted backend of four items, every number worked out below.

World: foods apple (skewer), grape (skewer), pea (scoop); actions skewer, scoop.
T = 3 timesteps, N_batch = 1 (so trial t−1 is timestep t), rules: the baseline
(never ask) and Rule 1a, ε grid (0.5, 1.0), workload model DecayingWorkload()
(w0 = 0.20, Δ_label = 0.15, Δ_action = 0.10, λ = 0.5).

Calibration dish ``cal``: step-1 plate [apple, pea] target apple; step-2 plate
[pea] target pea. In the calibration set every answer is the truth at 90 with
a runner-up at 5, so μ* = 90, σ* = 0, μ+ = 5, σ+ = 0 for both modules and
Rule 1a asks iff c* ∉ [90, 90] or c* ∈ [5, 5], i.e. iff c* ≠ 90 (and w < ε).

Unless scripted otherwise, m1 names the target at 90 and m2 answers the
action of the label it is told at 90. On the calibration dish's simulation
every answer is that default, so nothing is asked and everything is right:
per module TN = 2; end to end 2 successes of 2.

Test dish ``test``: step-1 plate [grape, pea] target grape (A); step-2
plate [pea] target pea (B). Scripted answers:

  A t1: m1 "grape" 60 (right, unsure)   m2 on grape: "scoop" 90 (wrong, sure)
  A t2: m1 "grape" 90                   m2 on grape: "skewer" 90 (right)
  B t1: m1 "apple" 90 (wrong, sure)     m2 on apple: "skewer" 90 (wrong for pea)
  B t2: m1 "apple" 50 (wrong, unsure)   m2 on apple: "skewer" 90 (wrong)
                                        m2 on pea (after m1 asks): "scoop" 40 (right, unsure)
  B t3: m1 "pea" 90                     m2 on pea: "scoop" 90 (right)

Per module, test (each module alone; m2 hears m1's own label):

  m1 baseline: A t1 TN | B t1 FN, t2 FN, t3 TN    → FP 0, FN 2, TP 0, TN 2; N_q 0, SR 2/4
  m1 Rule 1a:  A t1 FP (60 ≠ 90, asks) | B t1 FN (90, silent), t2 TP (50, asks)
               → FP 1, FN 1, TP 1, TN 0; N_q 2; SR 2/3;
               MCC = (1·0 − 1·1)/√(2·2·1·1) = −0.5, nMCC 0.25
  m2 baseline: A t1 FN, t2 TN | B t1 FN, t2 FN, t3 TN → FP 0, FN 3, TP 0, TN 2; SR 2/5
  m2 Rule 1a:  the same (every answer m2 gives on m1's labels is at 90)

End to end, test (a timestep succeeds iff every module asked or was right):

  baseline: A t1 fail (m2 wrong), t2 ok | B t1 fail, t2 fail, t3 ok
            → 5 timesteps, 2 successes, SR 0.40; N_q 0, questions 0; TN 2, FN 3
  Rule 1a:  A t1 m1 asks, m2 silent and wrong → fail (the old accounting
            called this a success because *some* module asked)
            A t2 both right → ok
            B t1 both silent and wrong → fail
            B t2 m1 asks, m2 hears "pea", answers scoop 40 and asks → ok (2 questions)
            → 4 timesteps, 2 successes, SR 0.50 (old accounting: 3/4);
              N_q 2 timesteps, questions 3; TP 2 (A t1, B t2), TN 1, FN 1, FP 0

Workload of m2's question at B t2 in Rule 1a's end-to-end run (clock 3 of
the dish: A took clocks 0, 1 and B clocks 2, 3): m1 asked at clock 0 and at
clock 3, so w = 0.20 + 0.10 + 0.15·e^(−0.5·3) + 0.15·e^0
= 0.30 + 0.033470 + 0.15 = 0.483470 < 0.5: it asks at ε = 0.5 too.

Best ε: on the calibration dish nothing is asked at any ε, so ε = 0.5 and
1.0 tie on (nMCC, SR); the smallest-ε tie-break picks 0.5, the largest 1.0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biteask.backends.base import ActionRequests, Answer, Backend, DetectionRequests, Query
from biteask.foods import Dish, FoodCatalog, Split, virtual_images
from biteask.io.decision_log import group_end_to_end, read_decision_log
from biteask.outputs import NO_TOKEN, Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.simulation import SimulationSettings
from biteask.report import (
    end_to_end_rows,
    results_json,
    table_rows,
    tables_markdown,
    write_report,
)
from biteask.workload import DecayingWorkload

CATALOG = FoodCatalog(
    actions=("skewer", "scoop"),
    food_actions={"apple": "skewer", "grape": "skewer", "pea": "scoop"},
)
APPLE, GRAPE, PEA = (CATALOG.item(x) for x in ("apple", "grape", "pea"))
DISHES = (
    Dish("cal", "calibration", "calibration", virtual_images("cal", "calibration", [APPLE, PEA])),
    Dish("test", "test", "test dish", virtual_images("test", "test", [GRAPE, PEA])),
)
A, B = "test/step-1#grape", "test/step-2#pea"

#: (instance, trial) → m1's answer for the target: (label, confidence).
M1_SCRIPT = {
    (A, 0): ("grape", 60.0),
    (B, 0): ("apple", 90.0),
    (B, 1): ("apple", 50.0),
}
#: (instance, trial, label told) → m2's answer: (action, confidence).
M2_SCRIPT = {
    (A, 0, "grape"): ("scoop", 90.0),
    (B, 1, "pea"): ("scoop", 40.0),
}


class ScriptedOneByOne:
    """The same script, answering one :class:`Query` at a time (no fast path).

    The protocol then goes through the generic packing of
    :mod:`biteask.backends.batching`, and must give the same hand-worked numbers.
    """

    name = "scripted"
    model = "oracle"
    simulated = False

    def ask(self, query: Query) -> list[Answer]:
        image, purpose = query.image, query.purpose
        answers = []
        for trial in query.trials:
            if query.module.per_item:
                outputs = []
                for item in image.items:
                    label, c = item.label, 90.0
                    if purpose == "simulation" and item == image.target:
                        label, c = M1_SCRIPT.get((image.instance_id, trial), (label, c))
                    runner_up = next(x for x in CATALOG.labels if x != label)
                    outputs.append(_ranked((label, c), (runner_up, 5.0)))
                answers.append(Answer(tuple(outputs)))
            else:
                label = query.upstream or ""
                action, c = CATALOG.action_of(label), 90.0
                if purpose == "simulation":
                    action, c = M2_SCRIPT.get((image.instance_id, trial, label), (action, c))
                other = next(a for a in CATALOG.actions if a != action)
                answers.append(Answer((_ranked((action, c), (other, 5.0)),)))
        return answers


def _ranked(*pairs: tuple[str, float]) -> ModuleOutput:
    return ModuleOutput(tuple(Candidate(token, c) for token, c in pairs))


class ScriptedBackend(ScriptedOneByOne):
    """Answers from the scripts above; the truth at 90 (runner-up at 5) elsewhere.

    This one also has the vectorised fast path, which the protocol then uses.
    """

    name = "scripted"
    model = "oracle"
    simulated = False

    def __init__(self) -> None:
        self.m2_questions: list[tuple[str, int, str]] = []

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays:
        images = list(requests.images)
        plate = max(len(img.items) for img in images)
        ids = np.full((len(images), requests.n_trials, plate, 2), NO_TOKEN, dtype=np.int64)
        conf = np.full(ids.shape, np.nan)
        for i, img in enumerate(images):
            for trial in range(requests.n_trials):
                for s, item in enumerate(img.items):
                    label, c = item.label, 90.0
                    if requests.purpose == "simulation" and item == img.target:
                        label, c = M1_SCRIPT.get((img.instance_id, trial), (label, c))
                    runner_up = next(x for x in CATALOG.labels if x != label)
                    ids[i, trial, s] = [vocabulary.id(label), vocabulary.id(runner_up)]
                    conf[i, trial, s] = [c, 5.0]
        return OutputArrays(vocabulary, ids, conf)

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
        ids = np.full((len(requests), 2), NO_TOKEN, dtype=np.int64)
        conf = np.full(ids.shape, np.nan)
        for r in range(len(requests)):
            instance = requests.images[int(requests.image_index[r])].instance_id
            label, trial = requests.label(r), int(requests.trials[r])
            action, c = CATALOG.action_of(label), 90.0
            if requests.purpose == "simulation":
                action, c = M2_SCRIPT.get((instance, trial, label), (action, c))
            other = next(a for a in CATALOG.actions if a != action)
            ids[r] = [vocabulary.id(action), vocabulary.id(other)]
            conf[r] = [c, 5.0]
        return OutputArrays(vocabulary, ids, conf)


def run(keep_tables: bool = True, one_by_one: bool = False, **overrides: object) -> ProtocolResult:
    config = ProtocolConfig(
        rules=("baseline", "rule_1a"),
        epsilons=(0.5, 1.0),
        settings=SimulationSettings(max_timesteps=3, n_batch=1),
        seed=0,
        **overrides,  # type: ignore[arg-type]
    )
    backend: Backend = ScriptedOneByOne() if one_by_one else ScriptedBackend()
    return run_protocol(
        backend, DISHES, CATALOG, config, DecayingWorkload(), keep_tables=keep_tables
    )


@pytest.fixture(scope="module", params=[False, True], ids=["fast-path", "one-by-one"])
def result(request: pytest.FixtureRequest) -> ProtocolResult:
    """The protocol on the scripted backend: on its fast path, and one query at a time."""
    return run(one_by_one=request.param)


def counts(result: ProtocolResult, module: str, rule: str, split: Split) -> tuple[int, ...]:
    c = result.results[(module, rule, split)]
    return (c.fp, c.fn, c.tp, c.tn)


def test_calibration_intervals_are_the_scripted_ones(result: ProtocolResult) -> None:
    for module in ("m1", "m2"):
        ci = result.calibration.intervals(module)
        assert (ci.top_mean, ci.top_std, ci.second_mean, ci.second_std) == (90.0, 0.0, 5.0, 0.0)


def test_per_module_counts(result: ProtocolResult) -> None:
    # (FP, FN, TP, TN), worked out in the module docstring.
    assert counts(result, "m1", "baseline", "test") == (0, 2, 0, 2)
    assert counts(result, "m1", "rule_1a", "test") == (1, 1, 1, 0)
    assert counts(result, "m2", "baseline", "test") == (0, 3, 0, 2)
    assert counts(result, "m2", "rule_1a", "test") == (0, 3, 0, 2)
    for module in ("m1", "m2"):
        for rule in ("baseline", "rule_1a"):
            assert counts(result, module, rule, "calibration") == (0, 0, 0, 2)


def test_per_module_scores(result: ProtocolResult) -> None:
    m1 = result.results[("m1", "rule_1a", "test")]
    assert (m1.n_queries, m1.nmcc) == (2, 0.25)
    assert m1.success_rate == pytest.approx(2 / 3)
    assert result.results[("m1", "baseline", "test")].success_rate == 0.5
    assert result.results[("m2", "baseline", "test")].success_rate == 0.4


def test_end_to_end_every_module_must_ask_or_be_right(result: ProtocolResult) -> None:
    rule = result.end_to_end[("rule_1a", "test")]
    assert (rule.timesteps, rule.successes, rule.success_rate) == (4, 2, 0.5)
    assert (rule.n_queries, rule.questions) == (2, 3)
    c = rule.confusion
    assert (c.fp, c.fn, c.tp, c.tn) == (0, 1, 2, 1)
    base = result.end_to_end[("baseline", "test")]
    assert (base.timesteps, base.successes, base.success_rate) == (5, 2, 0.4)
    assert (base.n_queries, base.questions) == (0, 0)
    for rule_name in ("baseline", "rule_1a"):
        cal = result.end_to_end[(rule_name, "calibration")]
        assert (cal.timesteps, cal.successes, cal.questions) == (2, 2, 0)


def test_end_to_end_workload_of_the_second_question(result: ProtocolResult) -> None:
    m2 = next(
        t
        for t in result.tables
        if (t.mode, t.module, t.rule, t.split) == ("end_to_end", "m2", "rule_1a", "test")
    )
    # B is position 1; its t2 row: m2 asked at w = 0.483470 (docstring).
    row = int(np.flatnonzero((m2.position == 1) & (m2.timestep == 2))[0])
    assert bool(m2.queried[row]) and bool(m2.correct[row])
    assert m2.workload[row] == pytest.approx(0.483470, abs=1e-6)
    assert m2.epsilon == 0.5


def test_smallest_epsilon_wins_a_tie_by_default(result: ProtocolResult) -> None:
    assert result.config.tie_break == "smallest"
    assert result.best_epsilon[("m1", "rule_1a")] == 0.5
    assert result.best_epsilon[("m2", "rule_1a")] == 0.5
    largest = run(tie_break="largest")
    assert largest.best_epsilon[("m1", "rule_1a")] == 1.0
    assert results_json(largest)["tie_break"] == "largest"
    assert results_json(result)["tie_break"] == "smallest"


def test_rendered_tables_hold_the_hand_worked_cells(result: ProtocolResult) -> None:
    _, rows = table_rows(result, "I", "m1", compare_paper=False)
    # Table I cells are "FP, FN, TP, TN".
    assert rows == [
        ["BASELINE", "-", "0, 0, 0, 2", "0, 2, 0, 2"],
        ["RULE 1A", "0.50", "0, 0, 0, 2", "1, 1, 1, 0"],
    ]
    _, rows = table_rows(result, "II", "m1", compare_paper=False)
    # Table II cells are "N_q, nMCC, SR".
    assert rows == [
        ["BASELINE", "-", "0, 0.50, 1.00", "0, 0.50, 0.50"],
        ["RULE 1A", "0.50", "0, 0.50, 1.00", "2, 0.25, 0.67"],
    ]
    header, rows = end_to_end_rows(result)
    assert header[1:] == ["Calibration N_q, questions, SR", "Test N_q, questions, SR"]
    assert rows == [
        ["BASELINE", "0, 0, 1.00", "0, 0, 0.40"],
        ["RULE 1A", "0, 0, 1.00", "2, 3, 0.50"],
    ]
    markdown = tables_markdown(result)
    assert "| RULE 1A | 0.50 | 0, 0, 0, 2 | 1, 1, 1, 0 |" in markdown
    assert "| RULE 1A | 0, 0, 1.00 | 2, 3, 0.50 |" in markdown
    e2e = results_json(result)["end_to_end"]["rule_1a"]["test"]
    assert (e2e["Nq"], e2e["questions"], e2e["successes"], e2e["timesteps"]) == (2, 3, 2, 4)


def test_per_rule_samples_give_each_rule_fresh_answers() -> None:
    # With per-rule samples, the baseline reads trials 0-2 (the scripted ones)
    # and Rule 1a trials 3-5, where no answer is scripted: every answer is the
    # truth at 90, so Rule 1a never asks and is always right on the test dish:
    # m1 A t1 TN, B t1 TN → (FP, FN, TP, TN) = (0, 0, 0, 2).
    fresh = run(samples="per-rule")
    assert counts(fresh, "m1", "baseline", "test") == (0, 2, 0, 2)
    assert counts(fresh, "m1", "rule_1a", "test") == (0, 0, 0, 2)
    e2e = fresh.end_to_end[("rule_1a", "test")]
    assert (e2e.timesteps, e2e.successes, e2e.questions) == (2, 2, 0)
    assert results_json(fresh)["samples"] == "per-rule"


def test_decision_log_gives_back_the_end_to_end_outcome(
    result: ProtocolResult, tmp_path: Path
) -> None:
    write_report(result, tmp_path, plots=False)
    outcomes = group_end_to_end(read_decision_log(tmp_path / "decisions.jsonl"))
    assert set(outcomes) == {
        (r, s) for r in ("baseline", "rule_1a") for s in ("calibration", "test")
    }
    e = outcomes[("rule_1a", "test")]
    # As worked out in the module docstring: 4 timesteps, 2 successes, N_q 2, questions 3.
    assert (e.timesteps, e.successes, e.n_queries, e.questions) == (4, 2, 2, 3)
    assert outcomes == {key: result.end_to_end[key] for key in outcomes}  # type: ignore[index]


def test_the_metrics_only_path_gives_the_hand_worked_numbers() -> None:
    # What `biteask study` runs (no decision tables, counts made in chunks):
    # the same figures as the docstring, counted by a different code path.
    lean = run(keep_tables=False)
    assert lean.tables == []
    assert counts(lean, "m1", "rule_1a", "test") == (1, 1, 1, 0)
    assert counts(lean, "m2", "baseline", "test") == (0, 3, 0, 2)
    e = lean.end_to_end[("rule_1a", "test")]
    assert (e.timesteps, e.successes, e.n_queries, e.questions) == (4, 2, 2, 3)
    assert (e.confusion.fp, e.confusion.fn, e.confusion.tp, e.confusion.tn) == (0, 1, 2, 1)
    base = lean.end_to_end[("baseline", "test")]
    assert (base.timesteps, base.successes, base.questions) == (5, 2, 0)
    assert lean.best_epsilon[("m1", "rule_1a")] == 0.5
