"""Tables I and II, the calibration statistics and the end-to-end table for a terminal.

Laid out to fit 80 columns (no vertical rules; with ``--compare-paper`` the
paper's row sits under ours rather than beside it), so no cell wraps in a
default-width terminal or a CI log. The cells are exactly those of
:func:`biteask.report.table_rows`.
"""

from __future__ import annotations

from rich import box
from rich.console import RenderableType
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from biteask.protocol.run import ProtocolResult
from biteask.report.folder import (
    NOT_IN_LOG,
    end_to_end_rows,
    simulator_banner,
    source_line,
    table_rows,
)
from biteask.report.results import SLIPS_CLAUSE, Results, as_results

#: What a cell of each table holds (the arrows say which way is better).
CELL_LEGEND = {"I": "FP↓, FN↓, TP↑, TN↑", "II": "N_q↓, nMCC↑, SR↑"}


def _table(
    title: str, header: list[str], rows: list[list[str]], caption: str | None = None
) -> Table:
    out = Table(
        title=title,
        caption=caption,
        box=box.SIMPLE_HEAD,
        title_justify="left",
        caption_justify="left",
        pad_edge=False,
        padding=(0, 2, 0, 0),
    )
    for k, name in enumerate(header):
        out.add_column(name, no_wrap=True, justify="left" if k == 0 else "right")
    for row in rows:
        out.add_row(*(escape(cell) for cell in row))
    return out


def _calibration_lines(rows_of: Results) -> list[Text]:
    if rows_of.intervals is None:
        return [Text(f"calibration intervals: {NOT_IN_LOG}")]
    lines = []
    for module in rows_of.modules:
        ci = rows_of.intervals[module]
        lines.append(
            Text(
                f"{module} calibration: μ* {ci.top_mean:.2f}  σ* {ci.top_std:.2f}  "
                f"μ+ {ci.second_mean:.2f}  σ+ {ci.second_std:.2f}  ({ci.n_entries} entries)"
            )
        )
    return lines


def protocol_tables(result: ProtocolResult | Results, compare_paper: bool) -> list[RenderableType]:
    """Everything ``biteask reproduce`` (or ``biteask report``) prints, as rich renderables."""
    rows_of = as_results(result)
    parts: list[RenderableType] = []
    if rows_of.run.simulated:
        banner = simulator_banner(rows_of.run.backend, rows_of.run.model)
        parts.append(Text(banner, style="bold yellow"))
    parts.append(Text(source_line(rows_of.run)))
    parts += _calibration_lines(rows_of)
    tag = " (SIMULATED)" if rows_of.run.simulated else ""
    for table in ("I", "II"):
        for module in rows_of.modules:
            header, rows = table_rows(rows_of, table, module, compare_paper)
            if compare_paper:
                # Rules, ε, paper ε, cal, paper, test, paper → our row, then the paper's.
                rows = [
                    line
                    for r in rows
                    for line in ([r[0], r[1], r[3], r[5]], ["  paper", r[2], r[4], r[6]])
                ]
            header = ["Rules", "Best ε", "Calibration", "Test"]
            title = f"TABLE {table} — {module}{tag}"
            parts.append(_table(title, header, rows, f"cells: {CELL_LEGEND[table]}"))
            parts.append(Text(""))
    if rows_of.end_to_end_rules:
        header, rows = end_to_end_rows(rows_of)
        parts.append(
            _table(
                f"END TO END{tag}",
                ["Rules", "Calibration", "Test"],
                rows,
                "cells: N_q, questions, SR",
            )
        )
        several = "2 when both\nmodules" if len(rows_of.modules) == 2 else "one per\nmodule that"
        parts.append(
            Text(
                f"N_q counts timesteps with a question, questions every question ({several} "
                "asked); a timestep succeeds only if every module asked or was right"
                + (SLIPS_CLAUSE if rows_of.slips else "")
                + "."
            )
        )
    return parts
