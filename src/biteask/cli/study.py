"""The ``biteask study`` command (registered on the main app by :func:`register`).

``biteask study --seeds 200 --out study/`` runs the protocol of ``biteask
reproduce`` once per seed (simulator) or per bootstrap resample of a
recording's items (``--backend replay:PATH``) and writes ``study.json``,
``study.md``, ``seeds.csv``, ``calibration.csv`` and plots; see
:mod:`biteask.study` for the intervals and the schema. Seeds run on every
local core by default, or on Ray with ``--executor ray``.

``python -m biteask.cli.study study …`` runs the command without the rest of
the CLI.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from biteask.backends.registry import describe_backend
from biteask.backends.simulated.profile import (
    BUILTIN_PROFILES,
    SimulatorProfile,
    load_simulator_profile,
)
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
    run_alone,
)
from biteask.cli.family import Finish, family_profiles
from biteask.cli.operating_options import OperatingChoice, with_operating_options
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, load_catalog, load_dishes
from biteask.paths import check_output_dir
from biteask.protocol.pipeline_rules import parse_module_rules
from biteask.protocol.run import ProtocolConfig
from biteask.rules import REFERENCE_RULES, describe_rule
from biteask.study import StudyInfo, StudySpec, parse_seeds, study_json, write_study
from biteask.study.executors import EXECUTORS, make_executor
from biteask.study.profiles import PROFILES_FOLDER, combine_profiles, profiles_markdown
from biteask.study.runs import check_study_backend

ReferencesOption = Annotated[
    bool,
    typer.Option(
        "--references/--no-references",
        help="Run the references random (asks with probability p, p swept), oracle "
        "(asks exactly when the module is wrong), thinned_oracle (the oracle at a random "
        "fraction f of the wrong answers, f swept) and perfect_blame (asks a module where "
        "it was at fault at the last attempt, f swept) beside the rules, so every rule is "
        "judged against asking at random and against the best possible.",
    ),
]
HoldoutOption = Annotated[
    bool | None,
    typer.Option(
        "--holdout/--no-holdout",
        help="Also judge every rule on a fresh draw of the calibration dishes (split "
        "'holdout'); default: on when a conformal rule runs on the simulator.",
    ),
]
SeedsOption = Annotated[
    str,
    typer.Option(
        help="Seeds (or bootstrap resamples with replay): a count N for 0…N−1, "
        "or a range FIRST-LAST such as 0-199."
    ),
]
StudyBackendOption = Annotated[
    str,
    typer.Option(
        help="Where answers come from: 'simulated' (a seed per run) or 'replay:PATH' (a "
        "bootstrap over a recording's items). To study another backend, record it first "
        "(biteask record --backend …) and study the replay."
    ),
]
OutOption = Annotated[Path, typer.Option(help="Study folder to write.")]
StudySimProfileOption = Annotated[
    str | None,
    typer.Option(
        "--sim-profile",
        help=f"Simulator profile: a built-in name ({', '.join(BUILTIN_PROFILES)}; default "
        "paper) or a TOML file; several, comma-separated, run side by side; family:N "
        "(or family:PATH.toml:N) draws N profiles of a family and runs them all.",
    ),
]
WorkersOption = Annotated[
    int | None,
    typer.Option(help="Worker processes (local) or CPUs (local Ray); default: every core."),
]
ExecutorOption = Annotated[
    str,
    typer.Option(
        help=f"Where seeds run: {', '.join(EXECUTORS)} ('local': 'serial' with one worker, "
        f"else 'process', a local process pool; Ray needs {escape('biteask[ray]')})."
    ),
]
RayAddressOption = Annotated[
    str | None,
    typer.Option(
        "--ray-address", help="Ray cluster to connect to (default: RAY_ADDRESS, else a local Ray)."
    ),
]


@dataclass(frozen=True)
class StudyOptions:
    """Every option of ``biteask study`` as typed (checked by :meth:`setup`)."""

    seeds: str
    backend: str
    out: Path
    rules: str
    epsilons: str | None
    n_batch: int
    max_timesteps: int
    profile: str
    foods: Path | None
    dishes: Path | None
    sim_difficulty: float
    sim_temperature: float
    sim_profile: str | None
    tie_break: str
    samples: str
    plots: bool
    end_to_end: bool
    workers: int | None
    executor: str
    ray_address: str | None
    alpha: str = "0.1"
    alpha_schedule: str | None = None
    holdout: bool | None = None
    memory: bool = False
    references: bool = True
    modules: Path | None = None
    rule: list[str] | None = None
    operating: OperatingChoice = field(default_factory=OperatingChoice)

    def rule_list(self) -> str:
        """``--rules``, with the references after the rules when they are on (each once)."""
        if not self.references:
            return self.rules
        named = [part.strip() for part in self.rules.split(",")]
        return ",".join([*named, *(r for r in REFERENCE_RULES if r not in named)])

    def setup(self) -> tuple[StudySpec, tuple[int, ...], str | None]:
        """The study's spec, its seeds, and what the backend is if it is simulated.

        Everything is checked before the first seed runs, and the backend is
        built once here so that a bad --backend or --sim-profile fails now,
        not in every worker.
        """
        check_output_dir(self.out, "--out")
        check_study_backend(self.backend)
        seed_list = parse_seeds(self.seeds)
        config = protocol_config(
            rules=self.rule_list(),
            epsilons=self.epsilons,
            n_batch=self.n_batch,
            max_timesteps=self.max_timesteps,
            profile=self.profile,
            sim_difficulty=self.sim_difficulty,
            sim_temperature=self.sim_temperature,
            tie_break=self.tie_break,
            samples=self.samples,
            end_to_end=self.end_to_end,
            alpha=self.alpha,
            alpha_schedule=self.alpha_schedule,
            memory=self.memory,
        )
        if self.workers is not None and self.workers < 1:
            raise BiteaskInputError("--workers", f"must be >= 1, got {self.workers}")
        catalog = load_catalog(self.foods)
        # --rule names the pipeline's modules, so it is checked with them.
        config = replace(
            config,
            modules=pipeline(self.modules, catalog),
            module_rules=tuple(parse_module_rules(self.rule).items()),
        )
        # Before the backend is built: a bad target is named before a bad recording.
        simulated = self.backend.partition(":")[0] == "simulated"
        config = replace(config, operating=self.operating.settings(config, simulated))
        sim_profile = None if self.sim_profile is None else Path(self.sim_profile)
        chosen, brought = make_backend(
            self.backend,
            catalog,
            seed_list[0],
            self.sim_difficulty,
            self.sim_temperature,
            sim_profile,
        )
        if brought is None:
            load_dishes(catalog, self.dishes)
        config = replace(config, holdout=self._holdout(config))
        spec = StudySpec(
            backend=self.backend,
            config=config,
            workload_profile=self.profile,
            foods=self.foods,
            dishes=self.dishes,
            sim_difficulty=self.sim_difficulty,
            sim_temperature=self.sim_temperature,
            sim_profile=sim_profile,
        )
        return spec, seed_list, describe_backend(chosen) if chosen.simulated else None

    def profile_list(self) -> list[str]:
        """The profiles of ``--sim-profile`` (comma-separated), each once; [] for the default."""
        if self.sim_profile is None:
            return []
        names = [part.strip() for part in self.sim_profile.split(",")]
        if any(not name for name in names):
            raise BiteaskInputError(
                "--sim-profile", f"an empty profile name in {self.sim_profile!r}"
            )
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise BiteaskInputError("--sim-profile", f"{repeated[0]!r} is given twice")
        if len(names) > 1 and self.backend.partition(":")[0] != "simulated":
            raise BiteaskInputError(
                "--sim-profile", f"several profiles need the simulator, not {self.backend!r}"
            )
        return names

    def _holdout(self, config: ProtocolConfig) -> bool:
        """--holdout, by default on when a conformal rule runs on the simulator.

        The holdout split draws the calibration dishes afresh, which only the
        simulator can: a recording holds one answer per image (and a replay of
        a simulator's recording presents itself as "simulated", so the
        option's own word decides).
        """
        wanted = config.needs_candidates if self.holdout is None else self.holdout
        if wanted and self.backend.partition(":")[0] != "simulated":
            if self.holdout:
                raise BiteaskInputError(
                    "--holdout", "needs the simulator (a recording cannot draw fresh images)"
                )
            return False
        return wanted


def study(
    seeds: SeedsOption = "200",
    backend: StudyBackendOption = "simulated",
    out: OutOption = Path("biteask-study"),
    rules: RulesOption = DEFAULT_RULES,
    epsilons: EpsilonsOption = None,
    n_batch: NBatchOption = 10,
    max_timesteps: MaxTimestepsOption = 5,
    profile: ProfileOption = "mobility_limited",
    foods: FoodsOption = None,
    dishes: DishesOption = None,
    sim_difficulty: SimDifficultyOption = 1.0,
    sim_temperature: SimTemperatureOption = 1.0,
    sim_profile: StudySimProfileOption = None,
    tie_break: TieBreakOption = "smallest",
    samples: SamplesOption = "shared",
    plots: PlotsOption = True,
    end_to_end: EndToEndOption = True,
    workers: WorkersOption = None,
    executor: ExecutorOption = "local",
    ray_address: RayAddressOption = None,
    alpha: AlphaOption = "0.1",
    alpha_schedule: AlphaScheduleOption = None,
    holdout: HoldoutOption = None,
    memory: MemoryOption = False,
    references: ReferencesOption = True,
    modules: ModulesOption = None,
    rule: PipelineRuleOption = None,
    operating: OperatingChoice | None = None,
) -> None:
    """Run the protocol over many seeds (or bootstrap resamples) and report the spread.

    With --rule MODULE=NAME for every module, one more end-to-end row: each module
    under its own rule.
    """
    # Every parameter is a field of StudyOptions, under its own name.
    arguments = {k: v for k, v in locals().items() if k != "operating"}
    run_study(StudyOptions(**arguments, operating=operating or OperatingChoice()))


def run_study(options: StudyOptions) -> None:
    """Check the options, run every seed, write the study folder and print its summary.

    With several ``--sim-profile`` values, each profile is a study of its own
    under ``profiles/<name>/`` and the top-level files put them side by side
    (:mod:`biteask.study.profiles`).
    """
    family = guard(
        lambda: family_profiles(options.sim_profile, options.out, options.foods, options.backend)
    )
    if family is not None:
        _run_profiles(options, family.paths, family.finish)
        return
    profiles = guard(options.profile_list)
    if len(profiles) > 1:
        _run_profiles(options, profiles)
        return
    started = time.perf_counter()
    document, names, count, over = _run_one(options)
    print_study(document)
    console.print(
        f"\nStudy: {escape(str(options.out))}/ ({names}); {count} {over} "
        f"in {time.perf_counter() - started:.2f} s"
    )


def _run_profiles(options: StudyOptions, profiles: list[str], finish: Finish | None = None) -> None:
    """One study per profile under ``profiles/<name>/``, then the side-by-side files.

    ``finish`` (a family, :mod:`biteask.cli.family`) adds to the combined document
    and study.md.
    """
    started = time.perf_counter()
    out = guard(lambda: check_output_dir(options.out, "--out"))
    catalog = guard(lambda: load_catalog(options.foods))
    loaded = {value: _load_profile(catalog, value) for value in profiles}
    named = {value: profile.name or value for value, profile in loaded.items()}
    clash = sorted({n for n in named.values() if list(named.values()).count(n) > 1})
    if clash:
        fail(f"--sim-profile: two profiles are both named {clash[0]!r}")
    documents: dict[str, dict[str, Any]] = {}
    for value, name in named.items():
        err_console.print(f"profile {escape(name)}:")
        sub = replace(options, sim_profile=value, out=out / PROFILES_FOLDER / name)
        documents[name], _, count, over = _run_one(sub)
    descriptions = {named[v]: p.description for v, p in loaded.items()}
    combined, extra = combine_profiles(documents, descriptions), ""
    if finish is not None:
        combined, extra = finish(combined)
    markdown = profiles_markdown(combined) + (f"\n{extra}" if extra else "")
    try:
        (out / "study.json").write_text(study_json(combined), encoding="utf-8")
        (out / "study.md").write_text(markdown, encoding="utf-8")
    except OSError as exc:
        fail(f"--out: cannot write the study to {exc.filename or out} ({exc.strerror})")
    for name, document in documents.items():
        console.print(f"\n[bold]profile {escape(name)}[/]: {escape(descriptions[name])}")
        print_study(document)
    console.print(
        f"\nStudy: {escape(str(out))}/ (study.json, study.md, {PROFILES_FOLDER}/"
        f"{{{','.join(documents)}}}/); {len(documents)} profiles × {count} {over} "
        f"in {time.perf_counter() - started:.2f} s"
    )


def _load_profile(catalog: FoodCatalog, value: str) -> SimulatorProfile:
    return guard(lambda: load_simulator_profile(catalog, value))


def _run_one(options: StudyOptions) -> tuple[dict[str, Any], str, int, str]:
    """Run one study and write its folder: (document, files written, seeds, their word)."""
    spec, seed_list, simulated = guard(options.setup)
    run_on = guard(lambda: make_executor(options.executor, options.workers, options.ray_address))
    over = "bootstrap resamples" if spec.bootstrap else "seeds"
    if simulated:
        err_console.print(
            f"[yellow]SIMULATED backend:[/] answers come from {escape(simulated)}, "
            "not a real model."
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
    plots = options.plots and have_matplotlib()
    out = options.out
    try:
        document, written = write_study(StudyInfo(spec, seed_list), per_seed, out, plots=plots)
    except OSError as exc:
        where = exc.filename or out
        fail(f"--out: cannot write the study to {where} ({exc.strerror})")
    if options.plots and not plots:
        err_console.print(
            "[yellow]plots skipped:[/] install matplotlib with "
            + escape("pip install 'biteask[plots]'")
        )
    return document, ", ".join(p.name for p in written), len(seed_list), over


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
    columns = ["Rule", *(f"{m} {k}" for m in document["modules"] for k in ("N_q", "SR"))]
    if document["end_to_end"]:
        columns.append("both SR" if len(document["modules"]) == 2 else "all SR")
    for k, name in enumerate(columns):
        table.add_column(name, no_wrap=True, justify="left" if k == 0 else "right")

    def sr(s: dict[str, float]) -> str:
        return f"{s['mean']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"

    for rule in document["settings"]["rules"]:
        row = [describe_rule(rule).title]
        for module in document["modules"]:
            test = document["modules"][module][rule]["test"]
            row += [f"{test['Nq']['mean']:.1f}", sr(test["SR"])]
        if document["end_to_end"]:
            row.append(sr(document["end_to_end"][rule]["test"]["SR"]))
        table.add_row(*row)
    for name, parts in document["settings"].get("module_rules", {}).items():
        # A pipeline's module cells are its rules' own (each at its ε for that module).
        row = [name]
        for module in document["modules"]:
            test = document["modules"][module][parts[module]]["test"]
            row += [f"{test['Nq']['mean']:.1f}", sr(test["SR"])]
        table.add_row(*row, sr(document["end_to_end"][name]["test"]["SR"]))
    console.print(table)


def register(app: typer.Typer) -> None:
    """Add the ``study`` command to ``app``."""
    app.command("study")(with_operating_options(study, into="operating"))


def main() -> None:
    """Run ``study`` as its own program (``python -m biteask.cli.study study …``)."""
    run_alone("study", register)


if __name__ == "__main__":  # pragma: no cover
    main()
