"""The likelihood of one module's latent model, and its penalised loss with a cheap gradient.

:func:`item_loglik` is each image-item's log-likelihood of its mean signed
lead (or its bound) under the latent model of :mod:`biteask.backends.simulated.latent`;
:class:`PenalisedLoss` adds the weak normal priors on the food margins and
the dishes' clutter and is what :func:`~biteask.backends.simulated.latent.fit_latent`
minimises.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np
from scipy import special

from biteask.outputs import FloatArray

#: Prior standard deviations (logits) of a food's margin ``margin − difficulty`` (around 0:
#: weak, it only keeps a food that is never wrong finite) and of a dish's clutter.
FOOD_PRIOR_SD = 10.0
CLUTTER_PRIOR_SD = 1.0
#: Quantiles of u below 0 at which a systematic error's likelihood is evaluated.
_GRID = (np.arange(12) + 0.5) / 12
#: Gauss–Hermite nodes and log weights over ``z′ ~ N(0, 1)``, the error's log-normal draw.
_Z_NODES, _Z_WEIGHTS = np.polynomial.hermite_e.hermegauss(16)
_Z_LOG_WEIGHTS = np.log(_Z_WEIGHTS / _Z_WEIGHTS.sum())
_TINY = 1e-9


@dataclass(frozen=True)
class ItemSummary:
    """What the likelihood reads of all image-items of one module (one entry each)."""

    food: np.ndarray
    dish: np.ndarray
    stuck: np.ndarray
    censored: np.ndarray
    #: Mean lead in logits (where not censored) or the lead's bound (where censored).
    lead: FloatArray
    #: Mean signed lead in logits (+ where right, − where wrong), where not censored:
    #: the likelihood reads it under both branches, whatever its sign.
    signed: FloatArray
    #: Variance of the mean lead from the call noise: ``2·call_noise² / K``.
    noise_var: FloatArray
    #: Whether any trial has a lead (or a bound): an item whose every list is
    #: ambiguous (:func:`~biteask.backends.simulated.observe.observe`) is read only as
    #: right or wrong, ``P(u ≥ 0)`` or ``P(u < 0)``.
    lead_known: np.ndarray

    @cached_property
    def branches(self) -> tuple[tuple[np.ndarray, ItemSummary], tuple[np.ndarray, ItemSummary]]:
        """(mask, those items) of the exact and of the censored leads.

        Computed once: the loss reads the same items at every evaluation (8 per
        gradient, hundreds per fit), and cutting them out anew each time was a
        tenth of the fit's time.
        """
        exact = self.lead_known & ~self.censored
        censored = self.lead_known & self.censored
        return (exact, _subset(self, exact)), (censored, _subset(self, censored))


def _logsumexp_rows(x: FloatArray) -> FloatArray:
    """``log Σ_j exp(x[i, j])`` per row, shifted by the row's largest finite term.

    scipy's ``special.logsumexp`` gives the same, but its checks and its
    complex-number handling cost more than the sum itself on these small rows
    (16 or 12 terms), and the fit takes it on every evaluation.
    """
    top = x.max(axis=1)
    shift = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):  # a row of -inf alone sums to 0: log 0 = -inf
        return np.asarray(shift + np.log(np.exp(x - shift[:, None]).sum(axis=1)))


def _norm_logpdf(x: FloatArray, mean: FloatArray, sd: FloatArray) -> FloatArray:
    z = (x - mean) / sd
    return np.asarray(-0.5 * z * z - np.log(sd) - 0.5 * math.log(2 * math.pi))


def linear_truncated(
    y: FloatArray, loc: FloatArray, slope: FloatArray, mean: FloatArray, sd: float, tau2: FloatArray
) -> FloatArray:
    """``log ∫_{v>0} N(y; loc + slope·v, τ²) · N(v; mean, sd²) dv``, in closed form.

    A lead that is linear in a normal latent ``v`` truncated at 0, read through
    the call noise: the normal marginal of ``y`` times the posterior chance
    that ``v > 0``. Written in ``v`` (not in ``slope·v``) so that it stays
    right as ``slope → 0`` (then it is ``N(y; loc, τ²) · Φ(mean / sd)``).
    """
    total = slope**2 * sd**2 + tau2
    marginal = _norm_logpdf(y, loc + slope * mean, np.sqrt(total))
    ratio = (mean * tau2 + slope * (y - loc) * sd**2) / (sd * np.sqrt(tau2 * total))
    return np.asarray(marginal + special.log_ndtr(ratio))


def _exact_loglik(
    mu: FloatArray, s: float, rm: float, em: float, eg: float, en: float, items: ItemSummary
) -> FloatArray:
    """log P(mean signed lead) of an item whose leads are exact, under both branches.

    Read right (``u ≥ 0``) the signed lead is ``u + right_margin``; wrong
    (``u < 0``) it is ``−(error_margin + error_gain · (−u)) · w`` with ``w =
    exp(error_noise · z′)``: for each ``w`` linear in ``v = −u``, so both are
    :func:`linear_truncated`, and ``w`` is integrated by Gauss–Hermite. The
    item is *not* first classified by the sign of its mean lead: near the
    boundary the call noise flips that sign, and reading such an item under
    one branch only biases the fit (the right items kept are those whose
    noise pushed them up, which a ``right_margin`` above 0 then explains).
    """
    tau2 = np.maximum(items.noise_var, _TINY)
    right = linear_truncated(items.signed, np.asarray(rm), np.asarray(1.0), mu, s, tau2)
    w = np.exp(en * _Z_NODES)[None, :]
    wrong = linear_truncated(
        items.signed[:, None], -em * w, -eg * w, -mu[:, None], s, tau2[:, None]
    )
    wrong = _logsumexp_rows(wrong + _Z_LOG_WEIGHTS[None, :])
    return np.asarray(np.logaddexp(right, wrong))


def _censored_loglik(
    mu: FloatArray, s: float, rm: float, em: float, eg: float, en: float, items: ItemSummary
) -> FloatArray:
    """log P(lead above its bound) of an item whose runner-up is rounded away (no sign doubt).

    Right: ``u > max(0, bound − right_margin)``, the call noise neglected.
    Wrong: ``P(u < 0)`` times the chance the error's log-normal lead exceeds
    the bound, averaged over a grid of ``u``'s quantiles below 0.
    """
    floor = np.maximum(0.0, items.lead - rm)
    right = special.log_ndtr((mu - floor) / s)
    p_below = special.log_ndtr(-mu / s)
    # (clipped: an item far above the boundary has no mass below 0 to place a grid in)
    z = np.maximum(special.ndtri(_GRID[None, :] * np.exp(p_below)[:, None]), -12.0)
    u = mu[:, None] + s * z
    location = np.log(em + eg * np.maximum(-u, 0.0) + _TINY)
    bound = np.log(np.maximum(items.lead, _TINY))[:, None]
    above = special.log_ndtr((location - bound) / max(en, _TINY))
    wrong = p_below + _logsumexp_rows(above) - math.log(len(_GRID))
    return np.asarray(np.where(items.stuck, wrong, right))


def item_loglik(mu: FloatArray, scalars: Sequence[float], items: ItemSummary) -> FloatArray:
    """Each image-item's log-likelihood at latent means ``mu`` and scalars (``SCALARS[1:]``).

    Exact leads: :func:`_exact_loglik`; censored: :func:`_censored_loglik`;
    an item with no lead at all: only the side of the boundary it is on.
    """
    s, rm, em, eg, en = scalars
    out = special.log_ndtr(np.where(items.stuck, -mu, mu) / s)
    (exact, exact_items), (censored, censored_items) = items.branches
    for group, group_items, branch in (
        (exact, exact_items, _exact_loglik),
        (censored, censored_items, _censored_loglik),
    ):
        if group.any():  # each branch on its own items only: the loss is evaluated often
            out[group] = branch(mu[group], s, rm, em, eg, en, group_items)
    return np.asarray(out)


def _subset(items: ItemSummary, mask: np.ndarray) -> ItemSummary:
    return ItemSummary(*(getattr(items, f.name)[mask] for f in fields(ItemSummary)))


#: The negative log-likelihood (plus priors) as a function of the parameter vector.
Loss = Callable[[FloatArray], float]

#: The forward-difference step of scipy's own gradient (``approx_derivative``'s
#: "2-point": ``sqrt(eps) · max(1, |x|)``), which these gradients replace.
_STEP = math.sqrt(float(np.finfo(np.float64).eps))


class PenalisedLoss:
    """The loss of :func:`fit_latent`, its value and its gradient, for L-BFGS-B.

    The log-likelihood is a sum over image-items, and an item reads only the
    five scalars, its food's margin and its dish's clutter. So the gradient
    needs 8 evaluations of :func:`item_loglik`, not one per parameter (35 and
    more): one per scalar, one with every food's margin stepped at once (an
    item moves with its own food only, so each item's change, summed by food,
    is that food's difference), and one with every dish's clutter stepped.
    Each difference is the forward difference scipy would take, but per item,
    so no large total cancels against another; the priors' terms are exact.
    """

    def __init__(
        self, items: ItemSummary, n_foods: int, bounds: Sequence[tuple[float, float]]
    ) -> None:
        self.items = items
        self.n_foods = n_foods
        self.n_dishes = len(bounds) - 5 - n_foods
        self.upper = np.array([b[1] for b in bounds], dtype=np.float64)

    def _parts(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        food, clutter = x[5 : 5 + self.n_foods], x[5 + self.n_foods :]
        return food, clutter, food[self.items.food] - clutter[self.items.dish]

    @staticmethod
    def _prior(food: FloatArray, clutter: FloatArray) -> float:
        prior = (food**2).sum() / (2 * FOOD_PRIOR_SD**2)
        return float(prior + (clutter**2).sum() / (2 * CLUTTER_PRIOR_SD**2))

    def __call__(self, x: FloatArray) -> float:
        food, clutter, mu = self._parts(x)
        ll = item_loglik(mu, [float(v) for v in x[:5]], self.items).sum()
        return float(-ll + self._prior(food, clutter))

    def _steps(self, x: FloatArray) -> FloatArray:
        """Forward steps, turned backward where a step would leave the upper bound."""
        h = _STEP * np.maximum(1.0, np.abs(x))
        return np.where(x + h > self.upper, -h, h)

    def value_and_gradient(self, x: FloatArray) -> tuple[float, FloatArray]:
        """The loss at ``x`` and its gradient (``jac=True`` for :func:`scipy.optimize.minimize`)."""
        items = self.items
        food, clutter, mu = self._parts(x)
        scalars = [float(v) for v in x[:5]]
        ll = item_loglik(mu, scalars, items)
        total = float(ll.sum())
        h = self._steps(x)
        gradient = np.empty(len(x))
        for j in range(5):
            stepped = list(scalars)
            stepped[j] += float(h[j])
            gradient[j] = (total - float(item_loglik(mu, stepped, items).sum())) / h[j]
        h_food, h_dish = h[5 : 5 + self.n_foods], h[5 + self.n_foods :]
        by_food = item_loglik(mu + h_food[items.food], scalars, items) - ll
        by_dish = item_loglik(mu - h_dish[items.dish], scalars, items) - ll
        gradient[5 : 5 + self.n_foods] = (
            -np.bincount(items.food, by_food, minlength=self.n_foods) / h_food
            + food / FOOD_PRIOR_SD**2
        )
        gradient[5 + self.n_foods :] = (
            -np.bincount(items.dish, by_dish, minlength=self.n_dishes) / h_dish
            + clutter / CLUTTER_PRIOR_SD**2
        )
        return -total + self._prior(food, clutter), gradient
