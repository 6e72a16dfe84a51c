"""The page's geometry for the safety state machine: which button lies under each of a fixed
set of points, on each form of screen, as Chromium draws the sample screens on the tablet.

``safety_geometry.json`` is the table: ``points`` (x, y in CSS px at 1180 x 820, text 125 %)
and ``forms``, each form's button role per point: ``stop``, ``choice-N`` (the question's
N-th choice), ``control-VALUE`` (skip, done, stop), ``settings``, or ``""`` (no button).
``test_web_browser_steady.py`` draws every form again and fails when the page no longer
matches the table (``BITEASK_WRITE_GEOMETRY=1`` writes it anew); the state machine
(``test_safety_state_machine.py``) reads it without a browser.

:func:`form_of` names the form of a screen of the front end; :data:`SETTLE_S` is the
page's rule (``biteask.js``, ``settleMs``): for a second after a safety screen has gone,
the buttons of the screens that follow take no press, as none but STOP does within the
guard window after STOP.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from biteask.web.front import Screen

TABLE = Path(__file__).with_name("safety_geometry.json")
#: The size the table is drawn at, and its grid (columns, rows).
WIDTH, HEIGHT, TEXT_SIZE = 1180, 820, 125
COLUMNS, ROWS = 9, 13
#: The page's settle rule, in seconds (``settleMs`` in biteask.js).
SETTLE_S = 1.0
#: A button drawn at a point may take a tap only if no other was drawn there this long before.
SETTLED_S = 1.0

#: The role of the button under each point (see the module docstring), in Chromium.
ROLES_JS = """(points) => points.map(([x, y]) => {
  const b = document.elementFromPoint(x, y)?.closest("button, a");
  if (!b) return "";
  if (b.id === "stop") return "stop";
  if (b.classList.contains("choice")) return "choice-" + b.dataset.choice;
  if (b.classList.contains("control")) return "control-" + b.value;
  if (b.classList.contains("settings-link")) return "settings";
  return b.id || b.className || "?";
})"""


def points() -> list[tuple[float, float]]:
    """The fixed points, row by row, inset from the edges."""
    return [
        (WIDTH * (c + 0.5) / COLUMNS, HEIGHT * (r + 0.5) / ROWS)
        for r in range(ROWS)
        for c in range(COLUMNS)
    ]


def load() -> dict[str, list[str]]:
    """The table's forms: each form's button role per point."""
    data: dict[str, Any] = json.loads(TABLE.read_text(encoding="utf-8"))
    assert [tuple(p) for p in data["points"]] == points(), "the table's points are not these"
    return {str(k): [str(r) for r in v] for k, v in data["forms"].items()}


def write(forms: dict[str, list[str]]) -> None:
    """Write the table anew (``BITEASK_WRITE_GEOMETRY=1`` in the browser test)."""
    data = {"points": [list(p) for p in points()], "forms": forms}
    TABLE.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")


#: The questions about the food and the pace; every other question is a safety screen.
FOOD_AND_PACE = ("label", "action", "confirm", "continue")


def is_safety(form: str) -> bool:
    """Whether a form is a safety screen (screen.html's data-safety): the robot moving, or
    any question not about the food or the pace (Stopped, "Try again?")."""
    kind = form.split(":")
    if kind[0] in ("motion", "unreachable"):  # the robot moves, or may: STOP is the point
        return True
    return kind[0] == "question" and kind[1] not in FOOD_AND_PACE


def form_of(screen: Screen, held: bool) -> str:
    """The form of ``screen``; ``held``: within the guard window after STOP."""
    if screen.kind == "motion":
        return "motion:may-move" if screen.may_move else "motion"
    if screen.kind == "unreachable":  # its question, or STOP alone (before it, after the end)
        return "unreachable" if screen.question is not None else "unreachable:bare"
    if screen.kind == "question" and screen.question is not None:
        kind = screen.question.kind.value
        return f"question:{kind}:held" if kind == "stopped" and held else f"question:{kind}"
    return screen.kind
