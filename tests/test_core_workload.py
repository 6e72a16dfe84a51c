"""The default predictive workload model (our assumption; DESIGN.md "Workload").

w(q, t) = min(1, w0 + Δ_q + Σ_j Δ_{q_j} e^{−λ (t − t_j)}), with defaults
w0 = 0.20 (mobility limited) or 0.10 (no limitations), Δ_label = 0.15,
Δ_action = 0.10, λ = 0.5 per timestep.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biteask.workload import (
    DecayingWorkload,
    PastQuery,
    WorkloadObservation,
)


def test_first_questions_cost() -> None:
    model = DecayingWorkload()
    assert model.initial == 0.20
    assert model.increments["label"] == 0.15
    assert model.increments["action"] == 0.10
    assert model.decay_rate == 0.5
    assert model.predict("label", 0, []) == 0.35
    assert model.predict("action", 0, []) == 0.30
    # The clock does not matter without history.
    assert model.predict("label", 17, []) == 0.35


def test_label_query_then_next_timestep() -> None:
    model = DecayingWorkload()
    history = [PastQuery("label", 0)]
    # At t = 1: 0.35 + 0.15·e^{−0.5} = 0.35 + 0.0909796… = 0.4409796…
    assert model.predict("label", 1, history) == pytest.approx(0.35 + 0.15 * math.exp(-0.5))
    assert model.predict("label", 1, history) == pytest.approx(0.44098, abs=1e-5)
    # An action question after it: 0.30 + 0.15·e^{−0.5}.
    assert model.predict("action", 1, history) == pytest.approx(0.30 + 0.15 * math.exp(-0.5))
    # In the same timestep, no decay yet: 0.35 + 0.15 = 0.50.
    assert model.predict("label", 0, history) == pytest.approx(0.50)


def test_two_past_queries_add_up() -> None:
    model = DecayingWorkload()
    history = [PastQuery("label", 0), PastQuery("action", 1)]
    # At t = 2: 0.35 + 0.15·e^{−1} + 0.10·e^{−0.5}
    expected = 0.35 + 0.15 * math.exp(-1.0) + 0.10 * math.exp(-0.5)
    assert model.predict("label", 2, history) == pytest.approx(expected)


def test_future_queries_are_ignored() -> None:
    model = DecayingWorkload()
    assert model.predict("label", 1, [PastQuery("label", 2)]) == 0.35


def test_workload_decays_toward_w0_plus_delta() -> None:
    model = DecayingWorkload()
    history = [PastQuery("label", 0)]
    values = [model.predict("label", t, history) for t in range(0, 40)]
    assert all(a >= b for a, b in itertools.pairwise(values))
    assert all(a > b for a, b in itertools.pairwise(values[:10]))
    assert values[0] == pytest.approx(0.50)
    assert values[-1] == pytest.approx(0.35, abs=1e-8)
    assert model.predict("label", 1000, history) == 0.35


def test_workload_is_clamped_at_one() -> None:
    model = DecayingWorkload()
    burst = [PastQuery("label", 0)] * 10  # 0.35 + 1.5 before the clamp
    assert model.predict("label", 0, burst) == 1.0
    assert model.predict("action", 0, burst) == 1.0
    tracker = model.tracker(1)
    lanes = np.array([0])
    for _ in range(10):
        tracker.observe(lanes, "label", np.array([True]))
    assert tracker.predict(lanes, "label").tolist() == [1.0]


def test_a_burst_pushes_past_point_four() -> None:
    model = DecayingWorkload()
    assert model.predict("label", 1, [PastQuery("label", 0)]) > 0.4
    assert model.predict("action", 1, [PastQuery("action", 0)]) < 0.4  # 0.30 + 0.0607
    assert model.predict("action", 1, [PastQuery("label", 0), PastQuery("action", 0)]) > 0.4


def test_profiles() -> None:
    relaxed = DecayingWorkload.for_profile("no_limitations")
    assert relaxed.initial == 0.10
    assert relaxed.predict("label", 0, []) == 0.25
    assert relaxed.predict("action", 0, []) == 0.20
    limited = DecayingWorkload.for_profile("mobility_limited")
    assert limited.predict("label", 0, []) == 0.35
    custom = DecayingWorkload.for_profile("no_limitations", label=0.3, decay_rate=1.0)
    assert custom.predict("label", 0, []) == 0.40
    assert custom.decay_rate == 1.0
    with pytest.raises(ValueError, match="profile"):
        DecayingWorkload.for_profile("sleepy")  # type: ignore[arg-type]


def test_unknown_query_type_is_an_error() -> None:
    model = DecayingWorkload()
    with pytest.raises(ValueError, match="dance"):
        model.predict("dance", 0, [])
    with pytest.raises(ValueError, match="dance"):
        model.predict("label", 1, [PastQuery("dance", 0)])
    with pytest.raises(ValueError, match="dance"):
        model.tracker(2).predict(np.array([0, 1]), "dance")


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError):
        DecayingWorkload(initial=1.5)
    with pytest.raises(ValueError):
        DecayingWorkload(decay_rate=-0.1)
    with pytest.raises(ValueError):
        DecayingWorkload(increments={"label": -0.1})


def test_tracker_by_hand() -> None:
    model = DecayingWorkload()
    tracker = model.tracker(3)
    lanes = np.array([0, 1, 2])
    assert tracker.predict(lanes, "label").tolist() == [0.35, 0.35, 0.35]
    tracker.observe(lanes, "label", np.array([True, False, False]))
    tracker.observe(lanes, "action", np.array([False, True, False]))
    assert tracker.predict(lanes, "label").tolist() == pytest.approx([0.50, 0.45, 0.35])
    tracker.tick(lanes)
    expected = [0.35 + 0.15 * math.exp(-0.5), 0.35 + 0.10 * math.exp(-0.5), 0.35]
    assert tracker.predict(lanes, "label").tolist() == pytest.approx(expected)
    # Only ticked lanes age.
    tracker.tick(np.array([0]))
    assert tracker.predict(np.array([0, 1]), "label").tolist() == pytest.approx(
        [0.35 + 0.15 * math.exp(-1.0), 0.35 + 0.10 * math.exp(-0.5)]
    )


TYPES = ("label", "action", "confirm")


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(
        st.lists(
            st.tuples(st.sampled_from(TYPES), st.lists(st.booleans(), min_size=3, max_size=3))
        ),
        min_size=1,
        max_size=8,
    ),
    initial=st.sampled_from([0.10, 0.20]),
    decay=st.sampled_from([0.0, 0.5, 1.3]),
)
def test_tracker_agrees_with_predict(
    steps: list[list[tuple[str, list[bool]]]], initial: float, decay: float
) -> None:
    """Three lanes, random questions at random timesteps: tracker == predict(history)."""
    model = DecayingWorkload(initial=initial, decay_rate=decay)
    tracker = model.tracker(3)
    lanes = np.arange(3)
    histories: list[list[PastQuery]] = [[], [], []]
    for t, events in enumerate(steps):
        for query_type, asked in events:
            for q in TYPES:
                vectorised = tracker.predict(lanes, q)
                scalar = [model.predict(q, t, h) for h in histories]
                assert vectorised.tolist() == pytest.approx(scalar, abs=1e-9)
            tracker.observe(lanes, query_type, np.array(asked))
            for lane in range(3):
                if asked[lane]:
                    histories[lane].append(PastQuery(query_type, t))
        tracker.tick(lanes)
    t_end = len(steps)
    for q in TYPES:
        scalar = [model.predict(q, t_end, h) for h in histories]
        assert tracker.predict(lanes, q).tolist() == pytest.approx(scalar, abs=1e-9)


def _observations(model: DecayingWorkload, seed: int, n: int) -> list[WorkloadObservation]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = int(rng.integers(0, 8))
        k = int(rng.integers(0, 4))
        history = tuple(
            PastQuery(str(rng.choice(TYPES)), int(rng.integers(0, t + 1))) for _ in range(k)
        )
        query_type = str(rng.choice(TYPES))
        out.append(
            WorkloadObservation(history, query_type, t, model.predict(query_type, t, history))
        )
    return out


def test_fit_recovers_known_coefficients() -> None:
    truth = DecayingWorkload(
        initial=0.12, increments={"label": 0.22, "action": 0.07, "confirm": 0.03}, decay_rate=0.8
    )
    observations = _observations(truth, seed=1, n=80)
    assert max(o.rated_workload for o in observations) < 1.0  # no clamp in play
    fitted = DecayingWorkload.fit(observations)
    assert fitted.initial == pytest.approx(0.12, abs=1e-3)
    assert fitted.increments["label"] == pytest.approx(0.22, abs=1e-3)
    assert fitted.increments["action"] == pytest.approx(0.07, abs=1e-3)
    assert fitted.increments["confirm"] == pytest.approx(0.03, abs=1e-3)
    assert fitted.decay_rate == pytest.approx(0.8, abs=1e-3)


def test_fit_with_fixed_decay_rate() -> None:
    truth = DecayingWorkload(
        initial=0.25, increments={"label": 0.10, "action": 0.18, "confirm": 0.02}, decay_rate=0.5
    )
    fitted = DecayingWorkload.fit(_observations(truth, seed=2, n=60), decay_rate=0.5)
    assert fitted.decay_rate == 0.5
    assert fitted.initial == pytest.approx(0.25, abs=1e-3)
    assert fitted.increments["label"] == pytest.approx(0.10, abs=1e-3)
    assert fitted.increments["action"] == pytest.approx(0.18, abs=1e-3)
    assert fitted.increments["confirm"] == pytest.approx(0.02, abs=1e-3)


def test_fit_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        DecayingWorkload.fit([])
    bad = [WorkloadObservation((PastQuery("dance", 0),), "label", 1, 0.4)]
    with pytest.raises(ValueError, match="dance"):
        DecayingWorkload.fit(bad)


def _rated(n: int, rated: float = 0.3) -> list[WorkloadObservation]:
    """n observations covering every query type, each rated ``rated``."""
    types = ("label", "action", "confirm")
    return [
        WorkloadObservation((PastQuery(types[(i + 1) % 3], 0),), types[i % 3], 1, rated)
        for i in range(n)
    ]


def test_fit_on_too_few_observations_says_how_many_are_needed() -> None:
    # w0, three Δ and λ: five free coefficients.
    with pytest.raises(ValueError, match=r"needs at least 5 observations .* got 1") as info:
        DecayingWorkload.fit(_rated(1))
    assert "w0, Δ_label, Δ_action, Δ_confirm, λ" in str(info.value)
    # With λ fixed one observation fewer is enough.
    with pytest.raises(ValueError, match="needs at least 4 observations"):
        DecayingWorkload.fit(_rated(3), decay_rate=0.5)
    DecayingWorkload.fit(_rated(4), decay_rate=0.5)


@pytest.mark.parametrize("rated", [1.2, -0.1, math.nan, math.inf])
def test_fit_rejects_a_rating_outside_0_1_naming_the_observation(rated: float) -> None:
    observations = _rated(6)
    observations[3] = WorkloadObservation((), "label", 2, rated)
    with pytest.raises(ValueError, match=r"observations\[3\]\.rated_workload: must be a number"):
        DecayingWorkload.fit(observations)


def test_fit_rejects_nan_timesteps_and_unknown_types_naming_the_field() -> None:
    observations = _rated(6)
    observations[2] = WorkloadObservation((), "label", math.nan, 0.3)
    with pytest.raises(ValueError, match=r"observations\[2\]\.timestep: must be a finite number"):
        DecayingWorkload.fit(observations)
    observations[2] = WorkloadObservation(
        (PastQuery("label", 0), PastQuery("dance", 1)), "label", 2, 0.3
    )
    with pytest.raises(ValueError, match=r"observations\[2\]\.history\[1\]\.query_type: .*'dance'"):
        DecayingWorkload.fit(observations)


def test_fit_rejects_a_query_type_no_observation_mentions() -> None:
    observations = [WorkloadObservation((), "label", t, 0.35) for t in range(6)]
    with pytest.raises(ValueError, match=r"no observation asks or has asked query type 'action'"):
        DecayingWorkload.fit(observations)
    fitted = DecayingWorkload.fit(observations, query_types=["label"], decay_rate=0.5)
    assert fitted.predict("label", 0, []) == pytest.approx(0.35, abs=1e-6)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"decay_rate": math.nan},
        {"decay_rate": math.inf},
        {"increments": {"label": math.nan}},
        {"initial": math.nan},
    ],
)
def test_nan_coefficients_are_rejected(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="must be"):
        DecayingWorkload(**kwargs)  # type: ignore[arg-type]
