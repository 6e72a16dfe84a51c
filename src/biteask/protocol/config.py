"""What the protocol runs and what it gives back: :class:`ProtocolConfig`, :class:`ProtocolResult`.

Also the choice of the best ε (:func:`select_best`) and the constants of the
protocol (the paper's ε grid, the default seed, tie-breaks, sample sharing).
:mod:`biteask.protocol.run` re-exports every name here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, get_args

from biteask.calibration import CalibrationData
from biteask.errors import BiteaskInputError
from biteask.foods import Split as SplitName
from biteask.metrics import Confusion, EndToEndOutcome, FirstStep
from biteask.operating.settings import OperatingSettings
from biteask.protocol.pipeline_rules import PipelineRules, check_pipeline_rules, pipeline_name
from biteask.protocol.simulation import (
    DETECTION_CHUNK,
    DecisionTable,
    SimulationSettings,
    SplitSamples,
)
from biteask.rules import PAPER_RULES, AlphaSchedule, Rule, resolve_rule, tags_of
from biteask.rules.conformal import DEFAULT_ALPHA
from biteask.spec import MODULES, Module, Scope, Split, check_pipeline

if TYPE_CHECKING:  # the operating phase reads this module
    from biteask.protocol.operating import OperatingResult

#: The paper's ε grid: 0.05 to 0.50 in steps of 0.05.
EPSILON_GRID: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 11))
#: The default seed of a single run. It is not chosen to fit anything: one
#: seed is an example, and `biteask study` gives the spread over many.
DEFAULT_SEED = 0

Progress = Callable[[str, int], None]
#: How ties in (nMCC, SR) between ε values are broken.
TieBreak = Literal["smallest", "largest"]
TIE_BREAKS: tuple[str, ...] = get_args(TieBreak)
#: Whether rules share one draw of model answers or each get their own.
SampleSharing = Literal["shared", "per-rule"]
SAMPLE_SHARING: tuple[str, ...] = get_args(SampleSharing)
#: What names a rule: a built-in name, ``"module:Class"``, or a rule class.
RuleSpec = str | type[Rule]
#: A split in a result's keys: its plain name ("calibration", "test"). A
#: :class:`~biteask.spec.Split` equals and hashes as its name, so it finds the
#: same entry; the accessors of :class:`ProtocolResult` take either.
SplitKey = SplitName


def split_key(split: Split | str) -> SplitName:
    """The key the protocol stores for ``split``: its plain name."""
    return Split(split).value


@dataclass(frozen=True, init=False)
class ProtocolConfig:
    """What to run: rules, ε grid, T and N_batch, seed, end to end, tie-break, sampling.

    ``rules`` may name built-in rules, ``"module:Class"`` rules, or be rule
    classes; each is resolved (and checked) here. ``config.rules`` then holds
    the rules' names (what logs, tables and reports key on) and
    ``config.rule_classes`` the classes, in the same order.

    ``chunk_items``: samples are asked for in chunks of whole dishes of at
    most this many instances (memory stays flat). A split larger than this is
    answered chunk by chunk, which changes the simulator's draws for that split.

    ``alpha``: α (or the schedule α(w)) of the conformal rules. ``holdout``:
    also run every rule, at its best ε, on an independent draw of the
    calibration dishes (split ``holdout``, first-timestep metrics only;
    simulator only, see :func:`~biteask.protocol.holdout.holdout_dishes`).
    ``memory``: a question answered before in the meal (dish) is not asked
    again, the answer is used instead (:mod:`biteask.protocol.answer_memory`).
    ``frontier``: also run every rule with a knob at every value of its grid
    on the test dishes (:mod:`biteask.protocol.frontier`; no tables).
    ``operating``: targets and methods of operating points chosen without the
    test dishes (:mod:`biteask.protocol.operating`; simulator only).
    ``module_rules``: one rule per module (module → rule, ``--rule MODULE=NAME``),
    run end to end as one more row beside the rules' own
    (:mod:`biteask.protocol.pipeline_rules`); empty: no such row.
    """

    rules: tuple[str, ...]
    epsilons: tuple[float, ...]
    settings: SimulationSettings
    seed: int
    end_to_end: bool
    tie_break: TieBreak
    samples: SampleSharing
    chunk_items: int
    rule_classes: tuple[type[Rule], ...]
    alpha: AlphaSchedule
    holdout: bool
    memory: bool
    frontier: bool
    modules: tuple[Module, ...]
    operating: OperatingSettings | None
    module_rules: PipelineRules

    def __init__(
        self,
        rules: Iterable[RuleSpec] = PAPER_RULES,
        epsilons: tuple[float, ...] = EPSILON_GRID,
        settings: SimulationSettings | None = None,
        seed: int = DEFAULT_SEED,
        end_to_end: bool = True,
        tie_break: TieBreak = "smallest",
        samples: SampleSharing = "shared",
        chunk_items: int = DETECTION_CHUNK,
        rule_classes: Iterable[type[Rule]] | None = None,
        alpha: AlphaSchedule | float = DEFAULT_ALPHA,
        holdout: bool = False,
        memory: bool = False,
        frontier: bool = False,
        modules: tuple[Module, ...] = MODULES,
        operating: OperatingSettings | None = None,
        module_rules: Mapping[str, str] | PipelineRules = (),
    ) -> None:
        # rule_classes is given back by dataclasses.replace(); users name rules in `rules`.
        specs = tuple(rules)
        classes = tuple(
            resolve_rule(r, "rules") for r in (specs if rule_classes is None else rule_classes)
        )
        names = tuple(cls.name for cls in classes)
        if rule_classes is not None and names != tuple(str(r) for r in specs):
            raise ValueError(f"rule_classes {names} do not match rules {specs}")
        values = dict(
            rules=names,
            epsilons=tuple(epsilons),
            settings=settings or SimulationSettings(),
            seed=seed,
            end_to_end=end_to_end,
            tie_break=tie_break,
            samples=samples,
            chunk_items=chunk_items,
            rule_classes=classes,
            alpha=alpha if isinstance(alpha, AlphaSchedule) else AlphaSchedule(alpha),
            holdout=holdout,
            memory=memory,
            frontier=frontier,
            modules=tuple(modules),
            operating=operating,
            module_rules=tuple(dict(module_rules).items()),
        )
        for key, value in values.items():
            object.__setattr__(self, key, value)
        self._check()

    @property
    def needs_candidates(self) -> bool:
        """Whether some rule reads the candidates' confidences (conformal sets)."""
        return any(tags_of(cls).uses_candidates for cls in self.rule_classes)

    @property
    def needs_draws(self) -> bool:
        """Whether some rule asks on the engine's seeded draws (the random reference)."""
        return any(tags_of(cls).uses_draw for cls in self.rule_classes)

    @property
    def rule_names(self) -> tuple[str, ...]:
        """The rules' names, in order (the same as ``rules``)."""
        return self.rules

    def _check(self) -> None:
        if not self.rules:
            raise BiteaskInputError("--rules", "at least one rule is needed")
        repeated = sorted({r for r in self.rules if self.rules.count(r) > 1})
        if repeated:
            raise BiteaskInputError(
                "--rules", f"rules are listed more than once: {', '.join(repeated)}"
            )
        if self.tie_break not in TIE_BREAKS:
            raise BiteaskInputError(
                "--tie-break",
                f"unknown tie-break {self.tie_break!r}; expected one of {', '.join(TIE_BREAKS)}",
            )
        if self.samples not in SAMPLE_SHARING:
            raise BiteaskInputError(
                "--samples",
                f"unknown sample sharing {self.samples!r}; "
                f"expected one of {', '.join(SAMPLE_SHARING)}",
            )
        if len(set(self.epsilons)) != len(self.epsilons):
            raise BiteaskInputError("--epsilons", "the ε grid lists a value more than once")
        if not self.epsilons:
            raise BiteaskInputError("--epsilons", "the ε grid is empty")
        for eps in self.epsilons:
            if not 0.0 < eps <= 1.0:
                raise BiteaskInputError("--epsilons", f"epsilon must be in (0, 1], got {eps}")
        if self.chunk_items < 1:
            raise BiteaskInputError("chunk_items", f"must be >= 1, got {self.chunk_items}")
        self._check_modules()
        self._check_pipeline()

    def _check_pipeline(self) -> None:
        """``--rule MODULE=NAME``: every module named, rules of ``--rules``, shared samples."""
        pairs = check_pipeline_rules(
            dict(self.module_rules), self.modules, self.rules, self.rule_classes
        )
        object.__setattr__(self, "module_rules", pairs)
        if not pairs:
            return
        if not self.end_to_end:
            raise BiteaskInputError("--rule", "a pipeline runs end to end; drop --no-end-to-end")
        if self.samples != "shared":
            # Per-rule samples give each rule its own answers; a pipeline of two
            # rules would read neither's consistently.
            raise BiteaskInputError(
                "--rule", "a pipeline of rules needs --samples shared, not per-rule"
            )

    @property
    def pipeline_names(self) -> tuple[str, ...]:
        """The pipeline row's name (``m1=A+m2=B``), or () without ``--rule``."""
        return (pipeline_name(self.module_rules),) if self.module_rules else ()

    def _check_modules(self) -> None:
        """The pipeline is a chain, and a rule that plans a bite of m1 and m2 gets just those."""
        try:
            check_pipeline(self.modules)
        except ValueError as exc:
            raise BiteaskInputError("--modules", str(exc)) from None
        if self.modules == MODULES:
            return
        names = "+".join(m.name for m in self.modules)
        for name, cls in zip(self.rules, self.rule_classes, strict=True):
            if tags_of(cls).plans_bite:
                raise BiteaskInputError(
                    "--rules", f"{name} plans a bite of m1 and m2 only, not of {names}"
                )

    def grid(self, rule: str) -> tuple[float | None, ...]:
        """The values swept for ``rule``'s knob: the ε grid for a rule that takes ε, a
        rule's own ``knob_grid`` for its own knob, one None for a rule without a knob."""
        tags = tags_of(self.rule_classes[self.rules.index(rule)])
        if tags.takes_epsilon:
            return self.epsilons
        return tuple(float(v) for v in tags.knob_grid) if tags.knob is not None else (None,)

    def knob(self, rule: str) -> str | None:
        """The name of ``rule``'s swept knob (``epsilon``, ``k``, …), None if it has none."""
        return tags_of(self.rule_classes[self.rules.index(rule)]).swept_knob


@dataclass(frozen=True)
class SweepPoint:
    """One value of the sweep and the calibration-dish result at it.

    ``epsilon`` is the value of the rule's swept knob: ε for a rule that
    takes ε, its own knob's (k, p, …) for another (``knob`` names it).
    """

    epsilon: float | None
    confusion: Confusion

    @property
    def value(self) -> float | None:
        """The knob's value (the same as ``epsilon``, under a name for any knob)."""
        return self.epsilon


@dataclass
class ProtocolResult:
    """Everything the protocol produced; tables and reports are computed from it.

    Read it through the typed accessors (:meth:`confusion`, :meth:`best`,
    :meth:`sweep_of`, :meth:`end_to_end_of`), or as the rows every report
    draws from (:func:`biteask.results.from_protocol`); the dicts keyed by
    tuples stay for the readers written against them.
    """

    backend_name: str
    backend_model: str
    simulated: bool
    config: ProtocolConfig
    calibration: CalibrationData
    #: The samples of each split (with ``samples="per-rule"``: the first rule's);
    #: empty when the run kept no tables (``keep_tables=False``).
    samples: dict[SplitKey, SplitSamples]
    #: (module, rule) → the calibration-dish result at every ε.
    sweep: dict[tuple[str, str], list[SweepPoint]]
    best_epsilon: dict[tuple[str, str], float | None]
    #: (module, rule, split) → result at the best ε.
    results: dict[tuple[str, str, SplitKey], Confusion]
    #: (rule, split) → timestep-level result of both modules together.
    end_to_end: dict[tuple[str, SplitKey], EndToEndOutcome]
    #: Every decision table (empty when the run kept no tables).
    tables: list[DecisionTable]
    #: Instances (plate image, target) per split.
    n_items: dict[SplitKey, int] = field(default_factory=dict)
    #: (scope: a module or END_TO_END, rule, split) → first-timestep decisions at the
    #: best ε (splits calibration, test and, with ``config.holdout``, holdout).
    first_step: dict[tuple[Scope, str, str], FirstStep] = field(default_factory=dict)
    #: (scope: a module or END_TO_END, rule) → (knob value, questions, SR) on the test
    #: dishes at every value of the rule's grid (``config.frontier`` only; rules with a knob).
    frontier: dict[tuple[Scope, str], tuple[tuple[float, float, float], ...]] = field(
        default_factory=dict
    )
    #: Operating points chosen without the test dishes (``config.operating`` only).
    operating: OperatingResult | None = None

    def confusion(self, module: Module | str, rule: str, split: Split | str) -> Confusion:
        """The result of ``rule`` on ``module`` and ``split``, at its best ε."""
        return self.results[(str(module), rule, split_key(split))]

    def best(self, module: Module | str, rule: str) -> float | None:
        """The ε chosen on the calibration dishes (None for a rule without ε)."""
        return self.best_epsilon[(str(module), rule)]

    def sweep_of(self, module: Module | str, rule: str) -> list[SweepPoint]:
        """The calibration-dish result of ``rule`` at every ε of its grid."""
        return self.sweep[(str(module), rule)]

    def end_to_end_of(self, rule: str, split: Split | str) -> EndToEndOutcome:
        """Both modules together under ``rule`` (each at its best ε) on ``split``."""
        return self.end_to_end[(rule, split_key(split))]


@dataclass
class Tally:
    """What a protocol run has found so far (the fields of :class:`ProtocolResult`)."""

    sweep: dict[tuple[str, str], list[SweepPoint]] = field(default_factory=dict)
    best: dict[tuple[str, str], float | None] = field(default_factory=dict)
    results: dict[tuple[str, str, SplitKey], Confusion] = field(default_factory=dict)
    end_to_end: dict[tuple[str, SplitKey], EndToEndOutcome] = field(default_factory=dict)
    tables: list[DecisionTable] = field(default_factory=list)
    samples: dict[SplitKey, SplitSamples] = field(default_factory=dict)
    n_items: dict[SplitKey, int] = field(default_factory=dict)
    first_step: dict[tuple[Scope, str, str], FirstStep] = field(default_factory=dict)
    #: (module, rule) → (knob value, test confusion) at every value (the frontier).
    frontier: dict[tuple[str, str], list[tuple[float, Confusion]]] = field(default_factory=dict)
    #: rule → (knob value, test end-to-end outcome) at every value.
    frontier_end_to_end: dict[str, list[tuple[float, EndToEndOutcome]]] = field(
        default_factory=dict
    )
    operating: OperatingResult | None = None


def select_best(points: Sequence[SweepPoint], tie_break: TieBreak = "smallest") -> SweepPoint:
    """Best ε (or knob value): highest nMCC, then highest SR, then the smallest (or largest).

    A sweep point without a value (a rule without a knob) sorts as 0.
    """
    if not points:
        raise ValueError("cannot select the best ε of an empty sweep")
    if tie_break not in TIE_BREAKS:
        raise ValueError(f"unknown tie-break {tie_break!r}; expected one of {TIE_BREAKS}")
    sign = -1.0 if tie_break == "smallest" else 1.0

    def key(point: SweepPoint) -> tuple[float, float, float]:
        c = point.confusion
        # Rounded so that floating-point noise in nMCC cannot break a real tie.
        return (round(c.nmcc, 10), round(c.success_rate, 10), sign * (point.epsilon or 0.0))

    return max(points, key=key)


def progress_steps(config: ProtocolConfig) -> int:
    """How many progress ticks :func:`~biteask.protocol.run.run_protocol` makes (a bar's total)."""
    per_module = sum(len(config.grid(r)) + 1 for r in config.rules)
    together = len(config.rules) + len(config.pipeline_names) if config.end_to_end else 0
    return 3 + len(config.modules) * per_module + together
