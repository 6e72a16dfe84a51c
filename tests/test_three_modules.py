"""A pipeline of three modules: the engine by hand, the simulator's m3, and the rules that refuse.

The hand-worked case: one dish of two items, T = 3, one trial per timestep,
and every module asks iff its top confidence c* < 50. m3 is told m2's answer;
after m2 asked it is told the truth (its ``after_query`` features), and only
then — what m1 did does not decide what m3 hears.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from biteask.backends.base import ActionRequests
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import CalibrationData
from biteask.foods import FoodItem, default_catalog, load_dishes
from biteask.formats.modules import load_modules
from biteask.outputs import BoolArray, FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig
from biteask.protocol.samples import ModuleFeatures, SplitFeatures
from biteask.protocol.simulation import simulate_end_to_end
from biteask.rules import QueryRule, Rule, TimestepFeatures, Verdicts
from biteask.rules.base import RuleTags
from biteask.rules.conformal import ConformalJoint
from biteask.rules.which_module import WhichModule
from biteask.spec import (
    END_TO_END,
    M1,
    M2,
    RESERVED_MODULE_NAMES,
    Module,
    QueryType,
    Scope,
    check_pipeline,
)
from biteask.workload import DecayingWorkload

EXAMPLE = Path(__file__).parent.parent / "examples" / "three_modules.toml"
SIZES = ("small", "medium", "large")


class AskBelowHalf(Rule):
    """Ask iff c* < 50, whatever the workload."""

    name = "ask_below_half"
    title = "ASK < 50"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(features.c_star < 50.0, dict(self.common(workload)))


def _m3(simulator: dict[str, float] | None = None) -> Module:
    return Module(
        "m3",
        "bite size selector m3",
        QueryType.ACTION,
        space=lambda _catalog: SIZES,
        truth=lambda item: "large" if item.action == "scoop" else "small",
        prompt=lambda _catalog: "bite size",
        question=lambda upstream: f"Action: {upstream}",
        upstream=M2,
        simulator=simulator,
    )


def _features(c_star: list[list[float]], correct: list[list[bool]]) -> ModuleFeatures:
    """Features of two instances over three timesteps: c* and whether the answer is right."""
    c = np.array(c_star, dtype=np.float64)
    zeros = np.zeros_like(c)
    ids: IntArray = np.zeros(c.shape, dtype=np.int64)
    ok = np.array(correct, dtype=bool)
    return ModuleFeatures(
        TimestepFeatures(c, c, zeros, zeros, zeros, zeros, ids, ids), ok, ok, Vocabulary(["x"])
    )


# Rows: item 0, item 1; columns: timesteps 1, 2, 3. Cells that are never read are 99/True.
M1_TOLD = _features([[90, 40, 99], [95, 95, 95]], [[False, True, True], [True, True, True]])
M2_TOLD = _features([[80, 99, 99], [20, 20, 20]], [[True, True, True], [True, True, True]])
M2_AFTER = _features([[99, 95, 99], [99, 99, 99]], [[True, True, True], [True, True, True]])
# m3 told m2's own answer: at item 0, t2 sure and right (m1 asked, m2 did not).
M3_TOLD = _features([[30, 70, 99], [10, 10, 10]], [[True, True, True], [True, True, True]])
# m3 after m2 asked: item 1 sure and wrong at every timestep.
M3_AFTER = _features([[10, 10, 99], [60, 60, 60]], [[True, True, True], [False, False, False]])


def test_three_stages_by_hand() -> None:
    """Worked out by hand.

    Item 0, t1: m1 c*=90 silent and wrong; m2 (told m1's label) c*=80 silent
    and right; m3 (m2 silent: told m2's answer) c*=30 asks. m1 was silently
    wrong: the attempt fails. t2: m1 c*=40 asks; m2, told the truth, c*=95 is
    silent and right; m3 — m2 did not ask, so m3 is told m2's answer — c*=70
    is silent and right: the item succeeds at t2.

    Item 1, t1 to t3: m1 c*=95 silent and right; m2 c*=20 asks; m3, told the
    truth, c*=60 is silent and wrong: every attempt fails, and after T = 3
    the item fails.

    Timesteps: 2 + 3 = 5; one succeeds, so SR = 1/5. Each has one question
    (m3; m1; m2 ×3): N_q = 5, questions = 5. TP (asked, some module wrong)
    is item 0 t1 and item 1 t1-t3 = 4; FP (asked, all right) is item 0 t2.
    """
    m3 = _m3()
    modules = (M1, M2, m3)
    check_pipeline(modules)
    features = SplitFeatures(
        np.array([[0, 1]], dtype=np.int64),
        2,
        modules,
        (M1_TOLD, M2_TOLD, M3_TOLD),
        (None, M2_AFTER, M3_AFTER),
    )
    rules: dict[str, QueryRule] = {m.name: AskBelowHalf() for m in modules}
    t1, t2, t3 = simulate_end_to_end(features, rules, DecayingWorkload(), "test", 3)
    rows = [
        (int(t.instance[r]), int(t.timestep[r]), bool(t.queried[r]), bool(t.correct[r]))
        for t in (t1, t2, t3)
        for r in range(len(t))
    ]
    assert rows == [
        # m1
        (0, 1, False, False),
        (0, 2, True, True),
        (1, 1, False, True),
        (1, 2, False, True),
        (1, 3, False, True),
        # m2
        (0, 1, False, True),
        (0, 2, False, True),
        (1, 1, True, True),
        (1, 2, True, True),
        (1, 3, True, True),
        # m3
        (0, 1, True, True),
        (0, 2, False, True),
        (1, 1, False, False),
        (1, 2, False, False),
        (1, 3, False, False),
    ]
    assert {t.module for t in (t1, t2, t3)} == {"m1", "m2", "m3"}


def test_three_stages_outcome_by_hand() -> None:
    """The same case through the engine's counts: SR 1/5, 5 questions, TP 4, FP 1."""
    from biteask.protocol.engine import simulate_runs
    from biteask.protocol.simulation import end_to_end_stages

    modules = (M1, M2, _m3())
    features = SplitFeatures(
        np.array([[0, 1]], dtype=np.int64),
        2,
        modules,
        (M1_TOLD, M2_TOLD, M3_TOLD),
        (None, M2_AFTER, M3_AFTER),
    )
    stages = end_to_end_stages(features, {m.name: AskBelowHalf() for m in modules})
    (outcome,) = simulate_runs(
        features.layout, [stages], DecayingWorkload(), "test", 3, "end_to_end"
    )
    e = outcome.end_to_end
    assert (e.successes, e.confusion.n, e.n_queries, e.questions) == (1, 5, 5, 5)
    assert e.success_rate == pytest.approx(0.2)
    assert (e.confusion.tp, e.confusion.fp, e.confusion.tn, e.confusion.fn) == (4, 1, 0, 0)
    # Per module: m3 asked once (item 0, t1) and was silently wrong three times.
    m3 = outcome.confusions[2]
    assert (m3.tp, m3.fp, m3.tn, m3.fn) == (0, 1, 1, 3)


def test_a_rule_missing_for_a_module_is_an_error() -> None:
    modules = (M1, M2, _m3())
    features = SplitFeatures(
        np.array([[0, 1]], dtype=np.int64),
        2,
        modules,
        (M1_TOLD, M2_TOLD, M3_TOLD),
        (None, M2_AFTER, M3_AFTER),
    )
    with pytest.raises(ValueError, match="no rule for module m3"):
        simulate_end_to_end(
            features, {"m1": AskBelowHalf(), "m2": AskBelowHalf()}, DecayingWorkload(), "test", 3
        )
    with pytest.raises(ValueError, match="unknown module 'm4'; expected one of m1, m2, m3"):
        features.features("m4")


def test_the_simulated_m3_believes_the_truth_only_when_told_the_right_action() -> None:
    catalog = default_catalog()
    # A margin far past every difficulty: never a systematic error, so what it is told decides.
    sure = {
        "margin": 30.0,
        "temperature": 1.0,
        "call_noise": 0.1,
        "image_noise": 0.0,
        "rest": -8.0,
        "error_margin": 1.0,
        "error_noise": 0.0,
        "error_gain": 0.0,
        "right_margin": 0.0,
    }
    m3 = _m3(sure)
    backend = SimulatedBackend(catalog, seed=3)
    image = next(img for dish in load_dishes(catalog) for img in dish.images)
    target = image.items.index(image.target)
    told = Vocabulary(list(catalog.actions))
    right = told.id(image.target.action)
    wrong = told.id(next(a for a in catalog.actions if a != image.target.action))
    requests = ActionRequests(
        [image],
        np.zeros(4, dtype=np.int64),
        np.full(4, target, dtype=np.int64),
        np.array([right, right, wrong, wrong], dtype=np.int64),
        np.array([0, 1, 0, 1], dtype=np.int64),
        told,
        "simulation",
        m3,
    )
    answers: OutputArrays = backend.select_actions(requests, Vocabulary(list(SIZES)))
    truth = m3.truth(image.target)
    after = SIZES[(SIZES.index(truth) + 1) % len(SIZES)]
    tops = [answers.vocabulary.token(int(i)) for i in answers.top_ids]
    assert tops == [truth, truth, after, after]


def test_a_module_the_profile_does_not_name_takes_the_stated_default() -> None:
    from biteask.backends.simulated.backend import DEFAULT_MODULE_PROFILE

    backend = SimulatedBackend(default_catalog())
    assert backend.module_profile(_m3()) is DEFAULT_MODULE_PROFILE
    assert backend.module_profile(_m3({**vars(DEFAULT_MODULE_PROFILE), "margin": 9.0})).margin == 9


def test_conformal_joint_takes_the_largest_score_of_every_module() -> None:
    from biteask.calibration import ModuleCalibration

    def data(top: list[float]) -> ModuleCalibration:
        confidences = np.array([[c, 100.0 - c] for c in top])
        ids = np.array([[0, 1]] * 3, dtype=np.int64)  # "a" (the truth) first, then "b"
        outputs = OutputArrays(Vocabulary(["a", "b"]), ids, confidences)
        return ModuleCalibration.from_arrays(
            ["i0", "i1", "i2"], outputs, ["a", "a", "a"], np.ones(3, dtype=bool)
        )

    modules = (M1, M2, _m3())
    joint = CalibrationData(
        data([90, 60, 80]), data([70, 95, 80]), data([85, 85, 30]), modules=modules
    )
    rule = ConformalJoint(0.3).fit_bite(joint, "m3")
    # Scores 1 − c/100 of the truth: the largest of the three per instance.
    assert rule.scores_.tolist() == pytest.approx([0.3, 0.4, 0.7])


def test_which_module_refuses_a_pipeline_other_than_the_papers() -> None:
    from biteask.errors import BiteaskInputError

    modules = load_modules(EXAMPLE, default_catalog())
    with pytest.raises(BiteaskInputError, match="which_module plans a bite of m1 and m2 only"):
        ProtocolConfig(rules=("which_module",), modules=modules)
    with pytest.raises(ValueError, match="decides for the paper's m1 and m2 only, not m3"):
        WhichModule().fit_bite(
            CalibrationData(*(None,) * 3, modules=modules),  # type: ignore[arg-type]
            modules[2],
        )
    with pytest.raises(ValueError, match="unknown module 'm3'; expected one of m1, m2"):
        WhichModule().fit_bite(CalibrationData.__new__(CalibrationData), "m3")


def test_truth_is_read_per_food_for_m3() -> None:
    _, _, m3 = load_modules(EXAMPLE, default_catalog())
    assert m3.truth(FoodItem("oatmeal", "scoop")) == "large"


def test_a_three_module_run_ticks_as_many_steps_as_it_announces() -> None:
    from biteask.protocol.run import progress_steps, run_protocol

    catalog = default_catalog()
    modules = load_modules(EXAMPLE, catalog)
    config = ProtocolConfig(rules=("baseline", "rule_1a"), modules=modules)
    ticks: list[int] = []
    result = run_protocol(
        SimulatedBackend(catalog), load_dishes(catalog), catalog, config,
        progress=lambda _label, steps: ticks.append(steps),
    )  # fmt: skip
    # 3 + modules × (sweep of 10 + baseline 1 + a test each) + end to end per rule.
    assert sum(ticks) == progress_steps(config) == 3 + 3 * (10 + 1 + 2) + 2
    assert {key[0] for key in result.results} == {"m1", "m2", "m3"}


def test_the_openai_backend_refuses_a_module_it_has_no_parser_for() -> None:
    from biteask.backends.openai.backend import OpenAIBackend
    from biteask.errors import BiteaskInputError
    from openai_testkit import fast_config

    # No request is sent: the refusal comes while the prompt is built.
    backend = OpenAIBackend(fast_config("http://127.0.0.1:9"), default_catalog(), None)
    try:
        with pytest.raises(BiteaskInputError, match="answers m1 and m2 only, not m3"):
            backend.prompt_template_sha256(_m3())
    finally:
        backend.close()


@pytest.mark.parametrize("chunk_items", [4096, 5])
def test_three_modules_metrics_only_equal_the_run_with_tables(chunk_items: int) -> None:
    """The lean path (chunk by chunk, spilled features) gives a three-module run's numbers."""
    from biteask.protocol.run import run_protocol

    catalog = default_catalog()
    modules = load_modules(EXAMPLE, catalog)
    config = ProtocolConfig(
        rules=("baseline", "rule_2", "conformal_joint"), modules=modules, chunk_items=chunk_items
    )
    dishes = load_dishes(catalog)
    full = run_protocol(SimulatedBackend(catalog, seed=5), dishes, catalog, config)
    lean = run_protocol(
        SimulatedBackend(catalog, seed=5), dishes, catalog, config, keep_tables=False
    )
    assert lean.results == full.results and lean.end_to_end == full.end_to_end
    assert lean.best_epsilon == full.best_epsilon
    assert {key[0] for key in full.results} == {"m1", "m2", "m3"}
    assert lean.calibration.intervals("m3") == full.calibration.intervals("m3")


def test_a_reserved_module_name_is_refused_and_scopes_are_typed() -> None:
    assert {"end_to_end", "holdout", "test", "calibration"} <= RESERVED_MODULE_NAMES
    m3 = next(m for m in load_modules(EXAMPLE, default_catalog()) if m.name == "m3")
    with pytest.raises(ValueError, match="may not be named 'end_to_end'"):
        check_pipeline((M1, M2, replace(m3, name="end_to_end")))
    # A module's scope is never the end-to-end scope, whatever its name.
    assert Scope.of("end_to_end") != END_TO_END
    assert len({Scope.of("end_to_end"), END_TO_END}) == 2
    assert sorted([END_TO_END, Scope.of("m2"), Scope.of("m1")]) == [
        END_TO_END,
        Scope.of("m1"),
        Scope.of("m2"),
    ]


class PlanM2Only(Rule):
    """A bite rule that plans m2's question and never m1's (alone it never asks)."""

    name = "plan_m2_only"
    title = "PLAN M2"
    tags = RuleTags(plans_bite=True)

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(np.zeros(workload.size, dtype=bool), dict(self.common(workload)))

    def plan(
        self,
        m1: TimestepFeatures,
        m2: TimestepFeatures,
        m2_told: TimestepFeatures,
        workload: FloatArray,
    ) -> tuple[BoolArray, BoolArray, dict[str, FloatArray]]:
        n = workload.size
        return np.zeros(n, dtype=bool), np.ones(n, dtype=bool), dict(self.common(workload))


def _hand_features() -> SplitFeatures:
    return SplitFeatures(
        np.array([[0, 1]], dtype=np.int64),
        2,
        (M1, M2, _m3()),
        (M1_TOLD, M2_TOLD, M3_TOLD),
        (None, M2_AFTER, M3_AFTER),
    )


def test_a_bite_rule_plans_the_first_two_of_three_modules_and_m3_keeps_its_own_rule() -> None:
    """m2 follows the plan (it asks at every attempt, where alone it never would); m3, after
    m2 asked, decides by its own rule on the truth-told features: item 0 c*=10 asks at t1 and
    t2 (m1 silently wrong at t1), item 1 c*=60 is silent and wrong at every timestep."""
    rules: dict[str, QueryRule] = {"m1": PlanM2Only(), "m2": PlanM2Only(), "m3": AskBelowHalf()}
    t1, t2, t3 = simulate_end_to_end(_hand_features(), rules, DecayingWorkload(), "test", 3)
    assert t1.queried.tolist() == [False] * 5
    assert t2.queried.tolist() == [True] * 5
    assert [(int(i), int(t)) for i, t in zip(t3.instance, t3.timestep, strict=True)] == [
        (0, 1),
        (0, 2),
        (1, 1),
        (1, 2),
        (1, 3),
    ]
    assert t3.queried.tolist() == [True, True, False, False, False]


def test_a_bite_rule_on_only_one_module_of_the_pair_is_refused() -> None:
    rules: dict[str, QueryRule] = {"m1": AskBelowHalf(), "m2": PlanM2Only(), "m3": AskBelowHalf()}
    with pytest.raises(ValueError, match="plans m1 and m2 together, but only m2 runs one"):
        simulate_end_to_end(_hand_features(), rules, DecayingWorkload(), "test", 3)
