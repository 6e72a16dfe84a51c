"""``expected_cost``: ask iff acting is expected to cost more than asking.

The rule estimates, per decision, the probability p that the module's answer
is wrong, and asks iff

    p · 1 > cost_ratio · (1 + w),

the cost of a failed attempt counted as 1, and a question's cost
``cost_ratio`` when the person is fresh (w = 0), twice that when worn out
(w = 1). ``cost_ratio`` is its knob, swept like ε over
:data:`COST_RATIO_GRID`, from asking every time (0.01) to never (1.0).

**p on a first attempt** is a logistic model of "wrong" on the log-odds the
module's own confidence states, x = log((100 − c*)/c*) (c* clipped to
0.01–99.99 %): logit p = a + b · x, fitted on the module's calibration set by
maximum a posteriori (``scipy.optimize``) under a **prior that the
confidence means what it says**: a ~ N(0, s²) and b ~ N(1, s²), with s =
√(2 / ``prior_strength``) (1 at the default 2). With no data the model is
p = 1 − c*/100; each calibration instance moves it towards what the module
did. Why this prior: m1's calibration set often has no failure at all (its
plates are easy: m1 is right on 99 % of them, against about 70 % of the test
dishes' first attempts), and a model centred on a slope of 0 learns nothing
there; centred on the stated confidence it keeps lower c* riskier, so the
test dishes' c* (median near 63 % for m1 against 99.8 % on calibration) read
as the risk they are. A calibration set of confident failures (m2's) pulls
the slope towards 0 and the intercept up.

**p at a retry** (``failures ≥ 1``) reads what the robot tried
(``repeats_failure``, :mod:`biteask.protocol.tried`). An answer the robot
already acted on at a failed attempt of this item, told the same upstream
answers, failed once: the failure was this module's unless another module of
the bite was at fault, so the rule takes it to be wrong again with probability
``persistence`` and otherwise draws afresh, p = 1 − (1 − p₁)(1 − persistence)
(alone, a repeated answer is wrong for sure; ``persistence`` stays below 1
for the bites where another module failed). A *new* answer after a failure
is a new try: p = p₁, from its own c*. Where the history has no answers
(``repeats_failure`` is None) every retry is taken to repeat: failures
persist (every m2 failure of the paper's Table I lasts all five timesteps;
68–96 % of the simulator's first-attempt failures).

What it does not use, and why: the batch's agreement (s*, σ*), the
conformal set size and what the module upstream decided are not in the
calibration set (one answer per instance, m2 always told the true label), so
no weight for them can be learned there; they are left out rather than given
made-up weights.
"""

from __future__ import annotations

from typing import Any, Self

import numpy as np
from scipy import special

from biteask.calibration import ModuleCalibration
from biteask.errors import BiteaskInputError
from biteask.outputs import FloatArray
from biteask.rules.base import NotFittedError, Rule, RuleTags, TimestepFeatures, Verdicts

#: Cost ratios where first attempts are asked or not: at 0.01 all but the surest
#: ask (p₁ > 0.02 asks even worn out, w = 1); at 0.5 only the riskiest.
FIRST_ATTEMPT_RATIOS: tuple[float, ...] = (0.01, 0.02, 0.03, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)
#: Cost ratios where retries are asked or not: a retry's p ≈ persistence (0.8), so
#: the ratio sets the workload up to which a retry asks (w < p/ratio − 1); at 1.0
#: nothing asks, since p < 1: no question, the baseline.
RETRY_RATIOS: tuple[float, ...] = (0.6, 0.65, 0.7, 0.75, 0.8, 1.0)
#: The cost ratios swept by default (a question's cost, in failed attempts, at w = 0):
#: from asking every time to never asking, so the frontier spans every SR between.
COST_RATIO_GRID: tuple[float, ...] = FIRST_ATTEMPT_RATIOS + RETRY_RATIOS


def _positive(name: str, value: float, upper: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise BiteaskInputError(name, f"must be a number > 0, got {value!r}")
    if upper is not None and value >= upper:
        raise BiteaskInputError(name, f"must be below {upper}, got {value!r}")
    return float(value)


#: A fitted model: (intercept a, slope b) of logit P(wrong) = a + b · x (module doc).
Model = tuple[float, float]
#: Fitted models by (c*, wrong, prior_strength): the model does not depend on
#: cost_ratio, and a study fits the rule once per knob value, module and scope
#: (about a hundred identical fits per seed, most of its time, before this cache).
_MODELS: dict[tuple[bytes, bytes, float], Model] = {}
_MODELS_KEPT = 64


#: Confidences are clipped to this range (percent) before the log-odds: a stated
#: 100 % is not infinitely sure.
C_RANGE = (0.01, 99.99)
#: The prior's standard deviation of the intercept and of the slope (module doc).
PRIOR_SD = 1.0


def stated_log_odds(c_star: FloatArray) -> FloatArray:
    """log((100 − c*)/c*): the log-odds of "wrong" the model's own confidence states."""
    c = np.clip(np.asarray(c_star, dtype=np.float64), *C_RANGE)
    out: FloatArray = np.log((100.0 - c) / c)
    return out


def fit_model(
    c: FloatArray, wrong: np.ndarray[Any, np.dtype[np.bool_]], prior_strength: float
) -> Model:
    """(a, b) of logit P(wrong) = a + b · x on the stated log-odds x, by MAP (module doc).

    >>> fit_model(np.array([]), np.array([], dtype=bool), 2.0)  # no data: the prior's centre
    (0.0, 1.0)
    """
    key = (c.tobytes(), wrong.tobytes(), prior_strength)
    if key in _MODELS:
        return _MODELS[key]
    x = stated_log_odds(c)
    y = wrong.astype(np.float64)
    centre = np.array([0.0, 1.0])
    precision = prior_strength / 2.0  # 1 / s²

    def loss(theta: FloatArray) -> tuple[float, FloatArray]:
        z = theta[0] + theta[1] * x
        residual = special.expit(z) - y
        penalty = theta - centre
        value = float(np.sum(np.logaddexp(0.0, z) - y * z) + precision * penalty @ penalty / 2)
        gradient = np.array([residual.sum(), residual @ x]) + precision * penalty
        return value, gradient

    # Imported here: scipy.optimize would add ~0.3 s to every CLI start.
    from scipy import optimize

    found = optimize.minimize(loss, centre, jac=True, method="L-BFGS-B")
    if len(_MODELS) >= _MODELS_KEPT:
        _MODELS.clear()
    _MODELS[key] = (float(found.x[0]), float(found.x[1]))
    return _MODELS[key]


def first_attempt_p(model: Model, c_star: FloatArray) -> FloatArray:
    """P(wrong) at a first attempt under a :func:`fit_model` model, per instance.

    >>> first_attempt_p((0.0, 1.0), np.array([90.0, 50.0])).round(6).tolist()
    [0.1, 0.5]
    """
    intercept, slope = model
    p: FloatArray = special.expit(intercept + slope * stated_log_odds(c_star))
    return p


class ExpectedCost(Rule):
    """Ask iff P(wrong) > cost_ratio · (1 + w); P(wrong) learned on calibration (module doc)."""

    name = "expected_cost"
    title = "EXPECTED COST"
    colour = "magenta"
    marker = "*"
    tags = RuleTags(knob="cost_ratio", knob_grid=COST_RATIO_GRID, knob_asks_more="smaller")
    #: (a, b): logit P(wrong) = a + b · log((100 − c*)/c*).
    model_: Model

    def __init__(
        self, cost_ratio: float = 0.2, persistence: float = 0.8, prior_strength: float = 2.0
    ) -> None:
        self.cost_ratio = _positive("cost_ratio", cost_ratio)
        self.persistence = _positive("persistence", persistence, upper=1.0)
        self.prior_strength = _positive("prior_strength", prior_strength)

    def fit(self, calibration: ModuleCalibration) -> Self:
        """The logistic model of "wrong" on the stated log-odds, under its prior (module doc)."""
        c = np.asarray(calibration.outputs.top_confidences, dtype=np.float64)
        wrong = ~np.asarray(calibration.identified, dtype=bool)
        self.model_ = fit_model(c, wrong, self.prior_strength)
        return self

    def fitted_model(self) -> Model:
        """The fitted (a, b), or :class:`NotFittedError`."""
        try:
            return self.model_
        except AttributeError:
            raise NotFittedError(
                f"{self.name} is not fitted: call fit(calibration) first"
            ) from None

    def first_attempt(self, features: TimestepFeatures) -> FloatArray:
        """P(wrong) of an answer seen afresh: the model on the first trial's c*."""
        return first_attempt_p(self.fitted_model(), features.c_star)

    def p_wrong(self, features: TimestepFeatures) -> FloatArray:
        """P(the module's answer is wrong) per instance (first attempt, then the retry prior)."""
        first = self.first_attempt(features)
        if features.failures is None:
            return first
        retry = features.failures >= 1
        if features.repeats_failure is not None:
            retry = retry & features.repeats_failure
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
