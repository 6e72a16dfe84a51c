"""The paper's querying rules (Section III-B) and two bounds, as rule classes.

* ``NeverQuery`` — the paper's baseline: never asks.
* ``AlwaysQuery`` — asks every time (an upper bound on success, the worst workload).
* ``Rule1a`` — asks iff (c* ∉ I_TopConf or c* ∈ I_SecondTopConf) and w < ε.
* ``Rule1b`` — the same with c̄*, the mean top confidence over the batch.
* ``Rule2`` — asks iff G > w·ε, G = (s+ + σ+) − (s* − σ*).
"""

from __future__ import annotations

from typing import Self

import numpy as np

from biteask.calibration import ConfidenceIntervals, ModuleCalibration, in_closed
from biteask.outputs import FloatArray
from biteask.rules.base import (
    NotFittedError,
    Rule,
    RuleTags,
    TimestepFeatures,
    Verdicts,
    check_epsilon,
)


class NeverQuery(Rule):
    """The paper's baseline: never ask the person.

    >>> from biteask.outputs import Candidate, ModuleOutput
    >>> NeverQuery().decide([ModuleOutput((Candidate("tofu", 30.0),))], 0.2).queried
    False
    """

    name = "baseline"
    title = "BASELINE"
    colour = "grey"
    marker = "s"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Nobody asks."""
        return Verdicts(
            np.zeros(len(workload), dtype=bool),
            {"c_star": features.c_star, **self.common(workload)},
        )


class AlwaysQuery(Rule):
    """Ask every time: the best success rate at the highest workload."""

    name = "always"
    title = "ALWAYS"
    colour = "black"
    marker = "D"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Everybody asks."""
        return Verdicts(
            np.ones(len(workload), dtype=bool),
            {"c_star": features.c_star, **self.common(workload)},
        )


class Rule1a(Rule):
    """Query iff (c* ∉ I_TopConf or c* ∈ I_SecondTopConf) and w < ε.

    The intervals are learned by :meth:`fit` from the module's calibration
    data (``intervals_``), or given at construction. With the paper's m1
    intervals (I_TopConf = [81.11, 106.13]):

    >>> from biteask.outputs import Candidate, ModuleOutput
    >>> rule = Rule1a(ConfidenceIntervals(93.62, 12.51, 5.82, 11.66), epsilon=0.40)
    >>> rule.decide([ModuleOutput((Candidate("banana", 81.10),))], workload=0.35).queried
    True
    >>> rule.decide([ModuleOutput((Candidate("banana", 81.12),))], workload=0.35).queried
    False
    """

    name = "rule_1a"
    title = "RULE 1A"
    colour = "tab:blue"
    marker = "o"
    tags = RuleTags(takes_epsilon=True, epsilon_elementwise=True)
    intervals_: ConfidenceIntervals

    def __init__(
        self, intervals: ConfidenceIntervals | None = None, epsilon: float | None = None
    ) -> None:
        if epsilon is None:
            raise ValueError(f"{self.name} needs epsilon")
        self.epsilon = check_epsilon(epsilon)
        if intervals is not None:
            self.intervals_ = intervals

    def get_params(self) -> dict[str, object]:
        """ε, and the intervals when they were given (not learned)."""
        return {"intervals": self.__dict__.get("intervals_"), "epsilon": self.epsilon}

    def fit(self, calibration: ModuleCalibration) -> Self:
        """I_TopConf and I_SecondTopConf of the module's calibration data."""
        self.intervals_ = calibration.intervals
        return self

    @property
    def intervals(self) -> ConfidenceIntervals:
        """The fitted intervals (``intervals_``)."""
        try:
            return self.intervals_
        except AttributeError:
            raise NotFittedError(
                f"{self.name} has no calibration intervals: call fit(calibration) first"
            ) from None

    def _confidence(self, features: TimestepFeatures) -> tuple[str, FloatArray]:
        return "c_star", features.c_star

    def decide_many(
        self, features: TimestepFeatures, workload: FloatArray, epsilon: FloatArray | None = None
    ) -> Verdicts:
        """Atypical confidence (outside I_TopConf or inside I_SecondTopConf) and w < ε.

        ``epsilon`` (per instance) stands for ``self.epsilon`` in a merged ε sweep.
        """
        key, confidence = self._confidence(features)
        intervals = self.intervals
        atypical = ~in_closed(confidence, intervals.top_interval) | in_closed(
            confidence, intervals.second_interval
        )
        threshold = self.epsilon if epsilon is None else epsilon
        assert threshold is not None
        queried = atypical & (workload < threshold)
        return Verdicts(queried, {key: confidence, **self.common(workload, epsilon)})


class Rule1b(Rule1a):
    """Rule 1a on c̄*, the mean top confidence over N_batch trials."""

    name = "rule_1b"
    title = "RULE 1B"
    colour = "tab:orange"
    marker = "^"
    tags = RuleTags(uses_batch=True, takes_epsilon=True, epsilon_elementwise=True)

    def _confidence(self, features: TimestepFeatures) -> tuple[str, FloatArray]:
        return "c_bar_star", features.c_bar_star


class Rule2(Rule):
    """Query iff G > w·ε, with G = (s+ + σ+) − (s* − σ*) over N_batch trials.

    Eight trials agree and two disagree: s* = 0.8, σ* = 0.4, s+ = 0.2, σ+ = 0.4,
    so G = 0.6 − 0.4 = 0.2.

    >>> from biteask.outputs import Candidate, ModuleOutput
    >>> a = ModuleOutput((Candidate("skewer", 80.0), Candidate("scoop", 15.0)))
    >>> b = ModuleOutput((Candidate("scoop", 55.0), Candidate("skewer", 40.0)))
    >>> d = Rule2(epsilon=0.5).decide([a] * 8 + [b] * 2, workload=0.3)
    >>> d.queried, round(d.quantities["G"], 6)
    (True, 0.2)
    """

    name = "rule_2"
    title = "RULE 2"
    colour = "tab:green"
    marker = "v"
    # It asks where G > w·ε: a larger ε asks less.
    tags = RuleTags(
        uses_batch=True, takes_epsilon=True, epsilon_elementwise=True, knob_asks_more="smaller"
    )

    def __init__(self, epsilon: float | None = None) -> None:
        if epsilon is None:
            raise ValueError(f"{self.name} needs epsilon")
        self.epsilon = check_epsilon(epsilon)

    def decide_many(
        self, features: TimestepFeatures, workload: FloatArray, epsilon: FloatArray | None = None
    ) -> Verdicts:
        """The success-rate gap against w·ε (``epsilon`` per instance in a merged sweep)."""
        gap = features.gap
        threshold = self.epsilon if epsilon is None else epsilon
        assert threshold is not None
        queried = gap > np.round(workload * threshold, 12)
        return Verdicts(queried, {"G": gap, **self.common(workload, epsilon)})
