"""Several simulator profiles side by side: ``biteask study --sim-profile a,b,c``.

Each profile runs as a study of its own (the same seeds, rules and settings)
and keeps its whole folder under ``profiles/<name>/``. The top-level
``study.json`` is the first profile's document, unchanged (so a reader of a
single-profile study reads it as before), plus ``profiles.<name>`` holding
every profile's document (the first included) and ``profile_order``; the
top-level ``study.md`` puts the profiles' test-dish N_q and SR side by side,
with one line per profile saying what it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from biteask.rules import describe_rule
from biteask.spec import MODULES

__all__ = ["PROFILES_FOLDER", "combine_profiles", "profiles_markdown"]

#: The sub-folder holding each profile's own study.
PROFILES_FOLDER = "profiles"


def combine_profiles(
    documents: Mapping[str, dict[str, Any]], descriptions: Mapping[str, str]
) -> dict[str, Any]:
    """study.json of a multi-profile study: the first profile's document + ``profiles``.

    ``documents`` maps each profile's name to its study document, in the
    order given on the command line; ``descriptions`` its one-sentence
    description (kept as ``profiles.<name>.sim_profile_description``).
    """
    if not documents:
        raise ValueError("no profile to combine")
    order = list(documents)
    profiles = {
        name: {**doc, "sim_profile_description": descriptions.get(name, "")}
        for name, doc in documents.items()
    }
    return {**documents[order[0]], "profile_order": order, "profiles": profiles}


def _cell(summary: Mapping[str, float], digits: int) -> str:
    low, high = summary["ci_low"], summary["ci_high"]
    return f"{summary['mean']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _scope_rows(document: Mapping[str, Any], order: list[str], scope: str) -> list[list[str]]:
    """One row per rule: N_q and SR on the test dishes under each profile."""
    rows = []
    for rule in document["settings"]["rules"]:
        row = [describe_rule(rule).title]
        for name in order:
            profile = document["profiles"][name]
            cell = (
                profile["end_to_end"][rule]["test"]
                if scope == "end_to_end"
                else profile["modules"][scope][rule]["test"]
            )
            row += [f"{cell['Nq']['mean']:.1f}", _cell(cell["SR"], 2)]
        rows.append(row)
    return rows


def profiles_markdown(document: Mapping[str, Any]) -> str:
    """study.md of a multi-profile study: what each profile is, then the rules side by side."""
    from biteask.report import SIMULATOR_BANNER

    order: list[str] = list(document["profile_order"])
    over = "bootstrap resamples" if document["kind"] == "bootstrap" else "seeds"
    parts = [f"# biteask study: {len(order)} simulator profiles side by side", ""]
    if document["simulated"]:
        parts += [f"**{SIMULATOR_BANNER}**", ""]
    parts += ["Simulator profiles (each study in full under `profiles/<name>/`):", ""]
    for name in order:
        description = document["profiles"][name]["sim_profile_description"]
        parts.append(f"- **{name}** — {description}" if description else f"- **{name}**")
    settings = document["settings"]
    parts += [
        "",
        f"{document['seeds']['count']} {over} per profile; T = {settings['max_timesteps']}, "
        f"N_batch = {settings['n_batch']}; best ε by {document['selection']}. Test dishes; "
        f"every cell: N_q mean, SR mean [2.5th, 97.5th percentile] over {over}.",
        "",
    ]
    header = ["Rule"]
    for name in order:
        header += [f"{name} N_q", f"{name} SR"]
    scopes = [(m.name, m.title) for m in MODULES]
    if document["end_to_end"]:
        scopes.append(("end_to_end", "end to end (both modules at their best ε)"))
    for scope, title in scopes:
        parts += [f"## {title}", "", *_table(header, _scope_rows(document, order, scope)), ""]
    return "\n".join(parts)
