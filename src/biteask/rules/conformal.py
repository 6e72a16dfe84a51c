"""Split conformal querying, per module and for the whole bite (beyond the paper).

As KnowNo does for LLM planners (Ren et al., CoRL 2023), a module's answer
becomes a *prediction set*, calibrated so that it holds the truth with
probability ≥ 1 − α, and the robot asks iff that set is not one candidate:

* the score of a calibration instance is 1 − c/100, where c is the model's
  confidence in the true label or action (0 when the truth is not among its
  candidates);
* q̂ is the ⌈(n+1)(1−α)⌉/n empirical quantile of the n calibration scores,
  that is the k-th smallest score with k = ⌈(n+1)(1−α)⌉; when k > n, q̂ = 1;
* the set holds every label whose score is ≤ q̂: every candidate with
  confidence ≥ 100·(1 − q̂), and, when q̂ = 1, every label of the answer
  space (a label that is no candidate has confidence 0, score 1);
* ask iff the set does not hold exactly one candidate.

On data exchangeable with the calibration set, the set holds the truth with
probability ≥ 1 − α, so the share of decisions that act alone *and* are wrong
is ≤ α. α may depend on the workload through a non-decreasing schedule α(w)
(:class:`AlphaSchedule`); the guarantee then holds at the schedule's largest
α. ``docs/rules.md`` says what the guarantee does and does not cover.

:class:`ConformalJoint` calibrates one q̂ for the whole bite: the score of a
calibration instance is the larger of its m1 and m2 scores, so both sets hold
their truths together with probability ≥ 1 − α.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import Self

import numpy as np

from biteask.calibration import CalibrationData, ModuleCalibration
from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.rules.base import (
    NotFittedError,
    PredictionSet,
    Rule,
    RuleTags,
    TimestepFeatures,
    Verdicts,
)
from biteask.spec import Module

#: Slack for score ≤ q̂: confidences have two decimals and 1 − c/100 is
#: computed in floating point.
SCORE_TOLERANCE = 1e-9
#: The issue's default α.
DEFAULT_ALPHA = 0.1


def _check_alpha(alpha: float, where: str) -> float:
    if not (isinstance(alpha, int | float) and 0.0 < float(alpha) < 1.0):
        raise BiteaskInputError(where, f"α must be in (0, 1), got {alpha!r}")
    return float(alpha)


@dataclass(frozen=True)
class AlphaSchedule:
    """α(w): ``base`` below the first step, then each step's α from its workload on.

    The steps are ``(w_from, α)`` pairs with w_from increasing and α
    non-decreasing (never below ``base``): a tired person is asked less, never
    more. A constant α is a schedule with no steps.

    >>> s = AlphaSchedule.parse("0.05", "0.4:0.1,0.6:0.2")
    >>> s.alphas(np.array([0.2, 0.4, 0.59, 0.9])).tolist(), s.max_alpha, s.describe()
    ([0.05, 0.1, 0.1, 0.2], 0.2, '0.05; 0.1 from w = 0.4; 0.2 from w = 0.6')
    """

    base: float = DEFAULT_ALPHA
    steps: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        _check_alpha(self.base, "--alpha")
        previous_w, previous_alpha = -math.inf, self.base
        for w_from, alpha in self.steps:
            _check_alpha(alpha, "--alpha-schedule")
            if not 0.0 <= w_from <= 1.0 or w_from <= previous_w:
                raise BiteaskInputError(
                    "--alpha-schedule", "workloads must rise within [0, 1] (W:ALPHA,W:ALPHA,…)"
                )
            if alpha < previous_alpha:
                raise BiteaskInputError(
                    "--alpha-schedule",
                    f"α must not fall as the workload rises ({alpha:g} after {previous_alpha:g})",
                )
            previous_w, previous_alpha = w_from, alpha

    @classmethod
    def parse(cls, alpha: str | float, schedule: str | None = None) -> AlphaSchedule:
        """The schedule of ``--alpha A`` and ``--alpha-schedule "W:A,W:A"`` (may be empty)."""
        try:
            base = float(alpha)
        except ValueError:
            raise BiteaskInputError("--alpha", f"expected a number, got {alpha!r}") from None
        steps: list[tuple[float, float]] = []
        for part in (schedule or "").split(","):
            if not part.strip():
                continue
            found = re.fullmatch(r"\s*([0-9.]+)\s*:\s*([0-9.]+)\s*", part)
            if found is None:
                raise BiteaskInputError(
                    "--alpha-schedule", f"expected W:ALPHA (as 0.4:0.2), got {part.strip()!r}"
                )
            steps.append((float(found.group(1)), float(found.group(2))))
        return cls(base, tuple(steps))

    def alphas(self, workload: FloatArray) -> FloatArray:
        """α(w) per lane."""
        out = np.full(np.shape(workload), self.base, dtype=np.float64)
        for w_from, alpha in self.steps:
            out = np.where(workload >= w_from - SCORE_TOLERANCE, alpha, out)
        return out

    @property
    def max_alpha(self) -> float:
        """The largest α the schedule reaches: the level the guarantee holds at."""
        return self.steps[-1][1] if self.steps else self.base

    def describe(self) -> str:
        """Plain words for reports (``0.1``, or ``0.05; 0.1 from w = 0.4``)."""
        parts = [f"{self.base:g}"] + [f"{a:g} from w = {w:g}" for w, a in self.steps]
        return "; ".join(parts)


def conformal_quantile(scores: FloatArray, alpha: FloatArray | float) -> FloatArray:
    """q̂ per α: the k-th smallest of ``scores``, k = ⌈(n+1)(1−α)⌉; 1 where k > n.

    (n+1)(1−α) is rounded to 9 decimals before the ceiling, so that 10 · 0.9
    is 9, not 9.000000000000002. Scores lie in [0, 1], so q̂ = 1 is a set of
    every label, as an infinite q̂ would be.

    Four scores, sorted 0.0, 0.1, 0.2, 0.3: α = 0.1 gives k = ⌈4.5⌉ = 5 > 4, so
    q̂ = 1; α = 0.2, k = ⌈4.0⌉ = 4: 0.3; α = 0.4, k = ⌈3.0⌉ = 3: 0.2.

    >>> conformal_quantile(np.array([0.3, 0.1, 0.2, 0.0]), np.array([0.1, 0.2, 0.4])).tolist()
    [1.0, 0.3, 0.2]
    """
    ordered = np.sort(np.asarray(scores, dtype=np.float64))
    n = ordered.size
    if n == 0:
        raise ValueError("conformal calibration needs at least one calibration score")
    k = np.ceil(np.round((n + 1) * (1.0 - np.asarray(alpha, dtype=np.float64)), 9)).astype(int)
    result: FloatArray = np.where(k > n, 1.0, ordered[np.clip(k, 1, n) - 1])
    return result


class Conformal(Rule):
    """Ask iff the split-conformal prediction set of the module's answer is not one candidate.

    Fitted on the module's calibration scores; α(w) from ``alpha`` (a number
    or an :class:`AlphaSchedule`). Looks at the first trial of a timestep.
    It returns its prediction set (``Verdicts.prediction_set``); whether the
    set holds the truth (``covered``) is the engine's to say.
    """

    name = "conformal"
    title = "CONFORMAL"
    colour = "tab:red"
    marker = "*"
    tags = RuleTags(
        uses_candidates=True, takes_alpha=True, first_step_metrics=("covered", "set_size")
    )
    scores_: FloatArray
    n_labels_: int

    def __init__(self, alpha: AlphaSchedule | float = DEFAULT_ALPHA) -> None:
        self.alpha = alpha if isinstance(alpha, AlphaSchedule) else AlphaSchedule(alpha)

    @property
    def schedule(self) -> AlphaSchedule:
        """α(w), the ``alpha`` parameter as a schedule."""
        return self.alpha

    def fit(self, calibration: ModuleCalibration) -> Self:
        """The calibration scores 1 − c/100 of the module (every calibration instance)."""
        self.scores_ = calibration.truth_scores
        self.n_labels_ = len(calibration.outputs.vocabulary)
        return self

    def q_hat(self, alpha: FloatArray | float) -> FloatArray:
        """q̂ at ``alpha`` from the fitted scores."""
        try:
            scores = self.scores_
        except AttributeError:
            raise NotFittedError(f"{self.name} has no calibration scores: call fit first") from None
        return conformal_quantile(scores, alpha)

    def lane_q_hat(self, alpha: FloatArray, features: TimestepFeatures) -> FloatArray:
        """q̂ of each instance being decided (the same calibration for every one here)."""
        return self.q_hat(alpha)

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Ask iff the set {candidates with score ≤ q̂(α(w))} is not exactly one candidate."""
        if features.candidates is None:
            raise ValueError(f"{self.name} needs the candidates' confidences (uses_candidates)")
        alpha = self.schedule.alphas(workload)
        q_hat = self.lane_q_hat(alpha, features)
        limit = q_hat + SCORE_TOLERANCE
        # A missing candidate (NaN) has no score: it is never in the set.
        scores = 1.0 - np.nan_to_num(features.candidates, nan=-np.inf) / 100.0
        members = scores <= limit[:, None]
        size = members.sum(axis=-1).astype(np.float64)
        # q̂ = 1 admits every label, candidate or not (a label that is no
        # candidate has score 1).
        size = np.where(q_hat >= 1.0 - SCORE_TOLERANCE, float(max(self.n_labels_, 2)), size)
        quantities = {"c_star": features.c_star, "q_hat": q_hat, "alpha": alpha, "set_size": size}
        return Verdicts(
            size != 1,
            {**quantities, **self.common(workload)},
            PredictionSet(members, limit >= 1.0),
        )


class ConformalJoint(Conformal):
    """One calibration for the whole bite: score = max of every module's (m1's and m2's) scores.

    Each module asks iff its own set (at the joint q̂) is not one candidate, so
    the robot acts alone only when both sets are single, and the share of
    bites done alone and wrong is ≤ α.
    """

    name = "conformal_joint"
    title = "CONFORMAL JOINT"
    colour = "tab:brown"
    marker = "X"
    tags = replace(Conformal.tags, fits_bite=True)

    def fit(self, calibration: ModuleCalibration) -> Self:
        """Refused: the joint rule is fitted on both modules (:meth:`fit_bite`)."""
        raise ValueError(f"{self.name} is fitted on both modules: call fit_bite(data, module)")

    def fit_bite(self, calibration: CalibrationData, module: Module | str) -> Self:
        """The largest of every module's score per calibration instance; ``module``'s answers."""
        scores = [calibration.of(m).truth_scores for m in calibration.modules]
        if len({s.size for s in scores}) != 1:
            names = ", ".join(m.name for m in calibration.modules)
            raise ValueError(f"the calibration scores of {names} do not pair up")
        self.scores_ = np.maximum.reduce(scores)
        self.n_labels_ = len(calibration.of(module).outputs.vocabulary)
        return self


class ConformalOnline(Conformal):
    """``conformal`` whose calibration set takes in the person's answers over a rolling window.

    Each meal (``features.meal``) starts from the module's n calibration
    scores; every answer the person gives (score 1 − c/100 of the model's
    confidence c in it) replaces the oldest score, so the window stays n
    long. **No guarantee**: the answers that join are those the rule chose to
    ask about, so the window is no longer exchangeable with new items.
    """

    name = "conformal_online"
    title = "CONFORMAL ONLINE"
    colour = "tab:cyan"
    marker = "p"
    #: The engine calls :meth:`learn` after each decision.
    tags = replace(Conformal.tags, learns_online=True)
    windows_: FloatArray
    oldest_: IntArray

    def fit(self, calibration: ModuleCalibration) -> Self:
        """The calibration scores, and no meal begun yet."""
        super().fit(calibration)
        self.windows_ = np.zeros((0, self.scores_.size))
        self.oldest_ = np.zeros(0, dtype=np.int64)
        return self

    def _grow(self, meals: IntArray) -> None:
        """A window per meal up to the largest seen, each starting as the calibration set."""
        missing = int(meals.max(initial=-1)) + 1 - len(self.oldest_)
        if missing > 0:
            fresh = np.tile(self.scores_, (missing, 1))
            self.windows_ = np.concatenate([self.windows_, fresh])
            self.oldest_ = np.concatenate([self.oldest_, np.zeros(missing, dtype=np.int64)])

    def lane_q_hat(self, alpha: FloatArray, features: TimestepFeatures) -> FloatArray:
        """q̂ of each instance's meal window (without meals: the calibration set's)."""
        meals = features.meal
        if meals is None:
            return self.q_hat(alpha)
        self._grow(meals)
        ordered = np.sort(self.windows_[meals], axis=1)
        n = ordered.shape[1]
        k = np.ceil(np.round((n + 1) * (1.0 - np.asarray(alpha)), 9)).astype(int)
        picked = ordered[np.arange(meals.size), np.clip(k, 1, n) - 1]
        result: FloatArray = np.where(k > n, 1.0, picked)
        return result

    def learn(
        self, features: TimestepFeatures, queried: BoolArray, answer_confidence: FloatArray
    ) -> None:
        """The answers of this step join their meals' windows (the oldest score leaves).

        ``answer_confidence``: per instance, the model's first-trial confidence
        in the person's answer (read only where ``queried``).
        """
        if features.meal is None or not queried.any():
            return
        self._grow(features.meal)
        asked = features.meal[queried]
        self.windows_[asked, self.oldest_[asked]] = 1.0 - answer_confidence[queried] / 100.0
        self.oldest_[asked] = (self.oldest_[asked] + 1) % self.windows_.shape[1]
