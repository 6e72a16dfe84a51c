"""The two parts that make ``fit-simulator`` fast keep its numbers and its memory safe.

* :func:`biteask.backends.simulated.likelihood._logsumexp_rows` is scipy's
  ``logsumexp`` over rows, cheaper: the same values on rows of every kind
  (large, tiny, a lone finite term, all ``-inf``, a ``+inf``).
* :attr:`ItemSummary.branches` are the same items the likelihood cut out anew
  at each evaluation before.
* :func:`biteask.backends.simulated.gcpause.cycle_collection_paused` pauses the cycle collector
  for its block only, and leaves it off where it was off.
"""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest
from scipy import special

from biteask.backends.simulated.gcpause import cycle_collection_paused
from biteask.backends.simulated.likelihood import ItemSummary, _logsumexp_rows
from biteask.foods import default_catalog


def test_logsumexp_rows_matches_scipy_on_every_kind_of_row() -> None:
    rows = np.array(
        [
            [0.0, 0.0, 0.0, 0.0],  # log 4
            [1000.0, 1000.0, -np.inf, -np.inf],  # would overflow unshifted: 1000 + log 2
            [-1000.0, -1001.0, -1002.0, -np.inf],  # would underflow unshifted
            [-np.inf, 3.0, -np.inf, -np.inf],  # a lone finite term: itself
            [-np.inf, -np.inf, -np.inf, -np.inf],  # nothing: -inf, no warning of nan
            [np.inf, 0.0, 1.0, 2.0],  # +inf wins
        ]
    )
    got = _logsumexp_rows(rows)
    with np.errstate(invalid="ignore"):
        want = special.logsumexp(rows, axis=1)
    assert got[0] == pytest.approx(math.log(4.0))
    assert got[1] == pytest.approx(1000.0 + math.log(2.0))
    assert got[3] == 3.0
    assert got[4] == -np.inf and got[5] == np.inf
    np.testing.assert_allclose(got, want, rtol=1e-14)
    rng = np.random.default_rng(3)
    many = rng.normal(0.0, 30.0, (500, 16))
    np.testing.assert_allclose(_logsumexp_rows(many), special.logsumexp(many, axis=1), rtol=1e-13)


def test_the_branches_are_the_exact_and_the_censored_items() -> None:
    known = np.array([True, True, True, False])
    censored = np.array([False, True, False, True])
    items = ItemSummary(
        np.array([0, 1, 2, 3]),
        np.zeros(4, dtype=np.int64),
        np.zeros(4, dtype=bool),
        censored,
        np.array([0.1, 0.2, 0.3, 0.4]),
        np.array([0.1, 0.2, 0.3, 0.4]),
        np.full(4, 0.05),
        known,
    )
    (exact, exact_items), (cut, cut_items) = items.branches
    assert exact.tolist() == [True, False, True, False]
    assert cut.tolist() == [False, True, False, False]  # unknown leads are in neither
    assert exact_items.food.tolist() == [0, 2] and cut_items.food.tolist() == [1]
    assert items.branches is items.branches  # computed once


def test_the_collector_is_paused_in_the_block_and_restored_after() -> None:
    assert gc.isenabled()
    with cycle_collection_paused():
        assert not gc.isenabled()
        with cycle_collection_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the inner block leaves it as it found it
    assert gc.isenabled()
    with pytest.raises(RuntimeError), cycle_collection_paused():
        raise RuntimeError("the block fails")
    assert gc.isenabled()
    gc.disable()
    try:
        with cycle_collection_paused():
            pass
        assert not gc.isenabled()  # off before, off after
    finally:
        gc.enable()


class _Seen(Exception):
    """Raised by a stand-in once it has seen whether the collector runs."""


@pytest.mark.parametrize(
    ("entry", "inner"), [("fit_profile", "observe"), ("posterior_check", "recording_images")]
)
def test_the_fit_and_its_check_run_with_the_collector_paused(
    monkeypatch: pytest.MonkeyPatch, entry: str, inner: str
) -> None:
    from biteask.backends.simulated import fit

    seen: list[bool] = []

    def stand_in(*_args: object, **_kwargs: object) -> None:
        seen.append(gc.isenabled())
        raise _Seen

    monkeypatch.setattr(fit, inner, stand_in)
    with pytest.raises(_Seen):
        if entry == "fit_profile":
            fit.fit_profile([], default_catalog())
        else:
            fit.posterior_check(None, [], default_catalog())  # type: ignore[arg-type]
    assert seen == [False]  # paused while it works
    assert gc.isenabled()  # and running again after, though it failed
