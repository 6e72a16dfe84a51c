"""What every querying rule is made of: features, verdicts, decisions and the :class:`Rule` base.

A rule is an estimator in the scikit-learn sense: its parameters (ε, a
threshold) are set in ``__init__``; :meth:`Rule.fit` learns from a module's
calibration data and stores what it learned with a trailing underscore
(``intervals_``); :meth:`Rule.decide_many` is its one decision verb, on
:class:`TimestepFeatures` of many instances at once, and :meth:`Rule.decide`
is a thin adapter that runs that same code on one instance.

How reports and plots show a rule (``title``, ``colour``, ``marker``) and what
the engine must know (``uses_batch``, ``takes_epsilon``,
``epsilon_elementwise``) are class attributes, so a rule is one class.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol, Self

import numpy as np

from biteask.calibration import ModuleCalibration, batch_statistics, gap_value
from biteask.outputs import BoolArray, FloatArray, IntArray, ModuleOutput, OutputArrays, Vocabulary


@dataclass(frozen=True)
class TimestepFeatures:
    """What rules may look at for many instances in one timestep (arrays of equal length).

    ``c_star`` is the first trial's top confidence, ``c_bar_star`` the mean
    top confidence over the batch; ``s_*``/``sigma_*`` are the success-rate
    statistics of the batch against its majority token.

    Two optional arrays serve rules beyond the paper (conformal sets), and are
    filled only where such a rule runs (``Rule.uses_candidates``):
    ``candidates`` holds the first trial's ranked confidences (one more axis,
    of length k; NaN past the last candidate) and ``c_truth`` the first
    trial's confidence in the ground truth (0 where it is not a candidate).
    Only the simulation knows the truth; a rule reads ``c_truth`` to report
    coverage, never to decide.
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
    c_truth: FloatArray | None = None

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
        mapped: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            mapped[f.name] = None if value is None else function(value)
        return TimestepFeatures(**mapped)

    def select(self, mask: BoolArray, other: TimestepFeatures) -> TimestepFeatures:
        """Elementwise: these features where ``mask`` holds, ``other``'s elsewhere.

        An optional array present on one side only is dropped.
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if mine is None or theirs is None:
                out[f.name] = None
                continue
            # ``candidates`` has one axis more than the mask.
            lanes = mask.reshape(mask.shape + (1,) * (mine.ndim - mask.ndim))
            out[f.name] = np.where(lanes, mine, theirs)
        return TimestepFeatures(**out)

    @property
    def gap(self) -> FloatArray:
        """G = (s+ + σ+) − (s* − σ*) per instance (rounded against float noise)."""
        return gap_value(self.s_top, self.sigma_top, self.s_second, self.sigma_second)


@dataclass(frozen=True)
class Verdicts:
    """The vectorised result of a rule: who asks, and the quantities it used."""

    queried: BoolArray
    quantities: dict[str, FloatArray] = field(default_factory=dict)


@dataclass(frozen=True)
class Decision:
    """One decision of one rule: ask or not, and why.

    ``quantities`` holds what the rule used, among ``c_star``, ``c_bar_star``,
    ``G``, ``w`` and ``epsilon``.
    """

    rule: str
    queried: bool
    quantities: dict[str, float]


class QueryRule(Protocol):
    """What the simulation engine needs of a rule instance (every :class:`Rule` is one)."""

    @property
    def name(self) -> str:
        """The rule's name in logs and tables ("rule_1a", …)."""

    @property
    def uses_batch(self) -> bool:
        """Whether the rule looks at a batch of N_batch trials (else at one trial)."""

    @property
    def epsilon(self) -> float | None:
        """The workload threshold ε, or None for rules without one."""

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Verdicts for many instances at once."""

    def decide(self, outputs: Sequence[ModuleOutput], workload: float) -> Decision:
        """Ask or act for one instance, given its outputs this timestep and w."""


class NotFittedError(ValueError, AttributeError):
    """A rule that learns from calibration data was asked to decide before :meth:`Rule.fit`."""


def check_epsilon(epsilon: float) -> float:
    """ε must lie in (0, 1]; returned rounded to 10 decimals (0.35, not 0.35000000000000003)."""
    if not (isinstance(epsilon, int | float) and 0.0 < float(epsilon) <= 1.0):
        raise ValueError(f"epsilon must be in (0, 1], got {epsilon!r}")
    return round(float(epsilon), 10)


class Rule:
    """The base of every querying rule: subclass it, set its attributes, write ``decide_many``.

    ``name`` is the rule's key in logs, tables and ``--rules``; ``title``,
    ``colour`` and ``marker`` are how reports and plots show it. A rule with
    ``takes_epsilon = True`` is built as ``cls(epsilon=ε)`` for every ε of the
    sweep (and must accept that keyword); any other rule as ``cls()``.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    colour: ClassVar[str]
    #: A matplotlib marker.
    marker: ClassVar[str] = "o"
    #: Whether the rule looks at N_batch trials per timestep (else at trial 0).
    uses_batch: ClassVar[bool] = False
    #: Whether the rule depends on ε (and so is swept over the ε grid).
    takes_epsilon: ClassVar[bool] = False
    #: Whether ``decide_many`` reads ε only as ``self.epsilon`` in elementwise
    #: arithmetic, so the engine may decide runs that differ only in ε in one
    #: call, with an array of ε (set True only when that holds).
    epsilon_elementwise: ClassVar[bool] = False
    #: Whether the rule reads ``candidates`` and ``c_truth`` of its features
    #: (the protocol computes them only when some rule does).
    uses_candidates: ClassVar[bool] = False
    #: Quantities of ``Verdicts`` the engine sums over first-timestep
    #: decisions (``covered``, ``set_size``): the conformal guarantee's terms.
    first_step_metrics: ClassVar[tuple[str, ...]] = ()
    epsilon: float | None = None

    def fit(self, calibration: ModuleCalibration) -> Self:
        """Learn from one module's calibration data; the base rule learns nothing.

        In a metrics-only run (``keep_tables=False``) the dataset holds only
        the top and second confidences of each entry (and the intervals).
        """
        return self

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Verdicts for many instances at once (every subclass writes this one)."""
        raise NotImplementedError(f"{type(self).__name__} does not define decide_many")

    def decide(self, outputs: Sequence[ModuleOutput], workload: float) -> Decision:
        """Ask or act for one instance (the first output only, unless the rule uses a batch)."""
        if not outputs:
            raise ValueError(f"{self.name} needs at least one module output for the timestep")
        if not 0.0 <= workload <= 1.0:
            raise ValueError(f"workload must be in [0, 1], got {workload}")
        used = outputs if self.uses_batch else outputs[:1]
        arrays = OutputArrays.from_outputs(used, Vocabulary())
        features = TimestepFeatures.from_batch(
            OutputArrays(arrays.vocabulary, arrays.token_ids[None], arrays.confidences[None])
        )
        verdicts = self.decide_many(features, np.array([workload]))
        quantities = {k: float(v[0]) for k, v in verdicts.quantities.items()}
        return Decision(self.name, bool(verdicts.queried[0]), quantities)

    def common(self, workload: FloatArray) -> dict[str, FloatArray]:
        """The quantities every rule logs: w, and ε when the rule has one."""
        out = {"w": workload}
        if self.epsilon is not None:
            out["epsilon"] = np.full(workload.shape, self.epsilon)
        return out
