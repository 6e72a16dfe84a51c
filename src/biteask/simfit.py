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

import functools
import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from biteask.backends.base import ActionRequests, DetectionRequests, action_vocabulary
from biteask.backends.base import label_vocabulary as make_label_vocabulary
from biteask.backends.simulated import (
    CONFUSABLE_LOGITS,
    MAX_CONFUSABLE,
    MODULE_NAMES,
    OTHER_ACTION_LOGIT,
    SIMULATOR_SCHEMA,
    FoodProfile,
    ModuleProfile,
    SimulatedBackend,
    SimulatorProfile,
    load_simulator_profile,
)
from biteask.foods import FoodCatalog, FoodItem, PlateImage
from biteask.outputs import NO_TOKEN
from biteask.recording import RecordedCandidate, RecordedSample

#: Confidences (in %) below this are rounding noise: floored in ℓ, left out of spreads.
EXACT_FLOOR = 0.05
#: The floor a rounded-away confidence stands for (half the 0.01 rounding step).
ROUNDED_AWAY = 0.005
#: The logit gap between the second and third candidates that the model fixes.
SECOND_THIRD_GAP = {"m1": CONFUSABLE_LOGITS[0] - CONFUSABLE_LOGITS[1], "m2": -OTHER_ACTION_LOGIT}
#: Prior standard deviations (logits) of a food's difficulty and a dish's clutter.
DIFFICULTY_PRIOR_SD = 3.0
CLUTTER_PRIOR_SD = 1.0
#: A label is a food's confusable when it is named instead of the food, or
#: ranked second or third behind it, in at least this share of its trials.
CONFUSABLE_SHARE = 0.05


@dataclass(frozen=True)
class Trial:
    """One module answer about one image-item.

    ``ell`` is ``log(p_truth / p_best_other)`` (NaN when the truth is not in
    the list); ``exact`` whether both confidences were above the rounding
    floor; ``gap`` is ``log(p2 / p3)`` where both are exact (else NaN).
    """

    correct: bool
    ell: float
    exact: bool
    gap: float
    wrong: str | None
    #: When right: the next two tokens (where the model's doubt goes).
    behind: tuple[str, ...] = ()

    @property
    def runner_up(self) -> str | None:
        """The second token of a right answer."""
        return self.behind[0] if self.behind else None


@dataclass
class ItemObservations:
    """Every trial of one module on one image-item (a plate image and a target food)."""

    module: str
    image_id: str
    dish: str
    food: str
    action: str
    trials: list[Trial] = field(default_factory=list)

    @property
    def n_wrong(self) -> int:
        """Trials with a wrong answer."""
        return sum(not t.correct for t in self.trials)

    @property
    def stuck(self) -> bool:
        """Systematically wrong: wrong in most of its trials."""
        return 2 * self.n_wrong > len(self.trials)

    def median_ell(self) -> float:
        """The median ℓ over trials that list the truth (NaN if none do)."""
        values = [t.ell for t in self.trials if math.isfinite(t.ell)]
        return float(np.median(values)) if values else math.nan


def _log_ratio(a: float, b: float) -> tuple[float, bool]:
    """``log(a / b)`` of two confidences in %, with rounded-away ones floored."""
    exact = a >= EXACT_FLOOR and b >= EXACT_FLOOR
    return math.log(max(a, ROUNDED_AWAY) / max(b, ROUNDED_AWAY)), exact


#: A ranked list as plain (token, confidence in %) pairs, best first.
Ranked = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class Answer:
    """One module answer about one instance, from a recording or from the simulator."""

    module: str
    instance: str
    dish: str
    target: str
    action: str
    plate: frozenset[str]
    purpose: str
    trial: int
    input_label: str | None
    #: m1: one ranked list per food named on the plate; m2: exactly one.
    outputs: tuple[Ranked, ...]


def _gap(ranked: Ranked) -> float:
    if len(ranked) < 3 or ranked[2][1] < EXACT_FLOOR:
        return math.nan
    return math.log(ranked[1][1] / ranked[2][1])


def _trial(ranked: Ranked, truth: str) -> Trial:
    """One ranked list read against the true answer."""
    tokens = [token for token, _ in ranked]
    confs = [conf for _, conf in ranked]
    correct = tokens[0] == truth
    if truth in tokens:
        k = tokens.index(truth)
        other = confs[1] if k == 0 and len(confs) > 1 else (confs[0] if k else 0.0)
        ell, exact = _log_ratio(confs[k], other)
    else:
        ell, exact = math.nan, False
    behind = tuple(tokens[1:3]) if correct else ()
    return Trial(correct, ell, exact, _gap(ranked), None if correct else tokens[0], behind)


def _m1_trial(detections: Sequence[Ranked], truth: str, plate: frozenset[str]) -> Trial:
    """m1's detections on a plate read against the target food ``truth``.

    The target's list is the detection named ``truth``; failing that, the one
    that ranks ``truth`` highest (the model saw the item but named it
    otherwise); failing that, a detection that names no food on the plate.
    """
    if not detections:
        return Trial(False, math.nan, False, math.nan, None)
    for ranked in detections:
        if ranked[0][0] == truth:
            return _trial(ranked, truth)
    holding = [
        (conf, n) for n, ranked in enumerate(detections) for token, conf in ranked if token == truth
    ]
    if holding:
        return _trial(detections[max(holding)[1]], truth)
    stray = [ranked[0][0] for ranked in detections if ranked[0][0] not in plate]
    return Trial(False, math.nan, False, math.nan, stray[0] if stray else None)


def _recorded_answers(samples: Iterable[RecordedSample], catalog: FoodCatalog) -> Iterator[Answer]:
    """A recording's samples about catalog foods, with every spelling made canonical."""
    canonical = functools.lru_cache(maxsize=None)(catalog.canonical_label)

    def ranked(cands: Sequence[RecordedCandidate]) -> Ranked:
        seen: set[str] = set()
        out = []
        for cand in cands:
            token = canonical(cand.token) or cand.token
            if token not in seen:  # two spellings of one food: keep the better-ranked
                seen.add(token)
                out.append((token, cand.confidence))
        return tuple(out)

    for s in samples:
        food = canonical(s.target.label)
        if food is None or s.target.action not in catalog.actions:
            continue
        label = canonical(s.input_label) if s.input_label is not None else None
        yield Answer(
            s.module,
            s.instance,
            s.dish,
            food,
            s.target.action,
            frozenset(canonical(i.label) or i.label for i in s.items),
            s.purpose,
            s.trial,
            label or s.input_label,
            tuple(ranked(cands) for cands in s.outputs if cands),
        )


def observe_answers(answers: Iterable[Answer]) -> dict[str, list[ItemObservations]]:
    """Per module, every image-item with its trials.

    m1: every answer about the instance; m2: the answers told the true label.
    Trials are in (purpose, trial) order, so the result does not depend on
    the order of a recording's lines.
    """
    items: dict[tuple[str, str], ItemObservations] = {}
    ordered = sorted(answers, key=lambda a: (a.module, a.instance, a.purpose, a.trial))
    for a in ordered:
        if a.module == "m1":
            trial = _m1_trial(a.outputs, a.target, a.plate)
        elif a.input_label == a.target and a.outputs:
            trial = _trial(a.outputs[0], a.action)
        else:
            continue
        key = (a.module, a.instance)
        if key not in items:
            image_id = a.instance.rsplit("#", 1)[0]
            items[key] = ItemObservations(a.module, image_id, a.dish, a.target, a.action)
        items[key].trials.append(trial)
    out: dict[str, list[ItemObservations]] = {m: [] for m in MODULE_NAMES}
    for (module, _), obs in sorted(items.items()):
        out[module].append(obs)
    return out


def observe(
    samples: Iterable[RecordedSample], catalog: FoodCatalog
) -> dict[str, list[ItemObservations]]:
    """Per module, every image-item of a recording (targets in the catalog) with its trials."""
    return observe_answers(_recorded_answers(samples, catalog))


# ------------------------------------------------------------------ statistics --


@dataclass(frozen=True)
class ModuleStatistics:
    """What a recording (or a simulation) says about one module, in numbers a reader can check.

    ``persistence`` is P(another call is wrong | one call is wrong) on the
    same image-item: 1 when every failure repeats, near the error rate when
    failures are one-off.
    """

    accuracy: Mapping[str, float]
    items: Mapping[str, int]
    stuck_share: Mapping[str, float]
    persistence: float
    overall_accuracy: float


def statistics_of(observations: Sequence[ItemObservations]) -> ModuleStatistics:
    """Per-food accuracy, image-items and systematic-error share; persistence."""
    by_food: dict[str, list[ItemObservations]] = defaultdict(list)
    for obs in observations:
        by_food[obs.food].append(obs)
    accuracy, items, stuck = {}, {}, {}
    for food, group in sorted(by_food.items()):
        trials = [t for o in group for t in o.trials]
        accuracy[food] = sum(t.correct for t in trials) / len(trials)
        items[food] = len(group)
        stuck[food] = sum(o.stuck for o in group) / len(group)
    # Over ordered pairs of distinct trials of one item whose first is wrong:
    # how often the second is wrong too.
    both = sum(o.n_wrong * (o.n_wrong - 1) for o in observations)
    first = sum(o.n_wrong * (len(o.trials) - 1) for o in observations)
    all_trials = [t for o in observations for t in o.trials]
    overall = sum(t.correct for t in all_trials) / len(all_trials) if all_trials else math.nan
    return ModuleStatistics(accuracy, items, stuck, both / first if first else math.nan, overall)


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


def _temperature(obs: Sequence[ItemObservations], module: str) -> float | None:
    """``gap / median(log(p2 / p3))``; None with fewer than 5 usable third candidates."""
    gaps = [t.gap for o in obs for t in o.trials if math.isfinite(t.gap) and t.gap > 0]
    if len(gaps) < 5:
        return None
    return SECOND_THIRD_GAP[module] / float(np.median(gaps))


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


def _fit_module(module: str, obs: Sequence[ItemObservations], builtin: ModuleProfile) -> ModuleFit:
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
    for module in MODULE_NAMES:
        if not observations[module]:
            raise ValueError(
                f"the recording holds no {module} sample about a catalog food"
                + (" told its true label" if module == "m2" else "")
            )
        fits[module] = _fit_module(module, observations[module], base.module(module))
    confusable = _confusables(observations["m1"], catalog)
    wrong_action = _wrong_actions(observations["m2"])
    foods: dict[str, FoodProfile] = {}
    for food in sorted(set(fits["m1"].difficulty) | set(fits["m2"].difficulty)):
        action = wrong_action.get(food)
        foods[food] = FoodProfile(
            m1=fits["m1"].difficulty.get(food, 0.0),
            m2=fits["m2"].difficulty.get(food, 0.0),
            confusable=tuple(confusable.get(food, ())),
            wrong_action=action if action != catalog.action_of(food) else None,
        )
    profile = SimulatorProfile(
        fits["m1"].profile,
        fits["m2"].profile,
        {m: dict(fits[m].clutter) for m in MODULE_NAMES},
        foods,
    )
    observed = {m: statistics_of(observations[m]) for m in MODULE_NAMES}
    systematic: dict[str, dict[str, float]] = {}
    for module in MODULE_NAMES:
        per_food: dict[str, list[float]] = defaultdict(list)
        for o in observations[module]:
            per_food[o.food].append(p_systematic(profile, module, o.food, o.dish))
        systematic[module] = {f: float(np.mean(v)) for f, v in sorted(per_food.items())}
    return FitResult(profile, fits, observed, systematic)


# ------------------------------------------------------------ simulate & check --


def recording_images(samples: Iterable[RecordedSample], catalog: FoodCatalog) -> list[PlateImage]:
    """The recording's instances as plate images (catalog foods only), in first-seen order."""
    seen: dict[str, PlateImage] = {}
    for s in samples:
        target = catalog.canonical_label(s.target.label)
        if s.instance in seen or target is None or s.target.action not in catalog.actions:
            continue
        items: list[FoodItem] = []
        for item in s.items:
            label = catalog.canonical_label(item.label)
            if label is not None and label not in [i.label for i in items]:
                items.append(FoodItem(label, catalog.action_of(label)))
        # The target keeps its recorded action (a dish may override the catalog's).
        chosen = FoodItem(target, s.target.action)
        items = [chosen if i.label == target else i for i in items]
        image_id = s.instance.rsplit("#", 1)[0]
        seen[s.instance] = PlateImage(
            image_id, s.dish, s.split, tuple(items), chosen, None, s.image.sha256
        )
    return list(seen.values())


def simulated_answers(
    backend: SimulatedBackend, images: Sequence[PlateImage], n_trials: int
) -> list[Answer]:
    """``n_trials`` m1 answers per image, and m2's told the true label, as :class:`Answer`."""
    catalog = backend.catalog
    labels, actions = make_label_vocabulary(catalog), action_vocabulary(catalog)
    detected = backend.detect_foods(DetectionRequests(images, "simulation", n_trials), labels)
    n = len(images)
    truth = np.array([labels.id(img.target.label) for img in images], dtype=np.int64)
    requests = ActionRequests(
        images,
        np.repeat(np.arange(n), n_trials),
        np.array([img.items.index(img.target) for img in images], dtype=np.int64).repeat(n_trials),
        truth.repeat(n_trials),
        np.tile(np.arange(n_trials), n),
        labels,
        "simulation",
    )
    chosen = backend.select_actions(requests, actions)

    def ranked(ids: list[int], confs: list[float], tokens: list[str]) -> Ranked:
        return tuple((tokens[i], c) for i, c in zip(ids, confs, strict=True) if i != NO_TOKEN)

    m1_ids, m1_conf = detected.token_ids.tolist(), detected.confidences.tolist()
    m2_ids, m2_conf = chosen.token_ids.tolist(), chosen.confidences.tolist()
    out = []
    for i, image in enumerate(images):
        plate = frozenset(image.labels)
        for t in range(n_trials):
            lists = tuple(
                ranked(ids, confs, labels.tokens)
                for ids, confs in zip(m1_ids[i][t], m1_conf[i][t], strict=True)
                if ids[0] != NO_TOKEN
            )
            out.append(_answer(image, "m1", t, plate, None, lists))
        for t in range(n_trials):
            r = i * n_trials + t
            lists = (ranked(m2_ids[r], m2_conf[r], actions.tokens),)
            out.append(_answer(image, "m2", t, plate, image.target.label, lists))
    return out


def _answer(
    image: PlateImage,
    module: str,
    trial: int,
    plate: frozenset[str],
    input_label: str | None,
    outputs: tuple[Ranked, ...],
) -> Answer:
    return Answer(
        module,
        image.instance_id,
        image.dish,
        image.target.label,
        image.target.action,
        plate,
        "simulation",
        trial,
        input_label,
        outputs,
    )


def simulate_recording(
    backend: SimulatedBackend, images: Sequence[PlateImage], n_trials: int
) -> list[RecordedSample]:
    """``n_trials`` m1 answers per image and m2 answers told the true label, as recording lines.

    Enough to fit a profile to (not to replay the protocol, which also needs
    m2 on m1's labels and the calibration samples).
    """
    by_instance = {image.instance_id: image for image in images}
    samples = []
    for a in simulated_answers(backend, images, n_trials):
        image = by_instance[a.instance]
        samples.append(
            RecordedSample.model_validate(
                {
                    "schema": "biteask.recording/1",
                    "instance": a.instance,
                    "dish": a.dish,
                    "split": image.split,
                    "image": {"path": None, "sha256": image.sha256 or image.image_id},
                    "items": [{"label": i.label, "action": i.action} for i in image.items],
                    "target": {"label": a.target, "action": a.action},
                    "module": a.module,
                    "purpose": a.purpose,
                    "trial": a.trial,
                    "input_label": a.input_label,
                    "backend": backend.name,
                    "model": backend.model,
                    "outputs": [
                        [{"token": token, "confidence": conf} for token, conf in ranked]
                        for ranked in a.outputs
                    ],
                }
            )
        )
    return samples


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
    counts = Counter(s.instance for s in samples if s.module == "m1")
    n_trials = max(1, round(float(np.median(list(counts.values()))))) if counts else 1
    pooled: dict[str, list[ItemObservations]] = {m: [] for m in MODULE_NAMES}
    for k in range(repeats):
        backend = SimulatedBackend(catalog, result.profile, seed=seed + k)
        for module, obs in observe_answers(simulated_answers(backend, images, n_trials)).items():
            pooled[module].extend(obs)
    return {m: statistics_of(pooled[m]) for m in MODULE_NAMES}


# ------------------------------------------------------------------- write TOML --


def _key(name: str) -> str:
    bare = name.replace("_", "").replace("-", "")
    return name if bare.isascii() and bare.isalnum() else _string(name)


def _string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'


def _number(value: float) -> str:
    return f"{round(value, 3):.3f}".rstrip("0").rstrip(".") if value else "0.0"


def profile_to_toml(profile: SimulatorProfile, comment: Sequence[str] = ()) -> str:
    """A profile as TOML that :func:`load_simulator_profile` reads back."""
    lines = [f"# {line}" if line else "#" for line in comment]
    lines.append(f"schema = {_string(SIMULATOR_SCHEMA)}")
    for module in MODULE_NAMES:
        lines += ["", f"[{module}]"]
        prof = profile.module(module)
        for name in ModuleProfile.__dataclass_fields__:
            lines.append(f"{name} = {_number(float(getattr(prof, name)))}")
    for module in MODULE_NAMES:
        lines += ["", f"[clutter.{module}]"]
        for dish, value in sorted(profile.clutter.get(module, {}).items()):
            lines.append(f"{_key(dish)} = {_number(value)}")
    for food, spec in sorted(profile.foods.items()):
        lines += ["", f"[foods.{_key(food)}]"]
        lines.append(f"m1 = {_number(spec.m1)}")
        lines.append(f"m2 = {_number(spec.m2)}")
        lines.append("confusable = [" + ", ".join(_string(c) for c in spec.confusable) + "]")
        if spec.wrong_action is not None:
            lines.append(f"wrong_action = {_string(spec.wrong_action)}")
    return "\n".join(lines) + "\n"


def p_systematic(profile: SimulatorProfile, module: str, food: str, dish: str = "") -> float:
    """P(an image-item of ``food`` on ``dish`` is systematically wrong) under ``profile``."""
    prof = profile.module(module)
    spec = profile.foods.get(food, FoodProfile())
    difficulty = getattr(spec, module) + profile.clutter.get(module, {}).get(dish, 0.0)
    if prof.image_noise == 0:
        return float(difficulty > prof.margin)
    return float(stats.norm.cdf((difficulty - prof.margin) / prof.image_noise))
