"""study.md's "Operating points" tables, from study.json's ``operating`` (:mod:`.operating`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["operating_markdown"]

_TARGET_HEADER = (
    "Scope",
    "Rule",
    "Split",
    "Method",
    "Target",
    "SR",
    "met",
    "questions",
    "own frontier",
    "× frontier",
    "random",
    "× random",
)
_BUDGET_HEADER = (
    "Scope",
    "Rule",
    "Split",
    "Budget",
    "SR",
    "Q/meal",
    "meals within",
    "frontier SR",
    "ΔSR",
)
_NOTE = (
    "SR and questions per round of the split's dishes, mean over seeds; met: the share of "
    "seeds at or above the target; own frontier and random: the questions each needs for "
    "that SR on the same stream, with hindsight (docs/rules.md, 'Operating points')."
)


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _target_row(method: str, cell: dict[str, Any]) -> list[str]:
    return [
        method,
        f"{cell['target']:.2f}",
        f"{cell['sr']['mean']:.3f}",
        f"{cell['met_share']:.2f}",
        f"{cell['questions']['mean']:.2f}",
        _number(cell["frontier_questions"]),
        _number(cell["vs_frontier"]),
        _number(cell["random_questions"]),
        _number(cell["vs_random"]),
    ]


def _budget_row(cell: dict[str, Any]) -> list[str]:
    return [
        _number(cell["target"]),
        f"{cell['sr']['mean']:.3f}",
        f"{cell['questions_per_meal']['mean']:.2f}",
        f"{cell['met_share']:.3f}",
        f"{cell['frontier_sr']:.3f}",
        f"{cell['sr_gap']:+.3f}",
    ]


def _table(header: tuple[str, ...], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]


def operating_markdown(document: dict[str, Any], title_of: Callable[[str], str]) -> list[str]:
    """study.md's "Operating points" tables (none without ``operating``)."""
    section = document.get("operating")
    if not section:
        return []
    targets: list[list[str]] = []
    budgets: list[list[str]] = []
    for scope in (s for s in section if s not in ("settings", "frontier")):
        for rule, splits in section[scope].items():
            for split, methods in splits.items():
                where = [scope.replace("end_to_end", "end to end"), title_of(rule), split]
                for method, cell in methods.items():
                    if method == "budget":
                        budgets.append([*where, *_budget_row(cell)])
                    else:
                        targets.append([*where, *_target_row(method, cell)])
    parts = ["## Operating points (chosen without the test dishes)", ""]
    if targets:
        parts += [_NOTE, "", *_table(_TARGET_HEADER, targets)]
    if budgets:
        parts += _table(_BUDGET_HEADER, budgets)
    return parts
