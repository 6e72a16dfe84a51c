"""A study's files: study.json, study.md, seeds.csv, calibration.csv and the plots.

study.md and the plots draw from the study.json document
(:func:`biteask.study.summary.aggregate`); the CSV files from the per-seed
metrics. Rules are shown by :func:`biteask.rules.describe_rule`.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from biteask.report.results import end_to_end_module
from biteask.rules import describe_rule
from biteask.spec import Mode, Split
from biteask.study.beyond import beyond_markdown
from biteask.study.operating_report import operating_markdown
from biteask.study.runs import SeedMetrics
from biteask.study.summary import (
    CALIBRATION_STATISTICS,
    DECIMALS,
    StudyInfo,
    _eps_key,
    _number,
    aggregate,
    study_modules,
)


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


def _over(document: dict[str, Any]) -> str:
    return "bootstrap resamples" if document["kind"] == "bootstrap" else "seeds"


def _markdown_head(document: dict[str, Any]) -> list[str]:
    """Title, banner, backend, settings and what a cell holds."""
    from biteask.report import SIMULATOR_BANNER

    settings = document["settings"]
    over = _over(document)
    parts = ["# biteask study: the protocol over many " + over, ""]
    if document["simulated"]:
        parts += [f"**{SIMULATOR_BANNER}**", ""]
    said = [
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
            if document["kind"] == "bootstrap"
            else " (where one run lands 95% of the time)."
        )
        + " The 95% CI of the mean (Student t) is in study.json (mean_ci_low, mean_ci_high).",
        "",
    ]
    return [*parts, *said]


def _module_section(document: dict[str, Any], module: str, title: str) -> list[str]:
    """N_q, nMCC, SR, ΔSR and the most chosen ε of every rule and split of one module."""
    header = ["Rule", "Split", "N_q", "nMCC", "SR", "ΔSR vs baseline", "Best ε (mode)"]
    gains = document["differences_vs_baseline"]["modules"].get(module, {})
    rows = []
    for rule in document["settings"]["rules"]:
        for split in Split:
            cell = document["modules"][module][rule][split]
            diff = gains.get(rule, {}).get(split)
            best = document["best_epsilon"][module].get(rule)
            rows.append(
                [
                    describe_rule(rule).title,
                    split.value,
                    _fmt(cell["Nq"], 1),
                    _fmt(cell["nMCC"], 2),
                    _fmt(cell["SR"], 2),
                    "-" if diff is None else _fmt(diff["SR"], 2),
                    "-" if best is None else describe_rule(rule).format_knob(best["mode"]),
                ]
            )
    return [f"## {title}", "", _markdown_table(header, rows), ""]


def _end_to_end_section(document: dict[str, Any]) -> list[str]:
    header = ["Rule", "Split", "N_q", "questions", "SR", "ΔSR vs baseline"]
    gains = document["differences_vs_baseline"]["end_to_end"]
    rows = []
    pipelines = list(document["settings"].get("module_rules", {}))
    for rule in [*document["settings"]["rules"], *pipelines]:
        for split in Split:
            cell = document["end_to_end"][rule][split]
            diff = gains.get(rule, {}).get(split)
            rows.append(
                [
                    rule if rule in pipelines else describe_rule(rule).title,
                    split.value,
                    _fmt(cell["Nq"], 1),
                    _fmt(cell["questions"], 1),
                    _fmt(cell["SR"], 2),
                    "-" if diff is None else _fmt(diff["SR"], 2),
                ]
            )
    title = (
        "## End to end (both modules at their best ε)"
        if len(document["modules"]) == 2
        else f"## End to end (all {len(document['modules'])} modules, each at its best ε)"
    )
    return [title, "", _markdown_table(header, rows), ""]


def _calibration_and_best_sections(document: dict[str, Any]) -> list[str]:
    header = ["Module", "μ*", "σ*", "μ+", "σ+"]
    intervals = document["calibration_intervals"]
    rows = [
        [name] + [_fmt(intervals[name][s], 2) for s in CALIBRATION_STATISTICS]
        for name, _ in study_modules(document)
    ]
    parts = ["## Calibration intervals (Section II-A)", "", _markdown_table(header, rows), ""]
    settings = document["settings"]
    # Rules with their own knob (k, p, …) show it in the module tables, not in this ε table.
    swept = [r for r in settings["rules"] if describe_rule(r).takes_epsilon]
    if swept:
        epsilons = settings["epsilons"]
        header = ["Module", "Rule", *(f"{e:.2f}" for e in epsilons)]
        best = document["best_epsilon"]
        rows = [
            [name, describe_rule(rule).title]
            + [str(best[name][rule]["counts"][_eps_key(e)]) for e in epsilons]
            for name, _ in study_modules(document)
            for rule in swept
        ]
        title = f"## Best ε: how many {_over(document)} chose each"
        parts += [title, "", _markdown_table(header, rows), ""]
    return parts


def _versus_random_section(document: dict[str, Any]) -> list[str]:
    """Every rule against random asking at the rule's own questions (paired by seed)."""
    versus = document.get("versus_random")
    if not versus:
        return []
    header = ["Scope", "Rule", "questions", "SR", "random's SR there", "ΔSR (95% CI of mean)", ""]
    rows = []
    for scope in ("m1", "m2", "end_to_end"):
        for rule, cell in versus.get(scope, {}).items():
            own = (
                document["end_to_end"][rule]["test"]
                if scope == "end_to_end"
                else document["modules"][scope][rule]["test"]
            )
            d = cell["sr_difference"]
            low, high = d["mean_ci_low"], d["mean_ci_high"]
            ci = "" if low is None else f" [{low:+.3f}, {high:+.3f}]"
            rows.append(
                [
                    scope.replace("end_to_end", "end to end"),
                    describe_rule(rule).title,
                    f"{cell['questions']['mean']:.2f}",
                    f"{own['SR']['mean']:.3f}",
                    f"{cell['random_sr']['mean']:.3f}",
                    f"{d['mean']:+.3f}{ci}",
                    cell["verdict"],
                ]
            )
    title = "## Against random asking at the rule's own questions (test dishes)"
    return [title, "", versus["note"] + ".", "", _markdown_table(header, rows), ""]


#: Each module's section title in study.md (m2's is shorter than in tables.md).
def study_markdown(document: dict[str, Any]) -> str:
    """study.md: the study's tables (mean [2.5%, 97.5%] over seeds) in Markdown."""
    parts = _markdown_head(document)
    for name, title in study_modules(document):
        parts += _module_section(document, name, title)
    if document["end_to_end"]:
        parts += _end_to_end_section(document)
    parts += _calibration_and_best_sections(document)
    parts += _versus_random_section(document)
    parts += beyond_markdown(document, lambda rule: describe_rule(rule).title)
    parts += operating_markdown(document, lambda rule: describe_rule(rule).title)
    return "\n".join(parts)


#: The columns of seeds.csv.
SEEDS_COLUMNS = (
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
)


def _seed_rows(m: SeedMetrics) -> Iterator[list[object]]:
    """The seeds.csv rows of one seed: every module result, then end to end."""
    for (module, rule, split), c in m.confusions.items():
        best = m.best_epsilon[(module, rule)]
        yield [
            *(m.seed, Mode.MODULE, module, rule, split, "" if best is None else best),
            *(c.tp, c.fp, c.tn, c.fn, c.n_queries, c.n_queries),
            f"{_number(c.nmcc):.{DECIMALS}f}",
            f"{_number(c.success_rate):.{DECIMALS}f}",
            m.simulated,
        ]
    for (rule, split), e in m.end_to_end.items():
        c = e.confusion
        yield [
            *(m.seed, Mode.END_TO_END, end_to_end_module(tuple(m.intervals)), rule, split, ""),
            *(c.tp, c.fp, c.tn, c.fn, e.n_queries, e.questions),
            "",
            f"{_number(e.success_rate):.{DECIMALS}f}",
            m.simulated,
        ]


def seeds_csv(per_seed: Sequence[SeedMetrics]) -> str:
    """One row per seed, mode, module, rule and split (end to end: module ``m1+m2``)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(SEEDS_COLUMNS)
    for m in per_seed:
        writer.writerows(_seed_rows(m))
    return out.getvalue()


def calibration_csv(per_seed: Sequence[SeedMetrics]) -> str:
    """One row per seed and module: μ*, σ*, μ+, σ+ and the number of entries."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["seed", "module", *CALIBRATION_STATISTICS, "n_entries", "simulated"])
    for m in per_seed:
        for name, ci in m.intervals.items():  # the pipeline's modules, in order
            writer.writerow(
                [m.seed, name]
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
        from biteask.study.plots import plot_distributions, plot_tradeoff

        written.append(plot_distributions(document, per_seed, folder / "distributions.png"))
        written.append(plot_tradeoff(document, folder / "tradeoff.png"))
        if "calibration_error" in document:
            from biteask.study.plots import plot_reliability

            written.append(plot_reliability(document, folder / "reliability.png"))
    return document, written
