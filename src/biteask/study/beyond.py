"""The study's parts beyond the paper (issue 10): guarantee terms, asking quality, calibration.

They appear in ``study.json`` only when the study runs a rule beyond the
paper that reads prediction sets, or the holdout split (so a study of the
paper's rules writes the same bytes as before):

* ``conformal`` — per module, rule with prediction sets and split
  (calibration, test, holdout): ``coverage`` (the share of first decisions
  whose set held the truth), ``autonomous_error`` (acted alone and wrong),
  ``set_size`` and ``help_rate`` (asked), each a summary over seeds; end to
  end the same without ``set_size``. First-timestep decisions only.
* ``asking`` — IntroPlan's overask (asked though right) and overstep (acted
  though wrong) rates over every decision, per module, rule and split.
* ``calibration_error`` — per module, the ECE of the top confidence on the
  calibration set (10 equal-width bins): per seed (summarised) and pooled over
  seeds, with the pooled reliability bins.
* ``repeat_questions`` — per module (and end to end), rule and split: the
  questions about an item the same module had asked about before in the meal
  (``repeats``) and their share of all questions (``rate``, 0 for none), with
  or without ``--memory`` (``memory`` says which).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from biteask.metrics import (
    CALIBRATION_BINS,
    Confusion,
    FirstStep,
    asking_rates,
    expected_calibration_error,
)
from biteask.protocol.holdout import HOLDOUT
from biteask.protocol.run import ProtocolConfig, SplitKey
from biteask.spec import END_TO_END, Scope
from biteask.study.runs import SeedMetrics

#: What ``conformal`` reports per module, and end to end.
SET_METRICS: tuple[str, ...] = ("coverage", "autonomous_error", "set_size", "help_rate")
END_TO_END_SET_METRICS: tuple[str, ...] = ("coverage", "autonomous_error", "help_rate")
BEYOND_SPLITS: tuple[str, ...] = ("calibration", "test", HOLDOUT)
#: What study.json says of the guarantee's terms.
GUARANTEE_NOTE = (
    "first-timestep decisions only (later timesteps follow a failure); on data "
    "exchangeable with the calibration set (split holdout: a fresh draw of the calibration "
    "dishes) coverage >= 1 - alpha and autonomous_error <= alpha hold in expectation over "
    "seeds, at the schedule's largest alpha; the calibration split reuses the calibration "
    "images and the test dishes are a shift in distribution: both reported, not guaranteed"
)


def reports_beyond(config: ProtocolConfig) -> bool:
    """Whether study.json carries the sections of this module."""
    return config.needs_candidates or config.holdout or config.memory


def first_step_value(first: FirstStep, metric: str) -> float | None:
    """One guarantee term of a run's first decisions (None: the rule has no sets)."""
    if metric == "coverage":
        return first.coverage
    if metric == "autonomous_error":
        return first.autonomous_error
    if metric == "set_size":
        return first.mean_set_size
    if metric == "help_rate":
        return first.help_rate
    raise ValueError(f"unknown first-step metric {metric!r}")


def _splits(per_seed: Sequence[SeedMetrics]) -> list[str]:
    held = {key[2] for key in per_seed[0].first_step}
    return [s for s in BEYOND_SPLITS if s in held]


def _set_rules(config: ProtocolConfig, per_seed: Sequence[SeedMetrics]) -> list[str]:
    """The rules whose first decisions report prediction sets."""
    first = per_seed[0].first_step
    return [
        r
        for r in config.rules
        if any(
            first.get((Scope.of(m), r, "test"), FirstStep(Confusion(0, 0, 0, 0))).covered
            is not None
            for m in config.modules
        )
    ]


def conformal_section(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Any
) -> dict[str, Any]:
    """``conformal`` of study.json (``summarize``: the study's summary of per-seed values)."""
    splits, rules = _splits(per_seed), _set_rules(config, per_seed)

    def cell(scope: Scope, rule: str, split: str, metrics: Sequence[str]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for metric in metrics:
            values = [
                first_step_value(m.first_step[(scope, rule, split)], metric) for m in per_seed
            ]
            present = [v for v in values if v is not None]
            out[metric] = summarize(present) if present else None
        return out

    modules = {
        m.name: {r: {s: cell(Scope.of(m), r, s, SET_METRICS) for s in splits} for r in rules}
        for m in config.modules
    }
    _all_attempts(modules, per_seed, summarize)
    together: dict[str, Any] = {}
    if config.end_to_end:
        together = {
            r: {s: cell(END_TO_END, r, s, END_TO_END_SET_METRICS) for s in splits} for r in rules
        }
    return {
        "alpha": config.alpha.describe(),
        "guarantee_alpha": config.alpha.max_alpha,
        "note": GUARANTEE_NOTE,
        "rules": rules,
        "splits": splits,
        "modules": modules,
        "end_to_end": together,
    }


def _all_attempts(modules: dict[str, Any], per_seed: Sequence[SeedMetrics], summarize: Any) -> None:
    """A ``RULE+retry`` conformal rule's autonomous-error rate over every attempt, added.

    Its guarantee is about first attempts (which are the rule's own); this is
    the share of all its decisions that acted alone and wrong, on the splits
    simulated beyond the first timestep (calibration, test; not holdout).
    """
    for module, by_rule in modules.items():
        for rule, by_split in by_rule.items():
            if not rule.endswith("+retry"):
                continue
            for split in ("calibration", "test"):
                if split in by_split:
                    rates = [
                        asking_rates(m.confusions[(module, rule, split)])["overstep"]
                        for m in per_seed
                    ]
                    by_split[split]["autonomous_error_all_attempts"] = summarize(rates)


def asking_section(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Any
) -> dict[str, Any]:
    """``asking`` of study.json: overask and overstep rates over every decision."""

    def rates(confusions: Sequence[Confusion]) -> dict[str, Any]:
        per = [asking_rates(c) for c in confusions]
        return {k: summarize([p[k] for p in per]) for k in ("overask", "overstep")}

    splits: tuple[SplitKey, ...] = ("calibration", "test")
    modules = {
        m.name: {
            r: {s: rates([x.confusions[(m.name, r, s)] for x in per_seed]) for s in splits}
            for r in config.rules
        }
        for m in config.modules
    }
    together: dict[str, Any] = {}
    if config.end_to_end:
        together = {
            r: {s: rates([x.end_to_end[(r, s)].confusion for x in per_seed]) for s in splits}
            for r in config.rules
        }
    return {
        "definition": "overask = asked though right / decisions; "
        "overstep = acted though wrong / decisions (every timestep)",
        "modules": modules,
        "end_to_end": together,
    }


def calibration_error_section(per_seed: Sequence[SeedMetrics], summarize: Any) -> dict[str, Any]:
    """``calibration_error`` of study.json: ECE per seed and pooled, and the pooled bins."""
    out: dict[str, Any] = {"bins": CALIBRATION_BINS}
    for name in per_seed[0].reliability:  # the pipeline's modules, in order
        bins = [m.reliability[name] for m in per_seed]
        pooled = [
            (sum(b[k][0] for b in bins), sum(b[k][1] for b in bins), sum(b[k][2] for b in bins))
            for k in range(CALIBRATION_BINS)
        ]
        out[name] = {
            "ece": summarize([expected_calibration_error(b) for b in bins]),
            "ece_pooled": round(expected_calibration_error(pooled), 6),
            "reliability": [
                {
                    "low": k / CALIBRATION_BINS,
                    "high": (k + 1) / CALIBRATION_BINS,
                    "count": count,
                    "confidence": round(total / count, 6) if count else None,
                    "accuracy": round(right / count, 6) if count else None,
                }
                for k, (count, total, right) in enumerate(pooled)
            ],
        }
    return out


def beyond_sections(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Any
) -> dict[str, Any]:
    """Every section of this module, as study.json keys (empty for a paper-only study)."""
    if not reports_beyond(config):
        return {}
    return {
        "conformal": conformal_section(config, per_seed, summarize),
        "asking": asking_section(config, per_seed, summarize),
        "calibration_error": calibration_error_section(per_seed, summarize),
        "repeat_questions": repeat_section(config, per_seed, summarize),
    }


def _questions(m: SeedMetrics, scope: Scope, rule: str, split: SplitKey) -> int:
    if scope.end_to_end:
        return m.end_to_end[(rule, split)].questions
    return m.confusions[(scope.name, rule, split)].n_queries


def repeat_section(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Any
) -> dict[str, Any]:
    """``repeat_questions`` of study.json: repeat questions and their share, per seed."""
    splits: tuple[SplitKey, ...] = ("calibration", "test")
    scopes = [Scope.of(m) for m in config.modules] + ([END_TO_END] if config.end_to_end else [])

    def cell(scope: Scope, rule: str, split: SplitKey) -> dict[str, Any]:
        repeats = [m.first_step[(scope, rule, split)].repeats for m in per_seed]
        asked = [_questions(m, scope, rule, split) for m in per_seed]
        rates = [r / q if q else 0.0 for r, q in zip(repeats, asked, strict=True)]
        return {"repeats": summarize(repeats), "rate": summarize(rates)}

    return {
        "memory": config.memory,
        "definition": "a question about an item the same module asked about before in the "
        "meal (dish); rate = repeats / questions",
        **{
            scope.name: {r: {s: cell(scope, r, s) for s in splits} for r in config.rules}
            for scope in scopes
        },
    }


def _mean_ci(summary: dict[str, Any] | None, digits: int = 3) -> str:
    if summary is None:
        return "-"
    low, high = summary.get("mean_ci_low"), summary.get("mean_ci_high")
    if low is None or high is None:
        return f"{summary['mean']:.{digits}f}"
    return f"{summary['mean']:.{digits}f} ({low:.{digits}f} to {high:.{digits}f})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    return [*lines, *("| " + " | ".join(row) + " |" for row in rows), ""]


def beyond_markdown(document: dict[str, Any], title: Any) -> list[str]:
    """study.md's sections of this module (``title``: a rule's name → its title)."""
    if "conformal" not in document:
        return []
    conformal = document["conformal"]
    parts = [
        "## Rules beyond the paper: the conformal guarantee's terms",
        "",
        f"α = {conformal['alpha']} (the guarantee at α = {conformal['guarantee_alpha']:g}). "
        "First-timestep decisions; each cell: mean over seeds (95% CI of the mean). "
        "Guaranteed in expectation on `holdout` only: coverage ≥ 1 − α, autonomous error ≤ α.",
        "",
    ]
    header = ["Rule", "Module", "Split", "coverage", "autonomous error", "set size", "help rate"]
    rows = []
    for rule in conformal["rules"]:
        for module in [*document["modules"], "end to end"]:
            tree = (
                conformal["end_to_end"].get(rule, {})
                if module == "end to end"
                else conformal["modules"][module][rule]
            )
            for split, cell in tree.items():
                rows.append(
                    [title(rule), module, split]
                    + [_mean_ci(cell.get(k), 2 if k == "set_size" else 3) for k in SET_METRICS]
                )
    parts += _table(header, rows)
    asking = document["asking"]["modules"]
    header = ["Rule", *(f"{m} {k}" for m in asking for k in ("overask", "overstep"))]
    rows = [
        [title(rule)]
        + [_mean_ci(asking[m][rule]["test"][k]) for m in asking for k in ("overask", "overstep")]
        for rule in document["settings"]["rules"]
    ]
    parts += ["## Asking quality on the test dishes (every timestep)", "", *_table(header, rows)]
    error = document["calibration_error"]
    rows = [
        [m, _mean_ci(error[m]["ece"]), f"{error[m]['ece_pooled']:.3f}"] for m in document["modules"]
    ]
    parts += [
        "## Calibration error of the top confidence (calibration set, 10 bins)",
        "",
        *_table(["Module", "ECE per seed", "ECE pooled over seeds"], rows),
    ]
    return parts
