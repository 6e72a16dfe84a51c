"""``mypy --strict`` over the project, as one test of the slow tier.

The README's test command runs mypy here, not before pytest: on a fresh
clone mypy has no cache and took 42 s of wall time on a busy 2-core machine
(24.7 s of CPU), in which the cores did nothing else. As a test it checks
the same files (``[tool.mypy]`` in pyproject.toml) while the other workers
run tests. Its file is handed out among the first (the slow tier goes first).
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_mypy_strict_finds_no_error() -> None:
    # The project's own settings (strict, its files) from pyproject.toml, run where it lives.
    done = subprocess.run(
        [sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, f"mypy --strict found errors:\n{done.stdout}{done.stderr}"
    assert "Success: no issues found" in done.stdout, done.stdout


def test_the_project_asks_mypy_for_strict() -> None:
    # The test above is only as strict as the settings it reads.
    with (ROOT / "pyproject.toml").open("rb") as file:
        settings = tomllib.load(file)["tool"]["mypy"]
    assert settings["strict"] is True
    assert set(settings["files"]) >= {"src", "tests", "benchmarks", "scripts", "examples"}
