"""What every querying rule is made of: features, verdicts, decisions and the :class:`Rule` base.

A rule is an estimator in the scikit-learn sense: its parameters (ε, a
threshold) are set in ``__init__``; :meth:`Rule.fit` learns from a module's
calibration data and stores what it learned with a trailing underscore
(``intervals_``); :meth:`Rule.decide_many` is its one decision verb, on
:class:`TimestepFeatures` of many instances at once, and :meth:`Rule.decide`
is a thin adapter that runs that same code on one instance.

How reports and plots show a rule (``title``, ``colour``, ``marker``) are
class attributes, and what the engine must know of it is one
:class:`RuleTags` (``tags``), so a rule is one class.

A rule sees the item's history (``attempt``, ``failures``, ``asked``,
``upstream_asked``), never its truth: whatever needs the truth (coverage of a
prediction set) the engine computes from what the rule returns.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Protocol, Self

import numpy as np

from biteask.calibration import ModuleCalibration, batch_statistics, gap_value
from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray, FloatArray, IntArray, ModuleOutput, OutputArrays, Vocabulary
from biteask.rules.history import HistoryArrays, ItemHistory


@dataclass(frozen=True)
class TimestepFeatures:
    """What rules may look at for many instances in one timestep (arrays of equal length).

    ``c_star`` is the first trial's top confidence, ``c_bar_star`` the mean
    top confidence over the batch; ``s_*``/``sigma_*`` are the success-rate
    statistics of the batch against its majority token.

    ``candidates`` holds the first trial's ranked confidences (one more axis,
    of length k; NaN past the last candidate), for rules beyond the paper
    (conformal sets, ``RuleTags.uses_candidates``).

    The item's history, filled when a rule decides (by the offline engine,
    the metrics-only run and the live session alike; :class:`ItemHistory`
    for one instance): ``attempt`` is 1 for the first try at this item, 2
    after one failed attempt, …; ``failures`` the earlier attempts of this
    item that failed (as the robot or the person reported them); ``asked``
    whether this module already asked the person about this item;
    ``upstream_asked`` whether the module upstream of this one (whose answer
    this module is told) asked at this attempt (False for the first module);
    ``meal`` an id of the meal (one workload session) each instance belongs
    to, for a rule that learns as a meal goes. What the meal taught, by the
    food the robot believes the item is (its first module's answer, or the
    person's label; never the truth): ``food_failures`` the failed attempts at
    earlier items of this meal believed to be the same food; ``food_asked``
    whether this module asked the person about an earlier item of that food.
    ``repeats_failure``: this module's answer, told the same upstream answers,
    is one the robot acted on at an earlier failed attempt of this item
    (:mod:`biteask.protocol.tried`): alone, a module that repeats a failed
    answer is wrong for sure; False at a first attempt or after asking.
    ``fork_report``: the robot's own food-on-fork probability after this item's
    last failed attempt (ada_feeding's food-on-fork detection; offline drawn
    from the profile's ``[execution.report]``, :mod:`biteask.protocol.fork_reports`):
    NaN at a first attempt, None where the robot reports nothing. A high
    report after a failure says the robot holds food, so the bite went to the
    wrong item: the first module's label was likely wrong.

    ``draw`` is a uniform number in [0, 1) fixed per decision, a stable hash
    of (the run's seed, module, dish, item, timestep), for a rule that asks at
    random (``RuleTags.uses_draw``; filled only when such a rule runs).

    The truth is never here: a rule cannot read it, even to report coverage.
    """

    c_star: FloatArray
    c_bar_star: FloatArray
    s_top: FloatArray
    sigma_top: FloatArray
    s_second: FloatArray
    sigma_second: FloatArray
    top_id: IntArray
    majority_id: IntArray
    candidates: FloatArray | None = None
    attempt: IntArray | None = None
    failures: IntArray | None = None
    asked: BoolArray | None = None
    upstream_asked: BoolArray | None = None
    meal: IntArray | None = None
    draw: FloatArray | None = None
    food_failures: IntArray | None = None
    food_asked: BoolArray | None = None
    repeats_failure: BoolArray | None = None
    fork_report: FloatArray | None = None

    @classmethod
    def from_batch(cls, batch: OutputArrays) -> TimestepFeatures:
        """Features of trials along axis -2 of ``batch`` (shape ``(..., n_trials, k)``)."""
        stats = batch_statistics(batch)
        return cls(
            c_star=np.nan_to_num(batch.top_confidences[..., 0], nan=0.0),
            c_bar_star=stats.mean_top,
            s_top=stats.s_top,
            sigma_top=stats.sigma_top,
            s_second=stats.s_second,
            sigma_second=stats.sigma_second,
            top_id=batch.top_ids[..., 0],
            majority_id=stats.majority,
            candidates=batch.confidences[..., 0, :],
        )

    def take(self, index: IntArray | tuple[IntArray, IntArray]) -> TimestepFeatures:
        """The features at ``index`` (fancy indexing on every array)."""
        return self.map(lambda array: array[index])

    def map(self, function: Callable[[np.ndarray], np.ndarray]) -> TimestepFeatures:
        """The features with ``function`` applied to every array (the optional ones if present)."""
        # The engine calls this for every block of every timestep: the instance's
        # __dict__ holds exactly the fields, in order (cheaper than fields()).
        return self._of({k: None if v is None else function(v) for k, v in self.__dict__.items()})

    def with_values(self, **changes: np.ndarray | None) -> TimestepFeatures:
        """These features with the named arrays replaced: ``dataclasses.replace``, faster.

        The engine replaces a few arrays at every block of every timestep;
        ``replace`` would check every field and run ``__init__`` each time.
        Names must be fields (checked, as ``replace`` does).
        """
        unknown = changes.keys() - self.__dict__.keys()
        if unknown:
            raise TypeError(f"TimestepFeatures has no field {sorted(unknown)[0]!r}")
        return self._of({**self.__dict__, **changes})

    @classmethod
    def _of(cls, values: dict[str, Any]) -> TimestepFeatures:
        """An instance holding ``values`` (every field, in order), without ``__init__``."""
        made = object.__new__(cls)
        made.__dict__.update(values)
        return made

    def select(self, mask: BoolArray, other: TimestepFeatures) -> TimestepFeatures:
        """Elementwise: these features where ``mask`` holds, ``other``'s elsewhere.

        An optional array present on one side only is dropped.
        """
        out: dict[str, Any] = {}
        theirs_all = other.__dict__
        for name, mine in self.__dict__.items():
            theirs = theirs_all[name]
            if mine is None or theirs is None:
                out[name] = None
                continue
            # ``candidates`` has one axis more than the mask.
            lanes = mask.reshape(mask.shape + (1,) * (mine.ndim - mask.ndim))
            out[name] = np.where(lanes, mine, theirs)
        return self._of(out)

    if not TYPE_CHECKING:  # type checkers keep flagging unknown features

        def __getattr__(self, name: str) -> Any:
            # Only called for a name that is no field: say why the truth feature is gone.
            if name == "c_truth":
                raise AttributeError(
                    "TimestepFeatures has no c_truth: a rule never sees the truth; return "
                    "its prediction set (Verdicts.prediction_set), the engine computes coverage"
                )
            raise AttributeError(f"TimestepFeatures has no feature {name!r}")

    def with_history(self, history: HistoryArrays) -> TimestepFeatures:
        """These features with the item's history of every instance."""
        return self.with_values(
            attempt=history.attempt,
            failures=history.failures,
            asked=history.asked,
            upstream_asked=history.upstream_asked,
            meal=history.meal,
            # The engine's draws come with the features; one decision's with its history.
            draw=self.draw if history.draw is None else history.draw,
            food_failures=history.food_failures,
            food_asked=history.food_asked,
            repeats_failure=history.repeats_failure,
            fork_report=history.fork_report,
        )

    @property
    def gap(self) -> FloatArray:
        """G = (s+ + σ+) − (s* − σ*) per instance (rounded against float noise)."""
        return gap_value(self.s_top, self.sigma_top, self.s_second, self.sigma_second)


@dataclass(frozen=True)
class PredictionSet:
    """The labels a rule's prediction set holds, per instance, as the engine checks them.

    ``members[i, r]``: candidate r (of ``candidates``' ranking) is in the set;
    ``others[i]``: every label that is no candidate is in it too. The engine,
    which alone knows the truth, computes coverage from this.
    """

    members: BoolArray
    others: BoolArray


@dataclass(frozen=True)
class Verdicts:
    """The vectorised result of a rule: who asks, and the quantities it used."""

    queried: BoolArray
    quantities: dict[str, FloatArray] = field(default_factory=dict)
    #: A rule that forms prediction sets returns them here (coverage is the engine's).
    prediction_set: PredictionSet | None = None


@dataclass(frozen=True)
class Decision:
    """One decision of one rule: ask or not, and why.

    ``quantities`` holds what the rule used, among ``c_star``, ``c_bar_star``,
    ``G``, ``w`` and ``epsilon``.
    """

    rule: str
    queried: bool
    quantities: dict[str, float]


@dataclass(frozen=True)
class RuleTags:
    """What the engine must know of a rule class, in one place (``Rule.tags``).

    Tags describe the class's own ``decide_many``: a subclass that writes its
    own ``decide_many`` without setting ``tags`` loses ``epsilon_elementwise``
    (a promise about code it no longer runs).
    """

    #: The rule looks at N_batch trials per timestep (else at trial 0).
    uses_batch: bool = False
    #: The rule depends on ε (and so is swept over the ε grid); built as ``cls(epsilon=ε)``.
    takes_epsilon: bool = False
    #: ``decide_many`` takes ``epsilon=`` (a per-instance array) and reads ε only in
    #: elementwise arithmetic, so runs that differ only in ε may decide in one call.
    epsilon_elementwise: bool = False
    #: The rule reads ``candidates`` (computed only when some rule does).
    uses_candidates: bool = False
    #: Built with ``alpha=`` from the protocol's ``--alpha`` (and schedule).
    takes_alpha: bool = False
    #: Quantities of ``Verdicts`` the engine sums over first-timestep decisions
    #: (``covered`` is computed by the engine from ``Verdicts.prediction_set``).
    first_step_metrics: tuple[str, ...] = ()
    #: A rule of the whole bite of m1 and m2: the engine plans both questions at m1's
    #: turn (``plan(m1, m2, m2_told, w)``), or, for a rule with ``first`` and
    #: ``second``, decides m1 with ``first(m1, w, m2_asked)`` and m2 at its own
    #: turn with ``second(m1, m1_asked, m2, w)``.
    plans_bite: bool = False
    #: The engine calls ``learn(features, queried, answer_confidence)`` after each decision.
    learns_online: bool = False
    #: Fitted on the whole bite's calibration (``fit_bite(data, module)``), not one module's.
    fits_bite: bool = False
    #: The rule's own knob, swept like ε on the calibration dishes (a rule tagged
    #: ``takes_epsilon`` has the knob ``epsilon`` and the protocol's ε grid): the name
    #: of its constructor argument ("k", "p", "cost_ratio"), built as ``cls(**{knob: v})``.
    knob: str | None = None
    #: The values of ``knob`` swept by default, in sweep order.
    knob_grid: tuple[float, ...] = ()
    #: ``decide_many`` takes the knob by name (``p=``, a per-instance array) and reads
    #: it only elementwise, so runs that differ only in the knob decide in one call
    #: (what ``epsilon_elementwise`` is for ε).
    knob_elementwise: bool = False
    #: Which way of the knob asks more: "larger" (ε of Rules 1a and 1b, random's p) or
    #: "smaller" (Rule 2's ε, a cost ratio, a retry count). Operating points
    #: (:mod:`biteask.operating`) order the grid by it, fixed before any data is seen.
    knob_asks_more: Literal["larger", "smaller"] = "larger"
    #: The engine tells the rule each timestep's outcome (``observe(features, failed)``
    #: after every module of the timestep decided): a rule steered online.
    steered: bool = False
    #: The rule reads ``draw``, the engine's seeded uniform per decision (computed only then).
    uses_draw: bool = False
    #: A reference for studies, not for use with a person (``session``/``serve`` refuse it).
    reference: bool = False
    #: The engine asks exactly where the module is wrong, from its own correctness (the
    #: rule never sees it): the oracle. Its ``decide_many`` says who may be asked.
    oracle: bool = False
    #: The engine asks only where this module's answer, acted on at the item's previous
    #: timestep, was wrong (the truth of the last attempt): perfect_blame.
    blame: bool = False

    def __post_init__(self) -> None:
        if self.knob is not None and self.takes_epsilon and self.knob != "epsilon":
            raise ValueError(f"a rule that takes ε has the knob 'epsilon', not {self.knob!r}")
        if self.knob not in (None, "epsilon") and not self.knob_grid:
            raise ValueError(f"the knob {self.knob!r} needs a default grid (knob_grid)")
        if self.knob_elementwise and self.knob in (None, "epsilon"):
            raise ValueError("knob_elementwise needs a knob of the rule's own (not ε)")
        if self.knob_asks_more not in ("larger", "smaller"):
            raise ValueError(
                f"knob_asks_more must be 'larger' or 'smaller', not {self.knob_asks_more!r}"
            )

    @property
    def swept_knob(self) -> str | None:
        """The name of the knob the protocol sweeps: ``epsilon``, the rule's own, or None."""
        return "epsilon" if self.takes_epsilon else self.knob


#: Old-style class flags (before :class:`RuleTags`), still read from a rule's class body.
LEGACY_FLAGS: tuple[str, ...] = tuple(
    f.name
    for f in fields(RuleTags)
    if f.name not in ("knob", "knob_grid", "knob_elementwise", "knob_asks_more")
)


def knob_value(rule: object) -> float | None:
    """The value of the rule's swept knob (ε for an ε rule), or None for a rule without one."""
    knob = tags_of(rule).swept_knob
    if knob is None:
        return None
    value = getattr(rule, knob, None)
    return None if value is None else float(value)


def tags_of(rule: object) -> RuleTags:
    """The tags of a rule class or instance (a class without ``tags``: its old-style flags)."""
    cls = rule if isinstance(rule, type) else type(rule)
    tags = getattr(cls, "tags", None)
    if isinstance(tags, RuleTags):
        return tags
    flags = {n: getattr(cls, n) for n in LEGACY_FLAGS if hasattr(cls, n)}
    return _honest(cls, RuleTags(**flags))


def _honest(cls: type, tags: RuleTags) -> RuleTags:
    """``tags``, without ``epsilon_elementwise`` if ``decide_many`` takes no ``epsilon=``."""
    if not tags.epsilon_elementwise:
        return tags
    try:
        parameters = inspect.signature(getattr(cls, "decide_many")).parameters  # noqa: B009
    except (TypeError, ValueError):
        parameters = {}  # type: ignore[assignment]
    return tags if "epsilon" in parameters else replace(tags, epsilon_elementwise=False)


class QueryRule(Protocol):
    """What the simulation engine needs of a rule instance (every :class:`Rule` is one)."""

    tags: ClassVar[RuleTags]

    @property
    def name(self) -> str:
        """The rule's name in logs and tables ("rule_1a", …)."""

    @property
    def epsilon(self) -> float | None:
        """The workload threshold ε, or None for rules without one."""

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Verdicts for many instances at once."""

    def decide(
        self,
        outputs: Sequence[ModuleOutput],
        workload: float,
        history: ItemHistory | None = None,
    ) -> Decision:
        """Ask or act for one instance, given its outputs this timestep, w and its history."""


class ElementwiseEpsilon(Protocol):
    """A rule tagged ``epsilon_elementwise``: it decides with a per-instance ε given."""

    def decide_many(
        self, features: TimestepFeatures, workload: FloatArray, epsilon: FloatArray | None = None
    ) -> Verdicts:
        """Verdicts, each instance at its own ε."""


class NotFittedError(ValueError, AttributeError):
    """A rule that learns from calibration data was asked to decide before :meth:`Rule.fit`."""


def check_epsilon(epsilon: float) -> float:
    """ε must lie in (0, 1]; returned rounded to 10 decimals (0.35, not 0.35000000000000003)."""
    if not (isinstance(epsilon, int | float) and 0.0 < float(epsilon) <= 1.0):
        raise BiteaskInputError("epsilon", f"must be in (0, 1], got {epsilon!r}")
    return round(float(epsilon), 10)


class Rule:
    """The base of every querying rule: subclass it, set its attributes, write ``decide_many``.

    ``name`` is the rule's key in logs, tables and ``--rules``; ``title``,
    ``colour`` and ``marker`` are how reports and plots show it; ``tags``
    (a :class:`RuleTags`) what the engine must know. A rule tagged
    ``takes_epsilon`` is built as ``cls(epsilon=ε)`` for every ε of the sweep
    (and must accept that keyword); any other rule as ``cls()``. Its
    parameters are its constructor's (:meth:`get_params`, :meth:`clone`):
    nothing outside the rule writes into it.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    colour: ClassVar[str]
    #: A matplotlib marker.
    marker: ClassVar[str] = "o"
    tags: ClassVar[RuleTags] = RuleTags()
    epsilon: float | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = cls.__dict__
        tags = own.get("tags", cls.tags)
        if "tags" not in own and "decide_many" in own:
            # A promise about a decide_many the subclass no longer runs.
            tags = replace(tags, epsilon_elementwise=False, knob_elementwise=False)
        # A rule written before RuleTags sets flags in its class body (uses_batch = True).
        legacy = {n: own[n] for n in LEGACY_FLAGS if n in own}
        if "fit_bite" in own:
            legacy.setdefault("fits_bite", True)
        cls.tags = _honest(cls, replace(tags, **legacy))

    def get_params(self) -> dict[str, Any]:
        """The constructor's parameters, as this rule holds them (scikit-learn style)."""
        names = [
            p.name
            for p in inspect.signature(type(self).__init__).parameters.values()
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]
        return {n: getattr(self, n) for n in names if hasattr(self, n)}

    def clone(self, **changes: Any) -> Self:
        """A new, unfitted rule with these parameters, ``changes`` applied."""
        return type(self)(**{**self.get_params(), **changes})

    def fit(self, calibration: ModuleCalibration) -> Self:
        """Learn from one module's calibration data; the base rule learns nothing.

        In a metrics-only run (``keep_tables=False``) the dataset holds only
        the top and second confidences of each entry (and the intervals).
        """
        return self

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Verdicts for many instances at once (every subclass writes this one)."""
        raise NotImplementedError(f"{type(self).__name__} does not define decide_many")

    def decide(
        self,
        outputs: Sequence[ModuleOutput],
        workload: float,
        history: ItemHistory | None = None,
    ) -> Decision:
        """Ask or act for one instance (the first output only, unless the rule uses a batch).

        ``history`` is the item's (default: a first attempt, nothing asked).
        """
        if not 0.0 <= workload <= 1.0:
            raise ValueError(f"workload must be in [0, 1], got {workload}")
        from biteask.rules.runtime import decide_checked  # it imports this module

        verdicts = decide_checked(self, self.features_of(outputs, history), np.array([workload]))
        return self.decision(verdicts)

    def features_of(
        self, outputs: Sequence[ModuleOutput], history: ItemHistory | None = None
    ) -> TimestepFeatures:
        """The features of one instance, as :meth:`decide` gives them to ``decide_many``."""
        if not outputs:
            raise ValueError(f"{self.name} needs at least one module output for the timestep")
        used = outputs if tags_of(self).uses_batch else outputs[:1]
        arrays = OutputArrays.from_outputs(used, Vocabulary())
        return TimestepFeatures.from_batch(
            OutputArrays(arrays.vocabulary, arrays.token_ids[None], arrays.confidences[None])
        ).with_history((history or ItemHistory()).arrays())

    def decision(self, verdicts: Verdicts) -> Decision:
        """The :class:`Decision` of one instance's verdicts."""
        quantities = {k: float(v[0]) for k, v in verdicts.quantities.items()}
        return Decision(self.name, bool(verdicts.queried[0]), quantities)

    def common(
        self, workload: FloatArray, epsilon: FloatArray | None = None
    ) -> dict[str, FloatArray]:
        """The quantities every rule logs: w, and ε when the rule has one."""
        out = {"w": workload}
        if epsilon is not None:
            out["epsilon"] = np.broadcast_to(epsilon, workload.shape).astype(np.float64)
        elif self.epsilon is not None:
            out["epsilon"] = np.full(workload.shape, self.epsilon)
        return out
