"""Choosing which module to ask (issue 10): J = w·Σ costs + (1 − w)·(1 − success), by hand.

With w = 0.35, cost(m1) = Δ_label = 0.15 and cost(m2) = Δ_action = 0.10,
asking m1 costs 0.0525, m2 0.035, both 0.0875; the rest is 0.65·(1 − P1·P2).

A) m1 right with p1 = 0.6, m2 with p2 = 0.9, or 0.95 on the true label:
   none 0.65·(1 − 0.54) = 0.299; m1 0.0525 + 0.65·0.05 = 0.085;
   m2 0.035 + 0.65·0.4 = 0.295; both 0.0875 → ask m1 alone.
B) p1 = 0.99, p2 = p2_told = 0.5:
   none 0.65·(1 − 0.495) = 0.32825; m1 0.0525 + 0.65·0.5 = 0.3775;
   m2 0.035 + 0.65·0.01 = 0.0415; both 0.0875 → ask m2 alone; never m2
   alone (m1 first) → both; none or both → both.
C) p1 = p2 = p2_told = 0.99: none 0.65·(1 − 0.9801) = 0.012935 → no question.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import CalibrationData
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.rules import AskBoth, AskM1First, TimestepFeatures, WhichModule
from biteask.rules.which_module import ALL_OPTIONS, expected_cost

W = np.full(3, 0.35)
P1 = np.array([0.6, 0.99, 0.99])
P2 = np.array([0.9, 0.5, 0.99])
P2_TOLD = np.array([0.95, 0.5, 0.99])


def test_expected_cost_of_each_option_by_hand() -> None:
    costs = {o: expected_cost(W, P1, P2, P2_TOLD, (0.15, 0.10), o) for o in ALL_OPTIONS}
    assert costs[(False, False)].tolist() == pytest.approx([0.299, 0.32825, 0.012935])
    assert costs[(True, False)].tolist() == pytest.approx([0.085, 0.3775, 0.0590])
    assert costs[(False, True)].tolist() == pytest.approx([0.295, 0.0415, 0.0415])
    assert costs[(True, True)].tolist() == pytest.approx([0.0875, 0.0875, 0.0875])


def confident(p: np.ndarray) -> TimestepFeatures:
    """Features whose first trial's top confidence is 100·p."""
    zeros = np.zeros(p.size)
    ids = np.zeros(p.size, dtype=np.int64)
    return TimestepFeatures(p * 100.0, zeros, zeros, zeros, zeros, zeros, ids, ids)


@pytest.mark.parametrize(
    ("rule", "m1", "m2"),
    [
        (WhichModule(), [True, False, False], [False, True, False]),
        (AskM1First(), [True, True, False], [False, True, False]),
        (AskBoth(), [True, True, False], [True, True, False]),
    ],
)
def test_the_plan_is_the_cheapest_allowed_option(
    rule: WhichModule, m1: list[bool], m2: list[bool]
) -> None:
    ask1, ask2, quantities = rule.plan(confident(P1), confident(P2), confident(P2_TOLD), W)
    assert ask1.tolist() == m1
    assert ask2.tolist() == m2
    assert quantities["J"][2] == pytest.approx(0.012935)


def test_one_module_alone_asks_iff_asking_is_cheaper() -> None:
    # w·Δ_label = 0.0525 against 0.65·(1 − c*/100): equal at c* = 91.923…
    rule = WhichModule().fit_bite(CalibrationData.__new__(CalibrationData), "m1")
    verdicts = rule.decide_many(confident(np.array([0.919, 0.920])), np.full(2, 0.35))
    assert verdicts.queried.tolist() == [True, False]
    with pytest.raises(ValueError, match="fit_bite"):
        WhichModule().fit(None)  # type: ignore[arg-type]


def end_to_end_tables(rule: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    catalog = default_catalog()
    config = ProtocolConfig(rules=(rule,))
    result = run_protocol(
        SimulatedBackend(catalog, seed=seed), load_dishes(catalog), catalog, config
    )
    m1, m2 = (t for t in result.tables if t.mode == "end_to_end" and t.split == "test")
    assert (m1.instance == m2.instance).all() and (m1.timestep == m2.timestep).all()
    return m1.queried, m2.queried


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_end_to_end_the_options_hold(seed: int) -> None:
    m1, m2 = end_to_end_tables("which_module_both", seed)
    assert (m1 == m2).all()  # none or both
    m1, m2 = end_to_end_tables("which_module_m1_first", seed)
    assert not (m2 & ~m1).any()  # never m2 alone
    m1, m2 = end_to_end_tables("which_module", seed)
    assert m1.size > 0
