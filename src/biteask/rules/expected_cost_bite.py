"""``expected_cost_bite``: expected_cost with the whole bite in view (end to end).

End to end a bite fails if either module acts and is wrong, and after a
failed attempt :class:`~biteask.rules.expected_cost.ExpectedCost` on each
module takes *its own* repeated answer to be wrong again with probability
``persistence`` — so both modules ask at a retry, though one of them was
usually right. This rule decides each module in turn, each time for the
least expected cost of the whole bite:

* p₁, p₂: each module's first-attempt P(wrong) from its own c* (the same
  logistic model and prior as ``expected_cost``, fitted on each module's
  calibration set); p₂′: the mean of m2's P(wrong) over its calibration set
  (where m2 is always told the true label), m2's risk before it has answered;
* at a retry (``failures ≥ 1``) a module whose answer repeats one the robot
  acted on at a failed attempt (``repeats_failure``) is blamed by Bayes:
  P(module i was wrong | the bite failed) = bᵢ = pᵢ / (1 − (1 − p₁)(1 − p₂)),
  and 1 for a module when only the *other* one asked about this item before
  (a module that asked was told the truth, so the other was wrong); the
  failure persists with ``persistence``: rᵢ = persistence · bᵢ + (1 −
  persistence) · pᵢ. A module with a new answer, and every module at a first
  attempt, has rᵢ = pᵢ;
* the expected cost of asking the set S ⊆ {m1, m2} is

      J(S) = cost_ratio · (1 + w) · |S| + P(the bite fails | S),
      P(fails | S) = 1 − ∏_{i ∉ S} (1 − rᵢ)   (r₂ = p₂′ once m1 asks),

  one failed attempt costing 1, a question ``cost_ratio`` when fresh, as in
  ``expected_cost``. When *both* answers repeat the failed bite, acting alone
  repeats it: P(fails | ∅) = persistence + (1 − persistence) · (1 − (1 −
  p₁)(1 − p₂)), and asking m1 alone leaves m2 at fault where m1 was right:
  P(fails | {m1}) = (1 − b₁) · (persistence + (1 − persistence) · p₂′) + b₁ · p₂′;
* **m1's turn** (:meth:`ExpectedCostBite.first`): m2 has not answered yet,
  so p₂ = p₂′, and m2 is taken to repeat its answer exactly where m1 repeats
  its own (told the same label); m1 asks iff the S of least J (ties to fewer
  questions) holds m1;
* **m2's turn** (:meth:`ExpectedCostBite.second`), m1's decision made and
  m2's answer in: where m1 asked, m2 asks iff r₂ > cost_ratio · (1 + w) (and
  if m2 repeats a failed answer though the person just gave the label, the
  label it failed with was right, so the failure was m2's: b₂ = 1);
  where m1 acted, iff P(fails | ∅) − r₁ > cost_ratio · (1 + w), what asking m2
  saves.

* **the robot as a third cause**: where the robot can fumble a right bite
  (a profile with an ``[execution]`` table), the run calibrates the robot too
  (:mod:`biteask.robot.execution_trials`: right bites carried out and counted
  per action), and the rule estimates its success s per action, (landed +
  1)/(tried + 2); s is that of m2's answer at m2's turn, their mean s̄ at m1's.
  A failed bite is then blamed over three causes: it fails with 1 − (1 −
  p₁)(1 − p₂)s, the robot is to blame with (1 − p₁)(1 − p₂)(1 − s) over that,
  and where one module asked, the other module shares the blame with the
  robot (m1: p₁ / (p₁ + (1 − p₁)(1 − s))). After k failed attempts of the
  item a slip is the cause of all of them with (1 − s)^k, a wrong answer
  fails every time, so the blame reads s_k = 1 − (1 − s)^k (the k attempts
  are taken to have had the same answers). Every P(fails | S) counts the
  slip, P ↦ P + (1 − P)(1 − s), and where both answers repeat, the robot's
  cause b_R does not persist: P(fails | ∅) = (1 − b_R)(persistence + (1 −
  persistence)(1 − (1 − p₁)(1 − p₂)s)) + b_R(1 − s). Without the robot's
  calibration s = 1, and every formula above is the two-cause one, to the
  bit;
* **the robot's own report** (``fork_report``, the food-on-fork probability
  after the failed attempt; :mod:`biteask.robot.fork_report`): a wrong label
  leaves the wrong item on the fork with ``wrong_item_on_fork`` (0.5 by
  default: no calibration measures it), a right label whose bite failed
  leaves the fork empty. The detector's reading of a full and an empty fork
  is learned from the robot's own calibration trials (each keeps its report:
  :class:`~biteask.robot.execution_trials.DetectorFit`), and the report's
  likelihood ratio λ multiplies m1's weight in the blame (:func:`reported`).
  Without reports in the calibration, or at a timestep without a report, the
  blame is as above.

So at a retry it asks the module more likely at fault, and both only when
the other's risk alone is worth a question. The same two calls decide
offline and in a live session. Alone on one module (the per-module tables) it
is ``expected_cost``. ``cost_ratio`` is its knob, swept over the same grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Self

import numpy as np

from biteask.calibration import CalibrationData, DetectorFit
from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.rules.base import NotFittedError, RuleTags, TimestepFeatures, Verdicts
from biteask.rules.expected_cost import (
    COST_RATIO_GRID,
    ExpectedCost,
    Model,
    first_attempt_p,
    fit_model,
)
from biteask.spec import M1, M2, Module, module_named

#: (ask m1, ask m2), fewer questions first (argmin keeps the first of a tie).
OPTIONS: tuple[tuple[bool, bool], ...] = (
    (False, False),
    (True, False),
    (False, True),
    (True, True),
)


def reported(
    blame: tuple[FloatArray, FloatArray, FloatArray],
    chances: tuple[FloatArray, FloatArray, FloatArray],
    asked: tuple[BoolArray, BoolArray],
    evidence: FloatArray | None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``blame`` (m1, m2, the robot) after the robot's report of the failed bite.

    ``evidence`` is the report's likelihood ratio λ of "m1's label was wrong"
    against "it was right" (:meth:`~biteask.robot.execution_trials.DetectorFit.likelihood_ratio`;
    None, or NaN where there is no report: ``blame`` as it is). With (p₁, p₂,
    s) = ``chances``, m1's prior weight p₁ becomes p₁λ: the bite fails with
    Z = p₁λ + (1 − p₁)(1 − (1 − p₂)s), and m1 is to blame with p₁λ/Z, m2 with
    (p₁p₂λ + (1 − p₁)p₂)/Z, the robot with (1 − p₁)(1 − p₂)(1 − s)/Z. Where m2
    asked, m1 shares with the robot: p₁λ/(p₁λ + (1 − p₁)(1 − s)). Where m1 asked
    (its label was right, the fork empty), the report says nothing.

    λ = 4, p₁ = 0.1, p₂ = 0.4, s = 0.5: Z = 0.4 + 0.9 · 0.7 = 1.03, so m1 is to
    blame with 0.3883, m2 with (0.16 + 0.36)/1.03 = 0.5049, the robot with 0.27/1.03.

    >>> no = np.array([False])
    >>> chances = (np.array([0.1]), np.array([0.4]), np.array([0.5]))
    >>> old = blamed(*chances[:2], no, no, chances[2])
    >>> [round(float(b[0]), 4) for b in reported(old, chances, (no, no), np.array([4.0]))]
    [0.3883, 0.5049, 0.2621]
    """
    if evidence is None:
        return blame
    p1, p2, s = chances
    asked1, asked2 = asked
    known = np.isfinite(evidence) & ~asked1
    lr = np.where(known, evidence, 1.0)
    weight = p1 * lr
    whole = weight + (1.0 - p1) * (1.0 - (1.0 - p2) * s)
    alone = _share(weight, weight + (1.0 - p1) * (1.0 - s))  # m2 asked: m1 or the robot
    only2 = asked2 & ~asked1
    b1 = np.where(only2, alone, weight / whole)
    b2 = np.where(only2, p2, (weight * p2 + (1.0 - p1) * p2) / whole)
    robot = np.where(only2, 1.0 - alone, (1.0 - p1) * (1.0 - p2) * (1.0 - s) / whole)
    return (
        np.where(known, np.minimum(b1, 1.0), blame[0]),
        np.where(known, np.minimum(b2, 1.0), blame[1]),
        np.where(known, robot, blame[2]),
    )


def _model(data: CalibrationData, module: Module, prior_strength: float) -> Model:
    calibration = data.of(module)
    c = np.asarray(calibration.outputs.top_confidences, dtype=np.float64)
    return fit_model(c, ~np.asarray(calibration.identified, dtype=bool), prior_strength)


def _share(part: FloatArray, whole: FloatArray) -> FloatArray:
    """``part / whole``, 1 where ``whole`` is 0 (the only cause left is to blame)."""
    safe = np.where(whole > 0, whole, 1.0)
    out: FloatArray = np.where(whole > 0, part / safe, 1.0)
    return out


def blamed(
    p1: FloatArray,
    p2: FloatArray,
    asked1: BoolArray,
    asked2: BoolArray,
    success: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """P(m1, m2, the robot was to blame | the bite failed), per lane (module doc).

    The robot lands a right bite with ``success`` s (None: always, s = 1).
    m1 wrong with 0.1, m2 with 0.4, s = 1: the bite fails with 1 − 0.9 · 0.6 =
    0.46, so m1 is to blame with 0.1/0.46, m2 with 0.4/0.46; once m2 has
    asked, m1. With s = 0.5 the bite fails with 1 − 0.54 · 0.5 = 0.73, and the
    robot is to blame with 0.27/0.73; once m2 has asked, m1 with 0.1/(0.1 +
    0.9 · 0.5) = 0.1818.

    >>> no, yes = np.array([False]), np.array([True])
    >>> p1, p2, half = np.array([0.1]), np.array([0.4]), np.array([0.5])
    >>> [round(float(b[0]), 4) for b in blamed(p1, p2, no, no)]
    [0.2174, 0.8696, 0.0]
    >>> [float(b[0]) for b in blamed(p1, p2, no, yes)]
    [1.0, 0.4, 0.0]
    >>> [round(float(b[0]), 4) for b in blamed(p1, p2, no, no, half)]
    [0.137, 0.5479, 0.3699]
    >>> [round(float(b[0]), 4) for b in blamed(p1, p2, no, yes, half)]
    [0.1818, 0.4, 0.8182]
    """
    s = np.ones(p1.shape) if success is None else success
    slip = 1.0 - s
    fails = 1.0 - (1.0 - p1) * (1.0 - p2) * s
    only1, only2 = asked1 & ~asked2, asked2 & ~asked1
    # One module asked (it was right): the other module or the robot failed.
    alone1, alone2 = _share(p1, p1 + (1.0 - p1) * slip), _share(p2, p2 + (1.0 - p2) * slip)
    b1: FloatArray = np.where(only2, alone1, np.where(only1, p1, np.minimum(1.0, p1 / fails)))
    b2: FloatArray = np.where(only1, alone2, np.where(only2, p2, np.minimum(1.0, p2 / fails)))
    robot: FloatArray = np.where(
        only2,
        1.0 - alone1,
        np.where(only1, 1.0 - alone2, (1.0 - p1) * (1.0 - p2) * slip / fails),
    )
    return b1, b2, robot


@dataclass(frozen=True)
class BiteRisks:
    """Per lane: first-attempt P(wrong) pᵢ, P(wrong) now rᵢ, m1's blame b₁ (p₁ where
    m1's answer is new), whether both answers repeat the failed bite, the
    robot's success s on a right bite now, and the robot's blame b_R where both
    repeat (0 elsewhere; module doc)."""

    p1: FloatArray
    p2: FloatArray
    r1: FloatArray
    r2: FloatArray
    b1: FloatArray
    both_repeat: BoolArray
    success: FloatArray
    robot: FloatArray

    def slipped(self, fails: FloatArray) -> FloatArray:
        """P(the bite fails) when the modules fail with ``fails`` and the robot may slip."""
        out: FloatArray = fails + (1.0 - fails) * (1.0 - self.success)
        return out


class ExpectedCostBite(ExpectedCost):
    """expected_cost deciding each module in turn for the whole bite's least cost (module doc)."""

    name = "expected_cost_bite"
    title = "EXPECTED COST (BITE)"
    colour = "teal"
    marker = "X"
    tags = RuleTags(
        knob="cost_ratio",
        knob_grid=COST_RATIO_GRID,
        knob_asks_more="smaller",
        plans_bite=True,
        fits_bite=True,
    )
    #: Both modules' models, (m1's, m2's).
    models_: tuple[Model, Model]
    #: p₂′: m2's mean P(wrong) over its calibration set, told the true label.
    m2_told_risk_: float
    #: The robot's success on a right bite per m2 answer id, from its own
    #: calibration (:mod:`biteask.robot.execution_trials`); None: it always lands.
    robot_success_: FloatArray | None = None
    #: The mean of those over the actions tried: s before m2 has answered.
    robot_mean_: float = 1.0
    #: How the robot's food-on-fork detector reads a full and an empty fork, from its
    #: own calibration (None: no reports there, and the rule reads none).
    detector_: DetectorFit | None = None

    def __init__(
        self,
        cost_ratio: float = 0.2,
        persistence: float = 0.8,
        prior_strength: float = 2.0,
        workload_weight: float = 1.0,
        wrong_item_on_fork: float = 0.5,
    ) -> None:
        super().__init__(cost_ratio, persistence, prior_strength)
        if isinstance(wrong_item_on_fork, bool) or not isinstance(wrong_item_on_fork, int | float):
            raise BiteaskInputError(
                "wrong_item_on_fork", f"must be a number, got {wrong_item_on_fork!r}"
            )
        if not 0.0 <= wrong_item_on_fork <= 1.0:
            raise BiteaskInputError(
                "wrong_item_on_fork", f"must be a probability in [0, 1], got {wrong_item_on_fork!r}"
            )
        #: P(food on the fork | m1's label was wrong): no calibration measures it (the
        #: robot's own trials are all right bites), so the even guess by default.
        self.wrong_item_on_fork = float(wrong_item_on_fork)
        if isinstance(workload_weight, bool) or not isinstance(workload_weight, int | float):
            raise BiteaskInputError("workload_weight", f"must be a number, got {workload_weight!r}")
        if not workload_weight >= 0:
            raise BiteaskInputError("workload_weight", f"must be >= 0, got {workload_weight!r}")
        self.workload_weight = float(workload_weight)

    def fit_bite(self, calibration: CalibrationData, module: Module | str) -> Self:
        """Both modules' models; this instance decides alone with its own module's."""
        self.models_ = (
            _model(calibration, M1, self.prior_strength),
            _model(calibration, M2, self.prior_strength),
        )
        m2_c = np.asarray(calibration.of(M2).outputs.top_confidences, dtype=np.float64)
        self.m2_told_risk_ = float(first_attempt_p(self.models_[1], m2_c).mean())
        self.model_ = self.models_[0] if module_named(module) is M1 else self.models_[1]
        self.robot_success_, self.robot_mean_, self.detector_ = None, 1.0, None
        if calibration.executions is not None:
            self.detector_ = calibration.executions.detector()
            rates = calibration.executions.success_rates()
            self.robot_mean_ = float(np.mean(list(rates.values()))) if rates else 1.0
            tokens = calibration.of(M2).outputs.vocabulary.tokens
            self.robot_success_ = np.array([rates.get(t, self.robot_mean_) for t in tokens])
        return self

    def first_p(self, model: Model, features: TimestepFeatures) -> FloatArray:
        """A module's first-attempt P(wrong) under ``model``: from its c* (a subclass may
        read more of ``features``)."""
        return first_attempt_p(model, features.c_star)

    def report_evidence(self, reports: FloatArray | None) -> FloatArray | None:
        """The likelihood ratio of each report for "m1's label was wrong" (None: unread)."""
        if reports is None or self.detector_ is None:
            return None
        return self.detector_.likelihood_ratio(reports, self.wrong_item_on_fork)

    def success_of(self, answers: IntArray | None, shape: tuple[int, ...]) -> FloatArray:
        """The robot's success s on a right bite with m2's ``answers`` (ids; None: not
        yet answered, the mean over actions): 1 where it has no calibration of its own."""
        table = self.robot_success_
        if table is None:
            return np.ones(shape)
        if answers is None:
            return np.full(shape, self.robot_mean_)
        known = (answers >= 0) & (answers < table.size)
        out: FloatArray = np.where(known, table[np.where(known, answers, 0)], self.robot_mean_)
        return out

    def risks(self, m1: TimestepFeatures, m2: TimestepFeatures) -> BiteRisks:
        """Each module's P(wrong) now, and what a retry says of the failed bite (module doc)."""
        try:
            model1, model2 = self.models_
        except AttributeError:
            raise NotFittedError(f"{self.name} is not fitted: call fit_bite first") from None
        p1, p2 = self.first_p(model1, m1), self.first_p(model2, m2)
        success = self.success_of(m2.top_id, p1.shape)
        return self._bite(m1, (p1, p2, success), m2.asked, m2.repeats_failure)

    def _bite(
        self,
        m1: TimestepFeatures,
        chances: tuple[FloatArray, FloatArray, FloatArray],
        asked2: BoolArray | None,
        repeats2: BoolArray | None,
    ) -> BiteRisks:
        """The bite's risks from (p₁, p₂, s), m1's history and m2's (whether it asked
        about the item before, whether its answer repeats a failed one): Bayes' blame
        over m1, m2 and the robot at a retry."""
        p1, p2, success = chances
        none = np.zeros(p1.shape, dtype=bool)
        if m1.failures is None:
            return BiteRisks(p1, p2, p1, p2, p1, none, success, np.zeros(p1.shape))
        asked1 = none if m1.asked is None else m1.asked
        # k failed attempts all slipped: (1 - s)^k (a wrong answer fails every time).
        k = np.maximum(m1.failures, 1)
        slips_all = 1.0 - (1.0 - success) ** k
        asked2 = none if asked2 is None else asked2
        b1, b2, robot = reported(
            blamed(p1, p2, asked1, asked2, slips_all),
            (p1, p2, slips_all),
            (asked1, asked2),
            self.report_evidence(m1.fork_report),
        )
        retry, keep = m1.failures >= 1, self.persistence
        # Without the answers tried (an older log), every retry is taken to repeat.
        rep1 = retry if m1.repeats_failure is None else retry & m1.repeats_failure
        rep2 = retry if repeats2 is None else retry & repeats2
        r1 = np.where(rep1, keep * b1 + (1 - keep) * p1, p1)
        r2 = np.where(rep2, keep * b2 + (1 - keep) * p2, p2)
        both = rep1 & rep2
        return BiteRisks(
            p1, p2, r1, r2, np.where(rep1, b1, p1), both, success, np.where(both, robot, 0.0)
        )

    def fails_acting(self, risks: BiteRisks) -> FloatArray:
        """P(the bite fails) if neither module asks (module doc)."""
        keep, robot = self.persistence, risks.robot
        fresh = risks.slipped(1.0 - (1.0 - risks.p1) * (1.0 - risks.p2))
        # Both repeat: a module's failure persists; a slip's cause (both were right) does not.
        repeated = (1 - robot) * (keep + (1 - keep) * fresh) + robot * (1.0 - risks.success)
        out: FloatArray = np.where(
            risks.both_repeat, repeated, risks.slipped(1.0 - (1.0 - risks.r1) * (1.0 - risks.r2))
        )
        return out

    def fails_asking_m1(self, risks: BiteRisks) -> FloatArray:
        """P(the bite fails) if m1 asks and m2, told the true label, acts (module doc)."""
        keep, b1, robot = self.persistence, risks.b1, risks.robot
        told = risks.slipped(np.full(b1.shape, self.m2_told_risk_))
        # m2 repeats where it failed with a right label; the robot's cause does not persist.
        repeated = (
            (1 - b1 - robot) * (keep + (1 - keep) * told)
            + b1 * told
            + robot * (1.0 - risks.success)
        )
        out: FloatArray = np.where(risks.both_repeat, repeated, told)
        return out

    def unheard(self, m1: TimestepFeatures, m2_asked: BoolArray | None = None) -> BiteRisks:
        """The bite's risks at m1's turn, before m2 has answered (module doc).

        m2's risk is p₂′, its calibration mean; told the label it was told
        before, m2 is taken to repeat its answer exactly where m1 repeats its
        own. ``m2_asked``: whether m2 asked the person about this item before.
        """
        try:
            model1 = self.models_[0]
        except AttributeError:
            raise NotFittedError(f"{self.name} is not fitted: call fit_bite first") from None
        p1 = self.first_p(model1, m1)
        p2 = np.full(p1.shape, self.m2_told_risk_)
        success = self.success_of(None, p1.shape)
        return self._bite(m1, (p1, p2, success), m2_asked, m1.repeats_failure)

    def first(
        self, m1: TimestepFeatures, workload: FloatArray, m2_asked: BoolArray | None = None
    ) -> Verdicts:
        """m1's question at its turn: the S of least J, m2 not yet heard (module doc).

        ``m2_asked``: whether m2 asked about this item before (then m1 is to
        blame for the failure). m2 decides again at its own turn
        (:meth:`second`), with its answer.
        """
        risks = self.unheard(m1, m2_asked)
        ask = self.cost_ratio * (1.0 + self.workload_weight * workload)
        fails = (
            self.fails_acting(risks),
            self.fails_asking_m1(risks),
            risks.slipped(risks.r1),
            risks.slipped(0.0 * ask),
        )
        costs = np.stack(
            [
                np.round(ask * sum(option) + chance, 12)
                for option, chance in zip(OPTIONS, fails, strict=True)
            ]
        )
        best = np.argmin(costs, axis=0)
        chosen = np.array(OPTIONS)[best]
        quantities = {
            "c_star": m1.c_star,
            "p_wrong": risks.r1,
            "p_wrong_m2": risks.r2,
            "cost_ask": ask,
            "J": costs[best, np.arange(best.size)],
            "option": best.astype(np.float64),
            "cost_ratio": np.full(workload.shape, self.cost_ratio),
            **self.common(workload),
        }
        return Verdicts(chosen[:, 0], quantities)

    def second(
        self,
        m1: TimestepFeatures,
        asked1: BoolArray,
        m2: TimestepFeatures,
        workload: FloatArray,
    ) -> Verdicts:
        """m2's question at its own turn, m1's decision made: ask iff that lowers J.

        ``m2`` is what m2 answered now (told the person's label where m1
        asked). Where m1 asked, the bite fails only if m2 acts and is wrong
        (r₂); and if m2 then repeats a failed answer, the label it failed with
        was the person's now, so the failure was m2's: b₂ = 1. Where m1 acted,
        asking m2 leaves m1's risk r₁ alone.
        """
        risks = self.risks(m1, m2)
        keep, p2, success = self.persistence, risks.p2, risks.success
        retry = np.zeros(p2.shape, dtype=bool) if m2.failures is None else m2.failures >= 1
        # Without the answers tried (an older log), every retry is taken to repeat.
        confirmed = asked1 & (retry if m2.repeats_failure is None else retry & m2.repeats_failure)
        # Its label was right, so m2 or the robot failed: b₂ = p₂ / (p₂ + (1 − p₂)(1 − s)).
        b2 = _share(p2, p2 + (1.0 - p2) * (1.0 - success))
        r2 = np.where(confirmed, keep * b2 + (1 - keep) * p2, risks.r2)
        # Asking m2 saves its failures only where the robot then lands the bite (s).
        gain = np.where(asked1, r2 * success, self.fails_acting(risks) - risks.slipped(risks.r1))
        ask = self.cost_ratio * (1.0 + self.workload_weight * workload)
        asks: BoolArray = np.round(gain, 12) > np.round(ask, 12)
        quantities = {
            "c_star": m2.c_star,
            "p_wrong": np.where(asked1, r2, risks.r2),
            "p_wrong_m1": risks.r1,
            "gain": gain,
            "cost_ask": ask,
            "cost_ratio": np.full(workload.shape, self.cost_ratio),
            **self.common(workload),
        }
        return Verdicts(asks, quantities)
