"""The fit's likelihood and observation rules on tiny cases worked by hand.

* :func:`linear_truncated` at ``y = 0``, ``loc = 0``, ``slope = 1``, a standard
  normal latent and unit call noise is ``∫_0^∞ φ(v)² dv = 1 / (4√π)``.
* With ``right_margin = error_margin = error_noise = 0`` and ``error_gain = 1``
  the signed lead is ``u`` on both sides of the boundary, so an item's
  likelihood is ``N(y; μ, s² + τ²)`` whatever the sign of ``y``: the fit must
  not first sort items by the sign of their mean lead (which biased it).
* :func:`censored_mean` of one exact trial at 0 and one known past 0 (sd 1)
  solves ``−m + φ(m)/Φ(m) = 0``: ``m = 0.5061``.
* m1 on a plate: a target named as its plate-mate is ambiguous (no lead),
  not read off the mate's confident list.
* A systematic error whose calls flip between its wrong label W and another
  wrong label counts W's deficit where W trails, not the other label's lead.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from biteask.backends.simulated.latent import _signed_leads, censored_mean
from biteask.backends.simulated.likelihood import ItemSummary, item_loglik, linear_truncated
from biteask.backends.simulated.observe import ItemObservations, Trial, _m1_trial


def test_the_truncated_normal_convolution_at_zero_is_one_over_four_root_pi() -> None:
    got = linear_truncated(
        np.array([0.0]), np.asarray(0.0), np.asarray(1.0), np.array([0.0]), 1.0, np.array([1.0])
    )
    assert float(np.exp(got[0])) == pytest.approx(1 / (4 * math.sqrt(math.pi)), rel=1e-9)


def test_a_slope_of_zero_leaves_the_chance_that_the_latent_is_positive() -> None:
    # N(y; loc, τ²) · Φ(mean / sd) = φ(0.5) · Φ(1) for y = 0.5, loc = 0, τ = 1, mean = sd = 1.
    got = linear_truncated(
        np.array([0.5]), np.asarray(0.0), np.asarray(0.0), np.array([1.0]), 1.0, np.array([1.0])
    )
    assert float(np.exp(got[0])) == pytest.approx(stats.norm.pdf(0.5) * stats.norm.cdf(1.0))


def _items(signed: list[float], noise_var: float) -> ItemSummary:
    n = len(signed)
    y = np.array(signed)
    return ItemSummary(
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        y < 0,
        np.zeros(n, dtype=bool),
        np.abs(y),
        y,
        np.full(n, noise_var),
        np.ones(n, dtype=bool),
    )


def test_a_lead_continuous_at_the_boundary_has_a_normal_likelihood_on_both_sides() -> None:
    # s² = 0.75, τ² = 0.25: N(y; μ, 1) at y = 0.5, −0.3, 0 with μ = 0, 0.2, −0.1.
    items = _items([0.5, -0.3, 0.0], 0.25)
    mu = np.array([0.0, 0.2, -0.1])
    got = np.exp(item_loglik(mu, [math.sqrt(0.75), 0.0, 0.0, 1.0, 0.0], items))
    assert got == pytest.approx([stats.norm.pdf(0.5), stats.norm.pdf(-0.5), stats.norm.pdf(0.1)])
    assert got[0] == pytest.approx(0.35207, abs=1e-5)


def test_an_item_without_a_lead_is_read_only_as_right_or_wrong() -> None:
    unknown = dataclasses.replace(_items([0.4, -0.4], 0.01), lead_known=np.zeros(2, dtype=bool))
    got = np.exp(item_loglik(np.array([0.5, 0.5]), [1.0, 0.0, 0.0, 1.0, 0.3], unknown))
    assert got == pytest.approx([stats.norm.cdf(0.5), stats.norm.cdf(-0.5)])


def test_the_mean_of_trials_some_known_only_past_a_bound() -> None:
    m = censored_mean([0.0], [0.0], 1.0)
    assert m == pytest.approx(0.5061, abs=1e-3)
    assert -m + stats.norm.pdf(m) / stats.norm.cdf(m) == pytest.approx(0.0, abs=1e-4)
    assert censored_mean([1.0, 2.0], [], 1.0) == pytest.approx(1.5, abs=1e-6)
    # A wrong item (negative signed leads): the bound is on the magnitude.
    assert censored_mean([-1.0], [1.0], 1.0) == pytest.approx(-(1.0 + 0.5061), abs=1e-3)


def test_a_target_named_as_its_plate_mate_is_ambiguous() -> None:
    plate = frozenset({"cantaloupe", "honeydew"})
    # The honeydew item's own list (sure) and the cantaloupe item's (named honeydew).
    detections = (
        (("honeydew", 90.0), ("cantaloupe", 9.0), ("melon", 1.0)),
        (("honeydew", 55.0), ("cantaloupe", 44.0), ("melon", 1.0)),
    )
    trial = _m1_trial(detections, "cantaloupe", plate)
    assert not trial.correct and trial.ambiguous
    assert trial.wrong == "honeydew"
    assert math.isnan(trial.lead) and math.isnan(trial.lead_bound)


def test_a_target_named_as_a_food_off_the_plate_is_read_off_that_list() -> None:
    plate = frozenset({"cantaloupe", "honeydew"})
    detections = (
        (("honeydew", 90.0), ("cantaloupe", 9.0), ("melon", 1.0)),
        (("papaya", 60.0), ("cantaloupe", 30.0), ("melon", 10.0)),
    )
    trial = _m1_trial(detections, "cantaloupe", plate)
    assert not trial.correct and not trial.ambiguous and trial.wrong == "papaya"
    assert trial.lead == pytest.approx(math.log(2.0))


def _wrong(top: str, p1: float, second: str, p2: float) -> Trial:
    ranked = ((top, p1), (second, p2), ("truth", 100 - p1 - p2))
    return Trial(False, math.nan, True, math.nan, top, (), math.log(p1 / p2), ranked=ranked)


def test_a_systematic_error_counts_its_own_labels_deficit_where_it_trails() -> None:
    # W = "linguine" (2 of 3 calls); on the third call "noodles" beats it 40 : 20.
    item = ItemObservations("m1", "img", "dish", "fettuccine", "twirl")
    item.trials += [
        _wrong("linguine", 40.0, "noodles", 20.0),
        _wrong("linguine", 30.0, "noodles", 30.0),
        _wrong("noodles", 40.0, "linguine", 20.0),
    ]
    exact, bounds = _signed_leads(item)
    # −log 2, −0, and +log 2 (W trails by log 2): the mean is 0, not −(2/3)·log 2.
    assert exact == pytest.approx([-math.log(2.0), 0.0, math.log(2.0)])
    assert bounds == []
