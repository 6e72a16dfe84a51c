"""The food-on-fork report's noise model (:mod:`biteask.robot.fork_report`), by hand.

With accuracy a = 0.75 and concentration κ = 4 the report given food is
Beta(3, 1) (CDF x³, so the report of u is u^(1/3), pdf 3x²) and given an empty
fork Beta(1, 3) (CDF 1 − (1 − x)³, report 1 − (1 − u)^(1/3), pdf 3(1 − x)²).
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.robot.fork_report import ForkReportModel

MODEL = ForkReportModel(accuracy=0.75, concentration=4.0, wrong_item_on_fork=0.5)


def test_the_report_is_the_beta_inverse_cdf_of_u() -> None:
    assert MODEL.report(True, 0.125) == pytest.approx(0.5)  # 0.125^(1/3)
    assert MODEL.report(True, 0.001) == pytest.approx(0.1)
    assert MODEL.report(False, 0.875) == pytest.approx(0.5)  # 1 − 0.125^(1/3)
    assert MODEL.report(False, 0.271) == pytest.approx(0.1)  # 1 − 0.729^(1/3) = 1 − 0.9


def test_the_report_is_vectorised_and_the_same_as_one_at_a_time() -> None:
    food = np.array([True, False, True])
    u = np.array([0.125, 0.875, 0.512])
    reports = MODEL.report(food, u)
    assert reports == pytest.approx([0.5, 0.5, 0.8])  # 0.512^(1/3) = 0.8
    assert [MODEL.report(bool(f), float(x)) for f, x in zip(food, u, strict=True)] == list(reports)


def test_the_density_is_the_beta_pdf() -> None:
    assert MODEL.density(0.5, True) == pytest.approx(0.75)  # 3 · 0.5²
    assert MODEL.density(0.9, True) == pytest.approx(2.43)  # 3 · 0.81
    assert MODEL.density(0.9, False) == pytest.approx(0.03)  # 3 · 0.01
    assert MODEL.density(np.array([0.5, 0.9]), False) == pytest.approx([0.75, 0.03])


def test_a_failed_bite_holds_food_only_on_a_wrong_label() -> None:
    assert MODEL.on_fork(True, 0.49) is True
    assert MODEL.on_fork(True, 0.5) is False
    assert MODEL.on_fork(False, 0.0) is False  # a right label that failed: empty fork
    held = MODEL.on_fork(np.array([True, True, False]), np.array([0.1, 0.9, 0.1]))
    assert held.tolist() == [True, False, False]
    assert ForkReportModel(wrong_item_on_fork=1.0).on_fork(True, 0.999) is True
    assert ForkReportModel(wrong_item_on_fork=0.0).on_fork(True, 0.0) is False


def test_the_defaults_centre_on_the_accuracy() -> None:
    model = ForkReportModel()
    assert (model.accuracy, model.concentration, model.wrong_item_on_fork) == (0.8, 6.0, 0.5)
    u = (np.arange(20000) + 0.5) / 20000  # a fine grid of u: the mean of the Beta
    assert model.report(True, u).mean() == pytest.approx(0.8, abs=1e-3)
    assert model.report(False, u).mean() == pytest.approx(0.2, abs=1e-3)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"accuracy": 1.0}, "accuracy"),
        ({"accuracy": 0.0}, "accuracy"),
        ({"accuracy": float("nan")}, "accuracy"),
        ({"concentration": 0.0}, "concentration"),
        ({"concentration": float("inf")}, "concentration"),
        ({"wrong_item_on_fork": 1.5}, "wrong_item_on_fork"),
        ({"wrong_item_on_fork": -0.1}, "wrong_item_on_fork"),
    ],
)
def test_bad_values_name_their_field(changes: dict[str, float], field: str) -> None:
    with pytest.raises(ValueError, match=f"execution.report.{field}"):
        ForkReportModel(**changes)
