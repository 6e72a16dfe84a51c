"""Querying rules (Section III-B): given a module's outputs and the workload, ask or act.

Each rule has one verb, :meth:`decide`, which takes the module's outputs for
the current timestep (one trial for Rule 1a, a batch of N_batch trials for
Rules 1b and 2) and the predicted workload w, and returns a
:class:`Decision` carrying every quantity it used, so a log explains it.
The simulation calls the vectorised twin :meth:`decide_many` on
:class:`TimestepFeatures` of many instances at once; ``decide`` is that same
code on one instance.

* ``NeverQuery`` — the paper's baseline: never asks.
* ``AlwaysQuery`` — asks every time (an upper bound on success, the worst workload).
* ``Rule1a`` — asks iff (c* ∉ I_TopConf or c* ∈ I_SecondTopConf) and w < ε.
* ``Rule1b`` — the same with c̄*, the mean top confidence over the batch.
* ``Rule2`` — asks iff G > w·ε, G = (s+ + σ+) − (s* − σ*).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from biteask.calibration import ConfidenceIntervals, batch_statistics, gap_value, in_closed
from biteask.outputs import BoolArray, FloatArray, IntArray, ModuleOutput, OutputArrays, Vocabulary

RULE_NAMES: tuple[str, ...] = ("baseline", "always", "rule_1a", "rule_1b", "rule_2")
#: The rules of the paper's tables, in their order.
PAPER_RULES: tuple[str, ...] = ("baseline", "rule_1a", "rule_1b", "rule_2")
RULE_TITLES: dict[str, str] = {
    "baseline": "BASELINE",
    "always": "ALWAYS",
    "rule_1a": "RULE 1A",
    "rule_1b": "RULE 1B",
    "rule_2": "RULE 2",
}


@dataclass(frozen=True)
class TimestepFeatures:
    """What rules may look at for many instances in one timestep (arrays of equal length).

    ``c_star`` is the first trial's top confidence, ``c_bar_star`` the mean
    top confidence over the batch; ``s_*``/``sigma_*`` are the success-rate
    statistics of the batch against its majority token.
    """

    c_star: FloatArray
    c_bar_star: FloatArray
    s_top: FloatArray
    sigma_top: FloatArray
    s_second: FloatArray
    sigma_second: FloatArray
    top_id: IntArray
    majority_id: IntArray

    @classmethod
    def from_batch(cls, batch: OutputArrays) -> TimestepFeatures:
        """Features of trials along axis -2 of ``batch`` (shape ``(..., n_trials, k)``)."""
        stats = batch_statistics(batch)
        return cls(
            c_star=np.nan_to_num(batch.top_confidences[..., 0], nan=0.0),
            c_bar_star=stats.mean_top,
            s_top=stats.s_top,
            sigma_top=stats.sigma_top,
            s_second=stats.s_second,
            sigma_second=stats.sigma_second,
            top_id=batch.top_ids[..., 0],
            majority_id=stats.majority,
        )

    def take(self, index: IntArray | tuple[IntArray, IntArray]) -> TimestepFeatures:
        """The features at ``index`` (fancy indexing on every array)."""
        return TimestepFeatures(
            self.c_star[index],
            self.c_bar_star[index],
            self.s_top[index],
            self.sigma_top[index],
            self.s_second[index],
            self.sigma_second[index],
            self.top_id[index],
            self.majority_id[index],
        )

    @property
    def gap(self) -> FloatArray:
        """G = (s+ + σ+) − (s* − σ*) per instance (rounded against float noise)."""
        return gap_value(self.s_top, self.sigma_top, self.s_second, self.sigma_second)


@dataclass(frozen=True)
class Verdicts:
    """The vectorised result of a rule: who asks, and the quantities it used."""

    queried: BoolArray
    quantities: dict[str, FloatArray] = field(default_factory=dict)


@dataclass(frozen=True)
class Decision:
    """One decision of one rule: ask or not, and why.

    ``quantities`` holds what the rule used, among ``c_star``, ``c_bar_star``,
    ``G``, ``w`` and ``epsilon``.
    """

    rule: str
    queried: bool
    quantities: dict[str, float]


class QueryRule(Protocol):
    """A querying rule: one verb, ``decide``; ``decide_many`` is its vectorised twin."""

    @property
    def name(self) -> str:
        """The rule's name in logs and tables ("rule_1a", …)."""

    @property
    def uses_batch(self) -> bool:
        """Whether the rule looks at a batch of N_batch trials (else at one trial)."""

    @property
    def epsilon(self) -> float | None:
        """The workload threshold ε, or None for rules without one."""

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Verdicts for many instances at once."""

    def decide(self, outputs: Sequence[ModuleOutput], workload: float) -> Decision:
        """Ask or act for one instance, given its outputs this timestep and w."""


def check_epsilon(epsilon: float) -> float:
    """ε must lie in (0, 1]; returned rounded to 10 decimals (0.35, not 0.35000000000000003)."""
    if not (isinstance(epsilon, int | float) and 0.0 < float(epsilon) <= 1.0):
        raise ValueError(f"epsilon must be in (0, 1], got {epsilon!r}")
    return round(float(epsilon), 10)


class _RuleBase:
    name: ClassVar[str]
    uses_batch: ClassVar[bool] = False
    epsilon: float | None = None

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        raise NotImplementedError

    def decide(self, outputs: Sequence[ModuleOutput], workload: float) -> Decision:
        """Ask or act for one instance (the first output only, unless the rule uses a batch)."""
        if not outputs:
            raise ValueError(f"{self.name} needs at least one module output for the timestep")
        if not 0.0 <= workload <= 1.0:
            raise ValueError(f"workload must be in [0, 1], got {workload}")
        used = outputs if self.uses_batch else outputs[:1]
        arrays = OutputArrays.from_outputs(used, Vocabulary())
        features = TimestepFeatures.from_batch(
            OutputArrays(arrays.vocabulary, arrays.token_ids[None], arrays.confidences[None])
        )
        verdicts = self.decide_many(features, np.array([workload]))
        quantities = {k: float(v[0]) for k, v in verdicts.quantities.items()}
        return Decision(self.name, bool(verdicts.queried[0]), quantities)

    def _common(self, workload: FloatArray) -> dict[str, FloatArray]:
        out = {"w": workload}
        if self.epsilon is not None:
            out["epsilon"] = np.full(workload.shape, self.epsilon)
        return out


class NeverQuery(_RuleBase):
    """The paper's baseline: never ask the person.

    >>> from biteask.outputs import Candidate
    >>> NeverQuery().decide([ModuleOutput((Candidate("tofu", 30.0),))], 0.2).queried
    False
    """

    name = "baseline"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(
            np.zeros(len(workload), dtype=bool),
            {"c_star": features.c_star, **self._common(workload)},
        )


class AlwaysQuery(_RuleBase):
    """Ask every time: the best success rate at the highest workload."""

    name = "always"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(
            np.ones(len(workload), dtype=bool),
            {"c_star": features.c_star, **self._common(workload)},
        )


class Rule1a(_RuleBase):
    """Query iff (c* ∉ I_TopConf or c* ∈ I_SecondTopConf) and w < ε.

    With the paper's m1 intervals (I_TopConf = [81.11, 106.13]):

    >>> from biteask.outputs import Candidate
    >>> rule = Rule1a(ConfidenceIntervals(93.62, 12.51, 5.82, 11.66), epsilon=0.40)
    >>> rule.decide([ModuleOutput((Candidate("banana", 81.10),))], workload=0.35).queried
    True
    >>> rule.decide([ModuleOutput((Candidate("banana", 81.12),))], workload=0.35).queried
    False
    """

    name = "rule_1a"

    def __init__(self, intervals: ConfidenceIntervals, epsilon: float) -> None:
        self.intervals = intervals
        self.epsilon = check_epsilon(epsilon)

    def _confidence(self, features: TimestepFeatures) -> tuple[str, FloatArray]:
        return "c_star", features.c_star

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        key, confidence = self._confidence(features)
        atypical = ~in_closed(confidence, self.intervals.top_interval) | in_closed(
            confidence, self.intervals.second_interval
        )
        assert self.epsilon is not None
        queried = atypical & (workload < self.epsilon)
        return Verdicts(queried, {key: confidence, **self._common(workload)})


class Rule1b(Rule1a):
    """Rule 1a on c̄*, the mean top confidence over N_batch trials."""

    name = "rule_1b"
    uses_batch = True

    def _confidence(self, features: TimestepFeatures) -> tuple[str, FloatArray]:
        return "c_bar_star", features.c_bar_star


class Rule2(_RuleBase):
    """Query iff G > w·ε, with G = (s+ + σ+) − (s* − σ*) over N_batch trials.

    Eight trials agree and two disagree: s* = 0.8, σ* = 0.4, s+ = 0.2, σ+ = 0.4,
    so G = 0.6 − 0.4 = 0.2.

    >>> from biteask.outputs import Candidate
    >>> a = ModuleOutput((Candidate("skewer", 80.0), Candidate("scoop", 15.0)))
    >>> b = ModuleOutput((Candidate("scoop", 55.0), Candidate("skewer", 40.0)))
    >>> d = Rule2(epsilon=0.5).decide([a] * 8 + [b] * 2, workload=0.3)
    >>> d.queried, round(d.quantities["G"], 6)
    (True, 0.2)
    """

    name = "rule_2"
    uses_batch = True

    def __init__(self, epsilon: float) -> None:
        self.epsilon = check_epsilon(epsilon)

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        gap = features.gap
        assert self.epsilon is not None
        queried = gap > np.round(workload * self.epsilon, 12)
        return Verdicts(queried, {"G": gap, **self._common(workload)})


def make_rule(name: str, epsilon: float | None, intervals: ConfidenceIntervals | None) -> QueryRule:
    """Build a rule by name (one of :data:`RULE_NAMES`)."""
    if name == "baseline":
        return NeverQuery()
    if name == "always":
        return AlwaysQuery()
    if name in ("rule_1a", "rule_1b"):
        if intervals is None or epsilon is None:
            raise ValueError(f"{name} needs calibration intervals and epsilon")
        return Rule1a(intervals, epsilon) if name == "rule_1a" else Rule1b(intervals, epsilon)
    if name == "rule_2":
        if epsilon is None:
            raise ValueError("rule_2 needs epsilon")
        return Rule2(epsilon)
    raise ValueError(f"unknown rule {name!r}; expected one of {', '.join(RULE_NAMES)}")


def rule_takes_epsilon(name: str) -> bool:
    """Whether the rule's behaviour depends on ε (and so is swept)."""
    return name in ("rule_1a", "rule_1b", "rule_2")


@dataclass(frozen=True)
class RuleInfo:
    """How reports and plots show a rule: its name, title, colour and marker.

    ``takes_epsilon`` says whether the rule depends on ε (and so is swept).
    """

    name: str
    title: str
    colour: str
    marker: str
    takes_epsilon: bool


_COLOURS = {
    "baseline": ("grey", "s"),
    "always": ("black", "D"),
    "rule_1a": ("tab:blue", "o"),
    "rule_1b": ("tab:orange", "^"),
    "rule_2": ("tab:green", "v"),
}


def describe_rule(name: str) -> RuleInfo:
    """What reports and plots show for the rule called ``name``.

    A name no rule class is known by (a decision log of a rule defined in a
    file not imported here) is shown by its name, in black with a dot.
    """
    colour, marker = _COLOURS.get(name, ("black", "."))
    title = RULE_TITLES.get(name, name.upper().replace("_", " "))
    return RuleInfo(name, title, colour, marker, rule_takes_epsilon(name))
