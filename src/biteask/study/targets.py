"""Questions a rule needs to reach a target SR along its frontier, and the targets.

The reading of ``scripts/retry_goals.py`` (issue 18's goals), here so that
``study.json``'s ``family`` section (:mod:`biteask.study.family`) reads the
same numbers: along ``frontier.<scope>.<rule>`` (points sorted by mean
questions), the questions at which the mean SR first reaches the target,
linear between the two points around it. The targets are the paper's best
test SRs, m1 0.64 and m2 0.58, and half the bites end to end (0.50).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["TARGETS", "questions_at"]

TARGETS: dict[str, float] = {"m1": 0.64, "m2": 0.58, "end_to_end": 0.50}


def questions_at(
    points: Sequence[dict[str, Any]], target: float, key: str = "mean"
) -> float | None:
    """Questions (their ``key``: mean, ci_low, ci_high) where mean SR first reaches ``target``.

    >>> curve = ((0, 0.4), (4, 0.6), (8, 0.8))
    >>> pts = [{"questions": {"mean": q}, "sr": {"mean": s}} for q, s in curve]
    >>> round(questions_at(pts, 0.7), 6)
    6.0
    >>> questions_at(pts, 0.9) is None
    True
    """
    ordered = sorted(points, key=lambda p: float(p["questions"]["mean"]))
    previous: tuple[float, float] | None = None
    for point in ordered:
        if point["questions"].get(key) is None:
            return None  # one seed: no CI of the mean
        q, sr = float(point["questions"][key]), float(point["sr"]["mean"])
        if sr >= target:
            if previous is None or sr == previous[1]:
                return q
            q0, sr0 = previous
            return q0 + (q - q0) * (target - sr0) / (sr - sr0)
        previous = (q, sr)
    return None
