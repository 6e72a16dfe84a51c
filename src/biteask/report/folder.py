"""Tables I and II in the paper's layout, the report folder, and plots.

Every renderer here draws from one list of result rows
(:class:`~biteask.results.Results`), built from a protocol run
(:class:`~biteask.protocol.run.ProtocolResult`, which every function also
accepts) or from a decision log (``biteask report``). No number is typed in,
except the paper's own numbers shown beside ours on request
(``--compare-paper``), read from ``biteask/data/paper-tables.json``. What the
rows do not hold (a decision log without a run line has no calibration
intervals, seed, T or N_batch) is said in words, never made up.
"""

from __future__ import annotations

import csv
import io
import json
from importlib import resources
from pathlib import Path
from typing import Any

from biteask.io.decision_log import run_line, write_tables
from biteask.metrics import Confusion
from biteask.protocol.run import ProtocolResult
from biteask.report.from_log import run_record
from biteask.report.results import SLIPS_CLAUSE, Results, RunInfo, as_results, outcome_of
from biteask.spec import Module, Split

SIMULATOR_BANNER = (
    "SIMULATED: these numbers come from biteask's built-in simulator of a "
    "vision-language model, not from a real model."
)


def simulator_banner(backend: str, model: str) -> str:
    """The SIMULATED banner of a run's report: the built-in simulator's, or the backend's own."""
    if backend == "simulated":
        return SIMULATOR_BANNER
    return f"SIMULATED: these numbers come from the {backend} backend ({model}), not a real model."


def _source_caption(backend: str, model: str) -> str:
    if backend == "simulated":
        return "SIMULATED: built-in simulator of a vision-language model, not a real model"
    return f"SIMULATED: the {backend} backend ({model}), not a real model"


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


#: What each table's cells hold, in the Markdown and CSV headers.
_TABLE_CELLS = {"I": "FP↓, FN↓, TP↑, TN↑", "II": "N_q↓, nMCC↑, SR↑"}
#: What a decision log does not hold, in the words of tables.md and results.json.
NOT_IN_LOG = "not in the decision log"


def table_rows(
    result: ProtocolResult | Results, table: str, module: str | Module, compare_paper: bool
) -> tuple[list[str], list[list[str]]]:
    """Header and rows of Table I (``table="I"``) or II for one module."""
    rows_of = as_results(result)
    name = rows_of.module_name(module)
    # A module the paper has no table of (m3) shows "n/a" beside ours.
    paper = paper_tables()["modules"].get(name, {}) if compare_paper else {}
    what = _TABLE_CELLS[table]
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
    for rule in rows_of.rules:
        cal = fmt(rows_of.best(name, rule, Split.CALIBRATION).confusion)
        test = fmt(rows_of.best(name, rule, Split.TEST).confusion)
        info = rows_of.rule_info(rule)
        row = [info.title, info.format_knob(rows_of.best_epsilon(name, rule))]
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


def end_to_end_rows(result: ProtocolResult | Results) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the end-to-end table: N_q, questions and SR per split."""
    rows_of = as_results(result)
    header = ["Rules", "Calibration N_q, questions, SR", "Test N_q, questions, SR"]
    rows = []
    for rule in rows_of.end_to_end_rules:
        cells = [rows_of.rule_info(rule).title]
        for split in Split:
            e = outcome_of(rows_of.end_to_end(rule, split))
            cells.append(f"{e.n_queries}, {e.questions}, {e.success_rate:.2f}")
        rows.append(cells)
    return header, rows


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def source_line(run: RunInfo) -> str:
    """``Backend: NAME — MODEL``, as every report's header says it."""
    return f"Backend: {run.backend} — {run.model}"


def settings_line(run: RunInfo) -> str:
    """T, N_batch and seed (or that the source does not hold them), and what counts mean."""
    values = (("T", run.max_timesteps), ("N_batch", run.n_batch), ("seed", run.seed))
    known = ", ".join(f"{name} = {value}" for name, value in values if value is not None)
    unknown = [name for name, value in values if value is None]
    missing = ""
    if unknown:
        names = ", ".join(unknown[:-1]) + " and " + unknown[-1] if len(unknown) > 1 else unknown[0]
        missing = f"{names}: {NOT_IN_LOG}"
    said = "; ".join(part for part in (known, missing) if part)
    return f"{said}; counts are per-timestep decisions; SR = successful acquisitions / timesteps."


def _interval_rows(rows_of: Results, compare_paper: bool) -> list[list[str]]:
    assert rows_of.intervals is not None
    paper = paper_tables()["calibration_intervals"]
    rows = []
    for name in rows_of.modules:
        ci = rows_of.intervals[name]
        stats = (ci.top_mean, ci.top_std, ci.second_mean, ci.second_std)
        rows.append([name, *(f"{v:.2f}" for v in stats), str(ci.n_entries)])
        if compare_paper and name in paper:
            p = paper[name]
            stats = (p["top_mean"], p["top_std"], p["second_mean"], p["second_std"])
            rows.append([f"{name} (paper)", *(f"{v:.2f}" for v in stats), "-"])
    return rows


def _calibration_section(rows_of: Results, compare_paper: bool) -> list[str]:
    title = "## Calibration intervals (Section II-A)"
    if rows_of.intervals is None:
        said = (
            f"The calibration intervals (μ*, σ*, μ+, σ+) are {NOT_IN_LOG}: they come from "
            "the calibration set, which the log does not hold. `biteask reproduce` writes them."
        )
        return [title, "", said, ""]
    header = ["Module", "μ*", "σ*", "μ+", "σ+", "entries"]
    return [title, "", _markdown_table(header, _interval_rows(rows_of, compare_paper)), ""]


def tables_markdown(result: ProtocolResult | Results, compare_paper: bool = False) -> str:
    """Tables I and II (and the calibration intervals) as Markdown."""
    rows_of = as_results(result)
    run = rows_of.run
    parts = ["# biteask: Tables I and II", ""]
    if run.simulated:
        parts += [f"**{simulator_banner(run.backend, run.model)}**", ""]
    parts += [source_line(run)]
    if run.rebuilt_from is not None:
        parts += [
            f"Rebuilt from the decision log {run.rebuilt_from}; best ε by nMCC, then SR, "
            f"then the {run.tie_break} ε."
        ]
    parts += [settings_line(run), ""]
    parts += _calibration_section(rows_of, compare_paper)
    for table, title in (("I", "Table I — FP, FN, TP, TN"), ("II", "Table II — N_q, nMCC, SR")):
        for module in rows_of.modules:
            h, r = table_rows(rows_of, table, module, compare_paper)
            parts += [f"## {title}: {rows_of.title(module)}", "", _markdown_table(h, r), ""]
    if rows_of.end_to_end_rules:
        parts += [
            "## End to end (both modules at their best ε)"
            if len(rows_of.modules) == 2
            else f"## End to end (all {len(rows_of.modules)} modules, each at its best ε)",
            "",
            "A timestep succeeds only if every module asked or was right"
            + (SLIPS_CLAUSE if rows_of.slips else "")
            + ". N_q counts "
            "timesteps with a question; questions counts every question "
            + ("(2 when both asked)." if len(rows_of.modules) == 2 else "(one per module asked)."),
            "",
        ]
        h, r = end_to_end_rows(rows_of)
        parts += [_markdown_table(h, r), ""]
    return "\n".join(parts)


def tables_latex(result: ProtocolResult | Results) -> str:
    """Tables I and II as LaTeX ``table`` floats (booktabs), one per module.

    Each caption names the backend, and says SIMULATED when the numbers come
    from the simulator, so a table pasted into a paper carries its provenance.
    """
    rows_of = as_results(result)
    run = rows_of.run
    parts = []
    if run.simulated:
        parts.append(f"% {simulator_banner(run.backend, run.model)}")
    source = (
        _source_caption(run.backend, run.model)
        if run.simulated
        else f"backend {run.backend}, model {run.model}"
    )
    seed = f"seed {run.seed}" if run.seed is not None else f"seed {NOT_IN_LOG}"
    for table, caption in (("I", "FP, FN, TP, TN"), ("II", "$N_q$, nMCC, SR")):
        for module in rows_of.modules:
            _, rows = table_rows(rows_of, table, module, compare_paper=False)
            parts += [
                "\\begin{table}[t]",
                "\\centering",
                f"\\caption{{Table {table} ({caption}), module {module}. "
                f"{_latex_escape(source)}; {seed}.}}",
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


#: The columns of tables.csv.
CSV_COLUMNS = (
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
)


def tables_csv(result: ProtocolResult | Results) -> str:
    """One CSV row per module, rule and split at the best ε."""
    rows_of = as_results(result)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows_of.module_rows():
        c = row.confusion
        writer.writerow(
            [
                row.module,
                row.rule,
                rows_of.rule_info(row.rule).format_knob(rows_of.best_epsilon(row.module, row.rule)),
                row.split,
                c.fp,
                c.fn,
                c.tp,
                c.tn,
                c.n_queries,
                f"{c.nmcc:.4f}",
                f"{c.success_rate:.4f}",
                rows_of.run.simulated,
            ]
        )
    return out.getvalue()


def _modules_json(rows_of: Results) -> dict[str, Any]:
    return {
        module: {rule: _rule_json(rows_of, module, rule) for rule in rows_of.rules}
        for module in rows_of.modules
    }


def _rule_json(rows_of: Results, module: str, rule: str) -> dict[str, Any]:
    """One rule's entry: its chosen value, splits and sweep (a rule's own knob named)."""
    best = rows_of.best_epsilon(module, rule)
    knob = rows_of.rule_info(rule).knob
    own = knob not in (None, "epsilon")
    key = knob if own and knob is not None else "epsilon"
    head: dict[str, Any] = (
        {"best_epsilon": None, "knob": knob, "best_knob": best} if own else {"best_epsilon": best}
    )
    return {
        **head,
        **{split.value: rows_of.best(module, rule, split).confusion.as_dict() for split in Split},
        "sweep": [{key: p.epsilon, **p.confusion.as_dict()} for p in rows_of.sweep(module, rule)],
    }


def _provenance_json(run: RunInfo) -> dict[str, Any]:
    """Where a report rebuilt from a decision log came from, and what the log lacks."""
    if run.rebuilt_from is None:
        return {}
    return {
        "rebuilt_from": run.rebuilt_from,
        "not_in_log": ["seed", "max_timesteps", "n_batch", "samples", "calibration_intervals"],
    }


def results_json(result: ProtocolResult | Results) -> dict[str, Any]:
    """Everything in the tables, the sweep and the calibration statistics, as plain data.

    From a decision log, what the log does not hold is null and named in
    ``not_in_log`` (see docs/study.md, "Rebuilding a report").
    """
    rows_of = as_results(result)
    run = rows_of.run
    intervals = rows_of.intervals
    return {
        "schema": "biteask.results/1",
        "simulated": run.simulated,
        "note": simulator_banner(run.backend, run.model)
        if run.simulated
        else "answers from a recorded or live model",
        **_provenance_json(run),
        "backend": run.backend,
        "model": run.model,
        "seed": run.seed,
        "max_timesteps": run.max_timesteps,
        "n_batch": run.n_batch,
        "epsilon_grid": None if run.epsilons is None else list(run.epsilons),
        "selection": f"nMCC, then SR, then the {run.tie_break} epsilon",
        "tie_break": run.tie_break,
        "samples": run.samples,
        # Beyond the paper only: a run of the paper's rules writes the same keys as before.
        **({} if run.alpha is None else {"alpha": run.alpha}),
        **({} if run.memory is None else {"memory": run.memory}),
        **({} if run.conformal is None else {"conformal": run.conformal}),
        "calibration_intervals": None
        if intervals is None
        else {name: intervals[name].as_dict() for name in rows_of.modules},
        "items": dict(rows_of.items),
        "modules": _modules_json(rows_of),
        "end_to_end": {
            rule: {
                split.value: outcome_of(rows_of.end_to_end(rule, split)).as_dict()
                for split in Split
            }
            for rule in rows_of.end_to_end_rules
        },
    }


def write_table_files(rows_of: Results, folder: Path, compare_paper: bool = False) -> list[Path]:
    """Write tables.md, tables.csv, tables.tex and results.json into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in (
        ("tables.md", tables_markdown(rows_of, compare_paper)),
        ("tables.csv", tables_csv(rows_of)),
        ("tables.tex", tables_latex(rows_of)),
        ("results.json", json.dumps(results_json(rows_of), indent=2, ensure_ascii=False) + "\n"),
    ):
        path = folder / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def write_plot_files(rows_of: Results, folder: Path) -> list[Path]:
    """Write sweep.png and tradeoff.png into ``folder`` (needs matplotlib)."""
    from biteask.report.plots import plot_sweeps, plot_tradeoff

    return [
        plot_sweeps(rows_of, folder / "sweep.png"),
        plot_tradeoff(rows_of, folder / "tradeoff.png"),
    ]


def write_report(
    result: ProtocolResult, folder: Path, compare_paper: bool = False, plots: bool = True
) -> list[Path]:
    """Write tables (md, csv, tex), results.json, decisions.jsonl and plots into ``folder``."""
    rows_of = as_results(result)
    written = write_table_files(rows_of, folder, compare_paper)
    log = folder / "decisions.jsonl"
    with log.open("w", encoding="utf-8") as handle:
        # The run line first: with it, `biteask report` rebuilds this folder byte for byte.
        handle.write(run_line(run_record(rows_of)))
        write_tables(
            handle,
            ((t, result.samples[t.split]) for t in result.tables),  # type: ignore[index]
            result.backend_name,
            result.backend_model,
            result.simulated,
        )
    written.append(log)
    if plots:
        written += write_plot_files(rows_of, folder)
    return written
