"""The simulator speaks the per-request protocol: ``ask`` is its fast path on one query."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from biteask.backends.base import (
    ActionRequests,
    Backend,
    BatchedBackend,
    DetectionRequests,
    Query,
    action_vocabulary,
    label_vocabulary,
)
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import PlateImage, default_catalog, load_dishes
from biteask.spec import M1, M2


@pytest.fixture(scope="module")
def backend() -> SimulatedBackend:
    return SimulatedBackend(default_catalog(), seed=3)


@pytest.fixture(scope="module")
def image() -> PlateImage:
    # fettuccine_chicken_broccoli, step 1: three items on the plate, target fettuccine.
    dish = next(
        d for d in load_dishes(default_catalog()) if d.name == "fettuccine_chicken_broccoli"
    )
    return dish.images[0]


def test_the_simulator_is_a_backend_and_a_batched_backend(backend: SimulatedBackend) -> None:
    assert isinstance(backend, Backend)
    assert isinstance(backend, BatchedBackend)


@pytest.mark.parametrize("purpose", ["calibration", "simulation"])
def test_ask_m1_equals_detect_foods_on_that_one_request(
    backend: SimulatedBackend, image: PlateImage, purpose: Literal["calibration", "simulation"]
) -> None:
    answers = backend.ask(Query(image, M1, purpose, (0, 1, 2, 3)))
    fast = backend.detect_foods(
        DetectionRequests([image], purpose, 4), label_vocabulary(backend.catalog)
    )
    assert len(answers) == 4
    for trial, answer in enumerate(answers):
        expected = [fast.output((0, trial, d)) for d in range(fast.token_ids.shape[2])]
        assert list(answer.outputs) == [o for o in expected if o.candidates]
        # One ranked list per item on the plate, each led by some catalog label.
        assert len(answer.outputs) == 3
        assert answer.problem is None


def test_ask_m1_keeps_the_trial_numbers_asked_for(
    backend: SimulatedBackend, image: PlateImage
) -> None:
    every = backend.ask(Query(image, M1, "simulation", (0, 1, 2)))
    some = backend.ask(Query(image, M1, "simulation", (0, 2)))
    assert some == [every[0], every[2]]


def test_ask_m2_equals_select_actions_on_that_one_request(
    backend: SimulatedBackend, image: PlateImage
) -> None:
    catalog = backend.catalog
    trials = (0, 1, 2, 3, 4)
    for told in ("fettuccine", "chicken", "pizza"):  # the truth, another food, no food
        answers = backend.ask(Query(image, M2, "simulation", trials, upstream=told))
        # The fast path with the whole label vocabulary: the draws depend on
        # the label told, not on where it sits in a vocabulary.
        labels = label_vocabulary(catalog)
        n = len(trials)
        fast = backend.select_actions(
            ActionRequests(
                [image],
                np.zeros(n, dtype=np.int64),
                np.zeros(n, dtype=np.int64),  # the target, fettuccine, is item 0
                np.full(n, labels.id(told), dtype=np.int64),
                np.array(trials, dtype=np.int64),
                labels,
                "simulation",
            ),
            action_vocabulary(catalog),
        )
        assert [a.outputs for a in answers] == [(fast.output(r),) for r in range(n)], told
        # m2 ranks every action.
        assert all(len(a.outputs[0].candidates) == len(catalog.actions) for a in answers)


def test_a_query_to_m2_needs_what_m1_said(image: PlateImage) -> None:
    with pytest.raises(ValueError, match="needs an upstream answer"):
        Query(image, M2, "simulation", (0,))
