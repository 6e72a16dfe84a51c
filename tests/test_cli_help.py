"""Every command's --help keeps the words of its options: "biteask[plots]", not "biteask".

Help is rendered as rich markup, which reads an unescaped ``[plots]`` as a
style tag and drops it; the extras a help text names must survive.
"""

from __future__ import annotations

import re

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from biteask.cli import app

COMMANDS = sorted(get_command(app).commands)  # type: ignore[attr-defined]
EXTRA = re.compile(r"biteask\\?\[(\w+)\]")


def rendered_help(command: str) -> str:
    done = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "400"})
    assert done.exit_code == 0, done.output
    return " ".join(done.output.replace("│", " ").split())


def extras_named(command: str) -> set[str]:
    """The extras the command's own help texts name (as written in the source)."""
    found: set[str] = set()
    params = get_command(app).commands[command].params  # type: ignore[attr-defined]
    for param in params:
        found.update(EXTRA.findall(getattr(param, "help", None) or ""))
    return found


@pytest.mark.parametrize("command", COMMANDS)
def test_every_extra_a_help_names_is_shown_whole(command: str) -> None:
    text = rendered_help(command)
    for extra in extras_named(command):
        assert f"biteask[{extra}]" in text, (command, extra)
    assert "needs matplotlib: biteask)" not in text and "needs biteask)" not in text


@pytest.mark.parametrize(
    ("command", "extras"),
    [("reproduce", ["plots"]), ("report", ["plots"]), ("study", ["plots", "ray"])],
)
def test_the_extras_of_plots_and_ray_are_named(command: str, extras: list[str]) -> None:
    text = rendered_help(command)
    for extra in extras:
        assert f"biteask[{extra}]" in text, text
