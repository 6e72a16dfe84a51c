"""``expected_cost``: ask iff acting is expected to cost more than asking.

The rule estimates, per decision, the probability p that the module's answer
is wrong, and asks iff

    p · 1 > cost_ratio · (1 + w),

the cost of a failed attempt counted as 1, and a question's cost
``cost_ratio`` when the person is fresh (w = 0), twice that when worn out
(w = 1). ``cost_ratio`` is its knob, swept like ε over
:data:`COST_RATIO_GRID`, from asking every time (0.01) to never (1.0).

**p on a first attempt** is a logistic regression of "wrong" on c*,
standardised on the module's calibration set (scikit-learn's
``LogisticRegression``, L2 with C = 1: a unit Gaussian prior on the slope), with a
**Laplace prior on the base rate**: ``prior_strength`` pseudo-instances, half
wrong and half right, at the calibration set's mean c*. A calibration set
without any failure (m1's often has none) then gives p ≈ (0 + 1)/(n + 2) at
its mean c*, never 0, and a set of failures only never 1.

**p at a retry** (``failures ≥ 1``): failures persist (every m2 failure of
the paper's Table I lasts all five timesteps; 68–96 % of the simulator's
first-attempt failures), so the rule takes the failure to persist with
probability ``persistence`` and otherwise draws afresh:
p = 1 − (1 − p₁)(1 − persistence).

What it does not use, and why: the batch's agreement (s*, σ*), the
conformal set size and what the module upstream decided are not in the
calibration set (one answer per instance, m2 always told the true label), so
no weight for them can be learned there; they are left out rather than given
made-up weights.
"""

from __future__ import annotations

from typing import Any, Self

import numpy as np

from biteask.calibration import ModuleCalibration
from biteask.errors import BiteaskInputError
from biteask.outputs import FloatArray
from biteask.rules.base import NotFittedError, Rule, RuleTags, TimestepFeatures, Verdicts

#: Cost ratios where first attempts are asked or not: p₁ is small (m1's calibration
#: set often has no failure, so p₁ ≈ 1/(n + 2): 0.025 for 38 right answers), and
#: 0.01 is below p₁/2, so every first attempt asks even worn out (w = 1): SR 1.
FIRST_ATTEMPT_RATIOS: tuple[float, ...] = (0.01, 0.02, 0.03, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)
#: Cost ratios where retries are asked or not: a retry's p ≈ persistence (0.8), so
#: the ratio sets the workload up to which a retry asks (w < p/ratio − 1); at 1.0
#: nothing asks, since p < 1: no question, the baseline.
RETRY_RATIOS: tuple[float, ...] = (0.6, 0.65, 0.7, 0.75, 0.8, 1.0)
#: The cost ratios swept by default (a question's cost, in failed attempts, at w = 0):
#: from asking every time to never asking, so the frontier spans every SR between.
COST_RATIO_GRID: tuple[float, ...] = FIRST_ATTEMPT_RATIOS + RETRY_RATIOS


def _logistic() -> Any:
    """scikit-learn's LogisticRegression (the ``learn`` extra), or a clear error."""
    try:
        from sklearn.linear_model import LogisticRegression  # type: ignore[import-untyped]
    except ImportError:
        raise BiteaskInputError(
            "--rules", "expected_cost needs scikit-learn: pip install 'biteask[learn]'"
        ) from None
    return LogisticRegression


def _positive(name: str, value: float, upper: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise BiteaskInputError(name, f"must be a number > 0, got {value!r}")
    if upper is not None and value >= upper:
        raise BiteaskInputError(name, f"must be below {upper}, got {value!r}")
    return float(value)


#: Fitted models by (c*, wrong, prior_strength): the model does not depend on
#: cost_ratio, and a study fits the rule once per knob value, module and scope
#: (about a hundred identical fits per seed, most of its time, before this cache).
_MODELS: dict[tuple[bytes, bytes, float], tuple[float, float, float, float]] = {}
_MODELS_KEPT = 64


def fit_model(
    c: FloatArray, wrong: np.ndarray[Any, np.dtype[np.bool_]], prior_strength: float
) -> tuple[float, float, float, float]:
    """(intercept, slope, centre, scale) of the logistic model of "wrong" on c* (module doc)."""
    key = (c.tobytes(), wrong.tobytes(), prior_strength)
    if key in _MODELS:
        return _MODELS[key]
    # c* standardised on the calibration set, so that C = 1 is the usual unit prior.
    centre = float(c.mean()) if len(c) else 50.0
    scale = float(c.std()) if len(c) and c.std() > 0 else 1.0
    half = prior_strength / 2.0
    features = np.concatenate([(c - centre) / scale, [0.0, 0.0]])[:, None]
    labels = np.concatenate([wrong, [True, False]]).astype(int)
    weights = np.concatenate([np.ones(len(c)), [half, half]])
    model = _logistic()(C=1.0).fit(features, labels, sample_weight=weights)
    if len(_MODELS) >= _MODELS_KEPT:
        _MODELS.clear()
    _MODELS[key] = (float(model.intercept_[0]), float(model.coef_[0, 0]), centre, scale)
    return _MODELS[key]


def first_attempt_p(model: tuple[float, float, float, float], c_star: FloatArray) -> FloatArray:
    """P(wrong) at a first attempt under a :func:`fit_model` model, per instance."""
    intercept, slope, centre, scale = model
    logit = intercept + slope * (c_star - centre) / scale
    p: FloatArray = 1.0 / (1.0 + np.exp(-logit))
    return p


class ExpectedCost(Rule):
    """Ask iff P(wrong) > cost_ratio · (1 + w); P(wrong) learned on calibration (module doc)."""

    name = "expected_cost"
    title = "EXPECTED COST"
    colour = "tab:pink"
    marker = "*"
    tags = RuleTags(knob="cost_ratio", knob_grid=COST_RATIO_GRID)
    #: (intercept, slope, centre, scale): logit P(wrong) = intercept + slope·(c* − centre)/scale.
    model_: tuple[float, float, float, float]

    def __init__(
        self, cost_ratio: float = 0.2, persistence: float = 0.8, prior_strength: float = 2.0
    ) -> None:
        self.cost_ratio = _positive("cost_ratio", cost_ratio)
        self.persistence = _positive("persistence", persistence, upper=1.0)
        self.prior_strength = _positive("prior_strength", prior_strength)

    def fit(self, calibration: ModuleCalibration) -> Self:
        """The logistic model of "wrong" on c*/100, with the base-rate prior (module doc)."""
        c = np.asarray(calibration.outputs.top_confidences, dtype=np.float64)
        wrong = ~np.asarray(calibration.identified, dtype=bool)
        self.model_ = fit_model(c, wrong, self.prior_strength)
        return self

    def p_wrong(self, features: TimestepFeatures) -> FloatArray:
        """P(the module's answer is wrong) per instance (first attempt, then the retry prior)."""
        try:
            model = self.model_
        except AttributeError:
            raise NotFittedError(
                f"{self.name} is not fitted: call fit(calibration) first"
            ) from None
        first = first_attempt_p(model, features.c_star)
        if features.failures is None:
            return first
        retry = features.failures >= 1
        persisted: FloatArray = 1.0 - (1.0 - first) * (1.0 - self.persistence)
        return np.where(retry, persisted, first)

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Asks where p · 1 > cost_ratio · (1 + w); logs p_wrong and cost_ask."""
        p = self.p_wrong(features)
        cost_ask = self.cost_ratio * (1.0 + workload)
        quantities = {
            "c_star": features.c_star,
            "p_wrong": p,
            "cost_ask": cost_ask,
            "cost_ratio": np.full(workload.shape, self.cost_ratio),
        }
        return Verdicts(p > cost_ask, {**quantities, **self.common(workload)})
