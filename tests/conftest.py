"""Fixtures shared by the live-session tests."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from live_testkit import TINY

# The suite caches bytecode even where PYTHONDONTWRITEBYTECODE is set (as in many
# container images): it starts hundreds of Python processes (servers, killed and
# resumed sessions, CLI runs), and without the cache each one compiles biteask's
# sources again (0.25 s of CPU each), and each xdist worker rewrites every test
# file's asserts again. Set before the workers start, so they and every process a
# test starts inherit it; the caches go to __pycache__/, which git ignores.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """:data:`live_testkit.TINY` written to a file (a test module may define its own)."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    return path


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: four workers per core for a run with the slow tier, two for the fast tier.

    Much of the slow tier waits rather than computes: on servers it started, on
    Chromium, on killed and resumed sessions, on guard windows. One worker per
    core leaves a core idle while its worker waits; more workers fill that time.
    On a machine that other work keeps busy, the suite's share of the cores
    also grows with its workers (the scheduler shares a core by task). On two
    cores beside two ``yes`` loops, pytest took 719.8 s with two workers per
    core and 609.4 s with four (``.ci/run`` on fresh clones; CHANGELOG).
    The fast tier (``-m "not slow"``) computes, and each worker collects the
    whole suite first (about 12 s of CPU), so there four workers per core are
    slower: 90.6 s against 66.2 s with two, on two quiet cores.
    At most eight workers more than the cores. ``PYTEST_XDIST_AUTO_NUM_WORKERS``
    still wins (xdist reads it).
    """
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cores = cores or 1
    per_core = 2 if "not slow" in (config.getoption("markexpr") or "") else 4
    return min(per_core * cores, cores + 8)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The slow tier's files first, each file's tests in their order.

    With ``--dist loadfile`` a file is one unit of work, handed out in this order
    (``--no-loadscope-reorder`` in the project's addopts: xdist's default order, by
    number of tests, would put the files of one or two long tests last, where a
    worker runs them alone while the others wait). Long files first, short ones
    after, fill the workers evenly to the end.
    """
    files: dict[str, int] = {}
    for item in items:
        files.setdefault(item.nodeid.split("::")[0], len(files))

    def slow_first(item: pytest.Item) -> tuple[bool, int]:
        return item.get_closest_marker("slow") is None, files[item.nodeid.split("::")[0]]

    items.sort(key=slow_first)  # stable: a file's own tests keep their order
