"""Tables I and II in the paper's layout, the report folder, and plots.

Every number here is computed from the protocol's decision tables
(:class:`~biteask.experiment.ProtocolResult`), never typed in, except the
paper's own numbers shown beside ours on request (``--compare-paper``), read
from ``biteask/data/paper-tables.json``.
"""

from __future__ import annotations

import csv
import io
import json
from importlib import resources
from pathlib import Path
from typing import Any

from biteask.decisions import write_tables
from biteask.experiment import ProtocolResult
from biteask.metrics import Confusion
from biteask.rules import RULE_TITLES

SIMULATOR_BANNER = (
    "SIMULATED: these numbers come from biteask's built-in simulator of a "
    "vision-language model, not from a real model."
)


def paper_tables() -> dict[str, Any]:
    """The paper's Tables I and II and calibration statistics."""
    text = resources.files("biteask.data").joinpath("paper-tables.json").read_text("utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


def _eps(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _counts(c: Confusion) -> str:
    return f"{c.fp}, {c.fn}, {c.tp}, {c.tn}"


def _scores(c: Confusion) -> str:
    return f"{c.n_queries}, {c.nmcc:.2f}, {c.success_rate:.2f}"


def _paper_counts(row: dict[str, Any]) -> str:
    return f"{row['FP']}, {row['FN']}, {row['TP']}, {row['TN']}"


def _paper_scores(row: dict[str, Any]) -> str:
    return f"{row['Nq']}, {row['nMCC']:.2f}, {row['SR']:.2f}"


def table_rows(
    result: ProtocolResult, table: str, module: str, compare_paper: bool
) -> tuple[list[str], list[list[str]]]:
    """Header and rows of Table I (``table="I"``) or II for one module."""
    paper = paper_tables()["modules"][module] if compare_paper else {}
    what = "FP↓, FN↓, TP↑, TN↑" if table == "I" else "N_q↓, nMCC↑, SR↑"
    header = ["Rules", "Best ε", f"Calibration {what}", f"Test {what}"]
    if compare_paper:
        header = [
            "Rules",
            "Best ε",
            "Paper ε",
            f"Calibration {what}",
            "Paper",
            f"Test {what}",
            "Paper",
        ]
    rows = []
    fmt = _counts if table == "I" else _scores
    paper_fmt = _paper_counts if table == "I" else _paper_scores
    for rule in result.config.rules:
        best = result.best_epsilon[(module, rule)]
        cal = fmt(result.results[(module, rule, "calibration")])
        test = fmt(result.results[(module, rule, "test")])
        row = [RULE_TITLES[rule], _eps(best)]
        if compare_paper:
            theirs = paper.get(rule)
            if theirs is None:
                row += ["n/a", cal, "n/a", test, "n/a"]
            else:
                row += [
                    _eps(theirs["best_epsilon"]),
                    cal,
                    paper_fmt(theirs["calibration"]),
                    test,
                    paper_fmt(theirs["test"]),
                ]
        else:
            row += [cal, test]
        rows.append(row)
    return header, rows


def end_to_end_rows(result: ProtocolResult) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the end-to-end table: N_q, questions and SR per split."""
    header = ["Rules", "Calibration N_q, questions, SR", "Test N_q, questions, SR"]
    rows = [
        [RULE_TITLES[rule]]
        + [
            f"{e.n_queries}, {e.questions}, {e.success_rate:.2f}"
            for e in (result.end_to_end[(rule, "calibration")], result.end_to_end[(rule, "test")])
        ]
        for rule in result.config.rules
        if (rule, "test") in result.end_to_end
    ]
    return header, rows


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _source_line(result: ProtocolResult) -> str:
    return f"Backend: {result.backend_name} — {result.backend_model}"


def tables_markdown(result: ProtocolResult, compare_paper: bool = False) -> str:
    """Tables I and II (and the calibration intervals) as Markdown."""
    parts = ["# biteask: Tables I and II", ""]
    if result.simulated:
        parts += [f"**{SIMULATOR_BANNER}**", ""]
    settings = result.config.settings
    parts += [
        _source_line(result),
        f"T = {settings.max_timesteps}, N_batch = {settings.n_batch}, seed = {result.config.seed}; "
        "counts are per-timestep decisions; SR = successful acquisitions / timesteps.",
        "",
        "## Calibration intervals (Section II-A)",
        "",
    ]
    header = ["Module", "μ*", "σ*", "μ+", "σ+", "entries"]
    paper = paper_tables()["calibration_intervals"]
    rows = []
    for module in ("m1", "m2"):
        ci = result.calibration.intervals(module)
        rows.append(
            [
                module,
                f"{ci.top_mean:.2f}",
                f"{ci.top_std:.2f}",
                f"{ci.second_mean:.2f}",
                f"{ci.second_std:.2f}",
                str(ci.n_entries),
            ]
        )
        if compare_paper:
            p = paper[module]
            rows.append(
                [
                    f"{module} (paper)",
                    f"{p['top_mean']:.2f}",
                    f"{p['top_std']:.2f}",
                    f"{p['second_mean']:.2f}",
                    f"{p['second_std']:.2f}",
                    "-",
                ]
            )
    parts += [_markdown_table(header, rows), ""]
    for table, title in (("I", "Table I — FP, FN, TP, TN"), ("II", "Table II — N_q, nMCC, SR")):
        for module, name in (
            ("m1", "food item detector m1"),
            ("m2", "high-level action selector m2"),
        ):
            h, r = table_rows(result, table, module, compare_paper)
            parts += [f"## {title}: {name}", "", _markdown_table(h, r), ""]
    if result.end_to_end:
        parts += [
            "## End to end (both modules at their best ε)",
            "",
            "A timestep succeeds only if every module asked or was right. N_q counts "
            "timesteps with a question; questions counts every question (2 when both asked).",
            "",
        ]
        h, r = end_to_end_rows(result)
        parts += [_markdown_table(h, r), ""]
    return "\n".join(parts)


def tables_latex(result: ProtocolResult) -> str:
    """Tables I and II as LaTeX ``table`` floats (booktabs), one per module.

    Each caption names the backend, and says SIMULATED when the numbers come
    from the simulator, so a table pasted into a paper carries its provenance.
    """
    parts = []
    if result.simulated:
        parts.append(f"% {SIMULATOR_BANNER}")
    source = (
        "SIMULATED: built-in simulator of a vision-language model, not a real model"
        if result.simulated
        else f"backend {result.backend_name}, model {result.backend_model}"
    )
    for table, caption in (("I", "FP, FN, TP, TN"), ("II", "$N_q$, nMCC, SR")):
        for module in ("m1", "m2"):
            _, rows = table_rows(result, table, module, compare_paper=False)
            parts += [
                "\\begin{table}[t]",
                "\\centering",
                f"\\caption{{Table {table} ({caption}), module {module}. "
                f"{_latex_escape(source)}; seed {result.config.seed}.}}",
                "\\begin{tabular}{llll}",
                "\\toprule",
                "Rules & Best $\\epsilon$ & Calibration & Test \\\\",
                "\\midrule",
                *(" & ".join(_latex_escape(cell) for cell in row) + " \\\\" for row in rows),
                "\\bottomrule",
                "\\end{tabular}",
                "\\end{table}",
                "",
            ]
    return "\n".join(parts)


def _latex_escape(text: str) -> str:
    """Escape the characters LaTeX treats specially in running text."""
    for char in ("\\", "&", "%", "$", "#", "_", "{", "}"):
        text = text.replace(char, "\\" + char if char != "\\" else "\\textbackslash{}")
    return text


def tables_csv(result: ProtocolResult) -> str:
    """One CSV row per module, rule and split at the best ε."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(
        [
            "module",
            "rule",
            "best_epsilon",
            "split",
            "FP",
            "FN",
            "TP",
            "TN",
            "Nq",
            "nMCC",
            "SR",
            "simulated",
        ]
    )
    for module in ("m1", "m2"):
        for rule in result.config.rules:
            for split in ("calibration", "test"):
                c = result.results[(module, rule, split)]
                writer.writerow(
                    [
                        module,
                        rule,
                        _eps(result.best_epsilon[(module, rule)]),
                        split,
                        c.fp,
                        c.fn,
                        c.tp,
                        c.tn,
                        c.n_queries,
                        f"{c.nmcc:.4f}",
                        f"{c.success_rate:.4f}",
                        result.simulated,
                    ]
                )
    return out.getvalue()


def results_json(result: ProtocolResult) -> dict[str, Any]:
    """Everything in the tables, the sweep and the calibration statistics, as plain data."""
    modules: dict[str, Any] = {}
    for module in ("m1", "m2"):
        modules[module] = {
            rule: {
                "best_epsilon": result.best_epsilon[(module, rule)],
                "calibration": result.results[(module, rule, "calibration")].as_dict(),
                "test": result.results[(module, rule, "test")].as_dict(),
                "sweep": [
                    {"epsilon": p.epsilon, **p.confusion.as_dict()}
                    for p in result.sweep[(module, rule)]
                ],
            }
            for rule in result.config.rules
        }
    settings = result.config.settings
    return {
        "schema": "biteask.results/1",
        "simulated": result.simulated,
        "note": SIMULATOR_BANNER if result.simulated else "answers from a recorded or live model",
        "backend": result.backend_name,
        "model": result.backend_model,
        "seed": result.config.seed,
        "max_timesteps": settings.max_timesteps,
        "n_batch": settings.n_batch,
        "epsilon_grid": list(result.config.epsilons),
        "selection": f"nMCC, then SR, then the {result.config.tie_break} epsilon",
        "tie_break": result.config.tie_break,
        "samples": result.config.samples,
        "calibration_intervals": {
            m: result.calibration.intervals(m).as_dict() for m in ("m1", "m2")
        },
        "items": {split: len(s.instances) for split, s in result.samples.items()},
        "modules": modules,
        "end_to_end": {
            rule: {
                split: result.end_to_end[(rule, split)].as_dict()
                for split in ("calibration", "test")
            }
            for rule in result.config.rules
            if (rule, "test") in result.end_to_end
        },
    }


def write_report(
    result: ProtocolResult, folder: Path, compare_paper: bool = False, plots: bool = True
) -> list[Path]:
    """Write tables (md, csv, tex), results.json, decisions.jsonl and plots into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in (
        ("tables.md", tables_markdown(result, compare_paper)),
        ("tables.csv", tables_csv(result)),
        ("tables.tex", tables_latex(result)),
        ("results.json", json.dumps(results_json(result), indent=2, ensure_ascii=False) + "\n"),
    ):
        path = folder / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    log = folder / "decisions.jsonl"
    with log.open("w", encoding="utf-8") as handle:
        write_tables(
            handle,
            ((t, result.samples[t.split]) for t in result.tables),  # type: ignore[index]
            result.backend_name,
            result.backend_model,
            result.simulated,
        )
    written.append(log)
    if plots:
        from biteask.plots import plot_sweeps, plot_tradeoff

        written.append(plot_sweeps(result, folder / "sweep.png"))
        written.append(plot_tradeoff(result, folder / "tradeoff.png"))
    return written
