"""The ``biteask`` command line.

* :mod:`~biteask.cli.commands` — the typer app and the commands ``reproduce`` and ``metrics``;
* :mod:`~biteask.cli.study`, :mod:`~biteask.cli.report`, :mod:`~biteask.cli.fit`,
  :mod:`~biteask.cli.record` (with :mod:`~biteask.cli.record_options` and
  :mod:`~biteask.cli.record_openai`) — the other commands;
* :mod:`~biteask.cli.common` — the consoles, the bad-input exit and the
  options every command shares.
"""

from __future__ import annotations

from biteask.cli.commands import app, main

__all__ = ["app", "main"]
