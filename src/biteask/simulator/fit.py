"""Fit a simulator profile to a recording of a real model (``biteask fit-simulator``).

The simulator's generative model (see :mod:`biteask.backends.simulated`)
has, per module, a persistent latent per image-item ``u ~ N(margin −
difficulty(food) − clutter(dish), image_noise²)``; ``u < 0`` is a systematic
error whose wrong answer has logit ``error_margin · exp(error_noise·z′)``; every
call adds ``N(0, call_noise²)`` to every logit; probabilities are
``softmax(logits / temperature)``. The fit reads, for every image-item and
trial of a recording, whether the module was right, what won when it was
wrong, and the log ratio ``ℓ = log(p_truth / p_best_other)`` — under the
model ``ℓ = (u + ε) / T`` where the item is read right and ``−(E + ε) / T``
where it is systematically wrong (``ε`` is the difference of two calls'
noises, variance ``2·call_noise²``). Then, per module:

* **temperature** from the gap between the second and third candidates,
  whose logits the model fixes (0 and −1.5 for m1, 0 and −2 for m2):
  ``T = gap / median(log(p2 / p3))``;
* **call_noise** from the spread of ℓ across the trials of one image-item
  (pooled): ``call_noise = T · sqrt(var / 2)``;
* **persistence** decides which image-items are systematically wrong: those
  wrong in most of their trials;
* **margin, image_noise, difficulty per food, clutter per dish**: maximum
  likelihood (``scipy.optimize.minimize``) of a censored normal — a
  systematically wrong item says only ``u < 0``, an item read right gives
  ``u ≈ T · median(ℓ)`` — with weak normal priors (difficulty sd 3, clutter
  sd 1 logits) so that a food seen on two images still gets a finite value;
* **error_margin, error_noise** from ``log(−T · median(ℓ))`` over the
  systematically wrong items (the error's lead is log-normal);
* **confusable** (m1): the labels the food was named as, or ranked second
  or third behind, most often first (each in at least 5 % of its trials);
  **wrong_action** (m2): the action it most often got instead of the right
  one.

What a recording cannot tell (``rest``, and any number without data, such as
the error confidence when no item is systematically wrong) keeps the
built-in profile's value, and the report says so. Difficulties are centred
on 0 (the prior), so ``margin`` is the typical food's: a catalog food the
recording never shows is simulated as hard as the recording's average food. Confidences below 0.05 %
are rounding noise, so they enter ℓ floored at 0.005 % and are left out of the
spread. m2 is read on the samples where it was told the true label.

:func:`posterior_check` simulates the fitted profile on the recording's own
image-items, with the same trials, and measures the same statistics, so the
fit can be judged against what it was fitted to.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from biteask.backends.simulated import (
    CONFUSABLE_LOGITS,
    MAX_CONFUSABLE,
    OTHER_ACTION_LOGIT,
    FoodProfile,
    ModuleProfile,
    SimulatedBackend,
    SimulatorProfile,
    load_simulator_profile,
)
from biteask.backends.simulated_profile import profile_to_toml
from biteask.foods import FoodCatalog
from biteask.recording import RecordedSample
from biteask.simulator.observe import (
    EXACT_FLOOR,
    ROUNDED_AWAY,
    Answer,
    ItemObservations,
    ModuleStatistics,
    Ranked,
    Trial,
    observe,
    observe_answers,
    recording_images,
    simulate_recording,
    simulated_answers,
    statistics_of,
)
from biteask.spec import M1, M2, MODULES, Module, module_named

__all__ = [
    "EXACT_FLOOR",
    "ROUNDED_AWAY",
    "Answer",
    "FitResult",
    "ItemObservations",
    "ModuleFit",
    "ModuleStatistics",
    "Ranked",
    "Trial",
    "fit_profile",
    "observe",
    "observe_answers",
    "p_systematic",
    "posterior_check",
    "profile_to_toml",
    "recording_images",
    "simulate_recording",
    "simulated_answers",
    "statistics_of",
]

#: The logit gap between the second and third candidates that the model fixes.
SECOND_THIRD_GAP = {
    M1.name: CONFUSABLE_LOGITS[0] - CONFUSABLE_LOGITS[1],
    M2.name: -OTHER_ACTION_LOGIT,
}
#: Prior standard deviations (logits) of a food's difficulty and a dish's clutter.
DIFFICULTY_PRIOR_SD = 3.0
CLUTTER_PRIOR_SD = 1.0
#: A label is a food's confusable when it is named instead of the food, or
#: ranked second or third behind it, in at least this share of its trials.
CONFUSABLE_SHARE = 0.05

# ------------------------------------------------------------------------- fit --


@dataclass(frozen=True)
class ModuleFit:
    """The fitted profile of one module and where each number came from."""

    profile: ModuleProfile
    difficulty: Mapping[str, float]
    clutter: Mapping[str, float]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class FitResult:
    """A fitted simulator profile, per-module details, and the recording's statistics."""

    profile: SimulatorProfile
    modules: Mapping[str, ModuleFit]
    observed: Mapping[str, ModuleStatistics]
    #: module → food → the fitted P(systematic error), averaged over the food's
    #: image-items in the recording (each on its own dish, with its clutter).
    systematic: Mapping[str, Mapping[str, float]]


def _temperature(obs: Sequence[ItemObservations], module: Module) -> float | None:
    """``gap / median(log(p2 / p3))``; None with fewer than 5 usable third candidates."""
    gaps = [t.gap for o in obs for t in o.trials if math.isfinite(t.gap) and t.gap > 0]
    if len(gaps) < 5:
        return None
    return SECOND_THIRD_GAP[module.name] / float(np.median(gaps))


def _call_noise(obs: Sequence[ItemObservations], temperature: float) -> float | None:
    """``T · sqrt(pooled within-item variance of ℓ / 2)`` over exact trials."""
    squares, dof = 0.0, 0
    for o in obs:
        values = np.array([t.ell for t in o.trials if t.exact and math.isfinite(t.ell)])
        if len(values) >= 2:
            squares += float(((values - values.mean()) ** 2).sum())
            dof += len(values) - 1
    if dof < 5:
        return None
    return temperature * math.sqrt(squares / dof / 2.0)


def _latent_fit(
    obs: Sequence[ItemObservations], temperature: float, call_noise: float
) -> tuple[float, float, dict[str, float], dict[str, float]]:
    """Margin, image noise, food difficulties and dish clutter by penalised maximum likelihood.

    An item read right contributes the normal density of ``û = T·median(ℓ)``
    (its variance widened by the median's own noise, ``(π/2)·2·call_noise²/K``);
    a systematically wrong one contributes ``P(u < 0)``.
    """
    foods = sorted({o.food for o in obs})
    dishes = sorted({o.dish for o in obs})
    food_index = np.array([foods.index(o.food) for o in obs])
    dish_index = np.array([dishes.index(o.dish) for o in obs])
    stuck = np.array([o.stuck for o in obs])
    u_hat = np.array([temperature * o.median_ell() if not o.stuck else 0.0 for o in obs])
    # An item read right whose ℓ is unknown (truth unlisted) tells only u > 0: drop its density.
    known = ~stuck & np.isfinite(u_hat)
    u_hat = np.where(known, np.maximum(u_hat, 1e-3), 0.0)
    k = np.array([max(1, len(o.trials)) for o in obs], dtype=np.float64)
    measurement = (math.pi / 2.0) * 2.0 * call_noise**2 / k
    free_ok = ~stuck & ~known
    n_f, n_d = len(foods), len(dishes)

    def unpack(x: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        return float(x[0]), float(math.exp(x[1])), x[2 : 2 + n_f], x[2 + n_f :]

    def loss(x: np.ndarray) -> float:
        margin, s, diff, clutter = unpack(x)
        m = margin - diff[food_index] - clutter[dish_index]
        wide = np.sqrt(s**2 + measurement)
        ll = np.where(stuck, stats.norm.logcdf(-m / s), 0.0).sum()
        ll += np.where(known, stats.norm.logpdf(u_hat, m, wide), 0.0).sum()
        ll += np.where(free_ok, stats.norm.logcdf(m / s), 0.0).sum()
        prior = (diff**2).sum() / (2 * DIFFICULTY_PRIOR_SD**2)
        prior += (clutter**2).sum() / (2 * CLUTTER_PRIOR_SD**2)
        return float(-ll + prior)

    start_margin = float(np.median(u_hat[known])) if known.any() else 1.0
    x0 = np.concatenate([[start_margin, 0.0], np.zeros(n_f + n_d)])
    bounds = [(-20.0, 40.0), (math.log(0.05), math.log(20.0))] + [(-20.0, 20.0)] * (n_f + n_d)
    result = optimize.minimize(loss, x0, method="L-BFGS-B", bounds=bounds)
    margin, s, diff, clutter = unpack(result.x)
    return (
        margin,
        s,
        {f: float(diff[i]) for i, f in enumerate(foods)},
        {d: float(clutter[i]) for i, d in enumerate(dishes)},
    )


def _fit_module(
    module: Module, obs: Sequence[ItemObservations], builtin: ModuleProfile
) -> ModuleFit:
    notes: list[str] = []
    temperature = _temperature(obs, module)
    if temperature is None:
        temperature = builtin.temperature
        notes.append("temperature: too few third-ranked confidences; kept the built-in value")
    call_noise = _call_noise(obs, temperature)
    if call_noise is None:
        call_noise = builtin.call_noise
        notes.append("call_noise: too few repeated trials; kept the built-in value")
    margin, image_noise, difficulty, clutter = _latent_fit(obs, temperature, call_noise)
    # The error's lead is log-normal: fit on log(Ê), Ê = −T·median(ℓ) > 0 for a stuck item.
    stuck = [o for o in obs if o.stuck and math.isfinite(o.median_ell()) and o.median_ell() < 0]
    if len(stuck) >= 2:
        leads = np.array([-temperature * o.median_ell() for o in stuck])
        k = np.array([len(o.trials) for o in stuck], dtype=np.float64)
        error_margin = float(np.exp(np.log(leads).mean()))
        # The median's own noise on the log scale (delta method), taken out of the spread.
        noise = float(np.mean((math.pi / 2.0) * 2.0 * call_noise**2 / k / leads**2))
        error_noise = math.sqrt(max(float(np.var(np.log(leads), ddof=1)) - noise, 0.0))
    else:
        error_margin, error_noise = builtin.error_margin, builtin.error_noise
        notes.append(
            "error_margin, error_noise: fewer than 2 systematically wrong image-items "
            "with the truth listed; kept the built-in values"
        )
    notes.append("rest: not identifiable from ranked lists; kept the built-in value")
    profile = ModuleProfile(
        margin=margin,
        temperature=temperature,
        call_noise=call_noise,
        image_noise=image_noise,
        rest=builtin.rest,
        error_margin=error_margin,
        error_noise=error_noise,
    )
    return ModuleFit(profile, difficulty, clutter, tuple(notes))


def _confusables(obs: Sequence[ItemObservations], catalog: FoodCatalog) -> dict[str, list[str]]:
    """Per food: the labels it was named as or ranked second or third behind, most often first.

    The simulator ranks a food's confusables at logits 0 and −1.5 behind it
    (and names one of them in a systematic error), so "named instead, or
    second" orders them and "third" breaks ties; a label must take part in
    at least :data:`CONFUSABLE_SHARE` of the food's trials.
    """
    first: dict[str, Counter[str]] = defaultdict(Counter)
    third: dict[str, Counter[str]] = defaultdict(Counter)
    trials: Counter[str] = Counter()
    for o in obs:
        for t in o.trials:
            trials[o.food] += 1
            if t.wrong is not None and t.wrong in catalog.food_actions and t.wrong != o.food:
                first[o.food][t.wrong] += 1
            for rank, token in enumerate(t.behind):
                if token in catalog.food_actions:
                    (first if rank == 0 else third)[o.food][token] += 1
    out = {}
    for food in trials:
        score = first[food] + third[food]
        labels = sorted(
            (x for x in score if score[x] >= CONFUSABLE_SHARE * trials[food]),
            key=lambda x: (-first[food][x], -third[food][x], x),
        )
        out[food] = labels[:MAX_CONFUSABLE]
    return out


def _wrong_actions(obs: Sequence[ItemObservations]) -> dict[str, str]:
    """Per food: the action it most often got instead of its own (else its usual runner-up)."""
    wrong: dict[str, Counter[str]] = defaultdict(Counter)
    runner: dict[str, Counter[str]] = defaultdict(Counter)
    for o in obs:
        for t in o.trials:
            if t.wrong is not None:
                wrong[o.food][t.wrong] += 1
            if t.runner_up is not None:
                runner[o.food][t.runner_up] += 1
    out = {}
    for food in {o.food for o in obs}:
        source = wrong[food] or runner[food]
        if source:
            out[food] = min(source, key=lambda a: (-source[a], a))
    return out


def fit_profile(
    samples: Sequence[RecordedSample],
    catalog: FoodCatalog,
    base: SimulatorProfile | None = None,
) -> FitResult:
    """Fit every number of the module docstring; the rest comes from ``base`` (built-in)."""
    base = base or load_simulator_profile(catalog)
    observations = observe(samples, catalog)
    fits: dict[str, ModuleFit] = {}
    for module in MODULES:
        if not observations[module.name]:
            # A module with an upstream is read only where it was told the truth.
            told = " told its true label" if module.upstream is not None else ""
            raise ValueError(
                f"the recording holds no {module.name} sample about a catalog food{told}"
            )
        fits[module.name] = _fit_module(module, observations[module.name], base.module(module))
    confusable = _confusables(observations[M1.name], catalog)
    wrong_action = _wrong_actions(observations[M2.name])
    foods: dict[str, FoodProfile] = {}
    for food in sorted(set(fits[M1.name].difficulty) | set(fits[M2.name].difficulty)):
        action = wrong_action.get(food)
        foods[food] = FoodProfile(
            m1=fits[M1.name].difficulty.get(food, 0.0),
            m2=fits[M2.name].difficulty.get(food, 0.0),
            confusable=tuple(confusable.get(food, ())),
            wrong_action=action if action != catalog.action_of(food) else None,
        )
    profile = SimulatorProfile(
        fits[M1.name].profile,
        fits[M2.name].profile,
        {m.name: dict(fits[m.name].clutter) for m in MODULES},
        foods,
    )
    observed = {m.name: statistics_of(observations[m.name]) for m in MODULES}
    systematic: dict[str, dict[str, float]] = {}
    for module in MODULES:
        per_food: dict[str, list[float]] = defaultdict(list)
        for o in observations[module.name]:
            per_food[o.food].append(p_systematic(profile, module, o.food, o.dish))
        systematic[module.name] = {f: float(np.mean(v)) for f, v in sorted(per_food.items())}
    return FitResult(profile, fits, observed, systematic)


def posterior_check(
    result: FitResult,
    samples: Sequence[RecordedSample],
    catalog: FoodCatalog,
    seed: int = 0,
    repeats: int = 4,
) -> dict[str, ModuleStatistics]:
    """The fitted profile simulated on the recording's image-items with as many trials.

    Which image-items are systematically wrong is one draw per seed, so the
    statistics pool ``repeats`` seeds (``seed``, ``seed + 1``, …): with few
    image-items per food one draw alone would mostly show its own luck.
    """
    images = recording_images(samples, catalog)
    counts = Counter(s.instance for s in samples if s.module == M1.name)
    n_trials = max(1, round(float(np.median(list(counts.values()))))) if counts else 1
    pooled: dict[str, list[ItemObservations]] = {m.name: [] for m in MODULES}
    for k in range(repeats):
        backend = SimulatedBackend(catalog, result.profile, seed=seed + k)
        for module, obs in observe_answers(simulated_answers(backend, images, n_trials)).items():
            pooled[module].extend(obs)
    return {m.name: statistics_of(pooled[m.name]) for m in MODULES}


def p_systematic(
    profile: SimulatorProfile, module: Module | str, food: str, dish: str = ""
) -> float:
    """P(an image-item of ``food`` on ``dish`` is systematically wrong) under ``profile``."""
    name = module_named(module).name
    prof = profile.module(name)
    spec = profile.foods.get(food, FoodProfile())
    difficulty = spec.difficulty(name) + profile.clutter.get(name, {}).get(dish, 0.0)
    if prof.image_noise == 0:
        return float(difficulty > prof.margin)
    return float(stats.norm.cdf((difficulty - prof.margin) / prof.image_noise))
