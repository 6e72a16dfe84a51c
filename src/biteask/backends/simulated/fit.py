"""Fit a simulator profile to recordings of a real model (``biteask fit-simulator``).

The simulator's generative model (/3, see :mod:`biteask.backends.simulated.backend`)
has, per module, a persistent latent per image-item ``u ~ N(margin −
difficulty(food) − clutter(dish), image_noise²)``; ``u < 0`` is a systematic
error whose wrong answer leads by ``(error_margin + error_gain·(−u)) ·
exp(error_noise·z′)``, a right answer leads by ``u + right_margin``; every
call adds ``N(0, call_noise²)`` to every logit; probabilities are
``softmax(logits / temperature)``. Per module:

* **temperature** from the gap between the second and third candidates,
  whose logits the model fixes (0 and −1.5 for m1, 0 and −2 for m2):
  ``T = gap / median(log(p2 / p3))``, over third candidates of at least 0.5 %
  (a smaller one is mostly rounding);
* **call_noise** from the spread, across the trials of one image-item, of the
  signed lead ``± log(p1 / p2)`` (+ where right), pooled:
  ``call_noise = T · sqrt(var / 2)``;
* **margin, image_noise, right_margin, error_margin, error_gain,
  error_noise, difficulty per food, clutter per dish**: maximum likelihood
  of each image-item's mean signed lead (censored where the runner-up is
  rounded away), :mod:`biteask.backends.simulated.latent`, with weak normal priors
  (difficulty sd 3, clutter sd 1 logits); the observed Fisher information
  gives each scalar a 95 % interval, and one that covers more than half of
  its plausible range is reported as **not identified** by these data;
  right_margin and error_margin (a jump in confidence at the boundary) stay
  0 unless a likelihood-ratio test rejects 0;
* **confusable** (m1): the labels the food was named as, or ranked second
  or third behind, most often first (each in at least 5 % of its trials);
  **wrong_action** (m2): the action it most often got instead of the right
  one.

What a recording cannot tell (``rest``) keeps the built-in profile's value,
and the report says so. Only ``margin − difficulty − clutter`` is identified:
the difficulties are centred on 0 (the prior), so ``margin`` is the typical
food's, and a catalog food the recordings never show is simulated as hard
as their average food. m2 is read on the samples where it was told the true
label. Several recordings are pooled by :func:`pool_recordings`, which keeps
the image-items of each file apart.

:func:`posterior_check` simulates the fitted profile on the recording's own
image-items, with the same trials, and measures the same statistics, so the
fit can be judged against what it was fitted to.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from biteask.backends.simulated.backend import (
    MAX_CONFUSABLE,
    FoodProfile,
    ModuleProfile,
    SimulatedBackend,
    SimulatorProfile,
    load_simulator_profile,
)
from biteask.backends.simulated.fit_execution import ExecutionFit, fit_execution
from biteask.backends.simulated.gcpause import cycle_collection_paused
from biteask.backends.simulated.latent import (
    BOUNDARY_CRITICAL,
    RANGES,
    SCALARS,
    LatentFit,
    fit_latent,
    side_only_cells,
)
from biteask.backends.simulated.observe import (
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
from biteask.backends.simulated.profile import profile_to_toml
from biteask.backends.simulated.scales import debias, raw_scales
from biteask.calibration import ExecutionTrials
from biteask.foods import FoodCatalog
from biteask.record.execution import execution_trials_path, read_execution_trials
from biteask.record.lines import RecordedSample, read_recording
from biteask.spec import M1, M2, MODULES, Module, module_named

__all__ = [
    "EXACT_FLOOR",
    "ROUNDED_AWAY",
    "Answer",
    "FitResult",
    "Identification",
    "ItemObservations",
    "ModuleFit",
    "ModuleStatistics",
    "Ranked",
    "Trial",
    "fit_profile",
    "fit_recordings",
    "observe",
    "observe_answers",
    "p_systematic",
    "pool_recordings",
    "posterior_check",
    "profile_to_toml",
    "recorded_trials",
    "recording_images",
    "simulate_recording",
    "simulated_answers",
    "statistics_of",
]

#: A label is a food's confusable when it is named instead of the food, or
#: ranked second or third behind it, in at least this share of its trials.
CONFUSABLE_SHARE = 0.05
#: A scalar whose 95 % interval covers more than this share of its plausible
#: range (:data:`~biteask.backends.simulated.latent.RANGES`) is "not identified", and so
#: is one whose estimate is correlated beyond this with another scalar's
#: (the data fix only a combination of the two).
UNIDENTIFIED_SHARE = 0.5
CONFOUNDED_CORRELATION = 0.8

# ------------------------------------------------------------------------- fit --


@dataclass(frozen=True)
class Identification:
    """How well the data pin one fitted number: its 95 % interval and whether it is identified."""

    name: str
    value: float
    ci_low: float
    ci_high: float
    identified: bool
    why: str


@dataclass(frozen=True)
class ModuleFit:
    """The fitted profile of one module and where each number came from."""

    profile: ModuleProfile
    difficulty: Mapping[str, float]
    clutter: Mapping[str, float]
    notes: tuple[str, ...]
    identification: tuple[Identification, ...] = ()
    #: (food, dish) read only as right or wrong (m1 named the food as a plate-mate,
    #: whose own list reads the same): their P(systematic) is not identified.
    side_only: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class FitResult:
    """A fitted simulator profile, per-module details, and the recording's statistics."""

    profile: SimulatorProfile
    modules: Mapping[str, ModuleFit]
    observed: Mapping[str, ModuleStatistics]
    #: module → food → the fitted P(systematic error), averaged over the food's
    #: image-items in the recording (each on its own dish, with its clutter).
    systematic: Mapping[str, Mapping[str, float]]
    #: The ``[execution]`` table fitted to the robot's calibration trials (None: the
    #: recordings carry none, and the fitted profile has no table).
    execution: ExecutionFit | None = None


def _identification(latent: LatentFit) -> tuple[Identification, ...]:
    """Each scalar's 95 % interval (value ± 1.96 SE, within its range) and its verdict."""
    out = []
    for name in SCALARS:
        low, high = RANGES[name]
        value, se = latent.values[name], latent.std_errors[name]
        if name in latent.held:
            why = (
                f"held at {low:g}: freeing it gains 2·Δlog-likelihood "
                f"{latent.held[name]:.2f} < {BOUNDARY_CRITICAL:g}, its 95 % point"
            )
            out.append(Identification(name, value, low, low, True, why))
            continue
        ci_low = max(low, value - 1.96 * se) if math.isfinite(se) else low
        ci_high = min(high, value + 1.96 * se) if math.isfinite(se) else high
        share = (ci_high - ci_low) / (high - low)
        identified = share <= UNIDENTIFIED_SHARE
        why = f"95 % interval covers {share:.0%} of its range {low:g}…{high:g}"
        partner = max(
            (k for k in latent.correlation if k[0] == name),
            key=lambda k: abs(latent.correlation[k]) if math.isfinite(latent.correlation[k]) else 0,
            default=None,
        )
        if partner is not None and abs(latent.correlation[partner]) > CONFOUNDED_CORRELATION:
            identified = False
            why += (
                f"; confounded with {partner[1]} (correlation {latent.correlation[partner]:+.2f})"
            )
        if name == "margin":
            identified = False
            why = (
                "only margin − difficulty − clutter is identified (per food and dish); "
                "the difficulties are centred on 0 by their prior"
            )
        out.append(Identification(name, value, ci_low, ci_high, identified, why))
    return tuple(out)


def _module_scales(
    module: Module,
    obs: Sequence[ItemObservations],
    builtin: ModuleProfile,
    scales: tuple[float, float] | None,
    notes: list[str],
) -> tuple[float, float]:
    """(temperature, call_noise): ``scales`` if given, else as read, else the built-in's."""
    raw = raw_scales(obs)
    temperature, call_noise = scales if scales is not None else (None, None)
    if scales is not None:
        read_t = raw.temperature(module.name) or math.nan
        notes.append(
            f"temperature, call_noise: as read {read_t:.3f}, "
            f"{raw.call_noise(read_t) or math.nan:.3f}; freed of the reading's selection "
            "by simulating the fit on the recording's image-items"
        )
    if temperature is None:
        temperature = raw.temperature(module.name)
    if temperature is None:
        temperature = builtin.temperature
        notes.append("temperature: too few third-ranked confidences; kept the built-in value")
    if call_noise is None:
        call_noise = raw.call_noise(temperature)
    if call_noise is None:
        call_noise = builtin.call_noise
        notes.append("call_noise: too few repeated trials; kept the built-in value")
    return temperature, call_noise


def _fit_module(
    module: Module,
    obs: Sequence[ItemObservations],
    builtin: ModuleProfile,
    scales: tuple[float, float] | None = None,
    quick: bool = False,
) -> ModuleFit:
    """One module's fit; ``scales`` (temperature, call_noise) as :func:`debias` freed them,
    else as read (:func:`raw_scales`); ``quick``: the first pass, no intervals."""
    notes: list[str] = []
    temperature, call_noise = _module_scales(module, obs, builtin, scales, notes)
    latent = fit_latent(obs, temperature, call_noise, quick=quick)
    if not latent.converged:
        notes.append("the likelihood's optimiser did not report convergence")
    identification = _identification(latent)
    for name, statistic in latent.held.items():
        notes.append(
            f"{name}: held at 0, no jump in confidence at the boundary: freeing it gains "
            f"2·Δlog-likelihood {statistic:.2f} < {BOUNDARY_CRITICAL:g}, its 95 % point"
        )
    for ident in identification:
        if not ident.identified:
            notes.append(f"{ident.name}: not identified by these data ({ident.why})")
    side_only = tuple(side_only_cells(obs))
    for food, dish in side_only:
        notes.append(
            f"{food} on {dish}: named as a food on its plate, whose own list reads the same; "
            "read only as right or wrong, so its P(systematic) is not identified"
        )
    notes.append("rest: not identifiable from ranked lists; kept the built-in value")
    values = latent.values
    profile = ModuleProfile(
        margin=values["margin"],
        temperature=temperature,
        call_noise=call_noise,
        image_noise=values["image_noise"],
        rest=builtin.rest,
        error_margin=values["error_margin"],
        error_noise=values["error_noise"],
        error_gain=values["error_gain"],
        right_margin=values["right_margin"],
    )
    return ModuleFit(
        profile, latent.difficulty, latent.clutter, tuple(notes), identification, side_only
    )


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


@cycle_collection_paused()
def fit_profile(
    samples: Sequence[RecordedSample],
    catalog: FoodCatalog,
    base: SimulatorProfile | None = None,
    executions: Sequence[ExecutionTrials] = (),
) -> FitResult:
    """Fit every number of the module docstring; the rest comes from ``base`` (built-in).

    ``executions``, the robot's calibration trials of the recordings, give the
    profile its ``[execution]`` table (:mod:`~biteask.backends.simulated.fit_execution`);
    without any it has none.
    """
    base = base or load_simulator_profile(catalog)
    observations = observe(samples, catalog)
    for module in MODULES:
        if not observations[module.name]:
            # A module with an upstream is read only where it was told the truth.
            told = " told its true label" if module.upstream is not None else ""
            raise ValueError(
                f"the recording holds no {module.name} sample about a catalog food{told}"
            )
    # First pass with the scales as read, to simulate; then the scales freed of the
    # reading's selection (scales.py), and the fit again with them.
    first = {
        m.name: _fit_module(m, observations[m.name], base.module(m), quick=True) for m in MODULES
    }
    raw = {m.name: raw_scales(observations[m.name]) for m in MODULES}
    images, n_trials = recording_images(samples, catalog), _n_trials(samples)
    freed = debias(_assemble(first, observations, catalog), raw, catalog, images, n_trials)
    fits = {
        m.name: _fit_module(m, observations[m.name], base.module(m), freed.get(m.name))
        for m in MODULES
    }
    execution = fit_execution(executions) if executions else None
    profile = _assemble(fits, observations, catalog, execution)
    observed = {m.name: statistics_of(observations[m.name]) for m in MODULES}
    systematic: dict[str, dict[str, float]] = {}
    for module in MODULES:
        per_food: dict[str, list[float]] = defaultdict(list)
        for o in observations[module.name]:
            per_food[o.food].append(p_systematic(profile, module, o.food, o.dish))
        systematic[module.name] = {f: float(np.mean(v)) for f, v in sorted(per_food.items())}
    return FitResult(profile, fits, observed, systematic, execution)


def _assemble(
    fits: Mapping[str, ModuleFit],
    observations: Mapping[str, Sequence[ItemObservations]],
    catalog: FoodCatalog,
    execution: ExecutionFit | None = None,
) -> SimulatorProfile:
    """The profile of the modules' fits, with each food's confusables and wrong action."""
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
    return SimulatorProfile(
        fits[M1.name].profile,
        fits[M2.name].profile,
        {m.name: dict(fits[m.name].clutter) for m in MODULES},
        foods,
        execution=None if execution is None else execution.table,
    )


def _n_trials(samples: Sequence[RecordedSample]) -> int:
    """The median number of m1 samples per instance (the calls of one image-item)."""
    counts = Counter(s.instance for s in samples if s.module == M1.name)
    return max(1, round(float(np.median(list(counts.values()))))) if counts else 1


def pool_recordings(
    recordings: Sequence[tuple[str, Sequence[RecordedSample]]], catalog: FoodCatalog
) -> list[RecordedSample]:
    """Several recordings as one: each file's instances get the prefix ``<k>:`` (k from 1).

    Recordings of different seeds (or sessions) hold the same image ids with
    independent draws, so they must not be read as trials of one image-item.
    A recording with no sample about a catalog food is a ValueError naming it.
    """
    pooled: list[RecordedSample] = []
    for k, (name, samples) in enumerate(recordings, start=1):
        if not samples:
            raise ValueError(f"{name}: the recording is empty")
        about = [s for s in samples if catalog.canonical_label(s.target.label) is not None]
        if not about:
            foods = sorted({s.target.label for s in samples})[:5]
            raise ValueError(
                f"{name}: no sample is about a food of the catalog (it names "
                f"{', '.join(foods)}…); recorded with another catalog? pass it with --foods"
            )
        pooled += [s.model_copy(update={"instance": f"{k}:{s.instance}"}) for s in samples]
    return pooled


def fit_recordings(paths: Sequence[Path], catalog: FoodCatalog) -> FitResult:
    """:func:`fit_profile` of the recordings at ``paths``, pooled (:func:`pool_recordings`),
    with the robot trials found beside them (:func:`recorded_trials`)."""
    read = [(str(path), read_recording(path)) for path in paths]
    executions = [t for t in recorded_trials(paths).values() if t is not None]
    return fit_profile(pool_recordings(read, catalog), catalog, executions=executions)


def recorded_trials(paths: Sequence[Path]) -> dict[Path, ExecutionTrials | None]:
    """Per recording, the robot's calibration trials kept beside it (None: there are none)."""
    out: dict[Path, ExecutionTrials | None] = {}
    for path in paths:
        beside = execution_trials_path(path)
        out[path] = read_execution_trials(beside) if beside.exists() else None
    return out


@cycle_collection_paused()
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
    n_trials = _n_trials(samples)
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
    # Imported here, not at the top: scipy.stats costs ~1 s of every CLI start.
    from scipy import stats

    name = module_named(module).name
    prof = profile.module(name)
    spec = profile.foods.get(food, FoodProfile())
    difficulty = spec.difficulty(name) + profile.clutter.get(name, {}).get(dish, 0.0)
    if prof.image_noise == 0:
        return float(difficulty > prof.margin)
    return float(stats.norm.cdf((difficulty - prof.margin) / prof.image_noise))
