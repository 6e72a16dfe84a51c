"""Fixtures shared by the live-session tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from live_testkit import TINY


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """:data:`live_testkit.TINY` written to a file (a test module may define its own)."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    return path
