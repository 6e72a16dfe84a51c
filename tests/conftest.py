"""Fixtures shared by the live-session tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from live_testkit import TINY


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """:data:`live_testkit.TINY` written to a file (a test module may define its own)."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    return path


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: twice as many workers as cores (at most eight more).

    Much of the suite waits rather than computes: on servers it started, on
    Chromium, on killed and resumed sessions, on guard windows. One worker per
    core leaves a core idle while its worker waits; a second worker per core
    fills that time. ``PYTEST_XDIST_AUTO_NUM_WORKERS`` still wins (xdist reads it).
    """
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cores = cores or 1
    return min(2 * cores, cores + 8)
