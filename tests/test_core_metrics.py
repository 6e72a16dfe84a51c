"""Metrics of Section IV-A: Table II follows from Table I under the stated definitions."""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biteask.metrics import Confusion

SHARED_TABLES = Path(__file__).resolve().parents[2] / "shared" / "paper" / "paper-tables.json"


def _packaged_text() -> str:
    return resources.files("biteask.data").joinpath("paper-tables.json").read_text("utf-8")


def _table_rows() -> list[tuple[str, str, str, dict[str, Any]]]:
    tables = json.loads(_packaged_text())
    rows = []
    for module, rules in tables["modules"].items():
        for rule, entry in rules.items():
            for split in ("calibration", "test"):
                rows.append((module, rule, split, entry[split]))
    return rows


ROWS = _table_rows()


def test_every_row_is_there() -> None:
    # 2 modules × 4 rules × 2 splits.
    assert len(ROWS) == 16
    assert {(m, r) for m, r, _, _ in ROWS} == {
        (m, r) for m in ("m1", "m2") for r in ("baseline", "rule_1a", "rule_1b", "rule_2")
    }


@pytest.mark.parametrize(
    ("module", "rule", "split", "row"), ROWS, ids=[f"{m}-{r}-{s}" for m, r, s, _ in ROWS]
)
def test_table_two_follows_from_table_one(
    module: str, rule: str, split: str, row: dict[str, Any]
) -> None:
    c = Confusion(tp=row["TP"], tn=row["TN"], fp=row["FP"], fn=row["FN"])
    assert c.n_queries == row["Nq"]
    assert round(c.nmcc, 2) == pytest.approx(row["nMCC"])
    assert round(c.success_rate, 2) == pytest.approx(row["SR"])


def test_packaged_tables_match_the_shared_copy() -> None:
    if not SHARED_TABLES.exists():
        pytest.skip(f"{SHARED_TABLES} is not there (running outside the workspace)")
    assert json.loads(_packaged_text()) == json.loads(SHARED_TABLES.read_text("utf-8"))
    assert _packaged_text() == SHARED_TABLES.read_text("utf-8")


# ------------------------------------------------------------ by hand ---


def test_m1_test_rule_1a_by_hand() -> None:
    # TP 2, TN 11, FP 3, FN 9: n = 25, SR = 16/25 = 0.64;
    # MCC = (2·11 − 3·9) / sqrt(5·11·14·20) = −5 / sqrt(15400) = −0.0403, nMCC = 0.4799.
    c = Confusion(tp=2, tn=11, fp=3, fn=9)
    assert c.n == 25
    assert c.n_queries == 5
    assert c.success_rate == pytest.approx(0.64)
    assert c.mcc == pytest.approx(-5 / math.sqrt(15400))
    assert c.nmcc == pytest.approx((1 - 5 / math.sqrt(15400)) / 2)


def test_m2_test_rule_2_by_hand() -> None:
    # TP 1, TN 12, FP 0, FN 15: SR = 13/28; MCC = 12 / sqrt(1·16·12·27) = 12/72 = 1/6.
    c = Confusion(tp=1, tn=12, fp=0, fn=15)
    assert c.success_rate == pytest.approx(13 / 28)
    assert c.mcc == pytest.approx(1 / 6)
    assert c.nmcc == pytest.approx(7 / 12)


def test_perfect_and_inverted() -> None:
    assert Confusion(tp=3, tn=4, fp=0, fn=0).mcc == pytest.approx(1.0)
    assert Confusion(tp=3, tn=4, fp=0, fn=0).nmcc == pytest.approx(1.0)
    assert Confusion(tp=0, tn=0, fp=3, fn=4).mcc == pytest.approx(-1.0)
    assert Confusion(tp=0, tn=0, fp=3, fn=4).nmcc == pytest.approx(0.0)
    assert Confusion(tp=0, tn=0, fp=3, fn=4).success_rate == pytest.approx(3 / 7)


@pytest.mark.parametrize(
    "c",
    [
        Confusion(tp=0, tn=14, fp=0, fn=0),  # every decision correct and silent
        Confusion(tp=0, tn=10, fp=4, fn=0),  # every output right
        Confusion(tp=0, tn=0, fp=0, fn=5),  # never asked, always wrong
        Confusion(tp=5, tn=0, fp=0, fn=0),  # always asked, always wrong
        Confusion(tp=0, tn=0, fp=0, fn=0),  # nothing at all
    ],
)
def test_mcc_is_zero_when_undefined(c: Confusion) -> None:
    assert c.mcc == 0.0
    assert c.nmcc == 0.5


def test_empty_confusion() -> None:
    c = Confusion(0, 0, 0, 0)
    assert c.n == 0
    assert c.success_rate == 0.0


def test_negative_counts_are_rejected() -> None:
    with pytest.raises(ValueError):
        Confusion(tp=-1, tn=0, fp=0, fn=0)


def test_addition_and_as_dict() -> None:
    total = Confusion(1, 2, 3, 4) + Confusion(10, 20, 30, 40)
    assert total == Confusion(11, 22, 33, 44)
    d = Confusion(tp=2, tn=11, fp=3, fn=9).as_dict()
    assert (d["FP"], d["FN"], d["TP"], d["TN"], d["Nq"]) == (3, 9, 2, 11, 5)
    assert d["SR"] == 0.64
    assert d["nMCC"] == pytest.approx(0.4799, abs=1e-4)


def test_from_decisions_labels() -> None:
    # (queried, correct): TP = asked & wrong; FP = asked & right; TN = silent & right; FN.
    c = Confusion.from_decisions([(True, False), (True, True), (False, True), (False, False)])
    assert c == Confusion(tp=1, tn=1, fp=1, fn=1)


# ---------------------------------------------------------- properties ---

counts = st.integers(0, 60)


@settings(max_examples=200, deadline=None)
@given(tp=counts, tn=counts, fp=counts, fn=counts)
def test_metric_properties(tp: int, tn: int, fp: int, fn: int) -> None:
    c = Confusion(tp=tp, tn=tn, fp=fp, fn=fn)
    n = tp + tn + fp + fn
    assert c.n == n
    assert c.n_queries == tp + fp
    if n:
        assert c.success_rate == pytest.approx((tp + fp + tn) / n)
    assert -1.0 - 1e-12 <= c.mcc <= 1.0 + 1e-12
    assert 0.0 - 1e-12 <= c.nmcc <= 1.0 + 1e-12
    assert c.nmcc == pytest.approx((c.mcc + 1) / 2)
    if (tp + fp) * (tp + fn) * (tn + fp) * (tn + fn) == 0:
        assert c.mcc == 0.0
    # MCC is symmetric under swapping the roles of the classes.
    assert Confusion(tp=tn, tn=tp, fp=fn, fn=fp).mcc == pytest.approx(c.mcc)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.booleans()), max_size=80))
def test_from_decisions_agrees_with_from_arrays(pairs: list[tuple[bool, bool]]) -> None:
    queried = np.array([q for q, _ in pairs], dtype=bool)
    correct = np.array([c for _, c in pairs], dtype=bool)
    by_pairs = Confusion.from_decisions(pairs)
    by_arrays = Confusion.from_arrays(queried, correct)
    assert by_pairs == by_arrays
    assert by_pairs.n == len(pairs)
    assert by_pairs.n_queries == int(queried.sum())
    if pairs:
        # A query never fails: successes are queries plus silent correct outputs.
        assert by_pairs.success_rate == pytest.approx(float(np.mean(queried | correct)))


def test_from_arrays_rejects_unequal_lengths() -> None:
    with pytest.raises(ValueError, match="same shape"):
        Confusion.from_arrays(np.array([True]), np.array([True, False, True]))


def test_from_arrays_equal_lengths_by_hand() -> None:
    queried = np.array([True, True, False, False, False])
    correct = np.array([False, True, True, False, True])
    assert Confusion.from_arrays(queried, correct) == Confusion(tp=1, tn=2, fp=1, fn=1)
