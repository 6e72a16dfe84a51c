"""The command starts both ways a user runs it, with every command registered."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out


@pytest.mark.parametrize(
    "how", [["-m", "biteask.cli"], ["-c", "from biteask.cli import main; main()"]]
)
def test_every_command_is_registered(how: list[str]) -> None:
    # `python -m biteask.cli` runs cli.py as __main__; a command module that
    # imported biteask.cli would import it a second time and fail half-built.
    done = subprocess.run(
        [sys.executable, *how, "--help"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    for command in ("reproduce", "study", "metrics", "report", "record", "fit-simulator"):
        assert command in done.stdout
