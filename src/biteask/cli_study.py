"""The ``biteask study`` command (registered on the main app by :func:`register`).

``biteask study --seeds 200 --out study/`` runs the protocol of ``biteask
reproduce`` once per seed (simulator) or per bootstrap resample of a
recording's items (``--backend replay:PATH``) and writes ``study.json``,
``study.md``, ``seeds.csv``, ``calibration.csv`` and plots; see
:mod:`biteask.study` for the intervals and the schema. Seeds run on every
local core by default, or on Ray with ``--executor ray``.

``python -m biteask.cli_study study …`` runs the command without the rest of
the CLI.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from biteask.cli_common import (
    DEFAULT_RULES,
    DishesOption,
    EndToEndOption,
    EpsilonsOption,
    FoodsOption,
    MaxTimestepsOption,
    NBatchOption,
    PlotsOption,
    ProfileOption,
    RulesOption,
    SamplesOption,
    SimDifficultyOption,
    SimProfileOption,
    SimTemperatureOption,
    TieBreakOption,
    console,
    err_console,
    fail,
    guard,
    have_matplotlib,
    make_backend,
    protocol_config,
    run_alone,
)
from biteask.errors import BiteaskInputError
from biteask.executors import EXECUTORS, make_executor
from biteask.foods import load_catalog, load_dishes
from biteask.paths import check_output_dir
from biteask.rules import RULE_TITLES
from biteask.simulation import MODULES
from biteask.study import StudyInfo, StudySpec, parse_seeds, write_study


def study(
    seeds: Annotated[
        str,
        typer.Option(
            help="Seeds (or bootstrap resamples with replay): a count N for 0…N−1, "
            "or a range FIRST-LAST such as 0-199."
        ),
    ] = "200",
    backend: Annotated[
        str,
        typer.Option(
            help="'simulated' (a seed per run) or 'replay:PATH' (a bootstrap over the "
            "recording's items)."
        ),
    ] = "simulated",
    out: Annotated[Path, typer.Option(help="Study folder to write.")] = Path("biteask-study"),
    rules: RulesOption = DEFAULT_RULES,
    epsilons: EpsilonsOption = None,
    n_batch: NBatchOption = 10,
    max_timesteps: MaxTimestepsOption = 5,
    profile: ProfileOption = "mobility_limited",
    foods: FoodsOption = None,
    dishes: DishesOption = None,
    sim_difficulty: SimDifficultyOption = 1.0,
    sim_temperature: SimTemperatureOption = 1.0,
    sim_profile: SimProfileOption = None,
    tie_break: TieBreakOption = "smallest",
    samples: SamplesOption = "shared",
    plots: PlotsOption = True,
    end_to_end: EndToEndOption = True,
    workers: Annotated[
        int | None,
        typer.Option(help="Worker processes (local) or CPUs (local Ray); default: every core."),
    ] = None,
    executor: Annotated[
        str,
        typer.Option(help=f"Where seeds run: {' or '.join(EXECUTORS)} (Ray needs biteask[ray])."),
    ] = "local",
    ray_address: Annotated[
        str | None,
        typer.Option(
            "--ray-address",
            help="Ray cluster to connect to (default: RAY_ADDRESS, else a local Ray).",
        ),
    ] = None,
) -> None:
    """Run the protocol over many seeds (or bootstrap resamples) and report the spread."""
    started = time.perf_counter()

    def setup() -> tuple[StudySpec, tuple[int, ...], bool]:
        # Everything is checked before the first seed runs, and the backend is
        # built once here so that a bad --backend or --sim-profile fails now,
        # not in every worker.
        check_output_dir(out, "--out")
        seed_list = parse_seeds(seeds)
        config = protocol_config(
            rules=rules,
            epsilons=epsilons,
            n_batch=n_batch,
            max_timesteps=max_timesteps,
            profile=profile,
            sim_difficulty=sim_difficulty,
            sim_temperature=sim_temperature,
            tie_break=tie_break,
            samples=samples,
            end_to_end=end_to_end,
        )
        if workers is not None and workers < 1:
            raise BiteaskInputError("--workers", f"must be >= 1, got {workers}")
        catalog = load_catalog(foods)
        chosen, brought = make_backend(
            backend, catalog, seed_list[0], sim_difficulty, sim_temperature, sim_profile
        )
        if brought is None:
            load_dishes(catalog, dishes)
        spec = StudySpec(
            backend=backend,
            config=config,
            workload_profile=profile,
            foods=foods,
            dishes=dishes,
            sim_difficulty=sim_difficulty,
            sim_temperature=sim_temperature,
            sim_profile=sim_profile,
        )
        return spec, seed_list, chosen.simulated

    spec, seed_list, simulated = guard(setup)
    run_on = guard(lambda: make_executor(executor, workers, ray_address))
    over = "bootstrap resamples" if spec.bootstrap else "seeds"
    if simulated:
        err_console.print(
            "[yellow]SIMULATED backend:[/] answers come from biteask's built-in VLM "
            "simulator, not a real model."
        )
    with Progress(
        TextColumn(f"study ({escape(over)})"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task("study", total=len(seed_list))
        per_seed = guard(lambda: run_on.run(spec, seed_list, lambda n: bar.update(task, advance=n)))
    try:
        document, written = write_study(
            StudyInfo(spec, seed_list), per_seed, out, plots=plots and have_matplotlib()
        )
    except OSError as exc:
        where = exc.filename or out
        fail(f"--out: cannot write the study to {where} ({exc.strerror})")
    if plots and not have_matplotlib():
        err_console.print(
            "[yellow]plots skipped:[/] install matplotlib with "
            + escape("pip install 'biteask[plots]'")
        )
    print_study(document)
    names = ", ".join(p.name for p in written)
    console.print(
        f"\nStudy: {escape(str(out))}/ ({names}); {len(seed_list)} {over} "
        f"in {time.perf_counter() - started:.2f} s"
    )


def print_study(document: dict[str, Any]) -> None:
    """Test-dish N_q (mean) and SR (mean [2.5%, 97.5%]) of every rule; fits 80 columns."""
    from biteask.report import SIMULATOR_BANNER

    if document["simulated"]:
        console.print(Text(SIMULATOR_BANNER, style="bold yellow"))
    over = "bootstrap resamples" if document["kind"] == "bootstrap" else "seeds"
    table = Table(
        title=f"Test dishes, {document['seeds']['count']} {over}: "
        "N_q mean, SR mean [2.5%, 97.5%]" + (" (SIMULATED)" if document["simulated"] else ""),
        box=box.SIMPLE_HEAD,
        title_justify="left",
        pad_edge=False,
        # The box puts one space between cells; no padding on top of it, so
        # that six columns (three of 17 characters) fit 80 columns.
        padding=0,
    )
    columns = ["Rule", "m1 N_q", "m1 SR", "m2 N_q", "m2 SR"]
    if document["end_to_end"]:
        columns.append("both SR")
    for k, name in enumerate(columns):
        table.add_column(name, no_wrap=True, justify="left" if k == 0 else "right")

    def sr(s: dict[str, float]) -> str:
        return f"{s['mean']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"

    for rule in document["settings"]["rules"]:
        row = [RULE_TITLES[rule]]
        for module in MODULES:
            test = document["modules"][module][rule]["test"]
            row += [f"{test['Nq']['mean']:.1f}", sr(test["SR"])]
        if document["end_to_end"]:
            row.append(sr(document["end_to_end"][rule]["test"]["SR"]))
        table.add_row(*row)
    console.print(table)


def register(app: typer.Typer) -> None:
    """Add the ``study`` command to ``app``."""
    app.command("study")(study)


def main() -> None:
    """Run ``study`` as its own program (``python -m biteask.cli_study study …``)."""
    run_alone("study", register)


if __name__ == "__main__":  # pragma: no cover
    main()
