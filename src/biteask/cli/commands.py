"""The ``biteask`` command.

``biteask reproduce`` runs the paper's protocol and writes a report folder;
``biteask metrics`` prints the metrics of any decision log; ``biteask report``
rebuilds a report folder from a decision log; ``biteask record`` records a
real model's answers for replay.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich import box
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from biteask.backends.base import Backend
from biteask.backends.registry import backend_names
from biteask.cli.common import (
    DEFAULT_RULES,
    AlphaOption,
    AlphaScheduleOption,
    DishesOption,
    EndToEndOption,
    EpsilonsOption,
    FoodsOption,
    MaxTimestepsOption,
    MemoryOption,
    ModulesOption,
    NBatchOption,
    PipelineRuleOption,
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
    pipeline,
    protocol_config,
    simulated_banner,
)
from biteask.cli.operating_options import OperatingChoice, with_operating_options
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog, load_catalog, load_dishes
from biteask.metrics import EndToEndOutcome
from biteask.paths import check_output_dir
from biteask.protocol.run import (
    DEFAULT_SEED,
    ProtocolConfig,
    ProtocolResult,
    progress_steps,
    run_protocol,
)
from biteask.spec import Mode, Module
from biteask.workload import DecayingWorkload

if TYPE_CHECKING:
    from biteask.io.decision_log import DecisionRecord

app = typer.Typer(
    help="Decide when a robot driven by foundation models should ask its user for help.",
    no_args_is_help=True,
    add_completion=False,
)


@dataclass(frozen=True)
class _Inputs:
    """The options of ``reproduce`` that name its inputs (the rest build the config)."""

    out: Path
    seed: int
    backend: str
    foods: Path | None
    dishes: Path | None
    sim_profile: Path | None
    sim_difficulty: float
    sim_temperature: float
    profile: str
    modules: Path | None = None


def _setup(
    inputs: _Inputs,
    config_of: Callable[[tuple[Module, ...]], ProtocolConfig],
    operating: OperatingChoice | None = None,
) -> tuple[Backend, tuple[Dish, ...], FoodCatalog, ProtocolConfig, DecayingWorkload]:
    """Check every option and input file of ``reproduce``; build what the run needs."""
    # Before the run, not after it: a report folder that cannot be written
    # would otherwise throw the whole protocol run away with a traceback.
    check_output_dir(inputs.out, "--out")
    if inputs.seed < 0:
        # numpy's own message ("expected non-negative integer") names no option.
        raise BiteaskInputError("--seed", f"must be >= 0, got {inputs.seed}")
    catalog = load_catalog(inputs.foods)
    config = config_of(pipeline(inputs.modules, catalog))
    if operating is not None:
        simulated = inputs.backend.partition(":")[0] == "simulated"
        config = replace(config, operating=operating.settings(config, simulated))
    chosen, brought = make_backend(
        inputs.backend,
        catalog,
        inputs.seed,
        inputs.sim_difficulty,
        inputs.sim_temperature,
        inputs.sim_profile,
    )
    dish_list = brought if brought is not None else load_dishes(catalog, inputs.dishes)
    workload = DecayingWorkload.for_profile(inputs.profile)  # type: ignore[arg-type]
    return chosen, dish_list, catalog, config, workload


def _run(
    chosen: Backend,
    dish_list: tuple[Dish, ...],
    catalog: FoodCatalog,
    config: ProtocolConfig,
    workload: DecayingWorkload,
) -> ProtocolResult:
    """The protocol, with a progress bar on stderr."""
    if chosen.simulated:
        simulated_banner(chosen)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task("protocol", total=progress_steps(config))

        def tick(label: str, steps: int) -> None:
            bar.update(task, advance=steps, description=label)

        return guard(lambda: run_protocol(chosen, dish_list, catalog, config, workload, tick))


def _write_report(
    result: ProtocolResult, out: Path, compare_paper: bool, plots: bool
) -> list[Path]:
    from biteask.report import write_report

    try:
        written = write_report(result, out, compare_paper, plots=plots and have_matplotlib())
    except OSError as exc:
        # check_output_dir ran before the protocol, so this is rarer (a full
        # disk, a folder where tables.md should go); the tables are on screen.
        where = exc.filename or out
        fail(f"--out: cannot write the report to {where} ({exc.strerror})")
    if plots and not have_matplotlib():
        # escape: rich would read "[plots]" as a style tag and print 'biteask'.
        err_console.print(
            "[yellow]plots skipped:[/] install matplotlib with "
            + escape("pip install 'biteask[plots]'")
        )
    return written


ReproduceBackendOption = Annotated[
    str,
    typer.Option(
        help=f"Where answers come from: {', '.join(backend_names())} "
        "(NAME or NAME:ARGUMENT; replay:PATH reads a recording; FILE.py:FUNCTION "
        "builds a backend of your own)."
    ),
]
ComparePaperOption = Annotated[
    bool, typer.Option("--compare-paper", help="Show the paper's numbers beside ours.")
]


@app.command()
@with_operating_options
def reproduce(
    backend: ReproduceBackendOption = "simulated",
    out: Annotated[Path, typer.Option(help="Report folder to write.")] = Path("biteask-report"),
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = DEFAULT_SEED,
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
    compare_paper: ComparePaperOption = False,
    plots: PlotsOption = True,
    end_to_end: EndToEndOption = True,
    tie_break: TieBreakOption = "smallest",
    samples: SamplesOption = "shared",
    alpha: AlphaOption = "0.1",
    alpha_schedule: AlphaScheduleOption = None,
    memory: MemoryOption = False,
    modules: ModulesOption = None,
    rule: PipelineRuleOption = None,
    operating_choice: OperatingChoice | None = None,
) -> None:
    """Run the paper's protocol and print Tables I and II; write a report folder.

    With --target-sr, also operating points (operating.json); the tables are the same.
    """
    started = time.perf_counter()
    inputs = _Inputs(
        out, seed, backend, foods, dishes, sim_profile, sim_difficulty, sim_temperature, profile,
        modules,
    )  # fmt: skip
    built = guard(
        lambda: _setup(
            inputs,
            lambda pipeline_modules: protocol_config(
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
                seed=seed,
                alpha=alpha,
                alpha_schedule=alpha_schedule,
                memory=memory,
                modules=pipeline_modules,
                module_rules=rule,
            ),
            operating_choice or OperatingChoice(),
        )
    )
    _show_and_write(_run(*built), out, compare_paper, plots, started)


def _show_and_write(
    result: ProtocolResult, out: Path, compare_paper: bool, plots: bool, started: float
) -> None:
    """The tables on the console, the report folder, and one line saying where it is."""
    print_tables(result, compare_paper)
    written = _write_report(result, out, compare_paper, plots)
    if result.operating is not None:
        from biteask.report.operating import operating_table, write_operating

        console.print(operating_table(result.operating))
        written.append(write_operating(result.operating, out))
    names = ", ".join(p.name for p in written)
    console.print(
        f"\nReport: {escape(str(out))}/ ({names}) in {time.perf_counter() - started:.2f} s"
    )


def print_tables(result: object, compare_paper: bool) -> None:
    """Print Tables I and II with rich, laid out for 80 columns."""
    from biteask.protocol.run import ProtocolResult
    from biteask.report.console import protocol_tables

    assert isinstance(result, ProtocolResult)
    for part in protocol_tables(result, compare_paper):
        console.print(part)


def _confusion_table(records: Sequence[DecisionRecord], title: str) -> Table:
    """TP, TN, FP, FN, N_q, MCC, nMCC, SR per mode, module, rule, split and ε."""
    from biteask.io.decision_log import group_confusions

    # Names and rule/module/split strings come from the user's file: escape
    # them so that rich prints brackets in them instead of reading markup.
    # Laid out for 80 columns: no vertical rules, "e2e" for end_to_end.
    out = Table(
        title=title, box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 0), title_justify="left"
    )
    for k, name in enumerate(
        ("mode", "module", "rule", "split", "ε", "TP", "TN", "FP", "FN", "N_q", "MCC", "nMCC", "SR")
    ):
        out.add_column(name, no_wrap=True, justify="left" if k < 4 else "right")
    for key, c in group_confusions(records).items():
        out.add_row(
            "e2e" if key.mode == Mode.END_TO_END else key.mode,
            escape(key.module),
            escape(key.rule),
            escape(key.split),
            "-" if key.epsilon < 0 else f"{key.epsilon:.2f}",
            *(str(v) for v in (c.tp, c.tn, c.fp, c.fn, c.n_queries)),
            *(f"{v:.2f}" for v in (c.mcc, c.nmcc, c.success_rate)),
        )
    return out


def _end_to_end_table(outcomes: dict[tuple[str, str], EndToEndOutcome]) -> Table:
    """Timesteps, N_q, questions, successes and SR per rule and split, end to end."""
    e2e = Table(
        title="End to end: a timestep succeeds only if every module asked or was right",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        title_justify="left",
    )
    for k, name in enumerate(("rule", "split", "timesteps", "N_q", "questions", "successes", "SR")):
        e2e.add_column(name, no_wrap=True, justify="left" if k < 2 else "right")
    for (rule, split), e in outcomes.items():
        e2e.add_row(
            escape(rule),
            escape(split),
            *(str(v) for v in (e.timesteps, e.n_queries, e.questions, e.successes)),
            f"{e.success_rate:.2f}",
        )
    return e2e


@app.command()
def metrics(
    decisions: Annotated[
        Path, typer.Argument(help="A decision log (JSON Lines) written by `biteask reproduce`.")
    ],
) -> None:
    """Print TP, TN, FP, FN, N_q, MCC, nMCC and SR per module, rule, split and ε."""
    from biteask.io.decision_log import group_end_to_end, read_decision_log

    records = guard(lambda: read_decision_log(decisions))
    if any(r.simulated for r in records):
        console.print(
            "[bold yellow]SIMULATED: this log was made with biteask's built-in simulator.[/]"
        )
    console.print(_confusion_table(records, f"Metrics of {escape(decisions.name)}"))
    outcomes = guard(lambda: group_end_to_end(records, where=str(decisions)))
    if outcomes:
        console.print(_end_to_end_table(outcomes))


def _register_commands() -> None:
    # Imported here, not at the top: these modules use helpers of this one.
    from biteask.cli import export as live_export
    from biteask.cli import family, fit, record, report, serve, study
    from biteask.cli import session as live_session

    study.register(app)
    report.register(app)
    fit.register(app)
    family.register(app)
    record.register(app)
    live_session.register(app)
    live_export.register(app)
    serve.register(app)


_register_commands()


def main() -> None:
    """Entry point of the ``biteask`` script."""
    app()
