"""The runs of a study: one protocol run per seed (or bootstrap resample), kept compact.

:func:`parse_seeds` reads ``--seeds``; a :class:`StudySpec` says what every
seed runs; a :class:`StudyContext` (built once per worker) runs one seed into
:class:`SeedMetrics`. With ``--backend replay:PATH`` the seeds are bootstrap
resamples of the recording's items (:func:`resample_dishes`, answered by
:class:`AliasedBackend`). See :mod:`biteask.study` for the definitions.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from biteask.backends.base import Answer, Backend, Query
from biteask.backends.registry import BackendOptions, build_backend
from biteask.calibration import ConfidenceIntervals
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog, PlateImage, load_catalog, load_dishes
from biteask.metrics import Confusion, EndToEndOutcome, FirstStep, reliability_bins
from biteask.protocol.operating import OperatingResult
from biteask.protocol.run import ProtocolConfig, ProtocolResult, SplitKey, run_protocol
from biteask.spec import Scope
from biteask.workload import DecayingWorkload

#: The second word of every bootstrap resample's seed sequence ([b, 1]), so
#: that the resampling stream differs from the protocol's own (seed b).
RESAMPLE_STREAM = 1

#: What ``--backend`` may name in a study: the simulator and a recording's replay.
STUDY_BACKENDS: tuple[str, ...] = ("simulated", "replay:PATH")

_SEEDS_HELP = "a count N (seeds 0 … N−1), a range FIRST-LAST (inclusive), or both, comma-separated"


def parse_seeds(text: str) -> tuple[int, ...]:
    """The seeds named by ``--seeds``: ``"200"`` is 0 … 199, ``"5-9"`` is 5 … 9 inclusive.

    Comma-separated parts are joined (``"0-9,20-29"``) and the seeds sorted,
    so the same seeds always make the same study; a seed named twice is an
    error, and so is anything that is neither a count nor a range.

    >>> parse_seeds("3"), parse_seeds("10-12"), parse_seeds("7-8,0-1")
    ((0, 1, 2), (10, 11, 12), (0, 1, 7, 8))
    """
    seeds: list[int] = []
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise BiteaskInputError("--seeds", f"expected {_SEEDS_HELP}, got {text!r}")
    for part in parts:
        count = re.fullmatch(r"\d+", part)
        span = re.fullmatch(r"(\d+)\s*-\s*(\d+)", part)
        if count:
            n = int(part)
            if n < 1:
                raise BiteaskInputError("--seeds", f"a count of seeds must be >= 1, got {part!r}")
            seeds.extend(range(n))
        elif span:
            first, last = int(span.group(1)), int(span.group(2))
            if last < first:
                raise BiteaskInputError(
                    "--seeds", f"range {part!r} ends before it starts (write FIRST-LAST)"
                )
            seeds.extend(range(first, last + 1))
        else:
            raise BiteaskInputError("--seeds", f"expected {_SEEDS_HELP}, got {part!r}")
    repeated = sorted({s for s, k in Counter(seeds).items() if k > 1})
    if repeated:
        raise BiteaskInputError("--seeds", f"seed {repeated[0]} is named more than once")
    return tuple(sorted(seeds))


def check_study_backend(backend: str) -> None:
    """A study runs the simulator (a seed per run) or a replay; any other backend is refused.

    Only the simulator can be seeded afresh for each run, and only a recording
    can be resampled; a real model (or a backend of your own) is recorded once
    with ``biteask record`` and its replay studied, so that every run reads
    the same answers and the study costs one recording, not one per seed.
    """
    name = backend.partition(":")[0]
    if name in ("simulated", "replay"):
        return
    raise BiteaskInputError(
        "--backend",
        f"a study runs only {' or '.join(repr(b) for b in STUDY_BACKENDS)}, not {backend!r}; "
        "record its answers first (biteask record), then study the replay "
        "(--backend replay:RECORDING.jsonl)",
    )


def seed_ranges(seeds: Sequence[int]) -> list[list[int]]:
    """Runs of consecutive seeds as ``[first, last]`` pairs (a compact, exact list).

    >>> seed_ranges([0, 1, 2, 5, 7, 8])
    [[0, 2], [5, 5], [7, 8]]
    """
    ranges: list[list[int]] = []
    for seed in seeds:
        if ranges and seed == ranges[-1][1] + 1:
            ranges[-1][1] = seed
        else:
            ranges.append([seed, seed])
    return ranges


@dataclass(frozen=True)
class StudySpec:
    """Everything a worker needs to run any seed of a study (picklable, hashable).

    ``backend`` is ``"simulated"`` or ``"replay:PATH"`` (then the study is a
    bootstrap over the recording's items). ``config.seed`` is ignored: each
    seed sets its own.
    """

    backend: str = "simulated"
    config: ProtocolConfig = field(default_factory=ProtocolConfig)
    workload_profile: str = "mobility_limited"
    foods: Path | None = None
    dishes: Path | None = None
    sim_difficulty: float = 1.0
    sim_temperature: float = 1.0
    sim_profile: Path | None = None

    @property
    def bootstrap(self) -> bool:
        """Whether seeds are bootstrap resamples of a recording's items."""
        return self.backend.startswith("replay:")


@dataclass(frozen=True)
class SeedMetrics:
    """The compact outcome of one seed: counts and intervals, no decision tables."""

    seed: int
    #: (module, rule, split) → confusion at the best ε.
    confusions: dict[tuple[str, str, SplitKey], Confusion]
    best_epsilon: dict[tuple[str, str], float | None]
    #: (rule, split) → both modules together.
    end_to_end: dict[tuple[str, SplitKey], EndToEndOutcome]
    intervals: dict[str, ConfidenceIntervals]
    n_items: dict[SplitKey, int]
    backend_name: str
    backend_model: str
    simulated: bool
    #: (scope: a module or END_TO_END, rule, split) → first-timestep decisions (issue 10).
    first_step: dict[tuple[Scope, str, str], FirstStep] = field(default_factory=dict)
    #: module → the reliability bins of its calibration set (top confidence
    #: against whether the top answer was right), see :func:`reliability_bins`.
    reliability: dict[str, tuple[tuple[int, float, float], ...]] = field(default_factory=dict)
    #: (scope: a module or END_TO_END, rule) → (knob value, questions, SR) on the test
    #: dishes at every value of the rule's grid (see :mod:`biteask.protocol.frontier`).
    frontier: dict[tuple[Scope, str], tuple[tuple[float, float, float], ...]] = field(
        default_factory=dict
    )
    #: Operating points chosen without the test dishes (``config.operating`` only).
    operating: OperatingResult | None = None

    @classmethod
    def from_result(cls, seed: int, result: ProtocolResult) -> SeedMetrics:
        """Keep what a study reports of one protocol run."""
        return cls(
            seed=seed,
            confusions=dict(result.results),
            best_epsilon=dict(result.best_epsilon),
            end_to_end=dict(result.end_to_end),
            intervals={m.name: result.calibration.intervals(m) for m in result.config.modules},
            n_items=dict(result.n_items),
            backend_name=result.backend_name,
            backend_model=result.backend_model,
            simulated=result.simulated,
            first_step=dict(result.first_step),
            reliability={
                m.name: reliability_bins(
                    result.calibration.of(m).outputs.top_confidences,
                    result.calibration.of(m).identified,
                )
                for m in result.config.modules
            },
            frontier=dict(result.frontier),
            operating=result.operating,
        )


class StudyContext:
    """What a worker builds once per study: catalog, dishes, backend, workload model.

    Building it reads the TOML files and the recording; running a seed then
    costs only the protocol itself (no files are read again).
    """

    def __init__(self, spec: StudySpec) -> None:
        check_study_backend(spec.backend)
        self.spec = spec
        self.catalog: FoodCatalog = load_catalog(spec.foods)
        # The backend registry, as for --backend in `biteask reproduce`.
        backend, brought = build_backend(
            spec.backend,
            BackendOptions(
                self.catalog, 0, spec.sim_difficulty, spec.sim_temperature, spec.sim_profile
            ),
        )
        self.backend: Backend = backend
        self.dishes: tuple[Dish, ...] = (
            brought if brought is not None else load_dishes(self.catalog, spec.dishes)
        )
        self.workload = DecayingWorkload.for_profile(spec.workload_profile)  # type: ignore[arg-type]

    def backend_for(self, seed: int) -> Backend:
        """The backend of one seed: the simulator seeded with it, or the recording."""
        if self.spec.bootstrap:
            return self.backend
        from biteask.backends.simulated.backend import SimulatedBackend

        if not isinstance(self.backend, SimulatedBackend):
            # 'simulated' re-registered as another backend: it cannot be seeded per run.
            raise BiteaskInputError(
                "--backend",
                f"'simulated' built a {type(self.backend).__name__}, not the simulator a "
                "study seeds per run; record it and study the replay (--backend replay:PATH)",
            )
        # The profile is parsed once per worker, not once per seed.
        return SimulatedBackend(
            self.catalog,
            self.backend.profile,
            seed,
            self.spec.sim_difficulty,
            self.spec.sim_temperature,
        )

    def run(self, seed: int) -> SeedMetrics:
        """The protocol for one seed (simulator) or one bootstrap resample (replay)."""
        # Every study holds each rule's frontier (its knob fixed at each value, test dishes).
        config = replace(self.spec.config, seed=seed, frontier=True)
        backend = self.backend_for(seed)
        dishes = self.dishes
        if self.spec.bootstrap:
            rng = np.random.default_rng([seed, RESAMPLE_STREAM])
            dishes, originals = resample_dishes(self.dishes, rng)
            backend = AliasedBackend(backend, originals)
        result = run_protocol(
            backend, dishes, self.catalog, config, self.workload, keep_tables=False
        )
        return SeedMetrics.from_result(seed, result)


def resample_dishes(
    dishes: Sequence[Dish], rng: np.random.Generator
) -> tuple[tuple[Dish, ...], dict[str, str]]:
    """Every dish with its plate images drawn with replacement (same size, eating order).

    The k-th extra copy of an image gets the id ``image~k+1``; returns the
    dishes and the map from those ids to the original ones.
    """
    resampled: list[Dish] = []
    originals: dict[str, str] = {}
    for dish in dishes:
        n = len(dish.images)
        drawn = np.sort(rng.integers(0, n, size=n))
        seen: Counter[int] = Counter()
        images: list[PlateImage] = []
        for index in drawn.tolist():
            image = dish.images[index]
            seen[index] += 1
            if seen[index] > 1:
                alias = f"{image.image_id}~{seen[index]}"
                originals[alias] = image.image_id
                image = replace(image, image_id=alias)
            images.append(image)
        resampled.append(replace(dish, images=tuple(images)))
    return tuple(resampled), originals


class AliasedBackend:
    """A backend that answers a copied image (``image~2``) as its original.

    The recording is keyed by image and target, so a copy is answered with the
    original's recorded answers.
    """

    def __init__(self, inner: Backend, originals: dict[str, str]) -> None:
        self.inner = inner
        self.originals = originals
        self.name = inner.name
        self.model = inner.model
        self.simulated = inner.simulated

    def _original(self, image: PlateImage) -> PlateImage:
        found = self.originals.get(image.image_id)
        return image if found is None else replace(image, image_id=found)

    def ask(self, query: Query) -> list[Answer]:
        """The original image's answers."""
        return self.inner.ask(replace(query, image=self._original(query.image)))


def run_seeds(
    spec: StudySpec, seeds: Iterable[int], context: StudyContext | None = None
) -> list[SeedMetrics]:
    """Run ``seeds`` one after the other in this process."""
    context = context or StudyContext(spec)
    return [context.run(seed) for seed in seeds]
