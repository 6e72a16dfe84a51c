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
    _fail,
    _guard,
    _have_matplotlib,
    _parse_epsilons,
    _parse_rules,
    check_simulator_knobs,
    console,
    err_console,
    make_backend,
)
from biteask.errors import BiteaskInputError
from biteask.executors import EXECUTORS, make_executor
from biteask.experiment import SAMPLE_SHARING, TIE_BREAKS, ProtocolConfig
from biteask.foods import load_catalog, load_dishes
from biteask.paths import check_output_dir
from biteask.rules import PAPER_RULES, RULE_NAMES, RULE_TITLES
from biteask.simulation import MODULES, SimulationSettings
from biteask.study import StudyInfo, StudySpec, parse_seeds, write_study
from biteask.workload import INITIAL_WORKLOAD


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
    rules: Annotated[
        str, typer.Option(help=f"Comma-separated rules, from: {', '.join(RULE_NAMES)}.")
    ] = ",".join(PAPER_RULES),
    epsilons: Annotated[
        str | None, typer.Option(help="Comma-separated ε grid (default 0.05,0.10,…,0.50).")
    ] = None,
    n_batch: Annotated[
        int, typer.Option("--n-batch", help="Trials per timestep for Rules 1b and 2 (N_batch).")
    ] = 10,
    max_timesteps: Annotated[
        int, typer.Option("--max-timesteps", help="Timesteps per item before it fails (T).")
    ] = 5,
    profile: Annotated[
        str,
        typer.Option(help=f"User profile for the workload model: {', '.join(INITIAL_WORKLOAD)}."),
    ] = "mobility_limited",
    foods: Annotated[
        Path | None, typer.Option(help="Food catalog TOML (label vocabulary and action space).")
    ] = None,
    dishes: Annotated[
        Path | None,
        typer.Option(help="Dishes TOML (ignored with replay: the recording brings its dishes)."),
    ] = None,
    sim_difficulty: Annotated[
        float,
        typer.Option(
            "--sim-difficulty", help="Simulator: multiply every food and dish difficulty."
        ),
    ] = 1.0,
    sim_temperature: Annotated[
        float,
        typer.Option(
            "--sim-temperature",
            help="Simulator: multiply its temperature (< 1: more overconfident).",
        ),
    ] = 1.0,
    sim_profile: Annotated[
        Path | None, typer.Option("--sim-profile", help="Simulator profile TOML.")
    ] = None,
    tie_break: Annotated[
        str,
        typer.Option(
            "--tie-break",
            help=f"Which ε wins a tie in nMCC and SR: {' or '.join(TIE_BREAKS)}.",
        ),
    ] = "smallest",
    samples: Annotated[
        str,
        typer.Option(
            "--samples",
            help="'shared': every rule sees the same model answers (paired differences); "
            "'per-rule': fresh answers for each rule.",
        ),
    ] = "shared",
    plots: Annotated[
        bool, typer.Option(help="Write plots (needs matplotlib: biteask[plots]).")
    ] = True,
    end_to_end: Annotated[bool, typer.Option(help="Also simulate both modules together.")] = True,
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
        if n_batch < 1:
            raise BiteaskInputError("--n-batch", f"N_batch must be >= 1, got {n_batch}")
        if max_timesteps < 1:
            raise BiteaskInputError("--max-timesteps", f"T must be >= 1, got {max_timesteps}")
        if profile not in INITIAL_WORKLOAD:
            raise BiteaskInputError(
                "--profile",
                f"unknown profile {profile!r}; expected one of {', '.join(INITIAL_WORKLOAD)}",
            )
        check_simulator_knobs(sim_difficulty, sim_temperature)
        if tie_break not in TIE_BREAKS:
            raise BiteaskInputError(
                "--tie-break", f"expected one of {', '.join(TIE_BREAKS)}, got {tie_break!r}"
            )
        if samples not in SAMPLE_SHARING:
            raise BiteaskInputError(
                "--samples", f"expected one of {', '.join(SAMPLE_SHARING)}, got {samples!r}"
            )
        if workers is not None and workers < 1:
            raise BiteaskInputError("--workers", f"must be >= 1, got {workers}")
        catalog = load_catalog(foods)
        chosen, brought = make_backend(
            backend, catalog, seed_list[0], sim_difficulty, sim_temperature, sim_profile
        )
        if brought is None:
            load_dishes(catalog, dishes)
        config = ProtocolConfig(
            rules=_parse_rules(rules),
            epsilons=_parse_epsilons(epsilons),
            settings=SimulationSettings(max_timesteps, n_batch),
            end_to_end=end_to_end,
            tie_break=tie_break,  # type: ignore[arg-type]
            samples=samples,  # type: ignore[arg-type]
        )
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

    spec, seed_list, simulated = _guard(setup)
    run_on = _guard(lambda: make_executor(executor, workers, ray_address))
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
        per_seed = _guard(
            lambda: run_on.run(spec, seed_list, lambda n: bar.update(task, advance=n))
        )
    try:
        document, written = write_study(
            StudyInfo(spec, seed_list), per_seed, out, plots=plots and _have_matplotlib()
        )
    except OSError as exc:
        where = exc.filename or out
        _fail(f"--out: cannot write the study to {where} ({exc.strerror})")
    if plots and not _have_matplotlib():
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
    app = typer.Typer(add_completion=False)

    @app.callback()
    def _root() -> None:
        """biteask study (stand-alone)."""

    register(app)
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
