"""The content-addressed SQLite answer cache."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from biteask.backends.cache import ResponseCache, cache_key
from biteask.errors import BiteaskInputError

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

BASE = {
    "image": "ab" * 32,
    "prompt": "cd" * 32,
    "model": "gpt-4o",
    "params": {"temperature": 1.0, "top_logprobs": 5},
    "sample": "simulation/3",
}


def test_the_key_depends_on_every_part_and_not_on_order() -> None:
    key = cache_key(BASE)
    assert key == cache_key(dict(reversed(list(BASE.items()))))
    assert len(key) == 64
    changed = [
        {**BASE, "image": "00" * 32},
        {**BASE, "prompt": "x"},
        {**BASE, "model": "o"},
        {**BASE, "params": {"temperature": 0.0, "top_logprobs": 5}},
        {**BASE, "sample": "simulation/4"},
    ]
    assert len({cache_key(c) for c in changed} | {key}) == 6


def test_put_get_reopen_and_write_only_mode(tmp_path: Path) -> None:
    path = tmp_path / "c.sqlite"
    with ResponseCache(path) as cache:
        cache.put("k", {"outputs": [[{"token": "banana", "confidence": 91.5}]]})
        assert cache.get("k") == {"outputs": [[{"token": "banana", "confidence": 91.5}]]}
        assert cache.get("missing") is None and (cache.hits, cache.misses) == (1, 1)
    with ResponseCache(path, read=False) as cache:
        assert cache.get("k") is None  # --no-cache: never read...
        cache.put("k2", {"v": 2})  # ...but still written
    with ResponseCache(path) as cache:
        assert len(cache) == 2 and cache.get("k2") == {"v": 2}
    mode = sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_a_file_that_is_no_cache_is_rejected(tmp_path: Path) -> None:
    junk = tmp_path / "junk.sqlite"
    junk.write_text("not a database at all, just text " * 40)
    with pytest.raises(BiteaskInputError) as info:
        ResponseCache(junk)
    assert str(junk) in str(info.value)


WRITER = """
import sys
from pathlib import Path
from biteask.backends.cache import ResponseCache
cache = ResponseCache(Path(sys.argv[1]))
i = 0
while True:
    cache.put(f"key{i}", {"i": i, "pad": "x" * 2000})
    i += 1
    if i == 50:
        print("ready", flush=True)
"""


def test_a_writer_killed_midway_leaves_a_consistent_cache(tmp_path: Path) -> None:
    path = tmp_path / "killed.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == b"ready"
    time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with ResponseCache(path) as cache:
        count = len(cache)
        assert count >= 50
        # Every stored answer is whole, and they are exactly keys 0..count-1.
        for i in (0, count // 2, count - 1):
            value = cache.get(f"key{i}")
            assert value is not None and value["i"] == i and len(value["pad"]) == 2000
        assert cache.get(f"key{count}") is None
    assert sqlite3.connect(path).execute("PRAGMA integrity_check").fetchone()[0] == "ok"
