"""The ``biteask export`` command (registered on the main app by :func:`register`).

``biteask export SESSION.db [SESSION2.db …] --out DIR`` writes
``DIR/decisions.jsonl`` (the decision log ``biteask metrics`` and
``biteask report`` read) and ``DIR/labels.jsonl`` (the person's answers as
labelled examples); see :mod:`biteask.live.export`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from biteask.cli.common import console, fail, guard, run_alone
from biteask.paths import check_output_dir


def export(
    sessions: Annotated[
        list[Path], typer.Argument(help="Session logs written by `biteask session`.")
    ],
    out: Annotated[Path, typer.Option(help="Folder for decisions.jsonl and labels.jsonl.")],
) -> None:
    """Export session logs: the decision log for `biteask metrics`, the answers as labels."""
    from biteask.live.export import export_sessions

    guard(lambda: check_output_dir(out, "--out"))
    try:
        counts = guard(lambda: export_sessions(sessions, out))
    except OSError as exc:
        fail(f"--out: cannot write to {exc.filename or out} ({exc.strerror})")
    console.print(
        f"{counts.sessions} session(s): {counts.decisions} decisions in "
        f"{escape(str(out / 'decisions.jsonl'))}, {counts.labels} answers in "
        f"{escape(str(out / 'labels.jsonl'))}"
    )


def register(app: typer.Typer) -> None:
    """Add ``biteask export`` to ``app``."""
    app.command(name="export")(export)


if __name__ == "__main__":  # pragma: no cover
    run_alone("export", register)
