"""The two test tiers: ``pytest -m "not slow"`` is the inner loop, the README's command runs all.

A test file that drives a browser, kills a process, loads the server with
meals, fits the simulator to recordings or runs a study's executors is
marked ``slow`` (``pytestmark = pytest.mark.slow``); the fast tier keeps at
least 1,200 tests, so it still covers most of the package. CI (``.ci/run``)
runs the README's test command as written, every tier, on every core.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
MARK = re.compile(r"^pytestmark = pytest\.mark\.slow\b", re.MULTILINE)
#: What makes a whole test file slow, as it reads in its source.
SLOW_SIGNS = {
    "a browser": re.compile(r"^from (browser|playwright)\b|^import browser\b", re.MULTILINE),
    "a kill": re.compile(r"SIGKILL|\.kill\(\)|kill_meal"),
    "a load of meals": re.compile(r"run_meals\("),
    "the pooled fit": re.compile(r"\"fit-simulator\", \*"),
}
#: A test that runs a study on worker processes or Ray (marked one by one).
EXECUTOR = re.compile(r"['\"]--executor['\"], ['\"](process|ray)['\"]")


def slow_files() -> dict[str, list[str]]:
    """Test file → the signs of slowness found in it."""
    found: dict[str, list[str]] = {}
    for path in sorted(TESTS.glob("test_*.py")):
        text = path.read_text(encoding="utf-8")
        signs = [why for why, pattern in SLOW_SIGNS.items() if pattern.search(text)]
        if signs:
            found[path.name] = signs
    return found


def test_every_browser_kill_fit_and_executor_file_is_in_the_slow_tier() -> None:
    unmarked = {
        name: signs
        for name, signs in slow_files().items()
        if not MARK.search((TESTS / name).read_text(encoding="utf-8"))
        and name != Path(__file__).name
    }
    assert unmarked == {}, f"mark these slow (pytestmark = pytest.mark.slow): {unmarked}"


def test_the_signs_find_the_files_they_name() -> None:
    found = slow_files()
    assert "a browser" in found["test_web_browser_stop.py"]
    assert "a kill" in found["test_live_session_resume.py"]
    assert "the pooled fit" in found["test_simulator_fit_pooled.py"]
    assert "a load of meals" in found["test_web_load.py"]
    assert "test_core_rules.py" not in found


def _marked_slow(node: ast.FunctionDef) -> bool:
    return any("mark.slow" in ast.unparse(d) for d in node.decorator_list)


def test_every_test_on_worker_processes_is_in_the_slow_tier() -> None:
    unmarked = []
    for path in sorted(TESTS.glob("test_*.py")):
        text = path.read_text(encoding="utf-8")
        if MARK.search(text) or path.name == Path(__file__).name:
            continue
        for node in ast.parse(text).body:
            if not (isinstance(node, ast.FunctionDef) and node.name.startswith("test_")):
                continue
            if EXECUTOR.search(ast.unparse(node)) and not _marked_slow(node):
                unmarked.append(f"{path.name}::{node.name}")
    assert unmarked == [], f"mark these @pytest.mark.slow: {unmarked}"


@pytest.mark.slow  # without the whole suite at hand it collects it in a second pytest
def test_the_fast_tier_keeps_most_of_the_suite(request: pytest.FixtureRequest) -> None:
    assert fast_tier_count(request.session) >= 1200


def fast_tier_count(session: pytest.Session) -> int:
    """Tests outside the slow tier: this session's own, where it collected the whole suite.

    Under the README's command (and on every xdist worker) the session holds
    every test file's tests, marks included, so counting those without
    ``slow`` is what ``pytest -m "not slow" --collect-only`` would count,
    without its 15 s of collecting everything again. A session of a part of
    the suite (a file, ``-m``, ``-k``) runs that second pytest instead.
    """
    files = {item.nodeid.split("::")[0] for item in session.items}
    whole = files >= {f"tests/{p.name}" for p in TESTS.glob("test_*.py")}
    option = session.config.option
    if whole and not option.markexpr and not option.keyword:
        return sum(1 for item in session.items if item.get_closest_marker("slow") is None)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-m",
            "not slow",
            "--collect-only",
            "-q",
            "-p",
            "no:cacheprovider",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return fast_tier_size(done.stdout)


def fast_tier_size(listing: str) -> int:
    """Tests in a ``--collect-only`` listing: per-file counts (``-qq``) or one id a line."""
    per_file = re.findall(r"^\S+: (\d+)$", listing, re.MULTILINE)
    if per_file:
        return sum(int(n) for n in per_file)
    return sum(1 for line in listing.splitlines() if "::" in line)


def test_a_listing_is_counted_in_either_form() -> None:
    assert fast_tier_size("tests/test_a.py: 3\ntests/test_b.py: 4\n") == 7
    assert fast_tier_size("tests/test_a.py::t1\ntests/test_a.py::t2\n\n2 tests collected") == 2


def _readme_test_command() -> str:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    commands: list[str] = re.findall(r"^python3 -m venv \.venv && .*$", readme, re.MULTILINE)
    tests = [c for c in commands if "bin/pytest" in c]
    assert len(tests) == 1, f"README.md: expected one test command, found {tests}"
    return tests[0]


def test_ci_runs_the_readme_test_command_on_every_core_and_every_tier() -> None:
    command = _readme_test_command()
    ci_lines = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert command in ci_lines, ".ci/run does not run the README's test command as written"
    pytest_part = command.split(".venv/bin/pytest", 1)[1]
    # Every tier: no -m; every core, one file per worker so a module's fixture is made once.
    assert " -m " not in f"{pytest_part} " and "-n auto" in pytest_part, pytest_part
    assert "--dist loadfile" in pytest_part, pytest_part


class _Options:
    """A stand-in for ``pytest.Config`` with one option, what the workers hook reads."""

    def __init__(self, markexpr: str) -> None:
        self.markexpr = markexpr

    def getoption(self, name: str) -> str:
        assert name == "markexpr", name
        return self.markexpr


def test_auto_workers_are_four_per_core_with_the_slow_tier_and_two_without(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import conftest

    monkeypatch.delenv("PYTEST_XDIST_AUTO_NUM_WORKERS", raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    workers = conftest.pytest_xdist_auto_num_workers
    assert workers(_Options("")) == 8  # type: ignore[arg-type]
    assert workers(_Options("slow")) == 8  # type: ignore[arg-type]
    assert workers(_Options("not slow")) == 4  # type: ignore[arg-type]
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)))
    assert workers(_Options("")) == 24  # type: ignore[arg-type]  # at most 8 more than cores
    monkeypatch.setenv("PYTEST_XDIST_AUTO_NUM_WORKERS", "3")
    assert workers(_Options("")) is None  # type: ignore[arg-type]  # xdist reads it itself
