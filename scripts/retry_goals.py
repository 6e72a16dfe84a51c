"""The goals of issue 18 on a study folder: questions at target SRs, per rule, vs random and oracle.

    python scripts/retry_goals.py STUDY_FOLDER   # reads STUDY_FOLDER/study.json
    python scripts/retry_goals.py --run --seeds 200 --workers 2 --json scripts/retry_goals.json

``--run`` runs the studies itself, one per simulator profile (``--sim-profile``,
default all three; ``--rules``, default the history-aware rules, the references
beside them), keeps each seed's curves
(``scripts/retry_goals_paired.py``) and adds to every row the **paired** 95%
CI of the difference in questions at the target with random and with the
oracle (a bootstrap over seeds, the same draw for both rules); "fewer than
random" then uses that CI. ``--raw PATH`` keeps the studies and curves,
``--from-raw PATH`` reports on them again without running, ``--json PATH``
writes the numbers of the report.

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

Row ``oracle`` is the thinned oracle's curve over f (``frontier.<scope>.thinned_oracle``,
a policy), ``oracle_line`` the line from the baseline to the oracle's point
(``modules.<m>.oracle.test``; ``oracle`` itself in a study without the thinned
oracle). A point with no question is the baseline for every rule: the frontier
comparison skips it. A rule that never reaches the target is ``-`` (and cannot
be best). Bad input (no study.json, frontier, random): one line, exit 2.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from biteask.study.targets import TARGETS, questions_at

REFERENCES = ("random", "oracle")
#: References beside random (paired with random and the oracle); none is a candidate.
OTHER_REFERENCES = ("oracle", "oracle_line", "thinned_oracle", "perfect_blame")
#: Not candidates for "the best biteask rule".
NOT_CANDIDATES = {"random", "baseline", "always", *OTHER_REFERENCES}
DEFAULT_PROFILE = "paper"
#: What ``--run`` runs: every simulator profile, issue 18's rules (and the references).
RUN_PROFILES = "paper,paper-slips,confident-errors,informative"
RUN_RULES = (
    "ask_at_retry,rule_2+retry,expected_cost,expected_cost_bite,expected_cost_batch,"
    "expected_cost_bite_batch,"
    "conformal,conformal+retry,conformal_joint,conformal_online"
)
RATIO_GOAL = 0.6
#: The best rule's questions within this many times the thinned oracle's (issue 25).
ORACLE_GOAL = 1.3
#: The profiles where the ratio goals apply: the default, and it with the robot's slips.
RATIO_PROFILES = (DEFAULT_PROFILE, "paper-slips")
#: Named --targets: the paper's best test SRs, and issue 25's hard targets.
TARGET_SETS: dict[str, dict[str, float]] = {
    "paper": dict(TARGETS),
    "hard": {"m1": 0.80, "m2": 0.95, "end_to_end": 0.70},
}
#: SR margins over random's curve within this of 0 are ties (see above_random).
TIE = 0.001


class GoalsInputError(Exception):
    """The study folder cannot be read as the goals need it (where: problem)."""


def _mean(summary: Any, where: str) -> float:
    try:
        return float(summary["mean"])
    except (TypeError, KeyError, ValueError):
        raise GoalsInputError(f"{where}: needs a summary with a numeric 'mean'") from None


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


def _summary(v: float) -> dict[str, float]:
    return {"mean": v, "mean_ci_low": v, "mean_ci_high": v}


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
        oracle = cells["oracle"]["test"]
        key = "questions" if scope == "end_to_end" else "Nq"
        q, sr = (float(x["mean"]) for x in (oracle[key], oracle["SR"]))
        sr0 = _baseline_sr(document, cells, scope)
    except (KeyError, TypeError, ValueError, StopIteration):
        return None
    return [
        {"questions": _summary(0.0), "sr": _summary(sr0)},
        {"questions": _summary(q), "sr": _summary(sr)},
    ]


def _baseline_sr(document: dict[str, Any], cells: dict[str, Any], scope: str) -> float:
    # The baseline's mean SR; without the baseline, random's at p = 0 (it never asks).
    if "baseline" in cells:
        return float(cells["baseline"]["test"]["SR"]["mean"])
    points = document["frontier"][scope]["random"]
    return float(next(p["sr"]["mean"] for p in points if float(p["knob"]) == 0))


def scope_rows(
    frontier: dict[str, Any],
    scope: str,
    where: str,
    document: dict[str, Any] | None = None,
    targets: dict[str, float] = TARGETS,
) -> dict[str, Any]:
    """Per rule: its questions at the target (mean and CI ends) and its points."""
    curves = frontier.get(scope)
    if not isinstance(curves, dict):
        raise GoalsInputError(f"{where}: no frontier.{scope}")
    curves = dict(curves)
    line = None if document is None else oracle_curve(document, scope)
    thinned = curves.pop("thinned_oracle", None)
    if thinned is not None:  # the oracle as a policy: its curve over f
        curves["oracle"] = thinned
        curves.update({} if line is None else {"oracle_line": line})
    elif line is not None and "oracle" not in curves:
        curves["oracle"] = line
    target = targets[scope]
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

    Random's SR is read at each point's mean questions (within random's curve). A point
    with no question (the baseline) or at SR 1 is skipped. None: no point to compare.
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
    """Whether every compared point of ``rule`` lies above random's curve (or ties with it).

    Both curves meet at their ends (no question; every question), and a knob
    value that asks a hundredth of a question, or all but a hundredth, lies on
    both: a margin within :data:`TIE` of 0 is a tie there, not "below".
    """
    margin = frontier_margin(rows, rule)
    return margin is None or margin[0] > -TIE


def margin_line(rows: dict[str, Any]) -> str:
    """Every biteask rule's smallest SR margin over random's curve, and at which knob."""
    said = []
    for rule in rows:
        margin = None if rule in NOT_CANDIDATES else frontier_margin(rows, rule)
        if margin is not None:
            said.append(f"{rule} {margin[0]:+.3f} (knob {margin[1]})")
    return "\nFrontier above random's, smallest margin: " + ("; ".join(said) or "-")


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None or b == 0 else f"{a / b:.2f}"


def _paired(cell: dict[str, Any] | None) -> str:
    """A paired difference as ``+d [low, high]`` (``-`` where a rule does not reach the target)."""
    if cell is None or cell.get("difference") is None:
        return "-"
    low, high = cell.get("ci_low"), cell.get("ci_high")
    ci = "" if low is None or high is None else f" [{low:+.2f}, {high:+.2f}]"
    return f"{cell['difference']:+.2f}{ci}"


def scope_report(
    profile: str,
    scope: str,
    rows: dict[str, Any],
    paired: dict[str, Any] | None = None,
    target: float | None = None,
) -> tuple[list[str], list[str]]:
    """The lines of one profile and scope, and its goal lines.

    ``paired`` (from ``--run``): per rule, ``random`` and ``oracle``, the
    paired bootstrap difference of questions at the target
    (:func:`retry_goals_paired.paired_difference`); without it, the columns
    say ``-`` and "fewer than random" compares the two CIs unpaired.
    """
    random, oracle = rows["random"]["mean"], rows.get("oracle", {}).get("mean")
    paired = paired or {}
    target = TARGETS[scope] if target is None else target
    lines = [
        f"### {profile} · {scope} · target SR {target:.2f}",
        "| rule | questions | 95% CI | / random | / oracle | − random (paired 95% CI) "
        "| − oracle (paired 95% CI) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in rows.items():
        ci = f"[{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}]"
        mine = paired.get(name, {})
        lines.append(
            f"| {name} | {_fmt(r['mean'])} | {ci} | {_ratio(r['mean'], random)} "
            f"| {_ratio(r['mean'], oracle)} | {_paired(mine.get('random'))} "
            f"| {_paired(mine.get('oracle'))} |"
        )
    lines.append(margin_line(rows))
    best = best_rule(rows)
    if best is None:
        return lines, [f"FAIL {profile} {scope}: no biteask rule reaches SR {target:.2f}"]
    return lines, _goals(profile, scope, rows, best, paired.get(best, {}).get("random"))


def _goals(
    profile: str, scope: str, rows: dict[str, Any], best: str, paired: dict[str, Any] | None
) -> list[str]:
    """The best rule's goal lines: fewer than random; on the default profile, 0.6x, above."""
    mine, random = rows[best], rows["random"]["mean"]
    if paired is not None and paired.get("ci_high") is not None:
        fewer = paired["ci_high"] < 0
        how = f"paired CI of the difference [{paired['ci_low']:+.2f}, {paired['ci_high']:+.2f}]"
    else:
        fewer = (
            mine["ci_high"] is not None
            and rows["random"]["ci_low"] is not None
            and mine["ci_high"] < rows["random"]["ci_low"]
        )
        how = "CIs apart"
    goals = [_goal(fewer, profile, scope, f"{best} needs fewer questions than random ({how})")]
    oracle = rows.get("oracle", {}).get("mean")
    if profile in RATIO_PROFILES and oracle:
        ratio = mine["mean"] / oracle
        ok = ratio <= ORACLE_GOAL
        goals.append(
            _goal(ok, profile, scope, f"{best} at {ratio:.3f}x the oracle (goal <= {ORACLE_GOAL})")
        )
    if profile in RATIO_PROFILES:
        ratio = None if random in (None, 0) else mine["mean"] / random
        ok = ratio is not None and ratio <= RATIO_GOAL
        said = "-" if ratio is None else f"{ratio:.3f}"
        goals.append(_goal(ok, profile, scope, f"{best} at {said}x random (goal <= {RATIO_GOAL})"))
        margin = frontier_margin(rows, best)
        said = (
            ""
            if margin is None
            else f" (smallest SR margin {margin[0]:+.4f} at knob {margin[1]}; ties within {TIE:g})"
        )
        goals.append(
            _goal(
                above_random(rows, best), profile, scope, f"{best}'s frontier above random's{said}"
            )
        )
    return goals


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


def read_study(folder: Path) -> dict[str, dict[str, Any]]:
    """Each profile's document of ``folder/study.json``."""
    path = folder / "study.json"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise GoalsInputError(f"{path}: cannot be read as JSON ({exc})") from None
    if not isinstance(document, dict):
        raise GoalsInputError(f"{path}: not a JSON object")
    return profiles_of(document)


def _paired_cells(
    curves: dict[str, Any], scope: str, resamples: int, target: float
) -> dict[str, Any]:
    """Per rule (the oracle too), its paired differences with random and the oracle."""
    from retry_goals_paired import paired_cells

    by_rule = curves.get(scope, {})
    rules = [r for r in by_rule if r not in NOT_CANDIDATES or r in OTHER_REFERENCES]
    return paired_cells(by_rule, rules, REFERENCES, target, resamples)


def _summary_rows(rows: dict[str, Any], paired: dict[str, Any]) -> dict[str, Any]:
    random, oracle = rows["random"]["mean"], rows.get("oracle", {}).get("mean")
    return {
        name: {
            "questions": r["mean"],
            "ci_low": r["ci_low"],
            "ci_high": r["ci_high"],
            "ratio_random": None if r["mean"] is None or not random else r["mean"] / random,
            "ratio_oracle": None if r["mean"] is None or not oracle else r["mean"] / oracle,
            **{f"minus_{k}": v for k, v in paired.get(name, {}).items()},
        }
        for name, r in rows.items()
    }


def report(
    profiles: dict[str, dict[str, Any]],
    where: str,
    curves: dict[str, dict[str, Any]] | None = None,
    resamples: int = 2000,
    targets: dict[str, float] = TARGETS,
) -> tuple[str, dict[str, Any]]:
    """The report of each profile's study document, and its numbers as a JSON-ready dict.

    ``curves`` (``--run``): per profile, its per-seed curves, for the paired CIs;
    ``targets``: the SR per scope (the paper's, or ``--targets``).
    """
    lines: list[str] = []
    goals: list[str] = []
    numbers: dict[str, Any] = {}
    for profile, doc in profiles.items():
        frontier = doc.get("frontier")
        if not isinstance(frontier, dict):
            raise GoalsInputError(f"{where}: profile {profile} has no frontier (run random)")
        numbers[profile] = {}
        for scope, target in targets.items():
            if scope not in frontier:
                continue
            rows = scope_rows(frontier, scope, where, doc, targets)
            paired = (
                {} if curves is None else _paired_cells(curves[profile], scope, resamples, target)
            )
            part, said = scope_report(profile, scope, rows, paired, target)
            lines += [*part, ""]
            goals += said
            numbers[profile][scope] = {
                "target_sr": target,
                "best": best_rule(rows),
                "rules": _summary_rows(rows, paired),
                "goals": said,
            }
        goals += conformal_goals(profile, doc)
    text = "\n".join([*lines, "## Goals", *goals]) + "\n"
    return text, {"goals": goals, "profiles": numbers}


def _arguments(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python scripts/retry_goals.py",
        description="Issue 18's goals: questions at the target SRs against random and the oracle.",
    )
    parser.add_argument("folder", nargs="?", type=Path, help="a study folder to read")
    parser.add_argument("--run", action="store_true", help="run the studies here (paired CIs)")
    parser.add_argument("--seeds", type=int, default=200, help="seeds 0..N-1 (--run)")
    parser.add_argument("--sim-profile", default=RUN_PROFILES, help="profiles (--run)")
    parser.add_argument("--rules", default=RUN_RULES, help="rules beside the references (--run)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (--run)")
    parser.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--raw", type=Path, help="--run: keep the studies and curves here")
    parser.add_argument(
        "--from-raw", help="report on --raw files (comma-separated: their rules side by side)"
    )
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    parser.add_argument(
        "--targets",
        default="paper",
        help="'paper' (m1 0.64, m2 0.58, end to end 0.50), 'hard' (issue 25's: m1 0.80, "
        "m2 0.95, end to end 0.70) or SCOPE=SR,…",
    )
    return parser.parse_args(list(argv))


def parse_targets(text: str) -> dict[str, float]:
    """``--targets``: a named set, or SCOPE=SR pairs (bad input: GoalsInputError)."""
    if text in TARGET_SETS:
        return dict(TARGET_SETS[text])
    targets: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        scope, _, value = part.partition("=")
        try:
            sr = float(value)
        except ValueError:
            sr = float("nan")
        if scope not in TARGETS or not 0.0 < sr <= 1.0:
            raise GoalsInputError(
                f"--targets: {part!r} must be SCOPE=SR with SCOPE one of {', '.join(TARGETS)} "
                f"and 0 < SR <= 1, or one of {', '.join(TARGET_SETS)}"
            )
        targets[scope] = sr
    if not targets:
        raise GoalsInputError("--targets: give at least one SCOPE=SR")
    return targets


def _raw(args: argparse.Namespace) -> dict[str, Any]:
    """The studies with their per-seed curves: run now, or read from ``--from-raw``."""
    if args.from_raw is not None:
        raws = []
        for path in (Path(part) for part in args.from_raw.split(",")):
            try:
                raws.append(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, json.JSONDecodeError) as exc:
                raise GoalsInputError(f"{path}: cannot be read as JSON ({exc})") from None
        from retry_goals_paired import merge_raws

        try:
            return merge_raws(raws)
        except ValueError as exc:
            raise GoalsInputError(f"{args.from_raw}: {exc}") from None
    from retry_goals_paired import run_profiles

    if args.seeds < 1 or args.workers < 1:
        raise GoalsInputError("--seeds and --workers must be >= 1")
    profiles = [p.strip() for p in args.sim_profile.split(",") if p.strip()]
    rules = [r.strip() for r in args.rules.split(",") if r.strip()]
    from biteask.errors import BiteaskInputError

    try:
        ran = run_profiles(profiles, rules, range(args.seeds), args.workers)
    except BiteaskInputError as exc:
        raise GoalsInputError(str(exc)) from None
    raw = {"seeds": args.seeds, "profiles": ran}
    if args.raw is not None:
        args.raw.write_text(json.dumps(raw), encoding="utf-8")
    return raw


def main(argv: Sequence[str]) -> int:
    """Print the report (a study folder, ``--run`` or ``--from-raw``); 2 on bad input."""
    args = _arguments(argv)
    try:
        targets = parse_targets(args.targets)
        if args.run or args.from_raw is not None:
            raw = _raw(args)
            profiles = {p: v["document"] for p, v in raw["profiles"].items()}
            curves = {p: v["seeds"] for p, v in raw["profiles"].items()}
            text, numbers = report(profiles, "--run", curves, args.resamples, targets)
            numbers = {"seeds": raw["seeds"], "resamples": args.resamples, **numbers}
        elif args.folder is not None:
            where = str(args.folder / "study.json")
            text, numbers = report(read_study(args.folder), where, targets=targets)
        else:
            raise GoalsInputError("give a STUDY_FOLDER, --run or --from-raw")
    except GoalsInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    if args.json is not None:
        args.json.write_text(json.dumps(numbers, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
