"""The latent model of one module, fitted by maximum likelihood (``biteask fit-simulator``).

Under the /3 simulator (:mod:`biteask.backends.simulated.backend`) the runner-up of
every answer has logit 0 (right: the first confusable or the food's wrong
action; systematically wrong: the truth or the first confusable), so the
winner's lead ``g = T · log(p1 / p2)`` reads, per trial, with noise
``N(0, 2·call_noise²)``:

* ``u + right_margin`` where the image-item is read right (``u ≥ 0``);
* ``L = (error_margin + error_gain · (−u)) · exp(error_noise · z′)`` where it
  is systematically wrong (``u < 0``);

with ``u ~ N(μ, image_noise²)``, ``μ = margin − difficulty(food) −
clutter(dish)``. A lead whose runner-up is rounded away is only known to
exceed its bound (censored). Each image-item contributes the likelihood of
its mean signed lead over its trials (:func:`censored_mean` where a few are
censored), integrated over ``u`` on *both* sides of the boundary whatever
its sign (:func:`~biteask.backends.simulated.likelihood.item_loglik`:
closed form per error draw, Gauss–Hermite over ``z′``), or, where most
trials are censored, of its bound.
:func:`fit_latent` maximises it with ``scipy.optimize.minimize`` (L-BFGS-B,
from several starts of the error scalars: :func:`_minimise`) under weak
normal priors on the food margins (sd 10) and clutter (sd 1), holds
``right_margin`` and ``error_margin`` at 0 unless a likelihood-ratio test
rejects that, and reads the standard errors off the inverse of a
finite-difference Hessian (the observed Fisher information).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, special

from biteask.backends.simulated.likelihood import (
    ItemSummary,
    Loss,
    PenalisedLoss,
)
from biteask.backends.simulated.observe import EXACT_FLOOR, ItemObservations
from biteask.outputs import FloatArray

#: The scalar parameters of one module's latent model, in the order of the vector.
SCALARS = ("margin", "image_noise", "right_margin", "error_margin", "error_gain", "error_noise")
#: The plausible range of each scalar: the optimiser's bounds, and what an
#: identifiability report measures a confidence interval against.
RANGES: Mapping[str, tuple[float, float]] = {
    "margin": (-20.0, 40.0),
    "image_noise": (0.02, 20.0),
    "right_margin": (0.0, 10.0),
    "error_margin": (0.0, 10.0),
    # Above 0: with error_margin held at 0 a gain of 0 gives no lead, which no profile
    # may have (a systematic error always leads); a tiny recording's fit reached it.
    "error_gain": (0.001, 5.0),
    "error_noise": (0.01, 3.0),
}
#: Starts of (error_margin, error_gain, error_noise) tried after the first fit. Where the
#: errors' leads span a short range of u only their typical size is pinned, and the
#: likelihood has separate optima along that ridge (a fixed lead with a wide spread, or
#: a lead growing with u with a narrow one): L-BFGS-B stops in whichever its start is
#: nearest, so a start in each.
ERROR_STARTS = ((0.0, 1.0, 0.3), (0.0, 2.0, 0.2), (0.5, 0.5, 1.0), (1.0, 0.2, 1.5))
_OPTIONS = {"maxfun": 200_000, "maxiter": 5_000}
#: Scalars whose lower bound, 0, is the simulator's continuous case: no jump in
#: confidence at the decision boundary (a right answer at u = 0 as unsure as a wrong
#: one). Only image-items within the call noise of the boundary speak to them, and a
#: few such items more or less in a recording move their estimate off 0, so each is
#: held at 0 unless a likelihood-ratio test rejects that (:data:`BOUNDARY_CRITICAL`).
BOUNDARY_NULL = ("right_margin", "error_margin")
#: The 95 % point of ``2 · Δ log-likelihood`` for a scalar whose null is on its bound:
#: a 50:50 mixture of χ²₀ and χ²₁ (Self & Liang 1987), so χ²₁'s 90 % point.
BOUNDARY_CRITICAL = 2.706
#: Error scalars this far apart (in any of the three) are another optimum.
_DISTINCT = 0.05


@dataclass(frozen=True)
class LatentFit:
    """The fitted latent model of one module, with a standard error per scalar."""

    values: Mapping[str, float]
    std_errors: Mapping[str, float]
    #: Correlation of each pair of scalars but margin (from the same covariance).
    correlation: Mapping[tuple[str, str], float]
    difficulty: Mapping[str, float]
    clutter: Mapping[str, float]
    converged: bool
    #: Scalars held at their bound by the likelihood-ratio test, with its statistic.
    held: Mapping[str, float] = field(default_factory=dict)


def _signed_leads(o: ItemObservations) -> tuple[list[float], list[float]]:
    """Per trial: the truth's lead over the item's wrong answer (− where it trails); the bounds.

    Signed, an image-item near the boundary averages to about its ``u``
    (its right and wrong calls cancel) instead of to the noise's size. In a
    systematic error the lead is that of its wrong answer ``W`` (the one it
    names most), so a call where another wrong label beats ``W`` counts
    ``W``'s deficit (a positive signed lead), not that label's lead: the
    simulator's ``W`` leads a logit-0 runner-up by ``L``, and only
    ``W``'s lead averages to ``−L`` (the other way it would be ``−|L|``,
    folded, and a barely-wrong item would look sure).
    """
    names = Counter(t.wrong for t in o.trials if not t.correct and t.wrong is not None)
    usual = names.most_common(1)[0][0] if o.stuck and names else None
    exact = []
    for t in o.trials:
        if not math.isfinite(t.lead):
            continue
        if t.correct or usual is None or t.wrong == usual:
            exact.append(t.lead if t.correct else -t.lead)
            continue
        conf = dict(t.ranked).get(usual, 0.0)
        if conf >= EXACT_FLOOR:
            exact.append(math.log(t.ranked[0][1] / conf))
    bounds = [t.lead_bound for t in o.trials if math.isfinite(t.lead_bound)]
    return exact, bounds


def side_only_cells(obs: Sequence[ItemObservations]) -> list[tuple[str, str]]:
    """(food, dish) where m1 named the food as a plate-mate, in any trial of any image-item.

    Its lists cannot all be told from that mate's, so its image-items are
    read only as right or wrong. Decided per food and dish, not per item, so
    that which items keep their leads does not depend on their own latent
    (that would bias the fit).
    """
    return sorted({(o.food, o.dish) for o in obs if any(t.ambiguous for t in o.trials)})


def censored_mean(exact: Sequence[float], bounds: Sequence[float], sd: float) -> float:
    """The mean of normal trials (sd ``sd``) of which some are only known past a bound.

    The maximum-likelihood mean (a Tobit model): ``exact`` are signed leads,
    ``bounds`` the magnitudes that censored trials exceed, on the side of the
    exact trials' mean. The exact trials alone would be the smaller ones
    (the larger were rounded away) and their mean too small.
    """
    sign = 1.0 if float(np.mean(exact)) >= 0 else -1.0
    x = sign * np.asarray(exact, dtype=np.float64)
    b = np.asarray(bounds, dtype=np.float64)

    def negative_loglik(m: float) -> float:
        return float(((x - m) ** 2).sum() / (2 * sd**2) - special.log_ndtr((m - b) / sd).sum())

    low, high = float(x.min()), float(max(x.max(), b.max(initial=x.max()))) + 5 * sd
    best = optimize.minimize_scalar(negative_loglik, bounds=(low, high), method="bounded")
    return sign * float(best.x)


def summarise(
    obs: Sequence[ItemObservations],
    temperature: float,
    call_noise: float,
    foods: Sequence[str],
    dishes: Sequence[str],
) -> ItemSummary:
    """Per image-item: its mean signed lead (logits), or its bound when most trials are censored."""
    lead, noise_var, censored, stuck, known = [], [], [], [], []
    mixed = set(side_only_cells(obs))
    for o in obs:
        exact, bounds = _signed_leads(o)
        known.append(bool(exact or bounds) and (o.food, o.dish) not in mixed)
        if len(bounds) > len(exact):
            lead.append(temperature * float(np.median(bounds)))
            noise_var.append(0.0)
            censored.append(True)
            stuck.append(o.stuck)
        else:
            mean = temperature * float(np.mean(exact)) if exact else 0.0
            if bounds and exact:
                mean = censored_mean(
                    [temperature * v for v in exact],
                    [temperature * b for b in bounds],
                    math.sqrt(2.0) * call_noise,
                )
            stuck.append(mean < 0 if exact else o.stuck)
            lead.append(abs(mean))
            noise_var.append(2.0 * call_noise**2 / max(1, len(exact)))
            censored.append(False)
    signed = np.where(stuck, -1.0, 1.0) * np.array(lead, dtype=np.float64)
    return ItemSummary(
        np.array([foods.index(o.food) for o in obs], dtype=np.int64),
        np.array([dishes.index(o.dish) for o in obs], dtype=np.int64),
        np.array(stuck, dtype=bool),
        np.array(censored, dtype=bool),
        np.where(stuck, np.maximum(-signed, 1e-3), signed),
        signed,
        np.array(noise_var, dtype=np.float64),
        np.array(known, dtype=bool),
    )


def _minimise(
    loss: PenalisedLoss,
    x0: FloatArray,
    bounds: Sequence[tuple[float, float]],
    starts: Sequence[tuple[float, float, float]] = ERROR_STARTS,
) -> tuple[FloatArray, bool]:
    """The minimum of ``loss`` by L-BFGS-B from ``x0`` and from each of :data:`ERROR_STARTS`.

    Stage 1 fits everything from ``x0``; stage 2 fits only the five scalars,
    the three error scalars from each start, the foods and dishes held where
    stage 1 left them (quick: five numbers, not dozens); from each other
    optimum they reach, everything is fitted again, and the lowest minimum
    is kept (with whether its optimiser converged).
    """
    fit = loss.value_and_gradient
    first = optimize.minimize(fit, x0, jac=True, method="L-BFGS-B", bounds=bounds, options=_OPTIONS)
    best: FloatArray = first.x
    best_loss, converged = float(first.fun), bool(first.success)

    def scalars_only(e: FloatArray) -> tuple[float, FloatArray]:
        value, gradient = fit(np.concatenate([e, first.x[5:]]))
        return value, gradient[:5]

    tries = [
        optimize.minimize(
            scalars_only,
            np.array([*first.x[:2], *start]),
            jac=True,
            method="L-BFGS-B",
            bounds=bounds[:5],
        )
        for start in starts
    ]
    # Each other optimum the tries found (its foods still stage 1's, so its
    # loss alone does not rank it): everything fitted again from it.
    seen = [best[2:5]]
    for r in sorted(tries, key=lambda r: float(r.fun)):
        if min(np.abs(r.x[2:5] - x).max() for x in seen) <= _DISTINCT:
            continue
        seen.append(r.x[2:5])
        again = optimize.minimize(
            fit,
            np.concatenate([r.x, first.x[5:]]),
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options=_OPTIONS,
        )
        if float(again.fun) < best_loss:
            best, best_loss, converged = again.x, float(again.fun), bool(again.success)
    return best, converged


def _held(
    loss: PenalisedLoss, x: FloatArray, bounds: Sequence[tuple[float, float]], i: int
) -> tuple[FloatArray, float, list[tuple[float, float]]]:
    """The fit with parameter ``i`` held at its lower bound: its optimum, ``2 · Δ log-likelihood``
    against ``x``, and the bounds that hold it."""
    low = bounds[i][0]
    trial = [*bounds[:i], (low, low), *bounds[i + 1 :]]  # (one held before stays held)
    start = np.concatenate([x[:i], [low], x[i + 1 :]])
    result = optimize.minimize(
        loss.value_and_gradient, start, jac=True, method="L-BFGS-B", bounds=trial, options=_OPTIONS
    )
    return result.x, max(0.0, 2.0 * (float(result.fun) - loss(x))), trial


def _hold_at_boundary(
    loss: PenalisedLoss, x: FloatArray, bounds: Sequence[tuple[float, float]]
) -> tuple[FloatArray, dict[str, float]]:
    """Each of :data:`BOUNDARY_NULL` held at its lower bound unless the data reject that.

    The fit is redone with the scalar fixed there; it is kept if it costs
    less than :data:`BOUNDARY_CRITICAL` in ``2 · Δ log-likelihood``. The two
    are confounded (a jump on either side of the boundary explains much of
    the same data), so the one the data need less (the smaller statistic,
    each held alone) is tested first and the other given that: tested in a
    fixed order, the first was held whenever the second could stand in for
    it (a right answer's jump fitted as an error's). Returns the parameters
    and, per scalar held this way, that statistic.
    """
    held: dict[str, float] = {}
    index = {name: SCALARS.index(name) - 1 for name in BOUNDARY_NULL}
    alone = {name: _held(loss, x, bounds, i) for name, i in index.items() if x[i] > bounds[i][0]}
    fixed = list(bounds)
    for k, name in enumerate(sorted(alone, key=lambda n: alone[n][1])):
        held_x, statistic, trial = alone[name] if k == 0 else _held(loss, x, fixed, index[name])
        if statistic < BOUNDARY_CRITICAL:
            x, held[name], fixed = held_x, statistic, trial
    return x, held


def _hessian(loss: Loss, x: FloatArray, bounds: Sequence[tuple[float, float]]) -> FloatArray:
    """Central finite differences of ``loss`` at ``x`` (steps kept inside the bounds)."""
    n = len(x)
    h = np.array([1e-3 * max(1.0, abs(v)) for v in x])
    low = np.array([b[0] for b in bounds])
    x = np.clip(x, low + h, None)  # a parameter at its lower bound: step from just inside
    out = np.empty((n, n))
    f0 = loss(x)
    for i in range(n):
        ei = np.zeros(n)
        ei[i] = h[i]
        out[i, i] = (loss(x + ei) - 2 * f0 + loss(x - ei)) / h[i] ** 2
        for j in range(i):
            ej = np.zeros(n)
            ej[j] = h[j]
            value = loss(x + ei + ej) - loss(x + ei - ej) - loss(x - ei + ej) + loss(x - ei - ej)
            out[i, j] = out[j, i] = value / (4 * h[i] * h[j])
    return out


def fit_latent(
    obs: Sequence[ItemObservations], temperature: float, call_noise: float, quick: bool = False
) -> LatentFit:
    """The latent model of one module by penalised maximum likelihood (module docstring).

    ``quick``: one start and no intervals (infinite standard errors), for a
    first pass whose profile is only simulated.
    """
    foods = sorted({o.food for o in obs})
    dishes = sorted({o.dish for o in obs})
    items = summarise(obs, temperature, call_noise, foods, dishes)
    n_foods = len(foods)
    bounds = [RANGES[name] for name in SCALARS[1:]] + [(-40.0, 40.0)] * n_foods
    bounds += [(-20.0, 20.0)] * len(dishes)
    loss = PenalisedLoss(items, n_foods, bounds)
    right = ~items.stuck & ~items.censored
    start = float(np.median(items.lead[right])) if right.any() else 1.0
    x0 = np.concatenate([[1.0, 0.1, 0.1, 1.0, 0.5], np.full(n_foods, start), np.zeros(len(dishes))])
    x, converged = _minimise(loss, x0, bounds, starts=() if quick else ERROR_STARTS)
    x, held = _hold_at_boundary(loss, x, bounds)
    free = np.array([SCALARS[i + 1] not in held for i in range(5)] + [True] * (len(x) - 5))
    # Quick: no information, so every standard error is infinite, every correlation NaN.
    zeros = np.zeros((len(x), len(x)))
    covariance = zeros if quick else _covariance(loss, x, bounds, free)
    # margin is the foods' mean margin (the difficulties are centred on 0).
    food_margin = x[5 : 5 + n_foods]
    margin = float(food_margin.mean())
    weights = np.zeros(len(x))
    weights[5 : 5 + n_foods] = 1.0 / n_foods
    margin_var = float(weights @ covariance @ weights)
    variance = np.concatenate([[margin_var], np.diag(covariance)[:5]])
    errors = np.where(variance > 0, np.sqrt(np.abs(variance)), math.inf)
    values = [margin, *(float(v) for v in x[:5])]
    sd = np.sqrt(np.abs(np.diag(covariance)[:5]))
    correlation = {
        (a, b): float(covariance[i, j] / (sd[i] * sd[j])) if sd[i] * sd[j] > 0 else math.nan
        for i, a in enumerate(SCALARS[1:])
        for j, b in enumerate(SCALARS[1:])
        if i != j
    }
    return LatentFit(
        dict(zip(SCALARS, values, strict=True)),
        {name: float(errors[i]) for i, name in enumerate(SCALARS)},
        correlation,
        {f: margin - float(food_margin[i]) for i, f in enumerate(foods)},
        {d: float(x[5 + n_foods + i]) for i, d in enumerate(dishes)},
        converged,
        held,
    )


def _covariance(
    loss: Loss, x: FloatArray, bounds: Sequence[tuple[float, float]], free: np.ndarray
) -> FloatArray:
    """The inverse observed information of the ``free`` parameters (0 for the others);
    infinite where the Hessian is singular."""
    hessian = _hessian(loss, x, bounds)[np.ix_(free, free)]
    out = np.zeros((len(x), len(x)))
    try:
        out[np.ix_(free, free)] = np.linalg.inv(hessian)
    except np.linalg.LinAlgError:
        return np.full((len(x), len(x)), math.inf)
    return out
