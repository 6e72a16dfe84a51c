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
its mean lead over its trials (or of its bound), integrated over ``u``: in
closed form where it is read right, on a grid of ``u``'s quantiles below 0
where it is wrong. :func:`fit_latent` maximises it with
``scipy.optimize.minimize`` (L-BFGS-B) under weak normal priors on the
difficulties (sd 3) and clutter (sd 1), and reads the standard errors off
the inverse of a finite-difference Hessian (the observed Fisher information).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize, special

from biteask.backends.simulated.observe import ItemObservations
from biteask.outputs import FloatArray

#: Prior standard deviations (logits) of a food's margin ``margin − difficulty`` (around 0:
#: weak, it only keeps a food that is never wrong finite) and of a dish's clutter.
FOOD_PRIOR_SD = 10.0
CLUTTER_PRIOR_SD = 1.0
#: The scalar parameters of one module's latent model, in the order of the vector.
SCALARS = ("margin", "image_noise", "right_margin", "error_margin", "error_gain", "error_noise")
#: The plausible range of each scalar: the optimiser's bounds, and what an
#: identifiability report measures a confidence interval against.
RANGES: Mapping[str, tuple[float, float]] = {
    "margin": (-20.0, 40.0),
    "image_noise": (0.02, 20.0),
    "right_margin": (0.0, 10.0),
    "error_margin": (0.0, 10.0),
    "error_gain": (0.0, 5.0),
    "error_noise": (0.01, 3.0),
}
#: Quantiles of u below 0 at which a systematic error's likelihood is evaluated.
_GRID = (np.arange(12) + 0.5) / 12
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
    #: Variance of the mean lead from the call noise: ``2·call_noise² / K``.
    noise_var: FloatArray
    #: Whether a systematic error's lead is over a runner-up at logit 0: its
    #: wrong answer is the food's usual runner-up (its first confusable). An
    #: error on a rarer label is read only as ``u < 0``.
    lead_known: np.ndarray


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


def _signed_leads(o: ItemObservations) -> tuple[list[float], list[float]]:
    """Per trial: the lead, signed + where the answer was right, − where wrong; and the bounds.

    Signed, an image-item near the boundary averages to about its ``u``
    (its right and wrong calls cancel) instead of to the noise's size.
    """
    exact = [t.lead if t.correct else -t.lead for t in o.trials if math.isfinite(t.lead)]
    bounds = [t.lead_bound for t in o.trials if math.isfinite(t.lead_bound)]
    return exact, bounds


def summarise(
    obs: Sequence[ItemObservations],
    temperature: float,
    call_noise: float,
    foods: Sequence[str],
    dishes: Sequence[str],
) -> ItemSummary:
    """Per image-item: its mean signed lead (logits), or its bound when most trials are censored."""
    lead, noise_var, censored, stuck = [], [], [], []
    usual = _usual_runner_up(obs)
    known = [
        Counter(t.wrong for t in o.trials if not t.correct).most_common(1)[0][0]
        == usual.get(o.food)
        if o.n_wrong
        else True
        for o in obs
    ]
    for o in obs:
        exact, bounds = _signed_leads(o)
        if len(bounds) > len(exact):
            lead.append(temperature * float(np.median(bounds)))
            noise_var.append(0.0)
            censored.append(True)
            stuck.append(o.stuck)
        else:
            mean = temperature * float(np.mean(exact)) if exact else 0.0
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
        np.array(noise_var, dtype=np.float64),
        np.array(known, dtype=bool),
    )


def _usual_runner_up(obs: Sequence[ItemObservations]) -> dict[str, str]:
    """Per food: the label most often second behind a right answer (its first confusable)."""
    counts: dict[str, Counter[str]] = defaultdict(Counter)
    for o in obs:
        for t in o.trials:
            if t.runner_up is not None:
                counts[o.food][t.runner_up] += 1
    return {food: c.most_common(1)[0][0] for food, c in counts.items()}


def _norm_logpdf(x: FloatArray, mean: FloatArray, sd: FloatArray) -> FloatArray:
    z = (x - mean) / sd
    return np.asarray(-0.5 * z * z - np.log(sd) - 0.5 * math.log(2 * math.pi))


def _right_loglik(mu: FloatArray, s: float, rm: float, items: ItemSummary) -> FloatArray:
    """log P(u ≥ 0, lead) of items read right: a normal convolved, truncated at u = 0."""
    y = items.lead - rm
    tau2 = np.maximum(items.noise_var, _TINY)
    total = s**2 + tau2
    exact = _norm_logpdf(y, mu, np.sqrt(total))
    post_mean = (mu * tau2 + y * s**2) / total
    post_sd = s * np.sqrt(tau2 / total)
    exact = exact + special.log_ndtr(post_mean / post_sd)
    # Censored: u > max(0, bound − right_margin), the call noise neglected.
    floor = np.maximum(0.0, items.lead - rm)
    censored = special.log_ndtr((mu - floor) / s)
    out: FloatArray = np.where(items.censored, censored, exact)
    return out


def _stuck_loglik(
    mu: FloatArray, s: float, em: float, eg: float, en: float, items: ItemSummary
) -> FloatArray:
    """log P(u < 0, lead) of systematic errors: the lead's log-normal averaged over u < 0."""
    p_below = special.log_ndtr(-mu / s)
    # u at the grid's quantiles of N(μ, s²) below 0 (each of equal weight).
    # (clipped: an item far above the boundary has no mass below 0 to place a grid in)
    z = np.maximum(special.ndtri(_GRID[None, :] * np.exp(p_below)[:, None]), -12.0)
    u = mu[:, None] + s * z
    location = np.log(em + eg * np.maximum(-u, 0.0) + _TINY)
    lead = items.lead[:, None]
    # The call noise of the mean lead, on the log scale (delta method).
    scale = np.sqrt(en**2 + items.noise_var[:, None] / lead**2)
    density = _norm_logpdf(np.log(lead), location, scale) - np.log(lead)
    above = special.log_ndtr((location - np.log(lead)) / en)
    per_u = np.where(items.censored[:, None], above, density)
    lead_ll = special.logsumexp(per_u, axis=1) - math.log(len(_GRID))
    return np.asarray(p_below + np.where(items.lead_known, lead_ll, 0.0))


#: The negative log-likelihood (plus priors) as a function of the parameter vector.
Loss = Callable[[FloatArray], float]


def _loss_function(items: ItemSummary, n_foods: int, n_dishes: int) -> Loss:
    def loss(x: FloatArray) -> float:
        s, rm, em, eg, en = (float(v) for v in x[:5])
        food, clutter = x[5 : 5 + n_foods], x[5 + n_foods :]
        mu = food[items.food] - clutter[items.dish]
        ll = np.where(
            items.stuck,
            _stuck_loglik(mu, s, em, eg, en, items),
            _right_loglik(mu, s, rm, items),
        ).sum()
        prior = (food**2).sum() / (2 * FOOD_PRIOR_SD**2)
        prior += (clutter**2).sum() / (2 * CLUTTER_PRIOR_SD**2)
        return float(-ll + prior)

    return loss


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


def fit_latent(obs: Sequence[ItemObservations], temperature: float, call_noise: float) -> LatentFit:
    """The latent model of one module by penalised maximum likelihood (module docstring)."""
    foods = sorted({o.food for o in obs})
    dishes = sorted({o.dish for o in obs})
    items = summarise(obs, temperature, call_noise, foods, dishes)
    loss = _loss_function(items, len(foods), len(dishes))
    right = ~items.stuck & ~items.censored
    start = float(np.median(items.lead[right])) if right.any() else 1.0
    n_foods = len(foods)
    x0 = np.concatenate([[1.0, 0.1, 0.1, 1.0, 0.5], np.full(n_foods, start), np.zeros(len(dishes))])
    bounds = [RANGES[name] for name in SCALARS[1:]] + [(-40.0, 40.0)] * n_foods
    bounds += [(-20.0, 20.0)] * len(dishes)
    result = optimize.minimize(
        loss, x0, method="L-BFGS-B", bounds=bounds, options={"maxfun": 200_000, "maxiter": 5_000}
    )
    covariance = _covariance(loss, result.x, bounds)
    # margin is the foods' mean margin (the difficulties are centred on 0).
    food_margin = result.x[5 : 5 + n_foods]
    margin = float(food_margin.mean())
    weights = np.zeros(len(result.x))
    weights[5 : 5 + n_foods] = 1.0 / n_foods
    margin_var = float(weights @ covariance @ weights)
    variance = np.concatenate([[margin_var], np.diag(covariance)[:5]])
    errors = np.where(variance > 0, np.sqrt(np.abs(variance)), math.inf)
    values = [margin, *(float(v) for v in result.x[:5])]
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
        {d: float(result.x[5 + n_foods + i]) for i, d in enumerate(dishes)},
        bool(result.success),
    )


def _covariance(loss: Loss, x: FloatArray, bounds: Sequence[tuple[float, float]]) -> FloatArray:
    """The inverse observed information; infinite where the Hessian is singular."""
    hessian = _hessian(loss, x, bounds)
    try:
        return np.asarray(np.linalg.inv(hessian))
    except np.linalg.LinAlgError:
        return np.full((len(x), len(x)), math.inf)
