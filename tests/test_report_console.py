"""What a person reads: console tables in 80 columns, LaTeX captions, rendered cells."""

from __future__ import annotations

import io

from rich.console import Console

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.report import tables_latex, tables_markdown
from biteask.report.console import protocol_tables
from test_oracle_protocol import run as run_oracle


def simulated() -> ProtocolResult:
    catalog = default_catalog()
    return run_protocol(
        SimulatedBackend(catalog, seed=3), load_dishes(catalog), catalog, ProtocolConfig()
    )


def render(result: ProtocolResult, compare_paper: bool) -> str:
    buffer = io.StringIO()
    console = Console(file=buffer, width=80, color_system=None)
    for part in protocol_tables(result, compare_paper):
        console.print(part)
    return buffer.getvalue()


def test_console_tables_fit_80_columns_without_cutting_cells() -> None:
    for compare_paper in (False, True):
        text = render(simulated(), compare_paper)
        lines = text.splitlines()
        assert max(len(line) for line in lines) <= 80
        assert "…" not in text  # rich's mark for a cut cell
        assert "TABLE II — m2 (SIMULATED)" in text
    assert "  paper" in render(simulated(), True)


def test_console_shows_the_hand_worked_oracle_cells() -> None:
    text = render(run_oracle(), compare_paper=False)
    rows = [" ".join(line.split()) for line in text.splitlines()]
    # Table I, m1 (FP, FN, TP, TN), then Table II, m1 (N_q, nMCC, SR), then end
    # to end (N_q, questions, SR): see tests/test_oracle_protocol.py.
    assert "RULE 1A 0.50 0, 0, 0, 2 1, 1, 1, 0" in rows
    assert "RULE 1A 0.50 0, 0.50, 1.00 2, 0.25, 0.67" in rows
    assert "RULE 1A 0, 0, 1.00 2, 3, 0.50" in rows
    assert "SIMULATED" not in text


def test_latex_and_markdown_say_simulated() -> None:
    result = simulated()
    tex = tables_latex(result)
    assert tex.count("\\caption{") == 4
    assert all("SIMULATED" in line for line in tex.splitlines() if "\\caption{" in line)
    assert "SIMULATED" in tables_markdown(result)
    oracle_tex = tables_latex(run_oracle())
    assert "SIMULATED" not in oracle_tex
    assert "backend scripted, model oracle" in oracle_tex
