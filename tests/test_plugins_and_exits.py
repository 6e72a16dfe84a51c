"""Plugins (a backend by its file, rules by entry point, the backend's own words) and exit codes.

Exit 2 is bad input only (``BiteaskInputError``); an error inside a rule or a
backend is a bug: exit 1, with a traceback that names the file it came from.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.backends.registry import BackendOptions, backend_names, build_backend
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog
from biteask.rules import resolve_rule

ROOT = Path(__file__).parents[1]
TRUTH = ROOT / "examples" / "truth_backend.py"
RETRY = ROOT / "examples" / "ask_at_retry_rule.py"

RAISING_RULE = """
import numpy as np
from biteask.rules import Rule2


class Cautious(Rule2):
    name = "cautious"

    def decide_many(self, features, workload):
        raise ValueError("a bug inside the rule")
"""

RAISING_BACKEND = """
from biteask.backends.registry import BackendOptions


class Flaky:
    name, model, simulated = "flaky", "flaky/1", True

    def ask(self, query):
        raise ValueError("a bug inside the backend")


def build(argument, options):
    return Flaky()
"""


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "biteask.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=600,
    )


def test_a_backend_is_named_by_its_file() -> None:
    options = BackendOptions(default_catalog())
    backend, dishes = build_backend(f"{TRUTH}:build:70", options)
    assert (backend.name, backend.model, dishes) == ("truth", "truth at 70%", None)
    assert build_backend(f"{TRUTH}:build", options)[0].model == "truth at 90%"
    with pytest.raises(BiteaskInputError, match="no function 'nope'"):
        build_backend(f"{TRUTH}:nope", options)
    with pytest.raises(BiteaskInputError, match="no backend file"):
        build_backend("missing.py:build", options)


def test_the_banner_and_captions_come_from_the_backend(tmp_path: Path) -> None:
    out = tmp_path / "r"
    args = ["reproduce", "--backend", f"{TRUTH}:build", "--rules", "baseline", "--no-plots"]
    done = CliRunner().invoke(app, [*args, "--no-end-to-end", "--out", str(out)])
    assert done.exit_code == 0, done.output
    assert "knows the truth" in " ".join(done.output.split())
    assert "built-in" not in done.output
    tex = (out / "tables.tex").read_text(encoding="utf-8")
    assert "the truth backend (truth at 90%)" in tex and "built-in" not in tex


def test_backend_help_lists_every_registered_name() -> None:
    # `study` runs only the simulator and replays (tests/test_study_backends.py).
    done = CliRunner().invoke(app, ["reproduce", "--help"], env={"COLUMNS": "300"})
    text = " ".join(done.output.replace("│", " ").split())
    assert ", ".join(backend_names()) in text
    assert "FILE.py:FUNCTION" in text


def test_a_plugin_registers_a_rule_by_entry_point(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    info = tmp_path / "retry_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: retry-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[biteask.rules]\nexample_ask_at_retry = ask_at_retry_rule:AskAtRetry\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(RETRY.parent))
    cls = resolve_rule("example_ask_at_retry")
    assert (cls.__name__, cls.name) == ("AskAtRetry", "example_ask_at_retry")


@pytest.mark.slow
def test_a_value_error_inside_a_rule_is_a_bug_not_bad_input(tmp_path: Path) -> None:
    (tmp_path / "cautious_rule.py").write_text(RAISING_RULE, encoding="utf-8")
    args = ["reproduce", "--rules", "baseline,cautious_rule.py:Cautious", "--no-plots"]
    done = cli(*args, "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert "cautious_rule.py" in done.stderr and "a bug inside the rule" in done.stderr
    assert "error:" not in done.stderr  # not the one-line bad-input message


@pytest.mark.slow
def test_a_value_error_inside_a_backend_is_a_bug_not_bad_input(tmp_path: Path) -> None:
    (tmp_path / "flaky_backend.py").write_text(RAISING_BACKEND, encoding="utf-8")
    args = ["reproduce", "--backend", "flaky_backend.py:build", "--rules", "baseline"]
    done = cli(*args, "--no-plots", "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert "flaky_backend.py" in done.stderr and "a bug inside the backend" in done.stderr


def test_bad_input_still_exits_2(tmp_path: Path) -> None:
    done = CliRunner().invoke(app, ["reproduce", "--epsilons", "0", "--out", str(tmp_path / "r")])
    assert done.exit_code == 2
    assert "--epsilons" in done.output
