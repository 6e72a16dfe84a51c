"""The goals of issue 18 on a study folder: questions at target SRs, per rule, vs random and oracle.

    python scripts/retry_goals.py STUDY_FOLDER   # reads STUDY_FOLDER/study.json

It reads ``frontier.<scope>.<rule>`` (a list of ``{knob, questions, sr}``, each
a ``{mean, ci_low, ci_high}`` summary over seeds, the rule's knob held fixed
at each value of its grid on the test dishes), per profile when the study ran
several (``profiles.<name>.frontier``). Along each frontier, points sorted by
mean questions, it interpolates linearly the questions at which the mean SR
first reaches the target: m1 0.64, m2 0.58, end to end 0.50 (the paper's best
test SRs, and half the bites end to end). It prints, per profile and scope,
every rule's questions there, the ratios to ``random`` and ``oracle``, and
whether each goal holds:

* on the default profile the best rule needs at most 0.6x random's questions;
* on every profile it needs fewer than random: the best rule's interpolated
  upper end of the 95% CI of the mean questions (``mean_ci_high``; ``ci_high``
  where a summary has no such key) below random's lower end (an unpaired,
  conservative check: the study's ``versus_random`` is the paired one);
* on the default profile the best rule's frontier lies above random's: at
  each of its points, random's mean SR at the same mean questions is lower;
* every conformal rule keeps coverage >= 1 - alpha and autonomous error <=
  alpha on holdout (``conformal.modules``, first attempts).

The oracle has no knob: its line runs from the baseline's point (no question)
to its own (``modules.<m>.oracle.test``), unless the frontier holds it. A
point with no question is the baseline for every rule, so the frontier
comparison skips it. A rule that never reaches the target is shown as ``-``
(and cannot be best).
Bad input (no study.json, no frontier, no random) is one line, exit 2.
"""

from __future__ import annotations

import itertools
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

TARGETS: dict[str, float] = {"m1": 0.64, "m2": 0.58, "end_to_end": 0.50}
REFERENCES = ("random", "oracle")
#: Not candidates for "the best biteask rule".
NOT_CANDIDATES = {"random", "oracle", "baseline", "always"}
DEFAULT_PROFILE = "paper"
RATIO_GOAL = 0.6


class GoalsInputError(Exception):
    """The study folder cannot be read as the goals need it (where: problem)."""


def _mean(summary: Any, where: str) -> float:
    try:
        return float(summary["mean"])
    except (TypeError, KeyError, ValueError):
        raise GoalsInputError(f"{where}: needs a summary with a numeric 'mean'") from None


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
        q, sr = float(point["questions"][key]), float(point["sr"]["mean"])
        if sr >= target:
            if previous is None or sr == previous[1]:
                return q
            q0, sr0 = previous
            return q0 + (q - q0) * (target - sr0) / (sr - sr0)
        previous = (q, sr)
    return None


def sr_at(points: Sequence[dict[str, Any]], questions: float) -> float | None:
    """Mean SR at ``questions`` (linear between points; None outside the curve's questions)."""
    ordered = sorted((float(p["questions"]["mean"]), float(p["sr"]["mean"])) for p in points)
    if not ordered or not ordered[0][0] <= questions <= ordered[-1][0]:
        return None
    for (q0, s0), (q1, s1) in itertools.pairwise(ordered):
        if q0 <= questions <= q1:
            return s0 if q1 == q0 else s0 + (s1 - s0) * (questions - q0) / (q1 - q0)
    return ordered[-1][1]


def profiles_of(document: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each profile's study document (one profile: the document itself)."""
    profiles = document.get("profiles")
    if isinstance(profiles, dict) and profiles:
        return {name: doc for name, doc in profiles.items() if isinstance(doc, dict)}
    name = str(document.get("settings", {}).get("sim_profile") or DEFAULT_PROFILE)
    return {name: document}


def _summary(value: float) -> dict[str, float]:
    return {"mean": value, "mean_ci_low": value, "mean_ci_high": value}


def oracle_curve(document: dict[str, Any], scope: str) -> list[dict[str, Any]] | None:
    """The oracle's line: from the baseline (no question) to the oracle's own point.

    The oracle has no knob, so it is one point of the test dishes
    (``modules.<m>.oracle.test``, ``end_to_end.oracle.test``); asking a share
    of its questions moves SR along the straight line from the baseline's.
    """
    table = document.get("end_to_end") if scope == "end_to_end" else document.get("modules", {})
    if not isinstance(table, dict):
        return None
    cells = table if scope == "end_to_end" else table.get(scope, {})
    try:
        oracle, baseline = cells["oracle"]["test"], cells["baseline"]["test"]
        key = "questions" if scope == "end_to_end" else "Nq"
        q, sr, sr0 = (float(x["mean"]) for x in (oracle[key], oracle["SR"], baseline["SR"]))
    except (KeyError, TypeError, ValueError):
        return None
    return [
        {"questions": _summary(0.0), "sr": _summary(sr0)},
        {"questions": _summary(q), "sr": _summary(sr)},
    ]


def scope_rows(
    frontier: dict[str, Any], scope: str, where: str, document: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Per rule: its questions at the target (mean and CI ends) and its points."""
    curves = frontier.get(scope)
    if not isinstance(curves, dict):
        raise GoalsInputError(f"{where}: no frontier.{scope}")
    curves = dict(curves)
    line = None if "oracle" in curves or document is None else oracle_curve(document, scope)
    if line is not None:
        curves["oracle"] = line
    target = TARGETS[scope]
    rows: dict[str, Any] = {}
    for rule, points in curves.items():
        for k, point in enumerate(points):
            _mean(point.get("questions"), f"{where}: frontier.{scope}.{rule}[{k}].questions")
            _mean(point.get("sr"), f"{where}: frontier.{scope}.{rule}[{k}].sr")
        low, high = _ci_keys(points)
        rows[rule] = {
            "points": points,
            "mean": questions_at(points, target),
            "ci_low": questions_at(points, target, low),
            "ci_high": questions_at(points, target, high),
        }
    if "random" not in rows:
        raise GoalsInputError(f"{where}: frontier.{scope} has no 'random' rule")
    return rows


def _ci_keys(points: Sequence[dict[str, Any]]) -> tuple[str, str]:
    """The CI of the mean (``mean_ci_*``) when the summaries have it, else ``ci_*``."""
    have = all("mean_ci_low" in p["questions"] for p in points)
    return ("mean_ci_low", "mean_ci_high") if have else ("ci_low", "ci_high")


def best_rule(rows: dict[str, Any]) -> str | None:
    """The candidate rule with the fewest questions at the target (None: none reaches it)."""
    reached = [(r["mean"], name) for name, r in rows.items() if name not in NOT_CANDIDATES]
    reached = [(q, name) for q, name in reached if q is not None]
    return min(reached)[1] if reached else None


def frontier_margin(rows: dict[str, Any], rule: str) -> tuple[float, Any] | None:
    """The smallest SR margin of ``rule``'s points over random's curve, and its knob.

    Random's SR is read at each point's mean questions (within random's curve).
    A point with no question is the baseline for every rule, and one at SR 1
    cannot lie above anything: both are skipped. None: no point to compare.
    """
    random_points = rows["random"]["points"]
    worst: tuple[float, Any] | None = None
    for point in rows[rule]["points"]:
        questions, sr = float(point["questions"]["mean"]), float(point["sr"]["mean"])
        theirs = sr_at(random_points, questions)
        if questions == 0 or sr >= 1.0 or theirs is None:
            continue
        if worst is None or sr - theirs < worst[0]:
            worst = (sr - theirs, point.get("knob"))
    return worst


def above_random(rows: dict[str, Any], rule: str) -> bool:
    """Whether every compared point of ``rule`` lies above random's curve."""
    margin = frontier_margin(rows, rule)
    return margin is None or margin[0] > 0


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None or b == 0 else f"{a / b:.2f}"


def scope_report(profile: str, scope: str, rows: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The lines of one profile and scope, and its goal lines."""
    random, oracle = rows["random"]["mean"], rows.get("oracle", {}).get("mean")
    lines = [
        f"### {profile} · {scope} · target SR {TARGETS[scope]:.2f}",
        "| rule | questions | 95% CI | / random | / oracle |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, r in rows.items():
        ci = f"[{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}]"
        lines.append(
            f"| {name} | {_fmt(r['mean'])} | {ci} | {_ratio(r['mean'], random)} "
            f"| {_ratio(r['mean'], oracle)} |"
        )
    best = best_rule(rows)
    goals: list[str] = []
    if best is None:
        goals.append(f"FAIL {profile} {scope}: no biteask rule reaches SR {TARGETS[scope]:.2f}")
        return lines, goals
    mine = rows[best]
    fewer = (
        mine["ci_high"] is not None
        and rows["random"]["ci_low"] is not None
        and mine["ci_high"] < rows["random"]["ci_low"]
    )
    goals.append(
        _goal(fewer, profile, scope, f"{best} needs fewer questions than random (CIs apart)")
    )
    if profile == DEFAULT_PROFILE:
        ratio = None if random in (None, 0) else mine["mean"] / random
        ok = ratio is not None and ratio <= RATIO_GOAL
        said = "-" if ratio is None else f"{ratio:.2f}"
        goals.append(_goal(ok, profile, scope, f"{best} at {said}x random (goal <= {RATIO_GOAL})"))
        margin = frontier_margin(rows, best)
        said = (
            "" if margin is None else f" (smallest SR margin {margin[0]:+.3f} at knob {margin[1]})"
        )
        goals.append(
            _goal(
                above_random(rows, best), profile, scope, f"{best}'s frontier above random's{said}"
            )
        )
    return lines, goals


def _goal(ok: bool, profile: str, scope: str, what: str) -> str:
    return f"{'PASS' if ok else 'FAIL'} {profile} {scope}: {what}"


def conformal_goals(profile: str, document: dict[str, Any]) -> list[str]:
    """The holdout guarantee of every conformal rule (first attempts)."""
    section = document.get("conformal")
    if not isinstance(section, dict):
        return []
    alpha = float(section.get("guarantee_alpha") or 0.1)
    out = []
    for module, by_rule in section.get("modules", {}).items():
        for rule, by_split in by_rule.items():
            held = by_split.get("holdout")
            if not held:
                continue
            coverage = _mean(held["coverage"], f"conformal.modules.{module}.{rule}.holdout")
            error = _mean(held["autonomous_error"], f"conformal.modules.{module}.{rule}.holdout")
            ok = coverage >= 1 - alpha and error <= alpha
            what = f"{rule} on holdout: coverage {coverage:.3f}, autonomous error {error:.3f}"
            out.append(_goal(ok, profile, module, f"{what} (alpha {alpha:g})"))
    return out


def report(folder: Path) -> str:
    """The whole report of a study folder."""
    path = folder / "study.json"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise GoalsInputError(f"{path}: cannot be read as JSON ({exc})") from None
    lines: list[str] = []
    goals: list[str] = []
    for profile, doc in profiles_of(document).items():
        frontier = doc.get("frontier")
        if not isinstance(frontier, dict):
            raise GoalsInputError(f"{path}: profile {profile} has no frontier (run random)")
        for scope in TARGETS:
            if scope not in frontier:
                continue
            rows = scope_rows(frontier, scope, str(path), doc)
            part, said = scope_report(profile, scope, rows)
            lines += [*part, ""]
            goals += said
        goals += conformal_goals(profile, doc)
    return "\n".join([*lines, "## Goals", *goals]) + "\n"


def main(argv: Sequence[str]) -> int:
    """Print the report of ``argv[0]``; 2 on bad input."""
    if len(argv) != 1:
        print("usage: python scripts/retry_goals.py STUDY_FOLDER", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(report(Path(argv[0])))
    except GoalsInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
