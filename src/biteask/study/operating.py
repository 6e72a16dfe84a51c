"""study.json's ``operating``: each rule at operating points chosen without the test dishes.

``operating.<scope>.<rule>.<split>.<method>`` (split ``holdout`` or ``test``,
method ``ltt`` or ``adaptive``; :mod:`biteask.protocol.operating` says how
each is run) holds, over seeds:

* ``target`` and ``method``; ``position`` and ``knob_value``: where the rule
  ran (LTT's choice; the adaptive controller's final position), each a
  summary (mean, std as the spread, intervals);
* ``sr`` and ``questions`` (per round of the split's dishes, the scale of
  the frontier), each a summary;
* ``met_share``: the fraction of seeds whose SR is at or above the target;
* ``frontier_questions``: the rule's own frontier *on the same stream* (each
  rung fixed, summarised over seeds) read at the SR reached, with
  :func:`~biteask.study.targets.questions_at`: the questions that hindsight
  (choosing the knob on these items) would have needed; ``random_questions``
  the same on random's frontier, when random runs; ``vs_frontier`` and
  ``vs_random`` the ratios of the questions to those two;
* ``top_rung_sr``: the mean SR of the most asking rung on the same stream (a
  target above it is out of the rule's reach);
* LTT: ``certified_share`` (seeds where a test certified the choice);
  adaptive: ``above_top_share`` (seeds where the position passed the top
  rung at least once: for a while the top rung ran, and with it the most
  questions) and
  ``shortfall_bound`` (the controller's (u_end − u_start)/(γD)).

A budget (``--question-budget Q``; method ``budget``, in every scope) holds
``sr``, ``questions``, ``questions_per_meal``, ``met_share`` (the share of
all meals, over seeds, that asked at most Q), ``frontier_sr`` (the stream
frontier's mean SR at Q questions per meal, linear between rungs) and
``sr_gap`` (SR minus that).

``operating.frontier.<scope>.<rule>.<split>`` is that stream's frontier, one
point per rung, in ladder order (least asking first), and
``operating.settings`` the settings.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from biteask.operating.ltt import KnobCounts
from biteask.operating.settings import OperatingSettings
from biteask.protocol.operating import OPERATING_SPLITS, OperatingOutcome, ladder_of
from biteask.protocol.run import ProtocolConfig
from biteask.study.runs import SeedMetrics
from biteask.study.targets import questions_at

Summarize = Callable[[Sequence[float]], dict[str, Any]]
RANDOM = "random"


def _sr(c: KnobCounts) -> float:
    return 1.0 - c.failures / c.decisions if c.decisions else 0.0


def _stream_frontier(
    per_seed: Sequence[SeedMetrics], key: tuple[Any, str, str], summarize: Summarize
) -> list[dict[str, Any]]:
    """One point per rung of the stream's frontier: questions per round and SR over seeds."""
    found = [m.operating.rungs[key] for m in per_seed if m.operating is not None]
    n_rungs = len(found[0][0])
    return [
        {
            "rung": i,
            "questions": summarize([rungs[i].questions / rounds for rungs, rounds in found]),
            "sr": summarize([_sr(rungs[i]) for rungs, _ in found]),
        }
        for i in range(n_rungs)
    ]


def sr_at_questions(points: Sequence[dict[str, Any]], questions: float) -> float:
    """Mean SR along a frontier (points by mean questions, joined linearly) at ``questions``.

    >>> pts = [{"questions": {"mean": q}, "sr": {"mean": s}} for q, s in ((0, 0.4), (4, 0.8))]
    >>> round(sr_at_questions(pts, 1.0), 6)
    0.5
    """
    ordered = sorted(points, key=lambda p: float(p["questions"]["mean"]))
    xs = [float(p["questions"]["mean"]) for p in ordered]
    ys = [float(p["sr"]["mean"]) for p in ordered]
    return float(np.interp(questions, xs, ys))


def _budget_cell(
    found: Sequence[OperatingOutcome],
    frontier: Sequence[dict[str, Any]],
    meals_per_round: int,
    summarize: Summarize,
) -> dict[str, Any]:
    """A budget's cell: SR, questions per meal, the share of meals within it, the frontier."""
    budget = found[0].target
    per_meal = [q for o in found for q in o.meal_questions]
    sr = summarize([o.sr for o in found])
    # The frontier's questions are per round of the split's dishes: per meal, divided.
    by_meal = [
        {"questions": {"mean": float(p["questions"]["mean"]) / meals_per_round}, "sr": p["sr"]}
        for p in frontier
    ]
    frontier_sr = sr_at_questions(by_meal, budget)
    return {
        "target": budget,
        "method": "budget",
        "position": summarize([o.position for o in found]),
        "knob_value": summarize([o.knob_value for o in found]),
        "sr": sr,
        "questions": summarize([o.questions for o in found]),
        "questions_per_meal": summarize(
            [sum(o.meal_questions) / len(o.meal_questions) for o in found]
        ),
        "met_share": round(sum(q <= budget for q in per_meal) / len(per_meal), 4),
        "frontier_sr": round(frontier_sr, 4),
        "sr_gap": round(float(sr["mean"]) - frontier_sr, 4),
    }


def _ratio(a: float, b: float | None) -> float | None:
    return None if b is None or b <= 0 else round(a / b, 4)


def _settings(settings: OperatingSettings) -> dict[str, Any]:
    return {
        "targets": dict(settings.targets),
        "methods": list(settings.methods),
        "delta": settings.delta,
        "mix_steps": settings.mix_steps,
        "gamma": settings.gamma,
        "calibration_rounds": settings.calibration_rounds,
        "stream_rounds": settings.stream_rounds,
        "holdout_items": settings.holdout_items,
        "adaptive_start": settings.start,
        "question_budget": settings.budget,
    }


def _frontiers(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Summarize
) -> dict[str, Any]:
    """``operating.frontier``: every stream's frontier, one point per rung."""
    first = per_seed[0].operating
    assert first is not None
    out: dict[str, Any] = {}
    for scope, rule, split in sorted(first.rungs, key=str):
        ladder = ladder_of(config, rule)
        assert ladder is not None
        points = _stream_frontier(per_seed, (scope, rule, split), summarize)
        for point, value in zip(points, ladder.values, strict=True):
            point["knob"] = value
        out.setdefault(scope.name, {}).setdefault(rule, {})[split] = points
    return out


def _target_cell(
    found: Sequence[OperatingOutcome],
    curve: Sequence[dict[str, Any]],
    random_curve: Sequence[dict[str, Any]] | None,
    summarize: Summarize,
) -> dict[str, Any]:
    """An LTT or adaptive cell: where it ran, what it reached, and hindsight's questions."""
    target, method = found[0].target, found[0].method
    sr = summarize([o.sr for o in found])
    questions = summarize([o.questions for o in found])
    hindsight = questions_at(curve, float(sr["mean"]))
    random_q = None if random_curve is None else questions_at(random_curve, float(sr["mean"]))
    cell: dict[str, Any] = {
        "target": target,
        "method": method,
        "position": summarize([o.position for o in found]),
        "knob_value": summarize([o.knob_value for o in found]),
        "sr": sr,
        "questions": questions,
        "met_share": round(sum(o.sr >= target - 1e-12 for o in found) / len(found), 4),
        "frontier_questions": None if hindsight is None else round(hindsight, 4),
        "random_questions": None if random_q is None else round(random_q, 4),
        "vs_frontier": _ratio(float(questions["mean"]), hindsight),
        "vs_random": _ratio(float(questions["mean"]), random_q),
        # Whether the target is within the rule's reach at all: its most asking rung.
        "top_rung_sr": curve[-1]["sr"]["mean"],
    }
    if method == "ltt":
        cell["certified_share"] = round(sum(bool(o.certified) for o in found) / len(found), 4)
    else:
        bounds = [o.shortfall_bound for o in found if o.shortfall_bound is not None]
        cell["shortfall_bound"] = summarize(bounds) if bounds else None
        cell["above_top_share"] = round(sum(o.above_top > 0 for o in found) / len(found), 4)
    return cell


def operating_section(
    config: ProtocolConfig, per_seed: Sequence[SeedMetrics], summarize: Summarize
) -> dict[str, Any]:
    """``operating`` of study.json (empty dict without ``config.operating``)."""
    settings = config.operating
    first = per_seed[0].operating
    if settings is None or first is None:
        return {}
    frontier = _frontiers(config, per_seed, summarize)
    out: dict[str, Any] = {"settings": _settings(settings), "frontier": frontier}
    for scope, rule, method, split in sorted(first.outcomes, key=str):
        found = [
            m.operating.outcomes[(scope, rule, method, split)] for m in per_seed if m.operating
        ]
        tree = out.setdefault(scope.name, {}).setdefault(rule, {}).setdefault(split, {})
        curve = frontier[scope.name][rule][split]
        if method == "budget":
            tree[method] = _budget_cell(found, curve, first.meals_per_round[split], summarize)
            continue
        random_curve = frontier[scope.name].get(RANDOM, {}).get(split)
        tree[method] = _target_cell(found, curve, random_curve, summarize)
    assert set(OPERATING_SPLITS) >= {s for (_, _, s) in first.rungs}
    return {"operating": out}
