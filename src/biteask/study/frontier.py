"""study.json's ``frontier`` and ``versus_random``: each rule's curve, and the rules against random.

* ``frontier`` — ``knobs.<rule>`` names each rule's knob ("epsilon", "p", …);
  ``frontier.<m1|m2|end_to_end>.<rule>`` is the list of the rule's points on
  the test dishes with its knob held fixed at each value of its grid (not the
  value chosen on the calibration dishes), in grid order:
  ``{knob: value, questions: summary, sr: summary}``, each summary over seeds
  as everywhere in study.json. End to end, both modules run at the value.
* ``versus_random`` (when ``random`` runs) — per scope and rule, the rule at
  its chosen knob against random asking *at the rule's own questions*, paired
  by seed: on each seed, random's SR at the rule's questions is read off that
  seed's random curve (its points sorted by questions, equal questions
  averaged, joined linearly; random's p runs from 0, the baseline, to 1,
  always asking, so every number of questions is inside it), and
  ``sr_difference`` summarises rule SR − that SR over seeds. ``verdict`` is
  ``beats random`` when the 95% CI of the mean difference lies above 0,
  ``below random`` when below, else ``no difference``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from biteask.protocol.run import ProtocolConfig
from biteask.spec import END_TO_END, Scope
from biteask.study.runs import SeedMetrics

RANDOM = "random"
SCOPES: tuple[Scope, ...] = (Scope.of("m1"), Scope.of("m2"), END_TO_END)
#: What study.json says of the comparison with random.
VERSUS_RANDOM_NOTE = (
    "rule SR minus random's SR at the rule's own questions on the same seed (random's "
    "curve of that seed, sorted by questions, joined linearly); verdict from the 95% CI "
    "of the mean difference"
)
Summarize = Callable[[Sequence[float]], dict[str, Any]]


def _scopes(config: ProtocolConfig) -> tuple[Scope, ...]:
    return SCOPES if config.end_to_end else SCOPES[:2]


def frontier_section(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Summarize
) -> dict[str, Any]:
    """``frontier`` of study.json (empty dict: no rule has a knob, or no frontier was run)."""
    held = per_seed[0].frontier
    rules = [r for r in config.rules if any((s, r) in held for s in _scopes(config))]
    if not rules:
        return {}
    out: dict[str, Any] = {"knobs": {r: config.knob(r) for r in rules}}
    for scope in _scopes(config):
        out[scope.name] = {}
        for rule in rules:
            curves = [m.frontier[(scope, rule)] for m in per_seed]
            out[scope.name][rule] = [
                {
                    "knob": value,
                    "questions": summarize([c[k][1] for c in curves]),
                    "sr": summarize([c[k][2] for c in curves]),
                }
                for k, (value, _, _) in enumerate(curves[0])
            ]
    return out


def random_sr_at(curve: Sequence[tuple[float, float, float]], questions: float) -> float:
    """Random's SR at ``questions`` on one seed's curve ((p, questions, SR) points).

    >>> random_sr_at([(0.0, 0, 0.5), (0.5, 4, 0.7), (1.0, 8, 1.0)], 6)
    0.85
    """
    by_q: dict[float, list[float]] = {}
    for _, q, sr in curve:
        by_q.setdefault(float(q), []).append(float(sr))
    xs = sorted(by_q)
    ys = [float(np.mean(by_q[x])) for x in xs]
    return float(np.interp(questions, xs, ys))


def _rule_points(
    per_seed: Sequence[SeedMetrics], scope: Scope, rule: str
) -> list[tuple[float, float]]:
    """(questions, SR) of the rule at its chosen knob on the test dishes, per seed."""
    if scope.end_to_end:
        return [
            (
                float(m.end_to_end[(rule, "test")].questions),
                m.end_to_end[(rule, "test")].success_rate,
            )
            for m in per_seed
        ]
    return [
        (
            float(m.confusions[(scope.name, rule, "test")].n_queries),
            m.confusions[(scope.name, rule, "test")].success_rate,
        )
        for m in per_seed
    ]


def verdict(difference: dict[str, Any]) -> str:
    """``beats random`` / ``below random`` / ``no difference`` from the CI of the mean."""
    low, high = difference.get("mean_ci_low"), difference.get("mean_ci_high")
    if low is not None and low > 0:
        return "beats random"
    if high is not None and high < 0:
        return "below random"
    return "no difference"


def versus_random_section(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Summarize
) -> dict[str, Any]:
    """``versus_random`` of study.json (empty without random or its frontier)."""
    from biteask.study.summary import summarize_difference

    if RANDOM not in config.rules or (SCOPES[0], RANDOM) not in per_seed[0].frontier:
        return {}
    out: dict[str, Any] = {"note": VERSUS_RANDOM_NOTE}
    for scope in _scopes(config):
        out[scope.name] = {}
        for rule in config.rules:
            if rule == RANDOM:
                continue
            mine = _rule_points(per_seed, scope, rule)
            theirs = [
                random_sr_at(m.frontier[(scope, RANDOM)], q)
                for m, (q, _) in zip(per_seed, mine, strict=True)
            ]
            difference = summarize_difference(
                [sr - r for (_, sr), r in zip(mine, theirs, strict=True)]
            )
            out[scope.name][rule] = {
                "questions": summarize([q for q, _ in mine]),
                "random_sr": summarize(theirs),
                "sr_difference": difference,
                "verdict": verdict(difference),
            }
    return out


def frontier_sections(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Summarize
) -> dict[str, Any]:
    """The sections of this module that the study has (none without a frontier)."""
    frontier = frontier_section(config, per_seed, summarize)
    if not frontier:
        return {}
    versus = versus_random_section(config, per_seed, summarize)
    return {"frontier": frontier, **({"versus_random": versus} if versus else {})}
