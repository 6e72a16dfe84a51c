"""The person's terms (``--target-sr``) and how an operating point is chosen (``--operating``).

``--target-sr m1=0.64,end_to_end=0.5`` names a target SR per scope (``m1``,
``m2``, any module of the pipeline, ``end_to_end``); ``--operating`` names
the methods, ``ltt``, ``adaptive`` or both (``ltt,adaptive``). With a target
and no method the default is :data:`DEFAULT_METHOD`, the one measured to hold
on the test dishes (``docs/rules.md``, "Operating points").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

from biteask.errors import BiteaskInputError
from biteask.operating.controller import DEFAULT_GAMMA
from biteask.operating.ltt import DEFAULT_DELTA, DEFAULT_MIX_STEPS

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "Method",
    "OperatingSettings",
    "parse_methods",
    "parse_targets",
]

Method = Literal["ltt", "adaptive"]
#: Where the adaptive controller starts: the top rung (ask most) or LTT's choice.
Start = Literal["top", "ltt"]
STARTS: tuple[Start, ...] = get_args(Start)
METHODS: tuple[Method, ...] = get_args(Method)
#: What ``--target-sr`` alone runs: the method that holds its target on the test dishes.
DEFAULT_METHOD: Method = "adaptive"
#: Rounds of the calibration dishes Learn-then-Test sees (6 dishes, 14 items a round).
DEFAULT_CALIBRATION_ROUNDS = 10
#: Rounds of the test dishes in one person's stream of meals (4 dishes, 16 items a
#: round): 20 rounds are 80 meals, about 420 decisions of m1.
DEFAULT_STREAM_ROUNDS = 20
#: Items of the large holdout, a fresh draw of the calibration dishes (0: none).
DEFAULT_HOLDOUT_ITEMS = 500


def parse_targets(text: str, scopes: Sequence[str]) -> tuple[tuple[str, float], ...]:
    """``"m1=0.64,end_to_end=0.5"`` → ``(("m1", 0.64), ("end_to_end", 0.5))``, checked.

    >>> parse_targets("m1=0.64, end_to_end=0.5", ("m1", "m2", "end_to_end"))
    (('m1', 0.64), ('end_to_end', 0.5))
    """
    out: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        scope, sep, value = part.partition("=")
        scope = scope.strip()
        if not sep or scope not in scopes:
            raise BiteaskInputError(
                "--target-sr",
                f"expected SCOPE=SR with SCOPE one of {', '.join(scopes)}, got {part!r}",
            )
        try:
            target = float(value)
        except ValueError:
            raise BiteaskInputError(
                "--target-sr", f"{scope}'s target must be a number in (0, 1), got {value.strip()!r}"
            ) from None
        if not 0.0 < target < 1.0:
            raise BiteaskInputError(
                "--target-sr", f"{scope}'s target must be in (0, 1), got {target!r}"
            )
        if scope in out:
            raise BiteaskInputError("--target-sr", f"{scope} has two targets")
        out[scope] = target
    if not out:
        raise BiteaskInputError("--target-sr", "expected at least one SCOPE=SR")
    return tuple(out.items())


def parse_methods(text: str) -> tuple[Method, ...]:
    """``"ltt,adaptive"`` → ``("ltt", "adaptive")``, checked."""
    found: list[Method] = []
    for part in (p.strip() for p in text.split(",")):
        if part not in METHODS:
            raise BiteaskInputError(
                "--operating", f"expected {' or '.join(METHODS)} (or both), got {part!r}"
            )
        if part not in found:
            found.append(part)
    return tuple(found)


@dataclass(frozen=True)
class OperatingSettings:
    """Targets, methods and the settings of each method (see the module docstring).

    ``delta``: LTT's δ; ``mix_steps``: LTT's mixes between two rungs;
    ``gamma``: the adaptive step (rungs per unit of error);
    ``calibration_rounds``: rounds of the calibration dishes LTT chooses on;
    ``stream_rounds``: rounds of the test dishes in the stream a study runs;
    ``holdout_items``: items of the large holdout (0: none);
    ``start``: where the adaptive controller starts, at LTT's choice (the
    calibration dishes' best guess) or at the top rung (asking most);
    ``budget``: questions per meal (None: no budget), run in every scope.
    """

    targets: tuple[tuple[str, float], ...]
    methods: tuple[Method, ...] = (DEFAULT_METHOD,)
    delta: float = DEFAULT_DELTA
    mix_steps: int = DEFAULT_MIX_STEPS
    gamma: float = DEFAULT_GAMMA
    calibration_rounds: int = DEFAULT_CALIBRATION_ROUNDS
    stream_rounds: int = DEFAULT_STREAM_ROUNDS
    holdout_items: int = DEFAULT_HOLDOUT_ITEMS
    start: Start = "ltt"
    budget: float | None = None

    def __post_init__(self) -> None:
        checks = (
            ("--delta", 0.0 < self.delta < 1.0, f"δ must be in (0, 1), got {self.delta}"),
            ("--gamma", self.gamma > 0.0, f"γ must be > 0, got {self.gamma}"),
            ("mix_steps", self.mix_steps >= 1, f"must be >= 1, got {self.mix_steps}"),
            (
                "--calibration-rounds",
                self.calibration_rounds >= 1,
                f"must be >= 1, got {self.calibration_rounds}",
            ),
            (
                "--stream-rounds",
                self.stream_rounds >= 1,
                f"must be >= 1, got {self.stream_rounds}",
            ),
            (
                "--holdout-items",
                self.holdout_items >= 0,
                f"must be >= 0, got {self.holdout_items}",
            ),
        )
        for name, ok, message in checks:
            if not ok:
                raise BiteaskInputError(name, message)
        if self.start not in STARTS:
            raise BiteaskInputError(
                "--adaptive-start", f"expected one of {', '.join(STARTS)}, got {self.start!r}"
            )
        if not self.methods:
            raise BiteaskInputError("--operating", "expected ltt, adaptive or both")
        if self.budget is not None and not self.budget > 0:
            raise BiteaskInputError(
                "--question-budget", f"questions per meal must be > 0, got {self.budget}"
            )
        if not self.targets and self.budget is None:
            raise BiteaskInputError("--target-sr", "expected a target (or --question-budget)")

    def target(self, scope: str) -> float | None:
        """The target SR of ``scope`` (None: no target there)."""
        return dict(self.targets).get(scope)
