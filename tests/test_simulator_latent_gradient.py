"""The fit's loss gradient: 8 likelihood evaluations, and the same numbers as differencing the loss.

:class:`PenalisedLoss` builds the gradient from per-item differences (an item
moves only with its own food and dish); it must agree with central
differences of the loss itself, parameter by parameter, on items of every kind
(exact leads of both signs, censored, and read only as right or wrong).
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.backends.simulated import likelihood
from biteask.backends.simulated.likelihood import ItemSummary, PenalisedLoss


def _items(rng: np.random.Generator, n: int, n_foods: int, n_dishes: int) -> ItemSummary:
    signed = rng.normal(0.8, 1.5, n)
    censored = rng.random(n) < 0.2
    known = rng.random(n) < 0.9
    return ItemSummary(
        rng.integers(0, n_foods, n),
        rng.integers(0, n_dishes, n),
        signed < 0,
        censored,
        np.abs(signed) + 0.05,
        signed,
        np.full(n, 0.05),
        known,
    )


@pytest.fixture
def problem() -> tuple[PenalisedLoss, np.ndarray]:
    rng = np.random.default_rng(7)
    n_foods, n_dishes = 6, 3
    items = _items(rng, 200, n_foods, n_dishes)
    bounds = [(0.05, 10.0), (0.0, 5.0), (0.0, 10.0), (0.0, 10.0), (0.0, 3.0)]
    bounds += [(-40.0, 40.0)] * n_foods + [(-20.0, 20.0)] * n_dishes
    x = np.concatenate([[1.1, 0.3, 0.7, 0.9, 0.4], rng.normal(1.0, 0.5, n_foods), [0.2, -0.1, 0]])
    return PenalisedLoss(items, n_foods, bounds), x


def test_the_gradient_matches_central_differences_of_the_loss(
    problem: tuple[PenalisedLoss, np.ndarray],
) -> None:
    loss, x = problem
    value, gradient = loss.value_and_gradient(x)
    assert value == pytest.approx(loss(x), rel=1e-12)
    h = 1e-5
    numeric = np.array([(loss(x + h * e) - loss(x - h * e)) / (2 * h) for e in np.eye(len(x))])
    assert gradient == pytest.approx(numeric, rel=2e-4, abs=2e-3)
    assert np.abs(gradient).max() > 1.0  # not trivially zero at this point


def test_the_gradient_takes_eight_likelihood_evaluations(
    problem: tuple[PenalisedLoss, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    loss, x = problem
    calls = []
    real = likelihood.item_loglik

    def counting(*args: object, **kwargs: object) -> np.ndarray:
        calls.append(1)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(likelihood, "item_loglik", counting)
    loss.value_and_gradient(x)
    assert len(calls) == 8  # 1 + 5 scalars + foods + dishes, whatever the number of foods


def test_a_step_past_the_upper_bound_is_taken_backward(
    problem: tuple[PenalisedLoss, np.ndarray],
) -> None:
    loss, x = problem
    at_top = x.copy()
    at_top[4] = 3.0  # error_noise at its upper bound here
    _, gradient = loss.value_and_gradient(at_top)
    h = 1e-6
    backward = (loss(at_top) - loss(at_top - h * np.eye(len(x))[4])) / h
    assert gradient[4] == pytest.approx(backward, rel=1e-3, abs=1e-3)
