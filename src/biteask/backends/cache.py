"""A content-addressed SQLite store of model answers, so that a rerun costs no calls.

A key is the SHA-256 of a canonical JSON of everything that determines an
answer. For the OpenAI backend that is the request body exactly as it is sent
(model, messages with the image, sampling parameters; see
:mod:`biteask.backends.openai.requests`) and the sample id (purpose and
trial: sample 3 of a batch is another draw than sample 4). The value is the
parsed answer (ranked candidates) and the usage of the call that produced
it, as JSON, with the version of the parser that read it (the backend asks
again for entries an older parser misread).

The database runs in WAL mode: every ``put`` is its own committed
transaction, so a process killed at any moment leaves the store consistent
(at worst without its last answer). ``read=False`` (``--no-cache``) skips
lookups but still stores fresh answers.

:class:`CachingBackend` puts a cache around any backend: the OpenAI backend
keys a trial by the hash of the request it sends, every other backend by
what the trial asks (:func:`identity_key`).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from biteask.backends.base import Answer, Backend, Query
from biteask.backends.batching import ask_all
from biteask.errors import BiteaskInputError
from biteask.io.sqlite_store import Schema, connect
from biteask.outputs import Candidate, ModuleOutput

CACHE_SCHEMA = "biteask.cache/1"
#: The cache file's migrations (see :mod:`biteask.io.sqlite_store`); 1: as before versions.
CACHE_FILE = Schema(
    "an answer cache",
    (
        (
            "CREATE TABLE IF NOT EXISTS answers ("
            " key TEXT PRIMARY KEY, value TEXT NOT NULL, created REAL NOT NULL)",
            "CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT)",
            f"INSERT OR IGNORE INTO meta VALUES ('schema', '{CACHE_SCHEMA}')",
        ),
    ),
)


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
            # NORMAL is durable against a killed process in WAL mode (not a power cut).
            self._db = connect(
                path,
                str(path),
                CACHE_FILE,
                wal=True,
                synchronous="NORMAL",
                timeout=30.0,
                check_same_thread=False,
            )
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


def outputs_to_json(outputs: Sequence[ModuleOutput]) -> list[list[dict[str, Any]]]:
    """Ranked outputs as JSON lists of ``{"token", "confidence"}`` (how entries hold them)."""
    return [[{"token": c.token, "confidence": c.confidence} for c in o.candidates] for o in outputs]


def outputs_from_json(value: Any) -> tuple[ModuleOutput, ...]:
    """The outputs :func:`outputs_to_json` wrote."""
    return tuple(
        ModuleOutput(tuple(Candidate(c["token"], c["confidence"]) for c in o)) for o in value
    )


def identity_key(backend: Backend, query: Query, trial: int) -> str:
    """The cache key of one trial by what it asks: backend, model, image, module, sample.

    The image's digest is part of it, so another image under the same id
    (an edited plate photo) is asked again, not answered from the cache.
    """
    return cache_key(
        {
            "backend": backend.name,
            "model": backend.model,
            "instance": query.image.instance_id,
            "image_sha256": query.image.sha256,
            "module": query.module.name,
            "purpose": str(query.purpose),
            "trial": trial,
            "upstream": query.upstream,
        }
    )


class CachingBackend:
    """Any backend, with its answers kept in a :class:`ResponseCache`.

    The key of a trial is ``inner.cache_key(query, trial)`` when the backend
    offers one (the OpenAI backend's is the hash of the request body it
    sends), else :func:`identity_key`. Answers with a ``problem`` (a sample
    that could not be read) are not kept, so a rerun asks for them again.
    Entries hold ``outputs`` and ``usage`` as the OpenAI backend's own
    entries do; an answer read back says so in its usage (``cached`` 1.0).
    """

    def __init__(self, inner: Backend, cache: ResponseCache) -> None:
        self.inner = inner
        self.cache = cache
        self.name = inner.name
        self.model = inner.model
        self.simulated = inner.simulated

    def key(self, query: Query, trial: int) -> str:
        """The cache key of one trial of ``query``."""
        own = getattr(self.inner, "cache_key", None)
        if callable(own):
            return str(own(query, trial))
        return identity_key(self.inner, query, trial)

    def ask(self, query: Query) -> list[Answer]:
        """One answer per trial: from the cache, else from the inner backend (then kept)."""
        return self.ask_many([query])[0]

    def ask_many(self, queries: Sequence[Query]) -> list[list[Answer]]:
        """Every query's answers; the misses of all queries go to the inner backend together."""
        keys = [{t: self.key(q, t) for t in q.trials} for q in queries]
        found: list[dict[int, Answer]] = []
        misses: list[tuple[int, Query]] = []
        for index, query in enumerate(queries):
            hits = {t: a for t, k in keys[index].items() if (a := self._get(k)) is not None}
            found.append(hits)
            missing = tuple(t for t in keys[index] if t not in hits)
            if missing:
                misses.append((index, replace(query, trials=missing)))
        if misses:
            answers = ask_all(self.inner, [miss for _, miss in misses])
            for (index, miss), got in zip(misses, answers, strict=True):
                for trial, answer in zip(miss.trials, got, strict=True):
                    found[index][trial] = answer
                    if answer.problem is None:
                        self._put(keys[index][trial], answer)
        return [[hits[t] for t in q.trials] for q, hits in zip(queries, found, strict=True)]

    def _get(self, key: str) -> Answer | None:
        value = self.cache.get(key)
        if value is None:
            return None
        usage = value.get("usage")
        return Answer(
            outputs_from_json(value["outputs"]),
            {**usage, "cached": 1.0} if isinstance(usage, dict) else None,
        )

    def _put(self, key: str, answer: Answer) -> None:
        self.cache.put(key, {"outputs": outputs_to_json(answer.outputs), "usage": answer.usage})
