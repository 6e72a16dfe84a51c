"""The options a live meal is made of, shared by ``biteask session`` and ``biteask serve``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from biteask.errors import BiteaskInputError
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources
from biteask.operating.controller import DEFAULT_GAMMA
from biteask.operating.settings import DEFAULT_METHOD, parse_methods, parse_targets
from biteask.protocol.pipeline_rules import parse_module_rules

RobotOption = Annotated[str, typer.Option(help="The robot: simulated (or rosbridge:HOST:PORT).")]
DishOption = Annotated[
    str | None, typer.Option(help="The dish to eat (default: the first test dish).")
]
ImagesOption = Annotated[
    Path | None, typer.Option(help="A folder of plate images, one bite each (a model backend).")
]
RuleM1Option = Annotated[str, typer.Option("--rule-m1", help="m1's querying rule.")]
RuleM2Option = Annotated[str, typer.Option("--rule-m2", help="m2's querying rule.")]
ModuleRuleOption = Annotated[
    list[str] | None,
    typer.Option(
        "--rule",
        help="MODULE=NAME: that module's querying rule (repeatable; m1 and m2 as --rule-m1 and"
        " --rule-m2; a module after m2 not named takes --rule-m2's rule, at --epsilon-m2).",
    ),
]
EpsilonM1Option = Annotated[str | None, typer.Option("--epsilon-m1", help="m1's ε.")]
EpsilonM2Option = Annotated[str | None, typer.Option("--epsilon-m2", help="m2's ε.")]
OutcomeOption = Annotated[
    str, typer.Option(help="Who says whether a bite was got: robot or person.")
]
SeedOption = Annotated[int, typer.Option(help="Seed of the simulator, the robot and the draws.")]
MemoryFileOption = Annotated[
    Path | None,
    typer.Option(
        "--memory-file",
        help="Remember answers across meals in this SQLite file (read at the start, appended to"
        " on every answer); implies --memory.",
    ),
]
TargetSrOption = Annotated[
    str | None,
    typer.Option(
        "--target-sr",
        help="SCOPE=S[,SCOPE=S]: steer the rule of a module (m1, m2, ...) or of every module"
        " (end_to_end) online, so that its SR on this person's bites follows S"
        " (docs/session.md, 'The operating point live').",
    ),
]
LiveOperatingOption = Annotated[
    str | None,
    typer.Option(
        "--operating",
        help="How --target-sr is followed: adaptive (the default, the only method live; ltt's"
        " fixed choice is made offline by biteask reproduce/study).",
    ),
]
QuestionBudgetOption = Annotated[
    float | None,
    typer.Option(
        "--question-budget",
        help="Questions the rules may ask in a meal: once spent, a rule that would ask acts"
        " (a question only the person can answer, when the model named nothing, is still asked).",
    ),
]
GammaOption = Annotated[
    float | None,
    typer.Option(
        "--gamma",
        help=f"The adaptive step, in knob rungs per unit of error (default {DEFAULT_GAMMA}).",
    ),
]


def operating_values(
    target_sr: str | None, operating: str | None, gamma: float | None, scopes: Sequence[str]
) -> dict[str, Any]:
    """``--target-sr``, ``--operating`` and ``--gamma`` as session settings, checked.

    ``ltt`` is refused live: its fixed choice is made offline, on calibration data.
    """
    if target_sr is None:
        for given, option in ((operating, "--operating"), (gamma, "--gamma")):
            if given is not None:
                raise BiteaskInputError(
                    option, "steers the operating point --target-sr sets; give --target-sr too"
                )
        return {}
    targets = parse_targets(target_sr, scopes)
    methods = parse_methods(operating or DEFAULT_METHOD)
    if "ltt" in methods:
        raise BiteaskInputError(
            "--operating",
            "ltt does not run live: its fixed choice is made offline, by biteask reproduce/study "
            "--target-sr ... --operating ltt; a live meal runs adaptive",
        )
    return {
        "targets": targets,
        "operating": DEFAULT_METHOD,
        "gamma": DEFAULT_GAMMA if gamma is None else gamma,
    }


def alpha_value(text: str) -> float:
    """``--alpha``'s value: a number in (0, 1) (a live session takes no schedule)."""
    try:
        alpha = float(text)
    except ValueError:
        raise BiteaskInputError("--alpha", f"{text!r} is not a number") from None
    if not 0.0 < alpha < 1.0:
        raise BiteaskInputError("--alpha", f"must be in (0, 1), got {text}")
    return alpha


def epsilon_value(text: str | None, option: str) -> float | None:
    """An ε option's value: a number, or None for ``none`` (a rule without ε)."""
    if text is None or text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise BiteaskInputError(option, f"{text!r} is not a number") from None


def module_rules(texts: list[str] | None) -> dict[str, str]:
    """``--rule MODULE=NAME`` options: module name → rule name, each module once.

    Whether the module is in the pipeline and the rule in the registry is
    checked when the session opens (:func:`~biteask.live.session_setup.build_rules`).
    The syntax is that of ``reproduce`` and ``study`` (one parser for all).
    """
    return parse_module_rules(texts)


def path_text(path: Path | None) -> str | None:
    """A path option as the log's meta keeps it."""
    return None if path is None else str(path)


def meal_settings(
    *,
    rule_m1: str,
    rule_m2: str,
    epsilon_m1: str | None,
    epsilon_m2: str | None,
    n_batch: int,
    max_timesteps: int,
    profile: str,
    outcome: str,
    seed: int,
    alpha: str = "0.1",
    memory: bool = False,
    memory_file: Path | None = None,
    rule: list[str] | None = None,
    operating: Mapping[str, Any] | None = None,
) -> SessionSettings:
    """The session settings the options say (checked when the session opens).

    ``--memory-file`` implies ``--memory``: answers from other meals are
    looked up only where this meal's are. ``--rule m1=NAME`` and ``--rule
    m2=NAME`` stand for ``--rule-m1`` and ``--rule-m2`` (and win over them).
    ``operating``: what :func:`operating_values` made of ``--target-sr``.
    """
    named = module_rules(rule)
    return SessionSettings(
        rule_m1=named.pop("m1", rule_m1),
        rule_m2=named.pop("m2", rule_m2),
        rules=tuple(named.items()),
        epsilon_m1=epsilon_value(epsilon_m1, "--epsilon-m1"),
        epsilon_m2=epsilon_value(epsilon_m2, "--epsilon-m2"),
        n_batch=n_batch,
        max_timesteps=max_timesteps,
        profile=profile,
        outcome=outcome,  # type: ignore[arg-type]
        seed=seed,
        alpha=alpha_value(alpha),
        memory=memory or memory_file is not None,
        memory_file=path_text(memory_file),
        **dict(operating or {}),
    )


#: The options of ``session`` and ``serve`` that :func:`meal_settings` reads, by name.
_MEAL_OPTIONS = (
    "rule_m1",
    "rule_m2",
    "epsilon_m1",
    "epsilon_m2",
    "n_batch",
    "max_timesteps",
    "profile",
    "outcome",
    "seed",
    "alpha",
    "memory",
    "memory_file",
    "rule",
)


def settings_of(options: Mapping[str, Any], scopes: Sequence[str]) -> SessionSettings:
    """The session settings of a command's options (by name: ``rule_m1``, …, ``target_sr``,
    ``operating``, ``gamma``, ``question_budget``); ``scopes``: what ``--target-sr`` may name."""
    operating = operating_values(
        options["target_sr"], options["operating"], options["gamma"], scopes
    )
    budget = options.get("question_budget")
    if budget is not None:
        if not budget > 0:
            raise BiteaskInputError("--question-budget", f"must be > 0, got {budget:g}")
        operating = {**operating, "question_budget": float(budget)}
    return meal_settings(**{name: options[name] for name in _MEAL_OPTIONS}, operating=operating)


def meal_sources(
    *,
    backend: str,
    robot: str,
    foods: Path | None,
    dishes: Path | None,
    dish: str | None,
    images: Path | None,
    camera: bool = False,
    modules: Path | None = None,
) -> SessionSources:
    """Where the meal's parts come from, as the options say (``--modules``: the pipeline)."""
    return SessionSources(
        backend=backend,
        robot=robot,
        foods=path_text(foods),
        dishes=path_text(dishes),
        dish=dish,
        images=path_text(images),
        camera=camera,
        modules=path_text(modules),
    )
