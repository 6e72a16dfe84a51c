"""Metrics of Section IV-A, computed from decisions only.

Per module and timestep: TP = queried and the module was wrong; TN = not
queried and right; FP = queried and right; FN = not queried and wrong.
N_q = TP + FP; SR = (TP + FP + TN) / (TP + TN + FP + FN) (a query always
succeeds); nMCC = (MCC + 1) / 2 with MCC = 0 where its denominator is 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from biteask.outputs import BoolArray, FloatArray, IntArray


@dataclass(frozen=True, slots=True)
class Confusion:
    """Counts of TP, TN, FP, FN over a set of decisions, and the metrics built on them.

    Table I, m1, test, Rule 1a of the paper:

    >>> c = Confusion(tp=2, tn=11, fp=3, fn=9)
    >>> c.n_queries, round(c.nmcc, 2), round(c.success_rate, 2)
    (5, 0.48, 0.64)
    """

    tp: int
    tn: int
    fp: int
    fn: int

    def __post_init__(self) -> None:
        for name in ("tp", "tn", "fp", "fn"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name.upper()} must be >= 0")

    @classmethod
    def from_decisions(cls, decisions: Iterable[tuple[bool, bool]]) -> Confusion:
        """Count ``(queried, correct)`` pairs."""
        tp = tn = fp = fn = 0
        for queried, correct in decisions:
            if queried:
                if correct:
                    fp += 1
                else:
                    tp += 1
            elif correct:
                tn += 1
            else:
                fn += 1
        return cls(tp=tp, tn=tn, fp=fp, fn=fn)

    @classmethod
    def from_arrays(cls, queried: BoolArray, correct: BoolArray) -> Confusion:
        """Count decisions given as two boolean arrays of equal length."""
        q = np.asarray(queried, dtype=bool)
        c = np.asarray(correct, dtype=bool)
        if q.shape != c.shape:
            raise ValueError(
                f"queried and correct must have the same shape, got {q.shape} and {c.shape}"
            )
        return cls(
            tp=int(np.sum(q & ~c)),
            tn=int(np.sum(~q & c)),
            fp=int(np.sum(q & c)),
            fn=int(np.sum(~q & ~c)),
        )

    def __add__(self, other: Confusion) -> Confusion:
        return Confusion(
            self.tp + other.tp, self.tn + other.tn, self.fp + other.fp, self.fn + other.fn
        )

    @property
    def n(self) -> int:
        """Number of decisions (timesteps)."""
        return self.tp + self.tn + self.fp + self.fn

    @property
    def n_queries(self) -> int:
        """N_q = TP + FP."""
        return self.tp + self.fp

    @property
    def mcc(self) -> float:
        """Matthews correlation coefficient; 0 where undefined."""
        denominator = (
            (self.tp + self.fp) * (self.tp + self.fn) * (self.tn + self.fp) * (self.tn + self.fn)
        )
        if denominator == 0:
            return 0.0
        return (self.tp * self.tn - self.fp * self.fn) / math.sqrt(denominator)

    @property
    def nmcc(self) -> float:
        """Normalised MCC, (MCC + 1) / 2, in [0, 1]."""
        return (self.mcc + 1.0) / 2.0

    @property
    def success_rate(self) -> float:
        """SR = (TP + FP + TN) / n; 0 for no decisions."""
        return (self.tp + self.fp + self.tn) / self.n if self.n else 0.0

    def as_dict(self) -> dict[str, float | int]:
        """The counts and metrics (rounded to 4 decimals) for reports."""
        return {
            "FP": self.fp,
            "FN": self.fn,
            "TP": self.tp,
            "TN": self.tn,
            "Nq": self.n_queries,
            "MCC": round(self.mcc, 4),
            "nMCC": round(self.nmcc, 4),
            "SR": round(self.success_rate, 4),
        }


@dataclass(frozen=True, slots=True)
class EndToEndOutcome:
    """Timestep-level outcome of both modules run together (end to end).

    At each timestep the modules decide in order. The timestep

    * **succeeds** iff *every* module either asked or was right (a module
      that stays silent and is wrong sends the item back to the plate, even
      if the other module asked);
    * **asked** iff *some* module asked; ``n_queries`` counts such timesteps;
    * ``questions`` counts the questions themselves: a timestep where both
      modules asked counts 2.

    ``confusion`` classifies timesteps by (asked, every module's own answer
    right): TP = asked and some module wrong, FP = asked though all were right,
    TN = silent and all right, FN = silent and some module wrong. Its own SR
    would count a TP as a success, which is wrong end to end (the module that
    was wrong may not be the one that asked), so the SR here is
    ``successes / timesteps``.

    Two timesteps: m1 asked and m2 was silently wrong (fails), then neither
    asked and both were right (succeeds):

    >>> import numpy as np
    >>> e = EndToEndOutcome.from_arrays(
    ...     [np.array([True, False]), np.array([False, False])],
    ...     [np.array([False, True]), np.array([False, True])],
    ... )
    >>> e.successes, e.timesteps, e.n_queries, e.questions, e.success_rate
    (1, 2, 1, 1, 0.5)
    """

    confusion: Confusion
    successes: int
    questions: int

    def __post_init__(self) -> None:
        if not 0 <= self.successes <= self.confusion.n:
            raise ValueError(f"successes must be in [0, {self.confusion.n}], got {self.successes}")
        if self.questions < self.confusion.n_queries:
            raise ValueError("questions cannot be fewer than the timesteps that had a question")

    @classmethod
    def from_arrays(
        cls,
        queried: Sequence[BoolArray],
        correct: Sequence[BoolArray],
        slipped: BoolArray | None = None,
    ) -> EndToEndOutcome:
        """From each module's ``queried`` and ``correct`` arrays, paired row by row.

        ``slipped`` marks the timesteps whose right bite the robot fumbled (no success).
        """
        if not queried or len(queried) != len(correct):
            raise ValueError("need one queried and one correct array per module (at least one)")
        shapes = {np.shape(a) for a in (*queried, *correct)}
        if len(shapes) != 1:
            raise ValueError(f"queried and correct must have the same shape, got {sorted(shapes)}")
        q = np.array([np.asarray(a, dtype=bool) for a in queried])
        c = np.array([np.asarray(a, dtype=bool) for a in correct])
        succeeded = np.all(q | c, axis=0)
        if slipped is not None:
            succeeded &= ~np.asarray(slipped, dtype=bool)
        return cls(
            confusion=Confusion.from_arrays(np.any(q, axis=0), np.all(c, axis=0)),
            successes=int(np.sum(succeeded)),
            questions=int(np.sum(q)),
        )

    @property
    def timesteps(self) -> int:
        """Number of timesteps (decisions of each module)."""
        return self.confusion.n

    @property
    def n_queries(self) -> int:
        """Timesteps that had at least one question."""
        return self.confusion.n_queries

    @property
    def success_rate(self) -> float:
        """Successful timesteps over timesteps; 0 for none."""
        return self.successes / self.timesteps if self.timesteps else 0.0

    def as_dict(self) -> dict[str, float | int]:
        """Counts and metrics (rounded to 4 decimals) for reports."""
        c = self.confusion
        return {
            "FP": c.fp,
            "FN": c.fn,
            "TP": c.tp,
            "TN": c.tn,
            "Nq": self.n_queries,
            "questions": self.questions,
            "successes": self.successes,
            "timesteps": self.timesteps,
            "SR": round(self.success_rate, 4),
        }


@dataclass(frozen=True, slots=True)
class FirstStep:
    """First-timestep decisions of one run: what a conformal guarantee speaks about.

    Later timesteps are conditioned on earlier failures (an item comes back
    only after a wrong silent answer), so only the first decision on each
    item is exchangeable with the calibration set. ``confusion`` counts them
    (end to end: asked = some module asked, right = every module right), so
    its FN are the decisions that acted alone and were wrong. ``covered`` and
    ``set_size`` are sums over the same decisions of what the rule reported
    (None for a rule that reports no prediction set; end to end, covered
    means every module's set held its truth). ``repeats`` is not about the
    first timestep: it counts the run's questions, at any timestep, about an
    item the same module had asked about before in the meal (end to end: of
    every module); see :mod:`biteask.protocol.answer_memory`.

    Ten decisions, two asked (one needlessly), one acted and was wrong, nine
    sets held the truth, twelve candidates in all:

    >>> f = FirstStep(Confusion(tp=1, tn=7, fp=1, fn=1), covered=9.0, set_size=12.0)
    >>> f.help_rate, f.autonomous_error, f.coverage, f.mean_set_size
    (0.2, 0.1, 0.9, 1.2)
    """

    confusion: Confusion
    covered: float | None = None
    set_size: float | None = None
    repeats: int = 0

    def __add__(self, other: FirstStep) -> FirstStep:
        return FirstStep(
            self.confusion + other.confusion,
            _add_optional(self.covered, other.covered),
            _add_optional(self.set_size, other.set_size),
            self.repeats + other.repeats,
        )

    @property
    def decisions(self) -> int:
        """First-timestep decisions (one per item)."""
        return self.confusion.n

    @property
    def help_rate(self) -> float:
        """The share of first decisions that asked."""
        return self.confusion.n_queries / self.decisions if self.decisions else 0.0

    @property
    def autonomous_error(self) -> float:
        """The share of first decisions that acted alone and were wrong (FN / n)."""
        return self.confusion.fn / self.decisions if self.decisions else 0.0

    @property
    def coverage(self) -> float | None:
        """The share of first decisions whose prediction set held the truth."""
        if self.covered is None or not self.decisions:
            return None
        return self.covered / self.decisions

    @property
    def mean_set_size(self) -> float | None:
        """The mean size of the prediction sets."""
        if self.set_size is None or not self.decisions:
            return None
        return self.set_size / self.decisions


def _add_optional(a: float | None, b: float | None) -> float | None:
    # A chunk with no decisions of a rule reports nothing; it adds nothing.
    if a is None:
        return b
    if b is None:
        return a
    return a + b


def asking_rates(confusion: Confusion) -> dict[str, float]:
    """IntroPlan's asking quality over every decision: overask = FP / n, overstep = FN / n.

    Overask: asked though the module's answer was right; overstep: acted
    though it was wrong. Both are shares of all decisions (0 for none).

    >>> asking_rates(Confusion(tp=2, tn=11, fp=3, fn=9))
    {'overask': 0.12, 'overstep': 0.36}
    """
    n = confusion.n
    return {
        "overask": confusion.fp / n if n else 0.0,
        "overstep": confusion.fn / n if n else 0.0,
    }


class FirstRows:
    """The engine's first-timestep rows, per stage: lanes, asked, right, reported quantities."""

    def __init__(self, n_stages: int) -> None:
        self.rows: list[list[tuple[IntArray, BoolArray, BoolArray, dict[str, FloatArray]]]] = [
            [] for _ in range(n_stages)
        ]

    def add(
        self,
        stage: int,
        lanes: IntArray,
        queried: BoolArray,
        correct: BoolArray,
        quantities: dict[str, FloatArray],
    ) -> None:
        """Stage ``stage``'s first decisions on ``lanes`` (one item position of every dish)."""
        self.rows[stage].append((lanes, queried, correct, quantities))


def first_steps(first: FirstRows, n_runs: int, n_dishes: int) -> list[tuple[FirstStep, ...]]:
    """Per run: each stage's :class:`FirstStep`, then all stages together.

    Lane ``r · n_dishes + d`` is dish d of run r, as in the engine.
    """
    stages = first.rows
    if not stages or not stages[0]:
        empty = FirstStep(Confusion(0, 0, 0, 0))
        return [(empty,) * (len(stages) + 1) for _ in range(n_runs)]
    run = np.concatenate([lanes for lanes, *_ in stages[0]]) // n_dishes
    asked = np.array([np.concatenate([r[1] for r in rows]) for rows in stages])
    right = np.array([np.concatenate([r[2] for r in rows]) for rows in stages])
    covered = np.array([_joined(rows, "covered", len(run)) for rows in stages])
    sizes = [_joined(rows, "set_size", len(run)) for rows in stages]
    # End to end: every module's set held its truth (NaN if some module has no set).
    together = [(asked.any(axis=0), right.all(axis=0), covered.prod(axis=0), None)]
    per_stage = [(asked[k], right[k], covered[k], sizes[k]) for k in range(len(stages))]
    columns = [_per_run(run, n_runs, *parts) for parts in per_stage + together]
    return [tuple(column[r] for column in columns) for r in range(n_runs)]


def _joined(
    rows: Sequence[tuple[IntArray, BoolArray, BoolArray, dict[str, FloatArray]]],
    key: str,
    n: int,
) -> FloatArray:
    if not any(key in r[3] for r in rows):
        return np.full(n, np.nan)
    return np.concatenate([r[3].get(key, np.full(len(r[0]), np.nan)) for r in rows])


def _per_run(
    run: IntArray,
    n_runs: int,
    asked: BoolArray,
    right: BoolArray,
    covered: FloatArray,
    sizes: FloatArray | None,
) -> list[FirstStep]:
    def count(mask: BoolArray) -> IntArray:
        result: IntArray = np.bincount(run[mask], minlength=n_runs)
        return result

    def total(values: FloatArray | None) -> list[float | None]:
        if values is None:
            return [None] * n_runs
        present = ~np.isnan(values)
        sums = np.bincount(run[present], weights=values[present], minlength=n_runs)
        seen = count(present)
        return [float(sums[r]) if seen[r] else None for r in range(n_runs)]

    tp, tn, fp, fn = (
        count(m) for m in (asked & ~right, ~asked & right, asked & right, ~asked & ~right)
    )
    cov, size = total(covered), total(sizes)
    return [
        FirstStep(Confusion(int(tp[r]), int(tn[r]), int(fp[r]), int(fn[r])), cov[r], size[r])
        for r in range(n_runs)
    ]


#: Equal-width confidence bins of the calibration error.
CALIBRATION_BINS = 10


def reliability_bins(
    confidence: FloatArray, correct: BoolArray, n_bins: int = CALIBRATION_BINS
) -> tuple[tuple[int, float, float], ...]:
    """Per equal-width bin of c/100 in [0, 1]: (count, sum of c/100, number right).

    Sums, not means, so that bins of many seeds add up (a pooled diagram).
    A confidence of exactly 100 falls in the last bin.

    >>> reliability_bins(np.array([95.0, 85.0, 91.0]), np.array([True, False, True]), 2)
    ((0, 0.0, 0.0), (3, 2.71, 2.0))
    """
    p = np.clip(np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=0.0) / 100.0, 0, 1)
    which = np.minimum((p * n_bins).astype(np.int64), n_bins - 1)
    count = np.bincount(which, minlength=n_bins)
    total = np.bincount(which, weights=p, minlength=n_bins)
    right = np.bincount(which, weights=np.asarray(correct, dtype=np.float64), minlength=n_bins)
    return tuple(
        (int(count[b]), round(float(total[b]), 10), float(right[b])) for b in range(n_bins)
    )


def expected_calibration_error(bins: Sequence[tuple[int, float, float]]) -> float:
    """ECE = Σ_b (n_b / n) · |accuracy_b − mean confidence_b| over the bins (0 for none).

    One bin of 3 answers at mean confidence 0.9033 with 2 right: |0.6667 − 0.9033| = 0.2367.

    >>> round(expected_calibration_error([(0, 0.0, 0.0), (3, 2.71, 2.0)]), 4)
    0.2367
    """
    n = sum(b[0] for b in bins)
    if n == 0:
        return 0.0
    return sum(abs(right - total) for count, total, right in bins if count) / n


def run_counts(
    row_lanes: list[IntArray],
    row_queried: list[list[BoolArray]],
    row_correct: list[list[BoolArray]],
    n_runs: int,
    n_dishes: int,
    row_slipped: list[BoolArray] | None = None,
) -> list[tuple[tuple[Confusion, ...], EndToEndOutcome]]:
    """Per-run confusions (one per stage) and end-to-end outcomes, from every decision.

    The engine's rows: ``row_lanes`` per step, and per stage its ``queried``
    and ``correct`` per step (lane ``r · n_dishes + d`` is dish d of run r);
    ``row_slipped`` per step, where a right bite slipped (not a success).
    """
    run = np.concatenate(row_lanes) // n_dishes if row_lanes else np.zeros(0, dtype=np.int64)
    queried = [_join_bool(q) for q in row_queried]
    correct = [_join_bool(c) for c in row_correct]

    def counts(q: BoolArray, c: BoolArray) -> IntArray:
        # Column 0: silent and wrong (FN), 1: silent and right (TN),
        # 2: asked and wrong (TP), 3: asked and right (FP).
        code = run * 4 + q.astype(np.int64) * 2 + c.astype(np.int64)
        result: IntArray = np.bincount(code, minlength=4 * n_runs).reshape(n_runs, 4)
        return result

    def confusion(row: IntArray) -> Confusion:
        return Confusion(tp=int(row[2]), tn=int(row[1]), fp=int(row[3]), fn=int(row[0]))

    per_stage = [counts(q, c) for q, c in zip(queried, correct, strict=True)]
    # End to end (EndToEndOutcome): a timestep asked if some stage asked, and
    # succeeded only if every stage asked or was right.
    q_all, c_all = np.array(queried), np.array(correct)
    together = counts(np.any(q_all, axis=0), np.all(c_all, axis=0))
    landed = (q_all | c_all).all(axis=0)
    if row_slipped is not None:
        landed &= ~_join_bool(row_slipped)
    successes = np.bincount(run[landed], minlength=n_runs)
    questions = np.bincount(run, weights=q_all.sum(axis=0), minlength=n_runs)
    return [
        (
            tuple(confusion(stage[r]) for stage in per_stage),
            EndToEndOutcome(confusion(together[r]), int(successes[r]), int(questions[r])),
        )
        for r in range(n_runs)
    ]


def _join_bool(parts: list[BoolArray]) -> BoolArray:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=bool)
