"""study.json's ``family`` section: ``biteask study --sim-profile family:N``.

Each drawn profile runs as one profile of a multi-profile study
(:mod:`biteask.study.profiles`). Per profile, scope and rule with a frontier,
``ratio`` is the questions the rule needs to reach the scope's target SR
along its frontier over random's questions to reach it along random's
(:func:`biteask.study.targets.questions_at`, the reading of
``scripts/retry_goals.py``, on ``profiles.<name>.frontier``): below 1 the
rule needs fewer questions than asking at random. ``worst.<scope>.<rule>`` is
the largest ratio over the profiles and the profile where it happened;
profiles where the rule or random does not reach the target have no ratio
(``null``) and are listed in ``unreached``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from biteask.study.frontier import RANDOM
from biteask.study.targets import TARGETS, questions_at

__all__ = ["FAMILY_NOTE", "family_markdown", "family_section"]

FAMILY_NOTE = (
    "ratio = questions at the target SR along the rule's frontier / random's questions at "
    "it along random's (mean SR over seeds, linear between frontier points; test dishes); "
    "worst = the largest ratio over the drawn profiles"
)


def _ratios(document: Mapping[str, Any], scope: str) -> dict[str, Any]:
    """Per rule of ``frontier.<scope>``: its questions at the target, random's, the ratio."""
    curves = document.get("frontier", {}).get(scope, {})
    if RANDOM not in curves:
        return {}
    target = TARGETS[scope]
    theirs = questions_at(curves[RANDOM], target)
    out: dict[str, Any] = {}
    for rule, points in curves.items():
        if rule == RANDOM:
            continue
        mine = questions_at(points, target)
        ratio = None if mine is None or not theirs else round(mine / theirs, 6)
        out[rule] = {
            "questions": None if mine is None else round(mine, 6),
            "random_questions": None if theirs is None else round(theirs, 6),
            "ratio": ratio,
        }
    return out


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
        profiles[profile] = {
            "seed": seeds[profile],
            "parameters": dict(values[profile]),
            **{scope: _ratios(document, scope) for scope in scopes},
        }
    worst: dict[str, Any] = {}
    for scope in scopes:
        worst[scope] = {}
        rules = list(dict.fromkeys(r for p in order for r in profiles[p][scope]))
        for rule in rules:
            cells = [(p, profiles[p][scope].get(rule, {}).get("ratio")) for p in order]
            reached = [(ratio, p) for p, ratio in cells if ratio is not None]
            high = max(reached, key=lambda c: c[0]) if reached else None
            worst[scope][rule] = {
                "ratio": None if high is None else high[0],
                "profile": None if high is None else high[1],
                "unreached": [p for p, ratio in cells if ratio is None],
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
        "(`study.json` `family.worst`).",
        "",
        "| Scope | Target SR | Rule | Worst ratio | Profile | Not reached |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for scope, rules in section["worst"].items():
        for rule, cell in rules.items():
            ratio = "-" if cell["ratio"] is None else f"{cell['ratio']:.2f}"
            lines.append(
                f"| {scope} | {section['targets'][scope]:.2f} | {rule} | {ratio} | "
                f"{cell['profile'] or '-'} | {len(cell['unreached'])} |"
            )
    return "\n".join(lines) + "\n"
