"""The studies behind scripts/retry_goals.py, kept per seed, and the paired CIs they allow.

``retry_goals.py --run`` calls :func:`run_profiles`: one study per simulator
profile (the frontier of every rule with a knob is in every study), and from
each seed's metrics the curves this module keeps (:func:`seed_curves`): per
scope and rule, the (questions, SR) of each knob value on the test dishes;
``oracle`` is the thinned oracle's curve over f where the study ran it, with
``oracle_line`` the line from the baseline (random at p = 0, which never asks)
to the oracle's own point (``oracle`` itself without the thinned oracle).

The difference in questions at a target SR between two rules is paired by
seed with a bootstrap over seeds (:func:`paired_difference`): each resample
draws the seeds with replacement, the same draw for both rules; both mean
curves are read at the target exactly as the study's mean frontier is
(:func:`questions_at`), and the 2.5th and 97.5th percentiles of the
difference are the 95% CI. A resample in which either rule does not reach
the target is left out and counted (``unreached``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from biteask.protocol.run import ProtocolConfig
from biteask.rules import REFERENCE_RULES
from biteask.spec import END_TO_END, Scope
from biteask.study import StudyInfo, StudySpec, aggregate
from biteask.study.executors import ProcessExecutor
from biteask.study.runs import SeedMetrics

SCOPES = (Scope.of("m1"), Scope.of("m2"), END_TO_END)
RESAMPLES = 2000
BOOTSTRAP_SEED = 0

#: One seed's curve: (questions, SR) per knob value, in grid order.
Curve = list[tuple[float, float]]


def questions_at(questions: Sequence[float], sr: Sequence[float], target: float) -> float | None:
    """Questions where SR first reaches ``target``, points taken in order of questions.

    The same reading as ``retry_goals.questions_at`` (linear between the last
    point below and the first at or above; None if none reaches it).

    >>> questions_at([0, 4, 8], [0.4, 0.6, 0.8], 0.7)
    6.0
    """
    order = sorted(range(len(questions)), key=lambda k: questions[k])
    previous: tuple[float, float] | None = None
    for k in order:
        q, s = float(questions[k]), float(sr[k])
        if s >= target:
            if previous is None or s == previous[1]:
                return q
            q0, s0 = previous
            return q0 + (q - q0) * (target - s0) / (s - s0)
        previous = (q, s)
    return None


def seed_curves(metrics: SeedMetrics, rules: Sequence[str]) -> dict[str, dict[str, Curve]]:
    """Per scope and rule (the oracle's line included), this seed's curve on the test dishes."""
    out: dict[str, dict[str, Curve]] = {}
    for scope in SCOPES:
        if (scope, "random") not in metrics.frontier:
            continue
        curves = {
            rule: [(float(q), float(sr)) for _, q, sr in metrics.frontier[(scope, rule)]]
            for rule in rules
            if (scope, rule) in metrics.frontier
        }
        baseline = next(sr for p, _, sr in metrics.frontier[(scope, "random")] if p == 0)
        if scope.end_to_end:
            end = metrics.end_to_end[("oracle", "test")]
            oracle = (float(end.questions), float(end.success_rate))
        else:
            cell = metrics.confusions[(scope.name, "oracle", "test")]
            oracle = (float(cell.n_queries), float(cell.success_rate))
        line = [(0.0, float(baseline)), oracle]
        thinned = curves.pop("thinned_oracle", None)  # the oracle as a policy, over f
        curves["oracle"] = line if thinned is None else thinned
        if thinned is not None:
            curves["oracle_line"] = line
        out[scope.name] = curves
    return out


def paired_difference(
    mine: Sequence[Curve], theirs: Sequence[Curve], target: float, resamples: int = RESAMPLES
) -> dict[str, Any]:
    """Questions at ``target``, mine minus theirs: the mean curves' and a paired bootstrap CI."""
    a, b = np.asarray(mine, dtype=float), np.asarray(theirs, dtype=float)  # seeds x points x 2
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = rng.integers(0, len(a), size=(resamples, len(a)))

    def at(curves: np.ndarray, rows: np.ndarray | None = None) -> float | None:
        mean = curves.mean(axis=0) if rows is None else curves[rows].mean(axis=0)
        return questions_at(mean[:, 0].tolist(), mean[:, 1].tolist(), target)

    point_a, point_b = at(a), at(b)
    differences: list[float] = []
    for rows in draws:
        qa, qb = at(a, rows), at(b, rows)
        if qa is not None and qb is not None:
            differences.append(qa - qb)
    low, high = (
        (float(np.percentile(differences, 2.5)), float(np.percentile(differences, 97.5)))
        if differences
        else (None, None)
    )
    return {
        "difference": None if point_a is None or point_b is None else point_a - point_b,
        "ci_low": low,
        "ci_high": high,
        "unreached": resamples - len(differences),
        "resamples": resamples,
    }


def paired_cells(
    by_rule: dict[str, list[Curve]],
    rules: Sequence[str],
    references: Sequence[str],
    target: float,
    resamples: int = RESAMPLES,
) -> dict[str, dict[str, Any]]:
    """Per rule of ``rules``, its :func:`paired_difference` with each reference but itself."""
    return {
        rule: {
            other: paired_difference(by_rule[rule], by_rule[other], target, resamples)
            for other in references
            if other != rule and other in by_rule
        }
        for rule in rules
    }


def run_profile(
    profile: str, rules: Sequence[str], seeds: Sequence[int], workers: int
) -> dict[str, Any]:
    """One profile's study document and its per-seed curves (``seeds.<scope>.<rule>``)."""
    names = (*rules, *(r for r in REFERENCE_RULES if r not in rules))
    holdout = any(name.startswith("conformal") for name in names)
    spec = StudySpec(config=ProtocolConfig(rules=names, holdout=holdout), sim_profile=Path(profile))
    per_seed = ProcessExecutor(workers).run(spec, tuple(seeds), lambda _: None)
    curves = [seed_curves(m, names) for m in per_seed]
    by_scope = {
        scope: {rule: [c[scope][rule] for c in curves] for rule in curves[0][scope]}
        for scope in curves[0]
    }
    document = aggregate(StudyInfo(spec, tuple(seeds)), per_seed)
    return {"document": document, "seeds": by_scope}


def run_profiles(
    profiles: Sequence[str], rules: Sequence[str], seeds: Sequence[int], workers: int
) -> dict[str, Any]:
    """Every profile's :func:`run_profile`, keyed by profile."""
    return {p: run_profile(p, rules, seeds, workers) for p in profiles}


def merge_raws(raws: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The first ``--raw`` file with the other files' rules added, profile by profile.

    The files must hold the same seeds: random's per-seed curves, which every
    run has, must be equal (else the pairing by seed would be wrong).
    """
    merged = raws[0]
    for other in raws[1:]:
        for profile, part in other.get("profiles", {}).items():
            base = merged["profiles"].get(profile)
            if base is None:
                merged["profiles"][profile] = part
                continue
            for scope, by_rule in part["seeds"].items():
                if by_rule.get("random") != base["seeds"].get(scope, {}).get("random"):
                    raise ValueError(
                        f"profile {profile} {scope}: random differs between the files "
                        "(not the same seeds?)"
                    )
                frontier = base["document"]["frontier"][scope]
                for rule, curves in by_rule.items():
                    base["seeds"][scope].setdefault(rule, curves)
                    if rule in part["document"]["frontier"][scope]:
                        frontier.setdefault(rule, part["document"]["frontier"][scope][rule])
    return merged
