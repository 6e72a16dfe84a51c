"""study.json's ``family`` section: ``biteask study --sim-profile family:N``.

Each drawn profile runs as one profile of a multi-profile study
(:mod:`biteask.study.profiles`). Per profile, scope and rule with a frontier,
``ratio`` is the questions the rule needs to reach the scope's target SR
along its frontier over random's questions to reach it along random's
(:func:`biteask.study.targets.questions_at`, the reading of
``scripts/retry_goals.py``, on ``profiles.<name>.frontier``): below 1 the
rule needs fewer questions than asking at random. ``worst.<scope>.<rule>`` is
the largest ratio over the profiles and the profile where it happened;
a profile where the rule or random does not reach the target, or where the
baseline already does (random asks no question), has no ratio (``null``) and
is listed in ``no_ratio`` with the reason. A fixed target can be trivial or
out of reach on a profile whose base error rates moved, so each cell also has
``halfway``: the same at the profile's own target, half the way from random's
mean SR at p = 0 (the baseline) to p = 1 (always asking).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from biteask.study.frontier import RANDOM
from biteask.study.targets import TARGETS, questions_at

__all__ = ["FAMILY_NOTE", "family_markdown", "family_section", "halfway_target"]

FAMILY_NOTE = (
    "ratio = questions at the target SR along the rule's frontier / random's questions at "
    "it along random's (mean SR over seeds, linear between frontier points; test dishes); "
    "halfway: the same at the profile's own target, half the way from random's SR at p = 0 "
    "to p = 1; worst = the largest ratio over the drawn profiles"
)


def halfway_target(points: Sequence[Mapping[str, Any]]) -> float:
    """Half the way from random's mean SR at p = 0 (the baseline) to p = 1 (always asking)."""
    by_knob = {float(p["knob"]): float(p["sr"]["mean"]) for p in points}
    low, high = by_knob[min(by_knob)], by_knob[max(by_knob)]
    return round(low + 0.5 * (high - low), 6)


def _cell(points: Sequence[dict[str, Any]], theirs: float | None, target: float) -> dict[str, Any]:
    mine = questions_at(points, target)
    return {
        "questions": None if mine is None else round(mine, 6),
        "random_questions": None if theirs is None else round(theirs, 6),
        "ratio": None if mine is None or not theirs else round(mine / theirs, 6),
    }


def _why(cell: Mapping[str, Any]) -> str:
    """Why a cell has no ratio."""
    if cell["random_questions"] is None:
        return "random does not reach the target"
    if cell["random_questions"] == 0:
        return "the baseline reaches the target (random needs no question)"
    return "the rule does not reach the target"


def _ratios(document: Mapping[str, Any], scope: str) -> tuple[float | None, dict[str, Any]]:
    """The halfway target, and per rule of ``frontier.<scope>`` its cells at both targets."""
    curves = document.get("frontier", {}).get(scope, {})
    if RANDOM not in curves:
        return None, {}
    halfway = halfway_target(curves[RANDOM])
    fixed = questions_at(curves[RANDOM], TARGETS[scope])
    at_half = questions_at(curves[RANDOM], halfway)
    out: dict[str, Any] = {}
    for rule, points in curves.items():
        if rule != RANDOM:
            cell = _cell(points, fixed, TARGETS[scope])
            cell["halfway"] = _cell(points, at_half, halfway)
            out[rule] = cell
    return halfway, out


def _worst(cells: Sequence[tuple[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """The largest ratio over the profiles, where, and why the others have none."""
    reached = [(cell["ratio"], p) for p, cell in cells if cell["ratio"] is not None]
    high = max(reached, key=lambda c: c[0]) if reached else None
    return {
        "ratio": None if high is None else high[0],
        "profile": None if high is None else high[1],
        "no_ratio": {p: _why(cell) for p, cell in cells if cell["ratio"] is None},
    }


def family_section(
    combined: Mapping[str, Any],
    name: str,
    where: str,
    seeds: Mapping[str, int],
    values: Mapping[str, Mapping[str, float]],
) -> dict[str, Any]:
    """``family`` of study.json: the family, each drawn profile's values and ratios, the worst.

    ``combined`` is the multi-profile document (``profiles.<name>``);
    ``seeds`` and ``values`` give each drawn profile's generator seed and
    drawn parameters.
    """
    order: Sequence[str] = combined["profile_order"]
    scopes = [s for s in TARGETS if s != "end_to_end" or combined.get("end_to_end")]
    profiles: dict[str, Any] = {}
    for profile in order:
        document = combined["profiles"][profile]
        entry: dict[str, Any] = {"seed": seeds[profile], "parameters": dict(values[profile])}
        entry["halfway_targets"] = {}
        for scope in scopes:
            entry["halfway_targets"][scope], entry[scope] = _ratios(document, scope)
        profiles[profile] = entry
    worst: dict[str, Any] = {}
    for scope in scopes:
        worst[scope] = {}
        rules = list(dict.fromkeys(r for p in order for r in profiles[p][scope]))
        for rule in rules:
            cells = [(p, profiles[p][scope][rule]) for p in order if rule in profiles[p][scope]]
            worst[scope][rule] = {
                **_worst(cells),
                "halfway": _worst([(p, cell["halfway"]) for p, cell in cells]),
            }
    return {
        "name": name,
        "file": where,
        "note": FAMILY_NOTE,
        "targets": {scope: TARGETS[scope] for scope in scopes},
        "profiles": profiles,
        "worst": worst,
    }


def family_markdown(section: Mapping[str, Any]) -> str:
    """The lines study.md adds under a family: the worst ratio to random per scope and rule."""
    lines = [
        f"## Family {section['name']}: worst ratio to random",
        "",
        "Questions at the target SR over random's, the largest over the drawn profiles "
        "(`study.json` `family.worst`); halfway: at each profile's own target, half the "
        "way from random's SR at p = 0 to p = 1.",
        "",
        "| Scope | Target SR | Rule | Worst ratio | Profile | No ratio | Halfway: worst "
        "| Profile | No ratio |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for scope, rules in section["worst"].items():
        for rule, cell in rules.items():
            row = [scope, f"{section['targets'][scope]:.2f}", rule]
            for part in (cell, cell["halfway"]):
                ratio = "-" if part["ratio"] is None else f"{part['ratio']:.2f}"
                row += [ratio, part["profile"] or "-", str(len(part["no_ratio"]))]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
