"""Predicted workload of asking the person a question (Section II, reference [24]).

The paper takes the workload w from a predictive model whose coefficients it
does not publish. :class:`DecayingWorkload` is therefore **our** model, an
assumption that can be fitted to data with :meth:`DecayingWorkload.fit`:

    w(q, t) = min(1, w0 + Δ_q + Σ_j Δ_{q_j} · exp(−λ (t − t_j)))

where w0 is the user's initial workload, Δ_q the increment of a query of
type q, and the sum runs over the queries already asked at timesteps
t_j ≤ t. The defaults (w0 = 0.20 for a user with mobility limitations,
0.10 without; Δ_label = 0.15, Δ_action = 0.10, Δ_confirm = 0.05;
λ = 0.5 per timestep) are chosen so that ε matters on the paper's grid: a
first food-label question costs 0.35 and a first action question 0.30, and
the rules ask only when w < ε, so an action question is allowed from
ε = 0.35 up and a food-label question from ε = 0.40 up (the paper's best ε
values are 0.35–0.45); a burst of questions pushes w past 0.4.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.spec import QueryType

__all__ = [
    "DEFAULT_DECAY_RATE",
    "DEFAULT_INCREMENTS",
    "INITIAL_WORKLOAD",
    "QUERY_TYPES",
    "WORKLOAD_DECIMALS",
    "DecayingTracker",
    "DecayingWorkload",
    "PastQuery",
    "Profile",
    "QueryType",
    "QueryTypeName",
    "WorkloadModel",
    "WorkloadObservation",
    "WorkloadTracker",
]

#: A query type as the workload model takes it: a :class:`~biteask.spec.QueryType`
#: or its value ("label"); a StrEnum member is that very string, so either
#: finds the same increment.
QueryTypeName = QueryType | str
#: Query types of the bite-acquisition pipeline: m1 asks for the food label,
#: m2 for the acquisition action; a yes/no confirmation is the cheapest.
#: Plain values, so that messages and logs print "label", not the enum member.
QUERY_TYPES: tuple[str, ...] = tuple(q.value for q in QueryType)
Profile = Literal["mobility_limited", "no_limitations"]
INITIAL_WORKLOAD: Mapping[str, float] = {"mobility_limited": 0.20, "no_limitations": 0.10}
DEFAULT_INCREMENTS: Mapping[str, float] = {
    QueryType.LABEL.value: 0.15,
    QueryType.ACTION.value: 0.10,
    QueryType.CONFIRM.value: 0.05,
}
DEFAULT_DECAY_RATE = 0.5

#: Workloads are rounded to this many decimals so that decimal thresholds
#: (ε = 0.35) compare as written rather than as 0.35000000000000003.
WORKLOAD_DECIMALS = 10


@dataclass(frozen=True, slots=True)
class PastQuery:
    """A question already asked: its type and the timestep it was asked at."""

    query_type: QueryTypeName
    timestep: float


@dataclass(frozen=True, slots=True)
class WorkloadObservation:
    """A logged pair for fitting: a query history and the workload the person rated."""

    history: tuple[PastQuery, ...]
    query_type: QueryTypeName
    timestep: float
    rated_workload: float


class WorkloadTracker(Protocol):
    """Vectorised workload state of many independent sessions ("lanes")."""

    def predict(self, lanes: IntArray, query_type: QueryTypeName) -> FloatArray:
        """Predicted workload of asking ``query_type`` now, per lane."""

    def observe(self, lanes: IntArray, query_type: QueryTypeName, asked: BoolArray) -> None:
        """Record that the lanes where ``asked`` is true asked ``query_type`` now."""

    def tick(self, lanes: IntArray) -> None:
        """Advance the clock of ``lanes`` by one timestep."""


class WorkloadModel(Protocol):
    """A predictive workload model: what asking a question now would cost."""

    def predict(
        self, query_type: QueryTypeName, timestep: float, history: Sequence[PastQuery]
    ) -> float:
        """Predicted workload in [0, 1] of asking ``query_type`` at ``timestep``."""

    def tracker(self, n_lanes: int) -> WorkloadTracker:
        """A fresh state for ``n_lanes`` sessions (each starts with no history)."""


@dataclass(frozen=True)
class DecayingWorkload:
    """Initial workload per profile, an increment per query type, exponential decay.

    >>> model = DecayingWorkload()
    >>> model.predict("label", 0, [])
    0.35
    >>> round(model.predict("label", 2, [PastQuery("label", 0)]), 4)  # 0.35 + 0.15·e^-1
    0.4052
    """

    initial: float = INITIAL_WORKLOAD["mobility_limited"]
    increments: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_INCREMENTS))
    decay_rate: float = DEFAULT_DECAY_RATE

    def __post_init__(self) -> None:
        # Written as "not (x >= 0)" so that NaN, which fails every comparison,
        # is rejected too instead of turning every prediction into NaN.
        if not 0.0 <= self.initial <= 1.0:
            raise BiteaskInputError(
                "workload", f"initial workload must be in [0, 1], got {self.initial}"
            )
        if not (0.0 <= self.decay_rate < math.inf):
            raise BiteaskInputError(
                "workload", f"decay rate must be a finite number >= 0, got {self.decay_rate}"
            )
        for query_type, delta in self.increments.items():
            if not (0.0 <= delta < math.inf):
                raise BiteaskInputError(
                    "workload",
                    f"increment of {query_type!r} must be a finite number >= 0, got {delta}",
                )

    @classmethod
    def for_profile(cls, profile: Profile, **overrides: float) -> DecayingWorkload:
        """The default model for a user profile ("mobility_limited" or "no_limitations")."""
        if profile not in INITIAL_WORKLOAD:
            raise BiteaskInputError(
                "--profile",
                f"unknown user profile {profile!r}; expected one of {list(INITIAL_WORKLOAD)}",
            )
        decay = overrides.pop("decay_rate", DEFAULT_DECAY_RATE)
        increments = dict(DEFAULT_INCREMENTS)
        increments.update(overrides)
        return cls(INITIAL_WORKLOAD[profile], increments, decay)

    def increment(self, query_type: QueryTypeName) -> float:
        """Δ_q, with a clear error for an unknown query type."""
        try:
            return self.increments[query_type]
        except KeyError:
            raise ValueError(
                f"unknown query type {query_type!r}; expected one of {list(self.increments)}"
            ) from None

    def predict(
        self, query_type: QueryTypeName, timestep: float, history: Sequence[PastQuery]
    ) -> float:
        """min(1, w0 + Δ_q + Σ_j Δ_{q_j} e^{−λ (t − t_j)}) over past queries t_j ≤ t."""
        load = self.initial + self.increment(query_type)
        for past in history:
            if past.timestep <= timestep:
                load += self.increment(past.query_type) * math.exp(
                    -self.decay_rate * (timestep - past.timestep)
                )
        return round(min(1.0, load), WORKLOAD_DECIMALS)

    def tracker(self, n_lanes: int) -> DecayingTracker:
        """Vectorised state: the decayed sum is updated in place, step by step."""
        return DecayingTracker(self, np.zeros(n_lanes))

    @classmethod
    def fit(
        cls,
        observations: Sequence[WorkloadObservation],
        query_types: Sequence[QueryTypeName] = QUERY_TYPES,
        decay_rate: float | None = None,
    ) -> DecayingWorkload:
        """Least-squares fit of w0, Δ_q (and λ unless given) to rated workloads.

        Uses :func:`scipy.optimize.least_squares` with w0 ∈ [0, 1], Δ_q ≥ 0,
        λ ≥ 0; the clamp at 1 is part of the model being fitted.

        Raises :class:`~biteask.errors.BiteaskInputError` (a ``ValueError``)
        when there are fewer observations than free coefficients (w0, one Δ
        per query type, λ unless given), when no observation mentions one of
        ``query_types``, or when an observation has a rating outside [0, 1]
        or NaN, a non-finite timestep, or an unknown query type; the message
        names the observation's index and field, e.g.
        ``observations[3].rated_workload``.
        """
        from scipy.optimize import least_squares

        types = list(query_types)
        fit_decay = decay_rate is None
        if decay_rate is not None and not (0.0 <= decay_rate < math.inf):
            raise BiteaskInputError("decay_rate", f"must be a finite number >= 0, got {decay_rate}")
        _check_fit_inputs(observations, types, fit_decay)

        def unpack(theta: NDArray[np.float64]) -> DecayingWorkload:
            lam = float(theta[-1]) if fit_decay else float(decay_rate or 0.0)
            return cls(
                float(theta[0]),
                dict(zip(types, map(float, theta[1 : 1 + len(types)]), strict=True)),
                lam,
            )

        rated = np.array([o.rated_workload for o in observations])

        def residuals(theta: NDArray[np.float64]) -> NDArray[np.float64]:
            model = unpack(theta)
            predicted = [model.predict(o.query_type, o.timestep, o.history) for o in observations]
            result: NDArray[np.float64] = np.asarray(predicted) - rated
            return result

        start = [
            INITIAL_WORKLOAD["mobility_limited"],
            *(DEFAULT_INCREMENTS.get(q, 0.1) for q in types),
        ]
        low = [0.0] * (1 + len(types))
        high = [1.0] * (1 + len(types))
        if fit_decay:
            start.append(DEFAULT_DECAY_RATE)
            low.append(0.0)
            high.append(10.0)
        solution = least_squares(residuals, np.asarray(start), bounds=(low, high))
        return unpack(solution.x)


def _check_fit_inputs(
    observations: Sequence[WorkloadObservation], types: Sequence[QueryTypeName], fit_decay: bool
) -> None:
    """Every observation fittable, and enough of them to determine every coefficient."""
    for index, obs in enumerate(observations):
        _check_observation(index, obs, types)
    free = ["w0", *(f"Δ_{q}" for q in types), *(["λ"] if fit_decay else [])]
    # Fewer ratings than coefficients leave the fit underdetermined:
    # least_squares would return its starting point or an arbitrary
    # minimiser, and the model would look fitted when it is not.
    if len(observations) < len(free):
        raise BiteaskInputError(
            "observations",
            f"fitting {', '.join(free)} needs at least {len(free)} observations "
            f"(one per free coefficient), got {len(observations)}",
        )
    # The same holds for a query type no observation mentions: its Δ would
    # stay at the starting value and be reported as if it had been fitted.
    seen = {q for o in observations for q in (o.query_type, *(p.query_type for p in o.history))}
    unseen = [q for q in types if q not in seen]
    if unseen:
        raise BiteaskInputError(
            "observations",
            f"no observation asks or has asked query type {unseen[0]!r}, so Δ_{unseen[0]} "
            f"cannot be fitted; pass query_types={[q for q in types if q in seen]}",
        )


def _check_observation(
    index: int, obs: WorkloadObservation, types: Sequence[QueryTypeName]
) -> None:
    """Reject a rating or timestep the model cannot fit, naming the observation and field."""
    where = f"observations[{index}]"
    rated = obs.rated_workload
    # NaN fails both comparisons, so it is caught here too.
    if not (isinstance(rated, numbers.Real) and 0.0 <= rated <= 1.0):
        raise BiteaskInputError(
            f"{where}.rated_workload", f"must be a number in [0, 1], got {rated!r}"
        )
    if not (isinstance(obs.timestep, numbers.Real) and math.isfinite(obs.timestep)):
        raise BiteaskInputError(
            f"{where}.timestep", f"must be a finite number, got {obs.timestep!r}"
        )
    if obs.query_type not in types:
        raise BiteaskInputError(
            f"{where}.query_type", f"unknown query type {obs.query_type!r}; known: {list(types)}"
        )
    for k, past in enumerate(obs.history):
        if not (isinstance(past.timestep, numbers.Real) and math.isfinite(past.timestep)):
            raise BiteaskInputError(
                f"{where}.history[{k}].timestep", f"must be a finite number, got {past.timestep!r}"
            )
        if past.query_type not in types:
            raise BiteaskInputError(
                f"{where}.history[{k}].query_type",
                f"unknown query type {past.query_type!r}; known: {list(types)}",
            )


@dataclass
class DecayingTracker:
    """Lane state of :class:`DecayingWorkload`: the decayed sum of past increments."""

    model: DecayingWorkload
    load: FloatArray

    def predict(self, lanes: IntArray, query_type: QueryTypeName) -> FloatArray:
        """w0 + Δ_q + decayed load, clamped at 1, per lane."""
        raw = self.model.initial + self.model.increment(query_type) + self.load[lanes]
        result: FloatArray = np.round(np.minimum(1.0, raw), WORKLOAD_DECIMALS).astype(np.float64)
        return result

    def observe(self, lanes: IntArray, query_type: QueryTypeName, asked: BoolArray) -> None:
        """Add Δ_q to the lanes that asked."""
        self.load[lanes[asked]] += self.model.increment(query_type)

    def tick(self, lanes: IntArray) -> None:
        """One timestep passes: every past increment decays by e^{−λ}."""
        self.load[lanes] *= math.exp(-self.model.decay_rate)
