"""What every ``biteask`` command shares: consoles, the bad-input exit, option parsers.

Kept apart from :mod:`biteask.cli` so that command modules (``cli_study``,
``cli_fit``, ``cli_record``) can use it without importing the app they are
registered on (``python -m biteask.cli`` would otherwise import itself twice).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from biteask.backends.base import Backend
from biteask.backends.registry import (
    BackendOptions,
    backend_names,
    build_backend,
    describe_backend,
)
from biteask.backends.simulated.profile import BUILTIN_PROFILES
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog
from biteask.protocol.pipeline_rules import parse_module_rules
from biteask.protocol.run import (
    DEFAULT_SEED,
    EPSILON_GRID,
    SAMPLE_SHARING,
    TIE_BREAKS,
    ProtocolConfig,
)
from biteask.protocol.simulation import SimulationSettings
from biteask.rules import PAPER_RULES, RULE_NAMES, AlphaSchedule, Rule, resolve_rule
from biteask.rules.runtime import RuleFault
from biteask.spec import MODULES, Module
from biteask.workload import INITIAL_WORKLOAD

# Tables are laid out for 80 columns; a file or CI log gets exactly 80.
console = Console() if sys.stdout.isatty() else Console(width=80)
err_console = Console(stderr=True)

T = TypeVar("T")


#: Exit codes of ``reproduce`` and ``metrics`` (``record`` has its own, see
#: biteask.cli.record); docs/design.md "Exit codes" lists them all.
EXIT_BAD_INPUT = 2


def fail(message: str) -> NoReturn:
    # The message is user text (paths, TOML keys such as [foods.strawberry],
    # "biteask[plots]"): escape it, or rich reads the brackets as markup and
    # drops them. soft_wrap: a path in the message must stay on one line, whole.
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=EXIT_BAD_INPUT)


#: A rule that broke the run's contract (:class:`~biteask.rules.runtime.RuleFault`): a bug.
EXIT_BAD_RULE = 1


def bad_rule(fault: RuleFault) -> NoReturn:
    """Say which rule (and file) broke the run and how, in one line; exit 1."""
    err_console.print(f"[bold red]error:[/] {escape(str(fault))}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=EXIT_BAD_RULE)


def guard(action: Callable[[], T]) -> T:
    """Run ``action``; bad input (:class:`BiteaskInputError`) becomes one clear line, exit 2.

    A rule whose verdicts the run cannot use, or that writes into its inputs
    (:class:`~biteask.rules.runtime.RuleFault`), is one line naming the rule,
    its file and the problem, exit 1. Any other error, a ``ValueError`` raised
    inside a rule or a backend among them, is a bug, not bad input: it goes
    on up, and the command exits 1 with a traceback that names the file it
    came from.
    """
    try:
        return action()
    except BiteaskInputError as exc:
        fail(str(exc))
    except RuleFault as exc:
        bad_rule(exc)
    raise AssertionError("unreachable")


def simulated_banner(backend: Backend) -> None:
    """Say on stderr that a simulated backend's answers come from no real model."""
    err_console.print(
        f"[yellow]SIMULATED backend:[/] answers come from {escape(describe_backend(backend))}, "
        "not a real model."
    )


def make_backend(
    spec: str,
    catalog: FoodCatalog,
    seed: int,
    difficulty: float,
    temperature: float,
    simulator_profile: Path | None,
) -> tuple[Backend, tuple[Dish, ...] | None]:
    """Build the backend named by ``--backend`` (and the dishes it brings, if any).

    A thin call to :func:`biteask.backends.registry.build_backend`: every
    registered backend (``backend_names()``) can be named.
    """
    options = BackendOptions(catalog, seed, difficulty, temperature, simulator_profile)
    return build_backend(spec, options)


def check_simulator_knobs(difficulty: float, temperature: float) -> None:
    """``--sim-difficulty`` must be finite and >= 0, ``--sim-temperature`` finite and > 0."""
    # NaN passes every comparison test, so finiteness is checked first.
    if not math.isfinite(difficulty) or difficulty < 0:
        raise BiteaskInputError(
            "--sim-difficulty", f"must be a finite number >= 0, got {difficulty}"
        )
    if not math.isfinite(temperature) or temperature <= 0:
        raise BiteaskInputError(
            "--sim-temperature", f"must be a finite number > 0, got {temperature}"
        )


def parse_rules(text: str) -> tuple[type[Rule], ...]:
    """``--rules``: comma-separated rules, each once: built-in names or ``module:Class``.

    Each rule is imported and checked now (:func:`biteask.rules.resolve_rule`),
    so a bad one fails before the protocol runs.
    """
    rules = tuple(resolve_rule(r.strip(), "--rules") for r in text.split(",") if r.strip())
    if not rules:
        raise BiteaskInputError("--rules", "name at least one rule")
    # A rule named twice would be run twice and fill Tables I and II, the
    # decision log and the plots with duplicate rows.
    names = [rule.name for rule in rules]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise BiteaskInputError("--rules", f"rule {repeated[0]!r} is listed twice")
    return rules


def parse_epsilons(text: str | None) -> tuple[float, ...]:
    """``--epsilons``: comma-separated values in (0, 1], each once (default: the paper's grid)."""
    if text is None:
        return EPSILON_GRID
    values = []
    for part in text.split(","):
        try:
            value = float(part)
        except ValueError:
            raise BiteaskInputError("--epsilons", f"{part!r} is not a number") from None
        if not 0.0 < value <= 1.0:
            raise BiteaskInputError("--epsilons", f"epsilon must be in (0, 1], got {value}")
        if round(value, 10) in values:
            # Same reason as a repeated rule: the sweep would hold the ε twice.
            raise BiteaskInputError("--epsilons", f"epsilon {value} is listed twice")
        values.append(round(value, 10))
    return tuple(values)


def have_matplotlib() -> bool:
    """Whether the ``plots`` extra (matplotlib) is installed."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------ the protocol's options ---
# One declaration per option, shared by `reproduce` and `study`, so the two
# commands spell and explain every protocol option the same way.

RulesOption = Annotated[
    str,
    typer.Option(
        help=f"Comma-separated rules: {', '.join(RULE_NAMES)}, or a rule class of your "
        "own as module:Class (a module on the import path or in this folder, or "
        "path/to/file.py:Class)."
    ),
]
BackendOption = Annotated[
    str,
    typer.Option(
        help=f"Where answers come from: {', '.join(backend_names())} "
        "(NAME or NAME:ARGUMENT; replay:PATH reads a recording; FILE.py:FUNCTION "
        "builds a backend of your own)."
    ),
]
EpsilonsOption = Annotated[
    str | None, typer.Option(help="Comma-separated ε grid (default 0.05,0.10,…,0.50).")
]
NBatchOption = Annotated[
    int, typer.Option("--n-batch", help="Trials per timestep for Rules 1b and 2 (N_batch).")
]
MaxTimestepsOption = Annotated[
    int, typer.Option("--max-timesteps", help="Timesteps per item before it fails (T).")
]
ProfileOption = Annotated[
    str, typer.Option(help=f"User profile for the workload model: {', '.join(INITIAL_WORKLOAD)}.")
]
FoodsOption = Annotated[
    Path | None, typer.Option(help="Food catalog TOML (label vocabulary and action space).")
]
DishesOption = Annotated[
    Path | None,
    typer.Option(help="Dishes TOML (ignored with replay: the recording brings its dishes)."),
]
SimDifficultyOption = Annotated[
    float,
    typer.Option("--sim-difficulty", help="Simulator: multiply every food and dish difficulty."),
]
SimTemperatureOption = Annotated[
    float,
    typer.Option(
        "--sim-temperature", help="Simulator: multiply its temperature (< 1: more overconfident)."
    ),
]
SimProfileOption = Annotated[
    Path | None,
    typer.Option(
        "--sim-profile",
        help=f"Simulator profile: a built-in name ({', '.join(BUILTIN_PROFILES)}) or a TOML file.",
    ),
]
TieBreakOption = Annotated[
    str,
    typer.Option(
        "--tie-break",
        help="Which ε wins when several share the best nMCC and SR: "
        f"{' or '.join(TIE_BREAKS)} (the paper's Rule 2 choices follow 'smallest').",
    ),
]
SamplesOption = Annotated[
    str,
    typer.Option(
        "--samples",
        help="'shared': every rule sees the same model answers (paired comparisons); "
        "'per-rule': fresh answers for each rule, as the paper drew them.",
    ),
]
AlphaOption = Annotated[
    str,
    typer.Option(
        "--alpha",
        help="α of the conformal rules: the set holds the truth with probability ≥ 1 − α "
        "(set by you, never tuned on the calibration split).",
    ),
]
AlphaScheduleOption = Annotated[
    str | None,
    typer.Option(
        "--alpha-schedule",
        help="α(w), non-decreasing in the workload: 'W:ALPHA,…' (as '0.4:0.2'), α from "
        "workload W on; --alpha below the first W. The guarantee holds at the largest α.",
    ),
]
MemoryOption = Annotated[
    bool,
    typer.Option(
        "--memory",
        help="Remember each answer for the meal: a question answered before is not asked "
        "again (any rule; the repeat-question rate is counted either way).",
    ),
]
ModulesOption = Annotated[
    Path | None,
    typer.Option(
        "--modules",
        help="A modules file (TOML, schema biteask.modules/1): the pipeline, upstream first "
        "(default: the paper's m1, m2; see examples/three_modules.toml).",
    ),
]
# Help is rich markup: a literal bracket is escaped, or "biteask[plots]" shows as "biteask".
PlotsOption = Annotated[
    bool, typer.Option(help=f"Write plots (needs matplotlib: {escape('biteask[plots]')}).")
]
EndToEndOption = Annotated[bool, typer.Option(help="Also simulate both modules together.")]
PipelineRuleOption = Annotated[
    list[str] | None,
    typer.Option(
        "--rule",
        metavar="MODULE=NAME",
        help="Repeatable, every module once: one more end-to-end row, each module"
        " under a rule of --rules at the ε chosen for it on that module; the row is named"
        " m1=NAME+m2=NAME.",
    ),
]


def protocol_config(
    *,
    rules: str,
    epsilons: str | None,
    n_batch: int,
    max_timesteps: int,
    profile: str,
    sim_difficulty: float,
    sim_temperature: float,
    tie_break: str,
    samples: str,
    end_to_end: bool,
    seed: int = DEFAULT_SEED,
    alpha: str = "0.1",
    alpha_schedule: str | None = None,
    holdout: bool = False,
    memory: bool = False,
    modules: tuple[Module, ...] = MODULES,
    module_rules: list[str] | None = None,
) -> ProtocolConfig:
    """Check the protocol's options and build its config; bad input names the option."""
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
    return ProtocolConfig(
        rules=parse_rules(rules),
        epsilons=parse_epsilons(epsilons),
        settings=SimulationSettings(max_timesteps, n_batch),
        seed=seed,
        end_to_end=end_to_end,
        tie_break=tie_break,  # type: ignore[arg-type]
        samples=samples,  # type: ignore[arg-type]
        alpha=AlphaSchedule.parse(alpha, alpha_schedule),
        holdout=holdout,
        memory=memory,
        modules=modules,
        module_rules=parse_module_rules(module_rules),
    )


def pipeline(path: Path | None, catalog: FoodCatalog) -> tuple[Module, ...]:
    """The modules of ``--modules`` (checked against ``catalog``), or the paper's m1, m2."""
    if path is None:
        return MODULES
    from biteask.formats.modules import load_modules

    return load_modules(path, catalog)


#: ``--rules``'s default: the paper's four rules.
DEFAULT_RULES = ",".join(PAPER_RULES)


def run_alone(name: str, register: Callable[[typer.Typer], None]) -> None:
    """Run one command module as its own program (``python -m biteask.cli.study study …``)."""
    app = typer.Typer(add_completion=False)

    @app.callback()
    def _root() -> None:
        # A callback keeps the command's name on the command line, as under `biteask`.
        pass

    _root.__doc__ = f"biteask {name} (stand-alone)."
    register(app)
    app()
