"""Calibration data and intervals of Section II-A, with values checkable by hand."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biteask.backends.base import (
    ActionRequests,
    Answer,
    DetectionRequests,
    Query,
    action_vocabulary,
    label_vocabulary,
)
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import (
    CalibrationData,
    CalibrationEntry,
    ConfidenceIntervals,
    SuccessRateIntervals,
)
from biteask.foods import FoodCatalog, load_catalog, load_dishes, split_dishes
from biteask.outputs import NO_TOKEN, Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.calibrate import build_calibration
from biteask.protocol.run import DEFAULT_SEED
from biteask.protocol.substitute import resolve_targets

X = NO_TOKEN
# Token ids used below: plate labels 0, 1, 2, 3 (A, B, C, D); foods not on the plate 7, 8, 9.
A, B, C, D = 0, 1, 2, 3


def resolve(
    detections: list[int], plate: list[int], targets: list[int], seed: int = 0
) -> tuple[list[int], list[bool]]:
    """resolve_targets on one image."""
    chosen, identified = resolve_targets(
        np.array([detections], dtype=np.int64),
        np.array([plate], dtype=np.int64),
        np.array([targets], dtype=np.int64),
        np.random.default_rng(seed),
    )
    return [int(i) for i in chosen[0]], [bool(b) for b in identified[0]]


# ------------------------------------------------------- resolve_targets ---


def test_identified_targets_use_their_matching_detection() -> None:
    # Detections name B, A, C in that order; each target finds its own.
    chosen, identified = resolve([B, A, C], [A, B, C], [A, B, C])
    assert chosen == [1, 0, 2]
    assert identified == [True, True, True]


def test_unidentified_target_takes_the_only_unmatched_detection() -> None:
    # Plate A, B; m1 said A and 9 (9 is on no plate): B is stood for by detection 1.
    for seed in range(20):
        chosen, identified = resolve([A, 9], [A, B], [A, B], seed)
        assert chosen == [0, 1]
        assert identified == [True, False]


def test_each_unmatched_detection_is_used_at_most_once_per_image() -> None:
    # Plate A, B, C; detections A, 8, 9: B and C take 8 and 9 in some order, never the same.
    seen: set[tuple[int, ...]] = set()
    for seed in range(40):
        chosen, identified = resolve([A, 8, 9], [A, B, C], [A, B, C], seed)
        assert chosen[0] == 0
        assert identified == [True, False, False]
        assert sorted(chosen[1:]) == [1, 2]
        seen.add(tuple(chosen))
    # Both orders happen: the substitute is drawn, not taken in list order.
    assert seen == {(0, 1, 2), (0, 2, 1)}


def test_when_no_unmatched_remain_a_matched_detection_is_reused() -> None:
    # Plate A, B, C, D; detections A, B, 9. C takes 9; D has nothing unmatched left,
    # so it reuses A's or B's detection (both matched).
    reused: Counter[int] = Counter()
    for seed in range(60):
        chosen, identified = resolve([A, B, 9], [A, B, C, D], [A, B, C, D], seed)
        assert chosen[:3] == [0, 1, 2]
        assert identified == [True, True, False, False]
        assert chosen[3] in (0, 1)
        reused[chosen[3]] += 1
    assert reused[0] > 0 and reused[1] > 0


def test_a_detection_of_another_plate_item_is_matched_not_unmatched() -> None:
    # Plate A, B; m1 saw A twice (B mistaken for A). There is no unmatched detection,
    # so B reuses one of the two A detections.
    for seed in range(10):
        chosen, identified = resolve([A, A], [A, B], [A, B], seed)
        assert chosen[0] == 0  # the first matching detection
        assert chosen[1] in (0, 1)
        assert identified == [True, False]


def test_image_without_detections_gives_minus_one() -> None:
    chosen, identified = resolve([X, X, X], [A, B, C], [A, B, C])
    assert chosen == [-1, -1, -1]
    assert identified == [False, False, False]


def test_padded_targets_give_minus_one() -> None:
    chosen, identified = resolve([A, B], [A, B], [A, X])
    assert chosen == [0, -1]
    assert identified == [True, False]


def test_unused_detection_slots_are_never_chosen() -> None:
    for seed in range(20):
        chosen, _ = resolve([X, 9, X], [A], [A], seed)
        assert chosen == [1]


def test_resolve_is_batched_over_images_independently() -> None:
    detections = np.array([[A, 9, X], [X, X, X], [C, B, A]], dtype=np.int64)
    plate = np.array([[A, B, X], [A, X, X], [A, B, C]], dtype=np.int64)
    chosen, identified = resolve_targets(detections, plate, plate, np.random.default_rng(3))
    assert chosen.tolist() == [[0, 1, -1], [-1, -1, -1], [2, 1, 0]]
    assert identified.tolist() == [
        [True, False, False],
        [False, False, False],
        [True, True, True],
    ]


def test_resolve_is_deterministic_for_a_seed() -> None:
    rng_detections = np.random.default_rng(0)
    detections = rng_detections.integers(0, 10, size=(50, 6))
    plate = np.tile(np.array([A, B, C, D, X, X]), (50, 1))
    first = resolve_targets(detections, plate, plate, np.random.default_rng(11))
    second = resolve_targets(detections, plate, plate, np.random.default_rng(11))
    assert np.array_equal(first[0], second[0])
    assert np.array_equal(first[1], second[1])


def test_substitute_draw_is_roughly_uniform() -> None:
    # One target, three unmatched detections: each should be drawn ~1/3 of the time.
    n = 3000
    detections = np.tile(np.array([7, 8, 9], dtype=np.int64), (n, 1))
    plate = np.full((n, 1), A, dtype=np.int64)
    chosen, identified = resolve_targets(detections, plate, plate, np.random.default_rng(5))
    assert not identified.any()
    counts = np.bincount(chosen[:, 0], minlength=3)
    assert counts.sum() == n
    assert np.all(np.abs(counts / n - 1 / 3) < 0.05), counts


@settings(max_examples=60, deadline=None)
@given(
    detections=st.lists(st.sampled_from([A, B, C, D, 7, 8, 9, X]), min_size=1, max_size=6),
    plate_size=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
)
def test_resolve_targets_properties(detections: list[int], plate_size: int, seed: int) -> None:
    plate = [A, B, C, D][:plate_size]
    chosen, identified = resolve(detections, plate, plate, seed)
    valid = [i for i, d in enumerate(detections) if d != X]
    unmatched = [i for i in valid if detections[i] not in plate]
    matched = [i for i in valid if detections[i] in plate]
    used: list[int] = []
    for target, pick, ident in zip(plate, chosen, identified, strict=True):
        if not valid:
            assert pick == -1 and not ident
            continue
        assert pick in valid
        if target in detections:
            assert ident
            assert pick == detections.index(target)
            continue
        assert not ident
        remaining = [u for u in unmatched if u not in used]
        if remaining:
            # An unmatched detection not yet used as a substitute.
            assert pick in remaining
            used.append(pick)
        elif matched:
            # None remain: a matched detection of the same image is reused.
            assert pick in matched
    assert len(used) == len(set(used))


# --------------------------------------------------- ConfidenceIntervals ---


def test_confidence_intervals_by_hand() -> None:
    # top 80, 100 → μ* = 90, σ* = 10 (population; the sample std would be 14.14).
    # second 20, missing → 20, 0 → μ+ = 10, σ+ = 10.
    ci = ConfidenceIntervals.from_confidences([80.0, 100.0], [20.0, float("nan")])
    assert ci.top_mean == pytest.approx(90.0)
    assert ci.top_std == pytest.approx(10.0)
    assert ci.second_mean == pytest.approx(10.0)
    assert ci.second_std == pytest.approx(10.0)
    assert ci.n_entries == 2
    assert ci.top_interval == pytest.approx((80.0, 100.0))
    assert ci.second_interval == pytest.approx((0.0, 20.0))


def test_confidence_intervals_three_values() -> None:
    # top 90, 96, 99: μ = 95, deviations −5, 1, 4 → σ² = 42/3 = 14.
    ci = ConfidenceIntervals.from_confidences([90.0, 96.0, 99.0], [6.0, 3.0, 0.0])
    assert ci.top_mean == pytest.approx(95.0)
    assert ci.top_std == pytest.approx(math.sqrt(14.0))
    assert ci.second_mean == pytest.approx(3.0)
    assert ci.second_std == pytest.approx(math.sqrt(6.0))  # (9 + 0 + 9) / 3


def test_confidence_intervals_from_entries_missing_second_is_zero() -> None:
    entries = [
        CalibrationEntry(
            "a", ModuleOutput((Candidate("x", 80.0), Candidate("y", 20.0))), "x", True
        ),
        CalibrationEntry("b", ModuleOutput((Candidate("x", 100.0),)), "x", True),
    ]
    ci = ConfidenceIntervals.from_entries(entries)
    assert (ci.top_mean, ci.top_std, ci.second_mean, ci.second_std) == pytest.approx(
        (90.0, 10.0, 10.0, 10.0)
    )


def test_confidence_intervals_empty_is_an_error() -> None:
    with pytest.raises(ValueError):
        ConfidenceIntervals.from_confidences([], [])
    with pytest.raises(ValueError):
        ConfidenceIntervals.from_entries([])


def test_confidence_intervals_closed_membership() -> None:
    ci = ConfidenceIntervals(93.62, 12.51, 5.82, 11.66)
    assert ci.in_top(81.11) and ci.in_top(106.13) and ci.in_top(81.12)
    assert not ci.in_top(81.10) and not ci.in_top(106.14)
    assert ci.in_second(17.48) and ci.in_second(-5.84) and ci.in_second(0.0)
    assert not ci.in_second(17.49)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0, 100, allow_nan=False), st.floats(0, 100, allow_nan=False)),
        min_size=1,
        max_size=30,
    )
)
def test_confidence_intervals_match_numpy_population_std(pairs: list[tuple[float, float]]) -> None:
    top = [p[0] for p in pairs]
    second = [p[1] for p in pairs]
    ci = ConfidenceIntervals.from_confidences(top, second)
    assert ci.top_mean == pytest.approx(float(np.mean(top)))
    assert ci.top_std == pytest.approx(float(np.std(top, ddof=0)), abs=1e-9)
    assert ci.second_std == pytest.approx(float(np.std(second, ddof=0)), abs=1e-9)
    assert ci.n_entries == len(pairs)


# -------------------------------------------------- SuccessRateIntervals ---

SKEWER = ModuleOutput((Candidate("skewer", 70.0), Candidate("scoop", 20.0)))
SCOOP = ModuleOutput((Candidate("scoop", 60.0), Candidate("skewer", 30.0)))


def test_success_rate_intervals_seven_three() -> None:
    sr = SuccessRateIntervals.from_outputs([SKEWER] * 7 + [SCOOP] * 3)
    assert sr.majority_token == "skewer"
    assert sr.s_top == pytest.approx(0.7)
    assert sr.sigma_top == pytest.approx(math.sqrt(0.21))
    assert sr.s_second == pytest.approx(0.3)
    assert sr.sigma_second == pytest.approx(math.sqrt(0.21))
    assert sr.n_trials == 10
    assert sr.top_interval == pytest.approx((0.7 - math.sqrt(0.21), 0.7 + math.sqrt(0.21)))
    assert sr.second_interval == pytest.approx((0.3 - math.sqrt(0.21), 0.3 + math.sqrt(0.21)))
    # G = (0.3 + 0.458) − (0.7 − 0.458) = 2·sqrt(0.21) − 0.4
    assert sr.gap == pytest.approx(2 * math.sqrt(0.21) - 0.4)


def test_success_rate_intervals_unanimous() -> None:
    sr = SuccessRateIntervals.from_outputs([SKEWER] * 10)
    assert (sr.s_top, sr.sigma_top, sr.s_second, sr.sigma_second) == (1.0, 0.0, 0.0, 0.0)
    assert sr.gap == -1.0


def test_success_rate_second_missing_counts_as_failure() -> None:
    alone = ModuleOutput((Candidate("scoop", 90.0),))
    sr = SuccessRateIntervals.from_outputs([SKEWER, SKEWER, SKEWER, alone])
    assert sr.majority_token == "skewer"
    assert sr.s_top == pytest.approx(0.75)
    assert sr.s_second == 0.0  # the lone "scoop" has no second, so no second-choice success


def test_majority_tie_goes_to_the_first_seen_top() -> None:
    assert SuccessRateIntervals.from_outputs([SCOOP] * 5 + [SKEWER] * 5).majority_token == "scoop"
    assert SuccessRateIntervals.from_outputs([SKEWER] * 5 + [SCOOP] * 5).majority_token == "skewer"
    mixed = [SKEWER, SCOOP, SCOOP, SKEWER]
    assert SuccessRateIntervals.from_outputs(mixed).majority_token == "skewer"


def test_success_rate_needs_at_least_one_trial() -> None:
    with pytest.raises(ValueError):
        SuccessRateIntervals.from_outputs([])


# ------------------------------------------------------ build_calibration ---


@dataclass
class SpyBackend:
    """A SimulatedBackend that remembers the m2 requests it was asked."""

    inner: SimulatedBackend
    name: str = "spy"
    model: str = "spy"
    simulated: bool = True
    action_requests: list[ActionRequests] = field(default_factory=list)

    def ask(self, query: Query) -> list[Answer]:
        return self.inner.ask(query)

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays:
        return self.inner.detect_foods(requests, vocabulary)

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
        self.action_requests.append(requests)
        return self.inner.select_actions(requests, vocabulary)


@pytest.fixture(scope="module")
def catalog() -> FoodCatalog:
    return load_catalog()


def _build(
    catalog: FoodCatalog, seed: int, difficulty: float = 1.0
) -> tuple[CalibrationData, SpyBackend]:
    dishes = split_dishes(load_dishes(catalog), "calibration")
    spy = SpyBackend(SimulatedBackend(catalog, seed=seed, difficulty_scale=difficulty))
    data = build_calibration(
        spy,
        [img for d in dishes for img in d.images],
        np.random.default_rng(seed),
        label_vocabulary(catalog),
        action_vocabulary(catalog),
    )
    return data, spy


@pytest.mark.parametrize(("seed", "difficulty"), [(DEFAULT_SEED, 1.0), (1, 4.0), (2, 8.0)])
def test_build_calibration_on_builtin_dishes(
    catalog: FoodCatalog, seed: int, difficulty: float
) -> None:
    data, spy = _build(catalog, seed, difficulty)
    # Every item on every plate image of the 6 calibration dishes: 3+3+3+6+3+6 = 24.
    assert len(data.m1_entries) == 24
    assert len(data.m2_entries) == 24
    ids = [e.instance_id for e in data.m1_entries]
    assert len(set(ids)) == 24
    assert ids == [e.instance_id for e in data.m2_entries]
    per_image = Counter(i.split("#")[0] for i in ids)
    assert per_image["fettuccine_chicken_broccoli/step-1"] == 3
    assert per_image["fettuccine_chicken_broccoli/step-3"] == 1
    assert len(per_image) == 14  # one plate image per item eaten
    for entry in data.m1_entries:
        assert entry.ground_truth == entry.instance_id.split("#")[1]
        assert entry.identified == (entry.output.top.token == entry.ground_truth)
        assert len(entry.output.candidates) <= 5
    for entry in data.m2_entries:
        assert entry.ground_truth == catalog.action_of(entry.instance_id.split("#")[1])
        assert entry.identified == (entry.output.top.token == entry.ground_truth)
    # m2 was asked about the label m1 gave for the target (identified or substituted).
    assert len(spy.action_requests) == 1
    requests = spy.action_requests[0]
    assert len(requests) == 24
    asked = [requests.label(r) for r in range(len(requests))]
    assert asked == [e.output.top.token for e in data.m1_entries]
    for r, entry in enumerate(data.m1_entries):
        image = requests.images[int(requests.image_index[r])]
        assert image.instance_id == entry.instance_id
        assert image.items[int(requests.target_index[r])].label == entry.ground_truth
    # Intervals are those of the entries.
    again = ConfidenceIntervals.from_entries(list(data.m1_entries))
    assert data.m1.top_mean == pytest.approx(again.top_mean)
    assert data.intervals("m2") is data.m2


def test_build_calibration_hard_model_substitutes(catalog: FoodCatalog) -> None:
    # A much harder model misses some targets; every target still has an entry.
    data, _ = _build(catalog, 3, 10.0)
    assert len(data.m1_entries) == 24
    assert any(not e.identified for e in data.m1_entries)


def test_build_calibration_is_deterministic(catalog: FoodCatalog) -> None:
    first, _ = _build(catalog, 5, 6.0)
    second, _ = _build(catalog, 5, 6.0)
    assert first.m1 == second.m1 and first.m2 == second.m2
    assert first.m1_entries == second.m1_entries
    assert first.m2_entries == second.m2_entries
