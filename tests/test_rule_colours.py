"""Plots tell the built-in rules apart: no two share a colour."""

from __future__ import annotations

from biteask.rules.registry import BUILTIN_RULES


def test_every_built_in_rule_has_a_colour_of_its_own() -> None:
    by_colour: dict[str, list[str]] = {}
    for name, cls in BUILTIN_RULES.items():
        by_colour.setdefault(cls.colour, []).append(name)
    shared = {colour: names for colour, names in by_colour.items() if len(names) > 1}
    assert not shared, f"rules sharing a colour: {shared}"
