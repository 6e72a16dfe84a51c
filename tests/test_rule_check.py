"""``check_rule``: every built-in rule passes it, and a rule broken in one way fails that check."""

from __future__ import annotations

from pathlib import Path
from typing import Self

import numpy as np
import pytest

from biteask.calibration import CalibrationData, ModuleCalibration
from biteask.outputs import FloatArray
from biteask.rules import (
    BUILTIN_RULES,
    CHECKS,
    NotFittedError,
    Rule,
    Rule1a,
    Rule2,
    RuleCheckError,
    RuleTags,
    TimestepFeatures,
    Verdicts,
    check_rule,
    tags_of,
)
from biteask.rules.check import default_calibration

EXAMPLE = Path(__file__).parents[1] / "examples" / "ask_at_retry_rule.py"


@pytest.fixture(scope="module")
def data() -> CalibrationData:
    return default_calibration(0)


@pytest.mark.parametrize("module", ["m1", "m2"])
@pytest.mark.parametrize("name", sorted(BUILTIN_RULES))
def test_every_built_in_rule_passes(name: str, module: str, data: CalibrationData) -> None:
    passed = check_rule(BUILTIN_RULES[name], data, module=module)
    expected = CHECKS if tags_of(BUILTIN_RULES[name]).epsilon_elementwise else CHECKS[:-1]
    assert passed == expected


def test_the_example_rule_passes(data: CalibrationData) -> None:
    assert "one_equals_many" in check_rule(f"{EXAMPLE}:AskAtRetry", data)


class _Base(Rule):
    title = "BROKEN"
    colour = "black"


class HiddenParameter(_Base):
    """Keeps its constructor's argument under another name: clone() cannot rebuild it."""

    name = "broken_params"

    def __init__(self, threshold: float = 50.0) -> None:
        self._limit = threshold

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(features.c_star < self._limit, self.common(workload))


class DecidesUnfitted(_Base):
    """Learns a threshold in fit, but decides without it (a default) before fit."""

    name = "broken_before_fit"
    limit_: float = 50.0

    def fit(self, calibration: ModuleCalibration) -> Self:
        self.limit_ = float(np.mean(calibration.intervals.top_interval))
        return self

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(features.c_star < self.limit_, self.common(workload))


class IntVerdicts(_Base):
    """Returns its verdicts as 0/1 integers."""

    name = "broken_shapes"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts((features.c_star < 50).astype(np.int64), self.common(workload))


class Mutates(_Base):
    """Rounds the confidences it was given, in place."""

    name = "broken_mutation"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        np.round(features.c_star, out=features.c_star)
        return Verdicts(features.c_star < 50.0, self.common(workload))


class CountsTheBatch(_Base):
    """Asks iff more than one instance is decided at once: one ≠ many."""

    name = "broken_one_many"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(np.full(len(workload), len(workload) > 1), self.common(workload))


class IgnoresLaneEpsilon(Rule2):
    """Tagged elementwise, but reads only ``self.epsilon``: a merged sweep goes wrong."""

    name = "broken_sweep"
    tags = RuleTags(uses_batch=True, takes_epsilon=True, epsilon_elementwise=True)

    def decide_many(
        self, features: TimestepFeatures, workload: FloatArray, epsilon: FloatArray | None = None
    ) -> Verdicts:
        return super().decide_many(features, workload)


@pytest.mark.parametrize(
    ("rule", "check"),
    [
        (HiddenParameter, "params"),
        (DecidesUnfitted, "before_fit"),
        (IntVerdicts, "shapes"),
        (Mutates, "not_mutated"),
        (CountsTheBatch, "one_equals_many"),
        (IgnoresLaneEpsilon, "merged_sweep"),
    ],
    ids=lambda v: v if isinstance(v, str) else v.__name__,
)
def test_a_broken_rule_fails_its_check(rule: type[Rule], check: str, data: CalibrationData) -> None:
    with pytest.raises(RuleCheckError) as info:
        check_rule(rule, data)
    assert info.value.check == check
    assert rule.name in str(info.value) and repr(check) in str(info.value)


def test_a_rule_2_subclass_reading_epsilon_in_an_if_is_not_merged(data: CalibrationData) -> None:
    # It writes its own decide_many without tags: its inherited promise of
    # elementwise ε is dropped, so the engine decides each ε with its own rule.
    class Cautious(Rule2):
        name = "cautious"

        def decide_many(  # type: ignore[override]  # the old way
            self, features: TimestepFeatures, workload: FloatArray
        ) -> Verdicts:
            if self.epsilon is not None and self.epsilon > 0.3:
                return Verdicts(np.ones(len(workload), dtype=bool), self.common(workload))
            return super().decide_many(features, workload)

    assert tags_of(Cautious).epsilon_elementwise is False
    assert tags_of(Cautious).uses_batch is True
    assert check_rule(Cautious, data) == CHECKS[:-1]


def test_old_style_flags_still_make_tags() -> None:
    class Old(_Base):
        name = "old_style"
        uses_batch = True
        takes_epsilon = True

        def __init__(self, epsilon: float = 0.5) -> None:
            self.epsilon = epsilon

        def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
            return Verdicts(workload < (self.epsilon or 0), self.common(workload))

    assert tags_of(Old) == RuleTags(uses_batch=True, takes_epsilon=True)


def test_clone_takes_new_parameters() -> None:
    rule = Rule2(epsilon=0.2)
    assert rule.get_params() == {"epsilon": 0.2}
    assert rule.clone(epsilon=0.4).epsilon == 0.4 and rule.epsilon == 0.2
    with pytest.raises(NotFittedError):
        Rule1a(epsilon=0.3).intervals  # noqa: B018 (the property raises)
