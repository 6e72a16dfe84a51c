"""The ``biteask fit-simulator`` command (registered on the main app by :func:`register`).

``biteask fit-simulator REC1.jsonl [REC2.jsonl …] --out profile.toml`` fits
the simulator's generative model to one or more recordings of a real model,
pooled with each file's image-items kept apart (see
:mod:`biteask.backends.simulated.fit`), writes the profile with each fitted number's
95 % interval and which ones the data do not identify as comments, and
prints what it fitted next to what the recordings show and what the fitted
profile does on the same image-items. ``biteask reproduce --sim-profile profile.toml`` then runs the
protocol on a simulator that fails the way that model failed.

The robot's calibration trials beside a recording (``REC.jsonl.execution.json``,
written by ``biteask record`` on a profile with an ``[execution]`` table) give
the profile its ``[execution]`` table
(:mod:`biteask.backends.simulated.fit_execution`); without any, it says it
fits none.

Exit codes: 0 the profile is written; 2 bad input (the message names the
file, line or option).

``python -m biteask.cli.fit fit-simulator …`` runs the command without the
rest of the CLI.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from biteask.backends.simulated.backend import load_simulator_profile
from biteask.backends.simulated.gcpause import cycle_collection_paused
from biteask.cli.common import run_alone
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, load_catalog
from biteask.record.lines import RecordedSample, read_recording
from biteask.spec import MODULES

if TYPE_CHECKING:
    from biteask.backends.simulated.fit import FitResult, ModuleStatistics

EXIT_BAD_INPUT = 2


def _fmt(value: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(value) else f"{value:.{digits}f}"


def _report(
    console: Console,
    result: FitResult,
    check: dict[str, ModuleStatistics],
) -> None:
    for module in (m.name for m in MODULES):
        fit = result.modules[module]
        prof = fit.profile
        console.print(
            f"[bold]{module}[/]: temperature {prof.temperature:.3f}, call_noise "
            f"{prof.call_noise:.3f}, margin {prof.margin:.3f}, image_noise "
            f"{prof.image_noise:.3f}, error_margin {prof.error_margin:.3f}, "
            f"error_noise {prof.error_noise:.3f}"
        )
        observed, simulated = result.observed[module], check[module]
        console.print(
            f"  persistence P(wrong again | wrong): recording "
            f"{_fmt(observed.persistence)}, fitted profile {_fmt(simulated.persistence)}"
        )
        for ident in fit.identification:
            verdict = "identified" if ident.identified else "NOT identified"
            console.print(
                f"  {ident.name} = {ident.value:.3f} "
                f"(95 % {ident.ci_low:.3f}…{ident.ci_high:.3f}): {verdict}",
                highlight=False,
            )
        for note in fit.notes:
            console.print(f"  note: {note}", highlight=False)
        table = Table(title=f"{module} per food", title_justify="left")
        for column in (
            "food",
            "image-items",
            "accuracy recorded",
            "accuracy fitted",
            "systematic share recorded",
            "P(systematic) fitted",
        ):
            table.add_column(column, justify="left" if column == "food" else "right")
        for food, accuracy in observed.accuracy.items():
            table.add_row(
                food,
                str(observed.items[food]),
                _fmt(accuracy),
                _fmt(simulated.accuracy.get(food, math.nan)),
                _fmt(observed.stuck_share[food]),
                _fmt(result.systematic[module][food]),
            )
        console.print(table)


def execution_lines(result: FitResult, missing: Sequence[str]) -> list[str]:
    """What the fit says of the ``[execution]`` table: each rate and interval, or why none."""
    fit = result.execution
    if fit is None:
        return [
            "execution: no recording carries robot trials (REC.jsonl.execution.json, "
            "written by `biteask record` on a profile with an [execution] table), so the "
            "fit fits no execution table: the fitted profile's right bites always land"
        ]
    lines = []
    for action, interval in fit.actions.items():
        landed, tried = fit.counts[action]
        lines.append(
            f"execution.actions.{action} = {interval.value:.3f} "
            f"[{interval.low:.3f}, {interval.high:.3f}] ({landed} of {tried} right bites landed)"
        )
    for name, interval in fit.report.items():
        lines.append(
            f"execution.report.{name} = {interval.value:.3f} "
            f"[{interval.low:.3f}, {interval.high:.3f}] (bootstrap)"
        )
    lines += [f"note: {note}" for note in fit.notes]
    if missing:
        lines.append(
            f"note: execution: {', '.join(missing)} carry no robot trials; fitted on the others"
        )
    return lines


def _comment(result: FitResult, names: Sequence[str], missing: Sequence[str]) -> list[str]:
    """The TOML's header: where it came from, and each fitted scalar's interval and verdict."""
    lines = [
        f"Simulator profile fitted by `biteask fit-simulator` to {', '.join(names)}.",
        "The generative model is documented in biteask's built-in simulator.toml.",
        "95 % intervals from the observed Fisher information (value ± 1.96 SE; execution:",
        "the Beta posterior of its counts under a uniform prior):",
    ]
    for module in MODULES:
        for ident in result.modules[module.name].identification:
            verdict = "identified" if ident.identified else f"NOT identified: {ident.why}"
            lines.append(
                f"  {module.name}.{ident.name} = {ident.value:.3f} "
                f"[{ident.ci_low:.3f}, {ident.ci_high:.3f}] {verdict}"
            )
        for food, dish in result.modules[module.name].side_only:
            lines.append(
                f"  {module.name}.systematic {dish}/{food}: NOT identified: named as a food "
                "on its plate (whose list reads the same); read only as right or wrong"
            )
    lines.append("  rest: not identifiable from ranked lists (the built-in value)")
    lines += [f"  {line}" for line in execution_lines(result, missing)]
    return lines


def _read_all(recordings: Sequence[Path], catalog: FoodCatalog) -> list[RecordedSample]:
    """Every recording, read and pooled (their image-items kept apart); errors name the file."""
    from biteask.backends.simulated.fit import pool_recordings

    with cycle_collection_paused():  # tens of thousands of samples, no cycles
        read = [(str(path), read_recording(path)) for path in recordings]
    try:
        return pool_recordings(read, catalog)
    except ValueError as exc:
        where, _, problem = str(exc).partition(": ")
        raise BiteaskInputError(where, problem) from None


def fit_simulator(
    recordings: Annotated[
        list[Path], typer.Argument(help="Recordings of a real model (JSON Lines), pooled.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Profile TOML to write.")] = Path(
        "profile.toml"
    ),
    foods: Annotated[Path | None, typer.Option(help="Food catalog TOML.")] = None,
    seed: Annotated[
        int, typer.Option(help="Seed of the check that simulates the fitted profile.")
    ] = 0,
    quiet: Annotated[
        bool, typer.Option("--quiet", help="Write the profile, print nothing.")
    ] = False,
) -> None:
    """Fit a simulator profile (simulator.toml format) to recordings of a real model."""
    # Imported here: scipy's optimizers cost every other command half a second.
    from biteask.backends.simulated.fit import (
        fit_profile,
        posterior_check,
        profile_to_toml,
        recorded_trials,
    )

    # The per-food table is wide; when output is not a terminal do not wrap it.
    console = Console() if sys.stdout.isatty() else Console(width=120)
    try:
        catalog = load_catalog(foods)
        samples = _read_all(recordings, catalog)
        trials = recorded_trials(recordings)
        missing = [p.name for p, t in trials.items() if t is None]
        executions = [t for t in trials.values() if t is not None]
        try:
            result = fit_profile(samples, catalog, executions=executions)
        except ValueError as exc:
            raise BiteaskInputError(", ".join(map(str, recordings)), str(exc)) from None
        missing = missing if executions else []
        comment = _comment(result, [p.name for p in recordings], missing)
        text = profile_to_toml(result.profile, comment)
        try:
            out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise BiteaskInputError(
                str(out), f"cannot write the profile ({exc.strerror})"
            ) from None
        # What we wrote must load: the same checks as --sim-profile.
        load_simulator_profile(catalog, out)
    except BiteaskInputError as exc:
        # One line, never wrapped: a path broken across lines cannot be copied.
        Console(stderr=True).print(
            f"[red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True
        )
        raise typer.Exit(EXIT_BAD_INPUT) from None
    if not quiet:
        _report(console, result, posterior_check(result, samples, catalog, seed))
        for line in execution_lines(result, missing):
            console.print(line, highlight=False)
        console.print(f"wrote {out}")


def register(app: typer.Typer) -> None:
    """Add the ``fit-simulator`` command to ``app``."""
    app.command("fit-simulator")(fit_simulator)


def main() -> None:
    """Run ``fit-simulator`` as its own program."""
    run_alone("fit-simulator", register)


if __name__ == "__main__":
    main()
