"""A content-addressed SQLite store of model answers, so that a rerun costs no calls.

A key is the SHA-256 of a canonical JSON of everything that determines an
answer: the digest of the image bytes, the prompt (messages with images
replaced by their digests), the model, the sampling parameters, and the
sample id (purpose and trial — sample 3 of a batch is another draw than
sample 4). The value is the parsed answer (ranked candidates) and the usage of
the call that produced it, as JSON, with the version of the parser that read
it (the backend asks again for entries an older parser misread).

The database runs in WAL mode: every ``put`` is its own committed
transaction, so a process killed at any moment leaves the store consistent
(at worst without its last answer). ``read=False`` (``--no-cache``) skips
lookups but still stores fresh answers.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError

CACHE_SCHEMA = "biteask.cache/1"


def cache_key(parts: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``parts`` (sorted keys, no spaces)."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class ResponseCache:
    """Answers stored by key; thread-safe; ``read=False`` only writes."""

    def __init__(self, path: Path, read: bool = True) -> None:
        self.path = path
        self.read = read
        self.hits = 0
        self.misses = 0
        self._lock = threading.Lock()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(str(path), check_same_thread=False, timeout=30.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            # NORMAL is durable against a killed process in WAL mode (not a power cut).
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS answers ("
                " key TEXT PRIMARY KEY, value TEXT NOT NULL, created REAL NOT NULL)"
            )
            self._db.execute("CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT)")
            self._db.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (CACHE_SCHEMA,))
            self._db.commit()
            row = self._db.execute("SELECT value FROM meta WHERE name='schema'").fetchone()
        except sqlite3.DatabaseError as exc:
            raise BiteaskInputError(str(path), f"is not a usable cache database ({exc})") from None
        if row is None or row[0] != CACHE_SCHEMA:
            raise BiteaskInputError(str(path), f"is a cache of another schema ({row})")

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored value for ``key``, or ``None`` (always ``None`` when not reading)."""
        if not self.read:
            with self._lock:
                self.misses += 1
            return None
        with self._lock:
            row = self._db.execute("SELECT value FROM answers WHERE key=?", (key,)).fetchone()
            if row is None:
                self.misses += 1
                return None
            self.hits += 1
        value: dict[str, Any] = json.loads(row[0])
        return value

    def put(self, key: str, value: Mapping[str, Any]) -> None:
        """Store ``value`` under ``key`` (replacing an older answer), committed at once."""
        text = json.dumps(value, sort_keys=True, ensure_ascii=False)
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO answers VALUES (?, ?, ?)", (key, text, time.time())
            )
            self._db.commit()

    def __len__(self) -> int:
        with self._lock:
            row = self._db.execute("SELECT COUNT(*) FROM answers").fetchone()
        return int(row[0])

    def close(self) -> None:
        """Close the database."""
        with self._lock:
            self._db.close()

    def __enter__(self) -> ResponseCache:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
