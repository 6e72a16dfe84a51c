"""Best-ε selection and end-to-end accounting, against hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from biteask.metrics import Confusion, EndToEndOutcome
from biteask.protocol.run import ProtocolConfig, SweepPoint, select_best

# nMCC of each: MCC's denominator is 0 (no queries), so MCC = 0 and nMCC = 0.5.
PERFECT = Confusion(tp=0, tn=4, fp=0, fn=0)  # SR 4/4 = 1.00
ONE_MISS = Confusion(tp=0, tn=3, fp=0, fn=1)  # SR 3/4 = 0.75
# MCC = (1·3 − 0·0)/√(1·1·3·3) = 1, nMCC 1.0; SR 1.0.
CAUGHT = Confusion(tp=1, tn=3, fp=0, fn=0)


def sweep(*confusions: Confusion) -> list[SweepPoint]:
    return [SweepPoint(round(0.05 * (k + 1), 2), c) for k, c in enumerate(confusions)]


def test_ties_go_to_the_smallest_epsilon_by_default() -> None:
    points = sweep(PERFECT, PERFECT, PERFECT)  # ε 0.05, 0.10, 0.15
    assert select_best(points).epsilon == 0.05
    assert select_best(points, "largest").epsilon == 0.15
    assert ProtocolConfig().tie_break == "smallest"


def test_sr_breaks_an_nmcc_tie_before_epsilon() -> None:
    # Equal nMCC (0.5); ε 0.10 has the higher SR, so it wins under either tie-break.
    points = sweep(ONE_MISS, PERFECT, ONE_MISS)
    assert select_best(points, "smallest").epsilon == 0.10
    assert select_best(points, "largest").epsilon == 0.10


def test_nmcc_comes_first() -> None:
    # ε 0.15 has nMCC 1.0 against 0.5; SR equal (1.0) with ε 0.05.
    points = sweep(PERFECT, ONE_MISS, CAUGHT)
    assert select_best(points).epsilon == 0.15


def test_bad_tie_break_and_duplicates_are_refused() -> None:
    with pytest.raises(ValueError, match="tie-break"):
        select_best(sweep(PERFECT), "middle")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tie-break"):
        ProtocolConfig(tie_break="middle")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sample sharing"):
        ProtocolConfig(samples="some")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="more than once: rule_1a"):
        ProtocolConfig(rules=("rule_1a", "baseline", "rule_1a"))
    with pytest.raises(ValueError, match="more than once"):
        ProtocolConfig(epsilons=(0.1, 0.1))


def test_end_to_end_outcome_by_hand() -> None:
    # Four timesteps, (m1 queried, m1 correct | m2 queried, m2 correct):
    #   1: asked, right  | silent, wrong  → asked, fails          (confusion TP)
    #   2: silent, wrong | asked, right   → asked, fails          (TP)
    #   3: asked, wrong  | asked, right   → asked twice, succeeds (TP)
    #   4: silent, right | silent, right  → silent, succeeds      (TN)
    e = EndToEndOutcome.from_arrays(
        [np.array([True, False, True, False]), np.array([False, True, True, False])],
        [np.array([True, False, False, True]), np.array([False, True, True, True])],
    )
    assert (e.timesteps, e.successes, e.success_rate) == (4, 2, 0.5)
    assert (e.n_queries, e.questions) == (3, 4)
    assert (e.confusion.tp, e.confusion.fp, e.confusion.tn, e.confusion.fn) == (3, 0, 1, 0)
    assert e.as_dict()["questions"] == 4


def test_end_to_end_outcome_rejects_unpaired_arrays() -> None:
    with pytest.raises(ValueError, match="same shape"):
        EndToEndOutcome.from_arrays(
            [np.array([True]), np.array([True, False])], [np.array([True]), np.array([True])]
        )
    with pytest.raises(ValueError, match="one queried and one correct"):
        EndToEndOutcome.from_arrays([], [])


@given(st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans())))
def test_end_to_end_success_needs_every_module(rows: list[tuple[bool, ...]]) -> None:
    q1, c1, q2, c2 = (np.array([r[k] for r in rows], dtype=bool) for k in range(4))
    e = EndToEndOutcome.from_arrays([q1, q2], [c1, c2])
    # A timestep succeeds iff m1 asked or was right AND m2 asked or was right.
    assert e.successes == sum((a or b) and (c or d) for a, b, c, d in rows)
    assert e.questions == sum(a + c for a, _, c, _ in rows)
    assert e.successes <= e.timesteps
