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

from biteask.outputs import BoolArray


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
        cls, queried: Sequence[BoolArray], correct: Sequence[BoolArray]
    ) -> EndToEndOutcome:
        """From each module's ``queried`` and ``correct`` arrays, paired row by row."""
        if not queried or len(queried) != len(correct):
            raise ValueError("need one queried and one correct array per module (at least one)")
        shapes = {np.shape(a) for a in (*queried, *correct)}
        if len(shapes) != 1:
            raise ValueError(f"queried and correct must have the same shape, got {sorted(shapes)}")
        q = np.array([np.asarray(a, dtype=bool) for a in queried])
        c = np.array([np.asarray(a, dtype=bool) for a in correct])
        succeeded = np.all(q | c, axis=0)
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
