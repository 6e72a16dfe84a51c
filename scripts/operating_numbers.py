"""Issue 26's goals, read off study folders run with --target-sr and --operating ltt,adaptive.

    python scripts/operating_numbers.py NAME=STUDY_DIR [NAME=STUDY_DIR ...]

prints, per study (a profile and a set of targets), scope and rule:

* adaptive on the test stream: mean SR, its distance to the target (goal: within
  ±0.03), questions per round, the rule's own stream frontier's questions at
  that SR (goal: ≤ 1.15×) and random's (goal: ≤ 0.6×);
* LTT: the share of seeds at or above the target on the holdout (≥ 500 items of
  the calibration dishes; goal: ≥ 90 % at δ = 0.1) and on the test stream, and
  the share of seeds where a test certified the choice.

Nothing here is computed that study.json does not hold: it is a reading.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def _f(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def rows(name: str, document: dict[str, Any]) -> list[str]:
    """The Markdown rows of one study."""
    section = document["operating"]
    out = []
    for scope in ("m1", "m2", "end_to_end"):
        for rule, splits in section.get(scope, {}).items():
            test, holdout = splits["test"], splits.get("holdout", {})
            adaptive, ltt = test.get("adaptive"), test.get("ltt")
            if adaptive is None or ltt is None:
                continue
            gap = adaptive["sr"]["mean"] - adaptive["target"]
            # The most asking rung's SR on the same stream: a target above it is out of reach.
            top = section["frontier"][scope][rule]["test"][-1]["sr"]["mean"]
            reach = "" if top >= adaptive["target"] else " (out of reach)"
            held = holdout.get("ltt")
            out.append(
                "| "
                + " | ".join(
                    [
                        name,
                        scope,
                        rule,
                        f"{adaptive['target']:.2f}",
                        f"{adaptive['sr']['mean']:.3f}",
                        f"{gap:+.3f}{reach}",
                        f"{adaptive['questions']['mean']:.2f}",
                        _f(adaptive["frontier_questions"]),
                        _f(adaptive["vs_frontier"]),
                        _f(adaptive["random_questions"]),
                        _f(adaptive["vs_random"]),
                        "-" if held is None else f"{held['met_share']:.2f}",
                        f"{ltt['met_share']:.2f}",
                        "-" if held is None else f"{held['certified_share']:.2f}",
                    ]
                )
                + " |"
            )
    return out


HEADER = (
    "| study | scope | rule | target | adaptive SR | Δ target | questions | own frontier "
    "| × frontier | random | × random | LTT met (holdout) | LTT met (test) | certified |"
)


def main(arguments: list[str]) -> None:
    """Print the table of every NAME=STUDY_DIR."""
    print(HEADER)
    print("|" + " --- |" * 14)
    for argument in arguments:
        name, _, folder = argument.partition("=")
        document = json.loads((Path(folder) / "study.json").read_text(encoding="utf-8"))
        for row in rows(name, document):
            print(row)


if __name__ == "__main__":
    main(sys.argv[1:])
