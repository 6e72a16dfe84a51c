"""A study with spread: the protocol over many seeds or bootstrap resamples.

Table II is one seed on 16 test items; over seeds, m1's Rule 1a test SR moves
by about ±0.13, so one run says little. A study runs the whole protocol
(calibration → ε sweep → best ε → test, end to end) once per *seed* and
reports every metric as a mean with intervals:

* **simulator** (``--backend simulated``, the default): seed s is the
  protocol run with ``ProtocolConfig(seed=s)`` and a simulator seeded with
  s — exactly ``biteask reproduce --seed s``. The spread is how much a single
  run moves from seed to seed;
* **replay** (``--backend replay:PATH``): the answers are fixed, so the items
  are resampled instead (a bootstrap). Resample b draws, for every dish of the
  recording (calibration and test), as many plate images as the dish has,
  uniformly with replacement, with ``numpy.random.default_rng([b, 1])``;
  they stay in eating order, and a repeated image is a copy under a new id
  (``image~2``) that the recording answers as the original, so it counts
  twice in the calibration set as in the simulation. The protocol then runs
  with seed b (its substitute draws).

Intervals (every summary in ``study.json``), over the N per-seed values
x_1 … x_N, in seed order:

* ``mean`` — the arithmetic mean; ``std`` — the sample standard deviation
  (ddof = 1; null for N = 1); ``min``, ``max``, ``n``;
* ``ci_low``, ``ci_high`` — the 2.5th and 97.5th percentiles of the x_i
  (``numpy.percentile``, linear interpolation between order statistics).
  With the simulator this is where one run lands 95% of the time; with replay
  it is the percentile bootstrap 95% confidence interval;
* ``mean_ci_low``, ``mean_ci_high`` — a 95% confidence interval of the mean:
  the Student t interval mean ± t_{0.975, N−1} · std / √N (null for N = 1).
  It shrinks as 1/√N; the percentile interval does not.

Paired differences: for every rule, metric, module and split, d_i = x_i(rule)
− x_i(baseline) on the same seed (the same samples with the default shared
sampling), summarised the same way, with ``frac_positive`` /
``frac_negative`` the share of seeds where the rule is above / below.

``study.json`` (schema ``biteask.study/1``)::

    schema, simulated, note, kind ("seeds" | "bootstrap"), backend, model,
    settings {rules, epsilons, max_timesteps, n_batch, workload_profile,
              tie_break, samples, end_to_end, chunk_items, foods, dishes,
              recording, sim_difficulty, sim_temperature, sim_profile},
    selection, intervals {ci, mean_ci, differences},
    seeds {count, ranges: [[first, last], …]}, items {calibration, test},
    modules.<m1|m2>.<rule>.<calibration|test>.<Nq|questions|nMCC|SR> = summary,
    end_to_end.<rule>.<calibration|test>.<Nq|questions|SR> = summary,
    calibration_intervals.<m1|m2>.<top_mean|top_std|second_mean|second_std> = summary,
    best_epsilon.<m>.<rule> = {counts: {"0.05": k, …}, mode, summary},
    differences_vs_baseline = {baseline, modules.<m>.<rule>.<split>.<metric>,
                               end_to_end.<rule>.<split>.<metric>}  (summaries + frac_*)

where a summary is ``{mean, std, ci_low, ci_high, mean_ci_low, mean_ci_high,
min, max, n}`` (floats rounded to 6 decimals). Per module, ``questions`` equals
N_q (one module asks at most once per timestep); end to end, N_q counts
timesteps with a question and ``questions`` every question.

Results do not depend on how the seeds are executed: each seed is computed
on its own and the aggregation runs in seed order, so any executor and any
number of workers write the same bytes.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from biteask.backends.base import Answer, Backend, Query
from biteask.calibration import ConfidenceIntervals
from biteask.errors import BiteaskInputError
from biteask.experiment import ProtocolConfig, ProtocolResult, run_protocol
from biteask.foods import SPLITS, Dish, FoodCatalog, PlateImage, Split, load_catalog, load_dishes
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.outputs import FloatArray
from biteask.rules import RULE_TITLES, rule_takes_epsilon
from biteask.simulation import MODULES
from biteask.workload import DecayingWorkload

STUDY_SCHEMA = "biteask.study/1"
#: Per-module metrics, end-to-end metrics and calibration statistics summarised.
MODULE_METRICS: tuple[str, ...] = ("Nq", "questions", "nMCC", "SR")
END_TO_END_METRICS: tuple[str, ...] = ("Nq", "questions", "SR")
CALIBRATION_STATISTICS: tuple[str, ...] = ("top_mean", "top_std", "second_mean", "second_std")
BASELINE = "baseline"
#: The second word of every bootstrap resample's seed sequence ([b, 1]), so
#: that the resampling stream differs from the protocol's own (seed b).
RESAMPLE_STREAM = 1
#: Decimals of every float in study.json and the CSV files.
DECIMALS = 6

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


# --------------------------------------------------------------- the runs ---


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
    confusions: dict[tuple[str, str, Split], Confusion]
    best_epsilon: dict[tuple[str, str], float | None]
    #: (rule, split) → both modules together.
    end_to_end: dict[tuple[str, Split], EndToEndOutcome]
    intervals: dict[str, ConfidenceIntervals]
    n_items: dict[Split, int]
    backend_name: str
    backend_model: str
    simulated: bool

    @classmethod
    def from_result(cls, seed: int, result: ProtocolResult) -> SeedMetrics:
        """Keep what a study reports of one protocol run."""
        return cls(
            seed=seed,
            confusions=dict(result.results),
            best_epsilon=dict(result.best_epsilon),
            end_to_end=dict(result.end_to_end),
            intervals={m: result.calibration.intervals(m) for m in MODULES},
            n_items=dict(result.n_items),
            backend_name=result.backend_name,
            backend_model=result.backend_model,
            simulated=result.simulated,
        )


class StudyContext:
    """What a worker builds once per study: catalog, dishes, backend, workload model.

    Building it reads the TOML files and the recording; running a seed then
    costs only the protocol itself (no files are read again).
    """

    def __init__(self, spec: StudySpec) -> None:
        # The CLI's own backend factory, so that --backend means the same in
        # `biteask study` as in `biteask reproduce` (imported here: the CLI
        # pulls in typer and rich, which a library user need not pay for).
        from biteask.cli_common import make_backend

        self.spec = spec
        self.catalog: FoodCatalog = load_catalog(spec.foods)
        backend, brought = make_backend(
            spec.backend,
            self.catalog,
            0,
            spec.sim_difficulty,
            spec.sim_temperature,
            spec.sim_profile,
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
        from biteask.backends.simulated import SimulatedBackend

        assert isinstance(self.backend, SimulatedBackend)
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
        config = replace(self.spec.config, seed=seed)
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


# ------------------------------------------------------------ aggregation ---


def _number(value: float) -> float:
    # + 0.0 turns a rounded -0.0 into 0.0, so the JSON never reads "-0.0".
    return round(float(value), DECIMALS) + 0.0


def summarize(values: Sequence[float] | FloatArray) -> dict[str, float | int | None]:
    """Mean and intervals of per-seed values (definitions in the module docstring).

    >>> s = summarize([1.0, 2.0, 3.0, 4.0])
    >>> s["mean"], s["ci_low"], s["ci_high"]
    (2.5, 1.075, 3.925)
    """
    from scipy.stats import t as student_t

    v = np.asarray(values, dtype=np.float64)
    n = int(v.size)
    if n == 0:
        raise ValueError("cannot summarise no values")
    mean = float(np.mean(v))
    low, high = np.percentile(v, [2.5, 97.5])
    std: float | None = None
    mean_low: float | None = None
    mean_high: float | None = None
    if n > 1:
        std = float(np.std(v, ddof=1))
        half = float(student_t.ppf(0.975, n - 1)) * std / math.sqrt(n)
        mean_low, mean_high = mean - half, mean + half
    return {
        "mean": _number(mean),
        "std": None if std is None else _number(std),
        "ci_low": _number(low),
        "ci_high": _number(high),
        "mean_ci_low": None if mean_low is None else _number(mean_low),
        "mean_ci_high": None if mean_high is None else _number(mean_high),
        "min": _number(float(np.min(v))),
        "max": _number(float(np.max(v))),
        "n": n,
    }


def summarize_difference(values: Sequence[float]) -> dict[str, float | int | None]:
    """:func:`summarize` of paired differences, with the share of seeds above and below 0."""
    v = np.asarray(values, dtype=np.float64)
    out = summarize(v)
    # A tolerance: SR differences are differences of ratios, 1e-12 off zero at worst.
    out["frac_positive"] = _number(float(np.mean(v > 1e-12)))
    out["frac_negative"] = _number(float(np.mean(v < -1e-12)))
    return out


def module_metric(confusion: Confusion, metric: str) -> float:
    """One per-module metric of a confusion (``Nq``, ``questions``, ``nMCC``, ``SR``)."""
    if metric in ("Nq", "questions"):
        return float(confusion.n_queries)
    if metric == "nMCC":
        return confusion.nmcc
    if metric == "SR":
        return confusion.success_rate
    raise ValueError(f"unknown module metric {metric!r}")


def end_to_end_metric(outcome: EndToEndOutcome, metric: str) -> float:
    """One end-to-end metric (``Nq``, ``questions``, ``SR``)."""
    if metric == "Nq":
        return float(outcome.n_queries)
    if metric == "questions":
        return float(outcome.questions)
    if metric == "SR":
        return outcome.success_rate
    raise ValueError(f"unknown end-to-end metric {metric!r}")


def module_values(
    per_seed: Sequence[SeedMetrics], module: str, rule: str, split: Split, metric: str
) -> list[float]:
    """One per-module metric of every seed, in seed order."""
    return [module_metric(m.confusions[(module, rule, split)], metric) for m in per_seed]


def end_to_end_values(
    per_seed: Sequence[SeedMetrics], rule: str, split: Split, metric: str
) -> list[float]:
    """One end-to-end metric of every seed, in seed order."""
    return [end_to_end_metric(m.end_to_end[(rule, split)], metric) for m in per_seed]


def _module_tree(
    rules: Sequence[str], cell: Callable[[str, str, Split, str], dict[str, Any]]
) -> dict[str, Any]:
    """``{module: {rule: {split: {metric: cell(module, rule, split, metric)}}}}``."""
    return {
        module: {
            rule: {
                split: {k: cell(module, rule, split, k) for k in MODULE_METRICS} for split in SPLITS
            }
            for rule in rules
        }
        for module in MODULES
    }


def _end_to_end_tree(
    rules: Sequence[str], cell: Callable[[str, Split, str], dict[str, Any]]
) -> dict[str, Any]:
    """``{rule: {split: {metric: cell(rule, split, metric)}}}``."""
    return {
        rule: {split: {k: cell(rule, split, k) for k in END_TO_END_METRICS} for split in SPLITS}
        for rule in rules
    }


def _minus(a: Sequence[float], b: Sequence[float]) -> list[float]:
    return [x - y for x, y in zip(a, b, strict=True)]


def _eps_key(value: float) -> str:
    return repr(float(value))


@dataclass(frozen=True)
class StudyInfo:
    """What study.json says about how the study was made (no executor details)."""

    spec: StudySpec
    seeds: tuple[int, ...]

    def settings(self) -> dict[str, Any]:
        """The protocol settings, with file names (not paths) of the inputs."""
        spec, config = self.spec, self.spec.config

        def name(path: Path | None) -> str | None:
            return None if path is None else path.name

        recording = spec.backend.removeprefix("replay:") if spec.bootstrap else None
        return {
            "rules": list(config.rules),
            "epsilons": list(config.epsilons),
            "max_timesteps": config.settings.max_timesteps,
            "n_batch": config.settings.n_batch,
            "workload_profile": spec.workload_profile,
            "tie_break": config.tie_break,
            "samples": config.samples,
            "end_to_end": config.end_to_end,
            "chunk_items": config.chunk_items,
            "foods": name(spec.foods),
            "dishes": None if spec.bootstrap else name(spec.dishes),
            "recording": None if recording is None else Path(recording).name,
            "sim_difficulty": None if spec.bootstrap else spec.sim_difficulty,
            "sim_temperature": None if spec.bootstrap else spec.sim_temperature,
            "sim_profile": None if spec.bootstrap else name(spec.sim_profile),
        }


def aggregate(info: StudyInfo, per_seed: Sequence[SeedMetrics]) -> dict[str, Any]:
    """The study.json document: every metric summarised over seeds, in seed order."""
    from biteask.report import SIMULATOR_BANNER

    if not per_seed:
        raise ValueError("a study needs at least one seed")
    if [m.seed for m in per_seed] != list(info.seeds):
        raise ValueError("per-seed metrics must come in the study's seed order")
    config = info.spec.config
    rules = config.rules
    first = per_seed[0]
    simulated = first.simulated

    modules = _module_tree(
        rules, lambda m, r, sp, k: summarize(module_values(per_seed, m, r, sp, k))
    )
    end_to_end: dict[str, Any] = {}
    if config.end_to_end:
        end_to_end = _end_to_end_tree(
            rules, lambda r, sp, k: summarize(end_to_end_values(per_seed, r, sp, k))
        )
    calibration = {
        module: {
            stat: summarize([getattr(m.intervals[module], stat) for m in per_seed])
            for stat in CALIBRATION_STATISTICS
        }
        for module in MODULES
    }
    best: dict[str, Any] = {}
    for module in MODULES:
        best[module] = {}
        for rule in rules:
            if not rule_takes_epsilon(rule):
                continue
            values = [m.best_epsilon[(module, rule)] for m in per_seed]
            chosen = [float(v) for v in values if v is not None]
            counts = Counter(chosen)
            # Most often chosen; ties go to the smallest ε (as the selection's default).
            mode = min(counts, key=lambda e: (-counts[e], e))
            best[module][rule] = {
                "counts": {_eps_key(e): counts.get(float(e), 0) for e in config.epsilons},
                "mode": mode,
                "summary": summarize(chosen),
            }
    return {
        "schema": STUDY_SCHEMA,
        "simulated": simulated,
        "note": SIMULATOR_BANNER if simulated else "answers from a recorded model",
        "kind": "bootstrap" if info.spec.bootstrap else "seeds",
        "backend": first.backend_name,
        "model": first.backend_model,
        "settings": info.settings(),
        "selection": f"nMCC, then SR, then the {config.tie_break} epsilon",
        "intervals": {
            "ci": "ci_low, ci_high: the 2.5th and 97.5th percentiles of the per-seed values "
            "(numpy.percentile, linear); for a bootstrap, the percentile bootstrap 95% CI",
            "mean_ci": "mean_ci_low, mean_ci_high: Student t 95% CI of the mean, "
            "mean ± t(0.975, n-1)·std/√n, std with ddof=1",
            "differences": "rule minus baseline on the same seed, summarised the same way; "
            "frac_positive/frac_negative: share of seeds above/below 0",
        },
        "seeds": {"count": len(info.seeds), "ranges": seed_ranges(info.seeds)},
        "items": {split: first.n_items.get(split, 0) for split in SPLITS},
        "modules": modules,
        "end_to_end": end_to_end,
        "calibration_intervals": calibration,
        "best_epsilon": best,
        "differences_vs_baseline": differences(config, per_seed),
    }


def differences(config: ProtocolConfig, per_seed: Sequence[SeedMetrics]) -> dict[str, Any]:
    """Each rule minus the baseline, seed by seed (empty without a baseline)."""
    if BASELINE not in config.rules:
        return {"baseline": None, "modules": {}, "end_to_end": {}}
    others = [r for r in config.rules if r != BASELINE]

    def module_gain(module: str, rule: str, split: Split, metric: str) -> dict[str, Any]:
        return summarize_difference(
            _minus(
                module_values(per_seed, module, rule, split, metric),
                module_values(per_seed, module, BASELINE, split, metric),
            )
        )

    def end_to_end_gain(rule: str, split: Split, metric: str) -> dict[str, Any]:
        return summarize_difference(
            _minus(
                end_to_end_values(per_seed, rule, split, metric),
                end_to_end_values(per_seed, BASELINE, split, metric),
            )
        )

    modules = _module_tree(others, module_gain)
    end_to_end = _end_to_end_tree(others, end_to_end_gain) if config.end_to_end else {}
    return {"baseline": BASELINE, "modules": modules, "end_to_end": end_to_end}


# ---------------------------------------------------------------- writers ---


def study_json(document: dict[str, Any]) -> str:
    """study.json's text (stable key order, UTF-8, newline at the end)."""
    return json.dumps(document, indent=2, ensure_ascii=False) + "\n"


def _fmt(summary: dict[str, Any], digits: int) -> str:
    return (
        f"{summary['mean']:.{digits}f} [{summary['ci_low']:.{digits}f}, "
        f"{summary['ci_high']:.{digits}f}]"
    )


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def study_markdown(document: dict[str, Any]) -> str:
    """study.md: the study's tables (mean [2.5%, 97.5%] over seeds) in Markdown."""
    from biteask.report import SIMULATOR_BANNER

    settings = document["settings"]
    rules = settings["rules"]
    kind = document["kind"]
    over = "bootstrap resamples" if kind == "bootstrap" else "seeds"
    parts = ["# biteask study: the protocol over many " + over, ""]
    if document["simulated"]:
        parts += [f"**{SIMULATOR_BANNER}**", ""]
    parts += [
        f"Backend: {document['backend']} — {document['model']}",
        f"{document['seeds']['count']} {over}; T = {settings['max_timesteps']}, "
        f"N_batch = {settings['n_batch']}; best ε by {document['selection']}; "
        f"items: {document['items']['calibration']} calibration, "
        f"{document['items']['test']} test.",
        "",
        "Every cell: mean [2.5th, 97.5th percentile] over "
        + over
        + (
            " (the percentile bootstrap 95% CI)."
            if kind == "bootstrap"
            else " (where one run lands 95% of the time)."
        )
        + " The 95% CI of the mean (Student t) is in study.json (mean_ci_low, mean_ci_high).",
        "",
    ]
    for module, name in (("m1", "food item detector m1"), ("m2", "action selector m2")):
        header = ["Rule", "Split", "N_q", "nMCC", "SR", "ΔSR vs baseline", "Best ε (mode)"]
        rows = []
        for rule in rules:
            for split in SPLITS:
                cell = document["modules"][module][rule][split]
                diff = (
                    document["differences_vs_baseline"]["modules"]
                    .get(module, {})
                    .get(rule, {})
                    .get(split)
                )
                best = document["best_epsilon"][module].get(rule)
                rows.append(
                    [
                        RULE_TITLES[rule],
                        split,
                        _fmt(cell["Nq"], 1),
                        _fmt(cell["nMCC"], 2),
                        _fmt(cell["SR"], 2),
                        "-" if diff is None else _fmt(diff["SR"], 2),
                        "-" if best is None else f"{best['mode']:.2f}",
                    ]
                )
        parts += [f"## {name}", "", _markdown_table(header, rows), ""]
    if document["end_to_end"]:
        header = ["Rule", "Split", "N_q", "questions", "SR", "ΔSR vs baseline"]
        rows = []
        for rule in rules:
            for split in SPLITS:
                cell = document["end_to_end"][rule][split]
                diff = document["differences_vs_baseline"]["end_to_end"].get(rule, {}).get(split)
                rows.append(
                    [
                        RULE_TITLES[rule],
                        split,
                        _fmt(cell["Nq"], 1),
                        _fmt(cell["questions"], 1),
                        _fmt(cell["SR"], 2),
                        "-" if diff is None else _fmt(diff["SR"], 2),
                    ]
                )
        parts += [
            "## End to end (both modules at their best ε)",
            "",
            _markdown_table(header, rows),
            "",
        ]
    header = ["Module", "μ*", "σ*", "μ+", "σ+"]
    rows = [
        [module]
        + [_fmt(document["calibration_intervals"][module][s], 2) for s in CALIBRATION_STATISTICS]
        for module in MODULES
    ]
    parts += ["## Calibration intervals (Section II-A)", "", _markdown_table(header, rows), ""]
    eps_rules = [r for r in rules if rule_takes_epsilon(r)]
    if eps_rules:
        epsilons = settings["epsilons"]
        header = ["Module", "Rule", *(f"{e:.2f}" for e in epsilons)]
        rows = [
            [module, RULE_TITLES[rule]]
            + [str(document["best_epsilon"][module][rule]["counts"][_eps_key(e)]) for e in epsilons]
            for module in MODULES
            for rule in eps_rules
        ]
        parts += [f"## Best ε: how many {over} chose each", "", _markdown_table(header, rows), ""]
    return "\n".join(parts)


def seeds_csv(per_seed: Sequence[SeedMetrics]) -> str:
    """One row per seed, mode, module, rule and split (end to end: module ``m1+m2``)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(
        [
            "seed",
            "mode",
            "module",
            "rule",
            "split",
            "best_epsilon",
            "TP",
            "FP",
            "TN",
            "FN",
            "Nq",
            "questions",
            "nMCC",
            "SR",
            "simulated",
        ]
    )
    for m in per_seed:
        for (module, rule, split), c in m.confusions.items():
            best = m.best_epsilon[(module, rule)]
            writer.writerow(
                [
                    m.seed,
                    "module",
                    module,
                    rule,
                    split,
                    "" if best is None else best,
                    c.tp,
                    c.fp,
                    c.tn,
                    c.fn,
                    c.n_queries,
                    c.n_queries,
                    f"{_number(c.nmcc):.{DECIMALS}f}",
                    f"{_number(c.success_rate):.{DECIMALS}f}",
                    m.simulated,
                ]
            )
        for (rule, split), e in m.end_to_end.items():
            c = e.confusion
            writer.writerow(
                [
                    m.seed,
                    "end_to_end",
                    "m1+m2",
                    rule,
                    split,
                    "",
                    c.tp,
                    c.fp,
                    c.tn,
                    c.fn,
                    e.n_queries,
                    e.questions,
                    "",
                    f"{_number(e.success_rate):.{DECIMALS}f}",
                    m.simulated,
                ]
            )
    return out.getvalue()


def calibration_csv(per_seed: Sequence[SeedMetrics]) -> str:
    """One row per seed and module: μ*, σ*, μ+, σ+ and the number of entries."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["seed", "module", *CALIBRATION_STATISTICS, "n_entries", "simulated"])
    for m in per_seed:
        for module in MODULES:
            ci = m.intervals[module]
            writer.writerow(
                [m.seed, module]
                + [f"{_number(getattr(ci, s)):.{DECIMALS}f}" for s in CALIBRATION_STATISTICS]
                + [ci.n_entries, m.simulated]
            )
    return out.getvalue()


def write_study(
    info: StudyInfo, per_seed: Sequence[SeedMetrics], folder: Path, plots: bool = True
) -> tuple[dict[str, Any], list[Path]]:
    """Write study.json, study.md, seeds.csv, calibration.csv (and plots) into ``folder``."""
    document = aggregate(info, per_seed)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in (
        ("study.json", study_json(document)),
        ("study.md", study_markdown(document)),
        ("seeds.csv", seeds_csv(per_seed)),
        ("calibration.csv", calibration_csv(per_seed)),
    ):
        path = folder / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    if plots:
        from biteask.study_plots import plot_distributions, plot_tradeoff

        written.append(plot_distributions(document, per_seed, folder / "distributions.png"))
        written.append(plot_tradeoff(document, folder / "tradeoff.png"))
    return document, written
