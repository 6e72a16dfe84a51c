"""The options of operating points on ``reproduce`` and ``study``: the person's target and how.

``--target-sr m1=0.64,end_to_end=0.5`` sets a target SR per scope;
``--operating ltt|adaptive`` how the knob is chosen without the test dishes
(default :data:`~biteask.operating.settings.DEFAULT_METHOD`); ``--delta``,
``--gamma``, ``--stream-rounds`` and ``--holdout-items`` set the methods.
Without ``--target-sr`` nothing changes: the paper's protocol, the same bytes.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Annotated, Any

import typer

from biteask.errors import BiteaskInputError
from biteask.operating.controller import DEFAULT_GAMMA
from biteask.operating.ltt import DEFAULT_DELTA
from biteask.operating.settings import (
    DEFAULT_CALIBRATION_ROUNDS,
    DEFAULT_HOLDOUT_ITEMS,
    DEFAULT_METHOD,
    DEFAULT_STREAM_ROUNDS,
    STARTS,
    OperatingSettings,
    parse_methods,
    parse_targets,
)
from biteask.protocol.run import ProtocolConfig
from biteask.spec import END_TO_END

TargetSrOption = Annotated[
    str | None,
    typer.Option(
        "--target-sr",
        help="Target success rate per scope, SCOPE=SR comma-separated (scopes: the modules, "
        "e.g. m1 and m2, and end_to_end), e.g. m1=0.64,end_to_end=0.5: every rule with a "
        "knob also runs at an operating point chosen for it without the test dishes.",
    ),
]
OperatingOption = Annotated[
    str | None,
    typer.Option(
        "--operating",
        help=f"How the operating point is chosen: ltt (Learn-then-Test on calibration draws, "
        f"δ-guaranteed there), adaptive (the knob follows the target over the bites seen), "
        f"or ltt,adaptive; default with --target-sr: {DEFAULT_METHOD}.",
    ),
]
DeltaOption = Annotated[
    float,
    typer.Option("--delta", help="LTT's δ: the chance that its certified choice misses."),
]
GammaOption = Annotated[
    float,
    typer.Option("--gamma", help="The adaptive step, in knob rungs per unit of error."),
]
StreamRoundsOption = Annotated[
    int,
    typer.Option(
        "--stream-rounds",
        help="Rounds of the test dishes in one person's stream of meals (adaptive's state "
        "carries across them).",
    ),
]
CalibrationRoundsOption = Annotated[
    int,
    typer.Option(
        "--calibration-rounds",
        help="Fresh draws of the calibration dishes that LTT chooses on (14 items a round).",
    ),
]
QuestionBudgetOption = Annotated[
    float | None,
    typer.Option(
        "--question-budget",
        help="Questions per meal the person allows: every rule with a knob also runs "
        "paced to it (in every scope), and a meal that has spent it asks no more.",
    ),
]
AdaptiveStartOption = Annotated[
    str,
    typer.Option(
        "--adaptive-start",
        help="Where the adaptive knob starts: ltt (LTT's choice on the calibration draws) "
        "or top (asking the most).",
    ),
]
HoldoutItemsOption = Annotated[
    int,
    typer.Option(
        "--holdout-items",
        help="Items of the large holdout (fresh draws of the calibration dishes) that "
        "operating points are judged on beside the test dishes; 0 for none.",
    ),
]


@dataclass(frozen=True)
class OperatingChoice:
    """The operating options as typed, before they are checked against the config."""

    target_sr: str | None = None
    operating: str | None = None
    delta: float = DEFAULT_DELTA
    gamma: float = DEFAULT_GAMMA
    stream_rounds: int = DEFAULT_STREAM_ROUNDS
    calibration_rounds: int = DEFAULT_CALIBRATION_ROUNDS
    holdout_items: int = DEFAULT_HOLDOUT_ITEMS
    question_budget: float | None = None
    adaptive_start: str = "ltt"

    def settings(self, config: ProtocolConfig, simulated: bool) -> OperatingSettings | None:
        """The checked settings (None: no ``--target-sr``); bad input names the option."""
        if self.target_sr is None and self.question_budget is None:
            if self.operating is not None:
                raise BiteaskInputError("--operating", "needs --target-sr (what to aim at)")
            return None
        if not simulated:
            raise BiteaskInputError(
                "--target-sr" if self.target_sr is not None else "--question-budget",
                "operating points need the simulator: they draw the dishes afresh (a "
                "recording holds one answer per image)",
            )
        scopes = [m.name for m in config.modules]
        if config.end_to_end:
            scopes.append(END_TO_END.name)
        methods = parse_methods(self.operating) if self.operating else (DEFAULT_METHOD,)
        if self.adaptive_start not in STARTS:
            raise BiteaskInputError(
                "--adaptive-start", f"expected ltt or top, got {self.adaptive_start!r}"
            )
        return OperatingSettings(
            targets=() if self.target_sr is None else parse_targets(self.target_sr, scopes),
            methods=methods,
            delta=self.delta,
            gamma=self.gamma,
            calibration_rounds=self.calibration_rounds,
            stream_rounds=self.stream_rounds,
            holdout_items=self.holdout_items,
            start=self.adaptive_start,
            budget=self.question_budget,
        )


#: Each field of :class:`OperatingChoice` as a command-line option: its annotation.
_OPTIONS: dict[str, Any] = {
    "target_sr": TargetSrOption,
    "operating": OperatingOption,
    "delta": DeltaOption,
    "gamma": GammaOption,
    "stream_rounds": StreamRoundsOption,
    "calibration_rounds": CalibrationRoundsOption,
    "holdout_items": HoldoutItemsOption,
    "question_budget": QuestionBudgetOption,
    "adaptive_start": AdaptiveStartOption,
}


def with_operating_options(
    command: Callable[..., None], into: str = "operating_choice"
) -> Callable[..., None]:
    """``command`` (with a keyword ``into`` taking an :class:`OperatingChoice`) taking every
    operating option on the command line instead, one group for every command with them.

    The options are appended to the command's signature (typer reads it), and
    gathered back into one :class:`OperatingChoice` when it runs.
    """
    signature = inspect.signature(command)
    kept = [p for p in signature.parameters.values() if p.name != into]
    defaults = OperatingChoice()
    added = [
        inspect.Parameter(
            f.name,
            inspect.Parameter.KEYWORD_ONLY,
            default=getattr(defaults, f.name),
            annotation=_OPTIONS[f.name],
        )
        for f in fields(OperatingChoice)
    ]

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> None:
        choice = OperatingChoice(**{f.name: kwargs.pop(f.name) for f in fields(OperatingChoice)})
        command(*args, **{into: choice}, **kwargs)

    run.__signature__ = signature.replace(parameters=[*kept, *added])  # type: ignore[attr-defined]
    annotations = {k: v for k, v in command.__annotations__.items() if k != into}
    run.__annotations__ = {**annotations, **_OPTIONS}
    return run
