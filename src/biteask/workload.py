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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from biteask.outputs import BoolArray, FloatArray, IntArray

QueryType = str
#: Query types of the bite-acquisition pipeline: m1 asks for the food label,
#: m2 for the acquisition action; a yes/no confirmation is the cheapest.
QUERY_TYPES: tuple[QueryType, ...] = ("label", "action", "confirm")
Profile = Literal["mobility_limited", "no_limitations"]
INITIAL_WORKLOAD: Mapping[str, float] = {"mobility_limited": 0.20, "no_limitations": 0.10}
DEFAULT_INCREMENTS: Mapping[str, float] = {"label": 0.15, "action": 0.10, "confirm": 0.05}
DEFAULT_DECAY_RATE = 0.5

#: Workloads are rounded to this many decimals so that decimal thresholds
#: (ε = 0.35) compare as written rather than as 0.35000000000000003.
WORKLOAD_DECIMALS = 10


@dataclass(frozen=True, slots=True)
class PastQuery:
    """A question already asked: its type and the timestep it was asked at."""

    query_type: QueryType
    timestep: float


@dataclass(frozen=True, slots=True)
class WorkloadObservation:
    """A logged pair for fitting: a query history and the workload the person rated."""

    history: tuple[PastQuery, ...]
    query_type: QueryType
    timestep: float
    rated_workload: float


class WorkloadTracker(Protocol):
    """Vectorised workload state of many independent sessions ("lanes")."""

    def predict(self, lanes: IntArray, query_type: QueryType) -> FloatArray:
        """Predicted workload of asking ``query_type`` now, per lane."""

    def observe(self, lanes: IntArray, query_type: QueryType, asked: BoolArray) -> None:
        """Record that the lanes where ``asked`` is true asked ``query_type`` now."""

    def tick(self, lanes: IntArray) -> None:
        """Advance the clock of ``lanes`` by one timestep."""


class WorkloadModel(Protocol):
    """A predictive workload model: what asking a question now would cost."""

    def predict(
        self, query_type: QueryType, timestep: float, history: Sequence[PastQuery]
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
    increments: Mapping[QueryType, float] = field(default_factory=lambda: dict(DEFAULT_INCREMENTS))
    decay_rate: float = DEFAULT_DECAY_RATE

    def __post_init__(self) -> None:
        if not 0.0 <= self.initial <= 1.0:
            raise ValueError(f"initial workload must be in [0, 1], got {self.initial}")
        if self.decay_rate < 0:
            raise ValueError(f"decay rate must be >= 0, got {self.decay_rate}")
        for query_type, delta in self.increments.items():
            if delta < 0:
                raise ValueError(f"increment of {query_type!r} must be >= 0, got {delta}")

    @classmethod
    def for_profile(cls, profile: Profile, **overrides: float) -> DecayingWorkload:
        """The default model for a user profile ("mobility_limited" or "no_limitations")."""
        if profile not in INITIAL_WORKLOAD:
            raise ValueError(
                f"unknown user profile {profile!r}; expected one of {list(INITIAL_WORKLOAD)}"
            )
        decay = overrides.pop("decay_rate", DEFAULT_DECAY_RATE)
        increments = dict(DEFAULT_INCREMENTS)
        increments.update(overrides)
        return cls(INITIAL_WORKLOAD[profile], increments, decay)

    def increment(self, query_type: QueryType) -> float:
        """Δ_q, with a clear error for an unknown query type."""
        try:
            return self.increments[query_type]
        except KeyError:
            raise ValueError(
                f"unknown query type {query_type!r}; expected one of {list(self.increments)}"
            ) from None

    def predict(
        self, query_type: QueryType, timestep: float, history: Sequence[PastQuery]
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
        query_types: Sequence[QueryType] = QUERY_TYPES,
        decay_rate: float | None = None,
    ) -> DecayingWorkload:
        """Least-squares fit of w0, Δ_q (and λ unless given) to rated workloads.

        Uses :func:`scipy.optimize.least_squares` with w0 ∈ [0, 1], Δ_q ≥ 0,
        λ ≥ 0; the clamp at 1 is part of the model being fitted.
        """
        from scipy.optimize import least_squares

        if not observations:
            raise ValueError("fitting a workload model needs at least one observation")
        types = list(query_types)
        for obs in observations:
            for q in (obs.query_type, *(p.query_type for p in obs.history)):
                if q not in types:
                    raise ValueError(f"observation uses unknown query type {q!r}; known: {types}")
        fit_decay = decay_rate is None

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


@dataclass
class DecayingTracker:
    """Lane state of :class:`DecayingWorkload`: the decayed sum of past increments."""

    model: DecayingWorkload
    load: FloatArray

    def predict(self, lanes: IntArray, query_type: QueryType) -> FloatArray:
        """w0 + Δ_q + decayed load, clamped at 1, per lane."""
        raw = self.model.initial + self.model.increment(query_type) + self.load[lanes]
        result: FloatArray = np.round(np.minimum(1.0, raw), WORKLOAD_DECIMALS).astype(np.float64)
        return result

    def observe(self, lanes: IntArray, query_type: QueryType, asked: BoolArray) -> None:
        """Add Δ_q to the lanes that asked."""
        self.load[lanes[asked]] += self.model.increment(query_type)

    def tick(self, lanes: IntArray) -> None:
        """One timestep passes: every past increment decays by e^{−λ}."""
        self.load[lanes] *= math.exp(-self.model.decay_rate)
