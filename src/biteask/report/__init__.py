"""Reports: Tables I and II, the report folder, the console tables and the plots.

Every renderer draws from one list of result rows (:mod:`biteask.report.results`),
built from a protocol run or from a decision log (:mod:`biteask.report.from_log`):

* :mod:`~biteask.report.folder` — Markdown, CSV, LaTeX, ``results.json`` and the folder;
* :mod:`~biteask.report.console` — the console tables (80 columns);
* :mod:`~biteask.report.plots` — ``sweep.png`` and ``tradeoff.png``.
"""

from __future__ import annotations

from biteask.report.folder import (
    CSV_COLUMNS,
    NOT_IN_LOG,
    SIMULATOR_BANNER,
    end_to_end_rows,
    paper_tables,
    results_json,
    settings_line,
    source_line,
    table_rows,
    tables_csv,
    tables_latex,
    tables_markdown,
    write_plot_files,
    write_report,
    write_table_files,
)

__all__ = [
    "CSV_COLUMNS",
    "NOT_IN_LOG",
    "SIMULATOR_BANNER",
    "end_to_end_rows",
    "paper_tables",
    "results_json",
    "settings_line",
    "source_line",
    "table_rows",
    "tables_csv",
    "tables_latex",
    "tables_markdown",
    "write_plot_files",
    "write_report",
    "write_table_files",
]
