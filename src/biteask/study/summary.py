"""A study's summaries: every metric over seeds as a mean with intervals, and paired differences.

:func:`aggregate` turns the per-seed :class:`~biteask.study.runs.SeedMetrics`
into the study.json document (schema and interval definitions in
:mod:`biteask.study`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biteask.foods import SPLITS
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.outputs import FloatArray
from biteask.protocol.run import ProtocolConfig, SplitKey
from biteask.rules import describe_rule
from biteask.spec import MODULES, Module
from biteask.study.beyond import beyond_sections
from biteask.study.frontier import frontier_sections
from biteask.study.operating import operating_section
from biteask.study.runs import SeedMetrics, StudySpec, seed_ranges

STUDY_SCHEMA = "biteask.study/1"
#: Per-module metrics, end-to-end metrics and calibration statistics summarised.
MODULE_METRICS: tuple[str, ...] = ("Nq", "questions", "nMCC", "SR")
END_TO_END_METRICS: tuple[str, ...] = ("Nq", "questions", "SR")
CALIBRATION_STATISTICS: tuple[str, ...] = ("top_mean", "top_std", "second_mean", "second_std")
BASELINE = "baseline"
#: Decimals of every float in study.json and the CSV files.
DECIMALS = 6
#: What study.json says each interval is.
INTERVALS = {
    "ci": "ci_low, ci_high: the 2.5th and 97.5th percentiles of the per-seed values "
    "(numpy.percentile, linear); for a bootstrap, the percentile bootstrap 95% CI",
    "mean_ci": "mean_ci_low, mean_ci_high: Student t 95% CI of the mean, "
    "mean ± t(0.975, n-1)·std/√n, std with ddof=1",
    "differences": "rule minus baseline on the same seed, summarised the same way; "
    "frac_positive/frac_negative: share of seeds above/below 0",
}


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
    per_seed: Sequence[SeedMetrics], module: str, rule: str, split: SplitKey, metric: str
) -> list[float]:
    """One per-module metric of every seed, in seed order."""
    return [module_metric(m.confusions[(module, rule, split)], metric) for m in per_seed]


def end_to_end_values(
    per_seed: Sequence[SeedMetrics], rule: str, split: SplitKey, metric: str
) -> list[float]:
    """One end-to-end metric of every seed, in seed order."""
    return [end_to_end_metric(m.end_to_end[(rule, split)], metric) for m in per_seed]


def _module_tree(
    rules: Sequence[str],
    cell: Callable[[str, str, SplitKey, str], dict[str, Any]],
    modules: Sequence[Module],
) -> dict[str, Any]:
    """``{module: {rule: {split: {metric: cell(module, rule, split, metric)}}}}``."""
    return {
        module.name: {
            rule: {
                split: {k: cell(module.name, rule, split, k) for k in MODULE_METRICS}
                for split in SPLITS
            }
            for rule in rules
        }
        for module in modules
    }


def _end_to_end_tree(
    rules: Sequence[str], cell: Callable[[str, SplitKey, str], dict[str, Any]]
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
            # --rule only: a study without it keeps its bytes.
            **(
                {"module_rules": {config.pipeline_names[0]: dict(config.module_rules)}}
                if config.module_rules
                else {}
            ),
        }


def _calibration_summary(per_seed: Sequence[SeedMetrics]) -> dict[str, Any]:
    """μ*, σ*, μ+, σ+ of each module, summarised over seeds."""
    return {
        name: {
            stat: summarize([getattr(m.intervals[name], stat) for m in per_seed])
            for stat in CALIBRATION_STATISTICS
        }
        for name in per_seed[0].intervals  # the pipeline's modules, in order
    }


def _best_epsilon_summary(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics]
) -> dict[str, Any]:
    """How often each ε was chosen, the most chosen, and a summary, per module and swept rule."""
    best: dict[str, Any] = {}
    for module in config.modules:
        best[module.name] = {}
        for rule in config.rules:
            if not describe_rule(rule).swept:
                continue
            values = [m.best_epsilon[(module.name, rule)] for m in per_seed]
            chosen = [float(v) for v in values if v is not None]
            counts = Counter(chosen)
            # Most often chosen; ties go to the smallest ε (as the selection's default).
            mode = min(counts, key=lambda e: (-counts[e], e))
            best[module.name][rule] = {
                "counts": {
                    _eps_key(e): counts.get(float(e), 0) for e in config.grid(rule) if e is not None
                },
                "mode": mode,
                "summary": summarize(chosen),
            }
    return best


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
        rules,
        lambda m, r, sp, k: summarize(module_values(per_seed, m, r, sp, k)),
        config.modules,
    )
    end_to_end: dict[str, Any] = {}
    if config.end_to_end:
        end_to_end = _end_to_end_tree(
            (*rules, *config.pipeline_names),
            lambda r, sp, k: summarize(end_to_end_values(per_seed, r, sp, k)),
        )
    return {
        "schema": STUDY_SCHEMA,
        "simulated": simulated,
        "note": SIMULATOR_BANNER if simulated else "answers from a recorded model",
        "kind": "bootstrap" if info.spec.bootstrap else "seeds",
        "backend": first.backend_name,
        "model": first.backend_model,
        "settings": info.settings(),
        "selection": f"nMCC, then SR, then the {config.tie_break} epsilon",
        "intervals": dict(INTERVALS),
        "seeds": {"count": len(info.seeds), "ranges": seed_ranges(info.seeds)},
        "items": {split: first.n_items.get(split, 0) for split in SPLITS},
        "modules": modules,
        "end_to_end": end_to_end,
        "calibration_intervals": _calibration_summary(per_seed),
        "best_epsilon": _best_epsilon_summary(config, per_seed),
        "differences_vs_baseline": differences(config, per_seed),
        **beyond_sections(config, per_seed, summarize),
        **frontier_sections(config, per_seed, summarize),
        **operating_section(config, per_seed, summarize),
        **pipeline_section(config.modules),
    }


STUDY_TITLES = {"m1": "food item detector m1", "m2": "action selector m2"}


def study_modules(document: dict[str, Any]) -> list[tuple[str, str]]:
    """(name, title) of the study's modules: its ``pipeline``, else the paper's m1, m2."""
    if "pipeline" in document:
        return [(m["name"], m["title"]) for m in document["pipeline"]]
    return [(m.name, STUDY_TITLES.get(m.name, m.title)) for m in MODULES]


def pipeline_section(modules: Sequence[Module]) -> dict[str, Any]:
    """``pipeline`` of study.json, the modules' names and titles: only for another pipeline
    than the paper's m1, m2 (whose study.json keeps its bytes)."""
    if tuple(modules) == MODULES:
        return {}
    return {"pipeline": [{"name": m.name, "title": m.title} for m in modules]}


def differences(config: ProtocolConfig, per_seed: Sequence[SeedMetrics]) -> dict[str, Any]:
    """Each rule minus the baseline, seed by seed (empty without a baseline)."""
    if BASELINE not in config.rules:
        return {"baseline": None, "modules": {}, "end_to_end": {}}
    others = [r for r in config.rules if r != BASELINE]

    def module_gain(module: str, rule: str, split: SplitKey, metric: str) -> dict[str, Any]:
        return summarize_difference(
            _minus(
                module_values(per_seed, module, rule, split, metric),
                module_values(per_seed, module, BASELINE, split, metric),
            )
        )

    def end_to_end_gain(rule: str, split: SplitKey, metric: str) -> dict[str, Any]:
        return summarize_difference(
            _minus(
                end_to_end_values(per_seed, rule, split, metric),
                end_to_end_values(per_seed, BASELINE, split, metric),
            )
        )

    modules = _module_tree(others, module_gain, config.modules)
    rows = (*others, *config.pipeline_names)  # the --rule pipeline's row too
    end_to_end = _end_to_end_tree(rows, end_to_end_gain) if config.end_to_end else {}
    return {"baseline": BASELINE, "modules": modules, "end_to_end": end_to_end}
