"""The ``biteask report`` command (registered on the main app by :func:`register`).

``biteask report DECISIONS.jsonl --out DIR`` rebuilds a report folder from a
decision log written by ``biteask reproduce``: Tables I and II, the
end-to-end table, ``tables.md``, ``tables.csv``, ``tables.tex``,
``results.json``, the plots, and a copy of the log. The best ε comes from the
log's calibration sweep by the same selection as ``reproduce``. A
``biteask.decisions/2`` log starts with its run line (the seed, T, N_batch,
the sample sharing, the tie-break, the calibration intervals, …): every file
comes out the same bytes as the folder the run wrote. An older log
(``biteask.decisions/1``) lacks them: ``--tie-break`` names the tie-break,
and what the log does not hold is said in the tables and is null in
results.json, never made up; see ``docs/study.md``.

``python -m biteask.cli.report report …`` runs the command without the rest
of the CLI.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from biteask.cli.common import (
    PlotsOption,
    console,
    err_console,
    fail,
    guard,
    have_matplotlib,
    run_alone,
)
from biteask.errors import BiteaskInputError
from biteask.paths import check_output_dir
from biteask.report.results import Results


def _same_folder(log: Path, out: Path) -> bool:
    try:
        return out.resolve() == log.resolve().parent
    except OSError:  # pragma: no cover - resolve() fails only on loops of links
        return False


def _load(decisions: Path, out: Path, tie_break: str | None) -> Results:
    """Check ``--out`` and the options, then read the log (before anything is written)."""
    from biteask.report.from_log import from_decision_log

    check_output_dir(out, "--out")
    if _same_folder(decisions, out):
        raise BiteaskInputError(
            "--out",
            f"{out} is the folder of {decisions.name}: the rebuilt report would overwrite "
            "the one the log came from (and its calibration intervals); name another folder",
        )
    return from_decision_log(decisions, tie_break)


def _write(
    rows: Results, decisions: Path, out: Path, compare_paper: bool, plots: bool
) -> list[Path]:
    """tables.md, tables.csv, tables.tex, results.json, a copy of the log, the plots."""
    from biteask.report import write_plot_files, write_table_files

    written = write_table_files(rows, out, compare_paper)
    copy = out / "decisions.jsonl"
    # The log's own bytes: the folder is then a report folder like reproduce's.
    copy.write_bytes(decisions.read_bytes())
    written.append(copy)
    if plots:
        written += write_plot_files(rows, out)
    return written


def report(
    decisions: Annotated[
        Path, typer.Argument(help="A decision log (JSON Lines) written by `biteask reproduce`.")
    ],
    out: Annotated[Path, typer.Option(help="Report folder to write (not the log's own).")],
    tie_break: Annotated[
        str | None,
        typer.Option(
            "--tie-break",
            help="The tie-break of a log without a run line (biteask.decisions/1): "
            "smallest (reproduce's default, taken when left out) or largest. "
            "A decisions/2 log says its own.",
        ),
    ] = None,
    compare_paper: Annotated[
        bool, typer.Option("--compare-paper", help="Show the paper's numbers beside ours.")
    ] = False,
    plots: PlotsOption = True,
) -> None:
    """Rebuild a report folder (tables, results.json, plots) from a decision log."""
    from biteask.report.console import protocol_tables

    started = time.perf_counter()
    rows = guard(lambda: _load(decisions, out, tie_break))
    for part in protocol_tables(rows, compare_paper):
        console.print(part)
    draw = plots and have_matplotlib()
    try:
        written = _write(rows, decisions, out, compare_paper, draw)
    except OSError as exc:
        fail(f"--out: cannot write the report to {exc.filename or out} ({exc.strerror})")
    if plots and not draw:
        err_console.print(
            "[yellow]plots skipped:[/] install matplotlib with "
            + escape("pip install 'biteask[plots]'")
        )
    names = ", ".join(p.name for p in written)
    console.print(
        f"\nReport: {escape(str(out))}/ ({names}) rebuilt from {escape(decisions.name)} "
        f"in {time.perf_counter() - started:.2f} s"
    )


def register(app: typer.Typer) -> None:
    """Add ``biteask report`` to ``app``."""
    app.command(name="report")(report)


if __name__ == "__main__":  # pragma: no cover
    run_alone("report", register)
