"""A run's operating points (``reproduce --target-sr``): a console table and ``operating.json``.

One row per scope, rule, method and split (:mod:`biteask.protocol.operating`):
the target, where the knob ran (LTT's choice, or where the adaptive
controller ended), and the SR and questions per round of the split's dishes
it reached. The paper's Tables I and II are not touched.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rich.table import Table

from biteask.protocol.operating import OperatingResult

__all__ = ["operating_records", "operating_table", "write_operating"]


def operating_records(found: OperatingResult) -> list[dict[str, Any]]:
    """One JSON-ready record per (scope, rule, method, split), in a stable order."""
    records: list[dict[str, Any]] = []
    for (scope, rule, method, split), outcome in sorted(
        found.outcomes.items(), key=lambda kv: (kv[0][0].name, kv[0][1], kv[0][2], kv[0][3])
    ):
        record: dict[str, Any] = {
            "scope": scope.name,
            "rule": rule,
            "method": method,
            "split": split,
            "target": outcome.target,
            "start": round(outcome.start, 6),
            "position": round(outcome.position, 6),
            "knob_value": round(outcome.knob_value, 6),
            "sr": round(outcome.sr, 6),
            "questions": round(outcome.questions, 6),
            "rounds": outcome.rounds,
        }
        if method == "ltt":
            record["certified"] = outcome.certified
            record["p_value"] = None if outcome.p_value is None else round(outcome.p_value, 6)
        else:
            bound = outcome.shortfall_bound
            record["shortfall_bound"] = None if bound is None else round(bound, 6)
            record["above_top"] = outcome.above_top
        records.append(record)
    return records


def operating_table(found: OperatingResult) -> Table:
    """The records as a rich table (80 columns)."""
    table = Table(title="Operating points (chosen without the test dishes)")
    for name in ("Scope", "Rule", "Method", "Split", "Target", "Knob", "SR", "Q/round"):
        table.add_column(name, justify="left" if name in ("Scope", "Rule") else "right")
    for r in operating_records(found):
        table.add_row(
            r["scope"],
            r["rule"],
            r["method"],
            r["split"],
            f"{r['target']:.2f}",
            f"{r['knob_value']:.3g}",
            f"{r['sr']:.3f}",
            f"{r['questions']:.2f}",
        )
    return table


def write_operating(found: OperatingResult, folder: Path) -> Path:
    """``operating.json`` in ``folder``: the records and a note on what they are."""
    path = folder / "operating.json"
    document = {
        "note": "operating points chosen without the test dishes (docs/rules.md, "
        "'Operating points'); questions per round of the split's dishes",
        "records": operating_records(found),
    }
    path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return path
