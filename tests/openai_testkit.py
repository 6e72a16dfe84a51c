"""Shared helpers of the openai/record/cache tests: images, a stub server, a fast backend."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from PIL import Image

from biteask.backends.cache import ResponseCache
from biteask.backends.openai import OpenAIBackend, OpenAIConfig, encode_image
from biteask.backends.openai_stub import PlateResponder, StubServer, StubState
from biteask.foods import FoodCatalog, default_catalog

REPO = Path(__file__).resolve().parents[1]
FLAIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "flair"
FLAIR_MISSING = "real FLAIR images not found at ../shared/data/flair (shared folder absent)"


def make_png(
    path: Path,
    size: tuple[int, int] = (64, 48),
    color: tuple[int, int, int] = (200, 80, 40),
    mode: str = "RGB",
    fmt: str = "PNG",
) -> Path:
    """Write a small solid image (distinct colours give distinct bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fill: Any = (*color, 128) if mode == "RGBA" else color
    Image.new(mode, size, fill).save(path, format=fmt)
    return path


def write_manifest(path: Path, entries: Sequence[dict[str, Any]]) -> Path:
    """Write a manifest JSON list."""
    path.write_text(json.dumps(list(entries), indent=1), encoding="utf-8")
    return path


def truth_of(manifest: Path, catalog: FoodCatalog | None = None) -> dict[str, list[str]]:
    """Digest of each image as sent → the catalog labels on it (for the stub's responder)."""
    catalog = catalog or default_catalog()
    truth: dict[str, list[str]] = {}
    for entry in json.loads(manifest.read_text(encoding="utf-8")):
        encoded = encode_image(manifest.parent / entry["file"])
        sent = _sent_digest(encoded.url)
        truth[sent] = [lbl for lbl in entry["items"] if catalog.canonical_label(lbl)]
    return truth


def _sent_digest(url: str) -> str:
    import base64
    import hashlib

    return hashlib.sha256(base64.b64decode(url.split(",", 1)[1])).hexdigest()


def fast_config(base_url: str, **changes: Any) -> OpenAIConfig:
    """A config with short timeouts and tiny backoffs for tests."""
    values: dict[str, Any] = {
        "model": "gpt-4o",
        "base_url": base_url,
        "timeout": 2.0,
        "max_retries": 2,
        "backoff_base": 0.01,
        "backoff_max": 0.05,
    }
    values.update(changes)
    return OpenAIConfig(**values)


@contextmanager
def stub(
    truth: dict[str, list[str]] | None = None, seed: int = 0, p_wrong: float = 0.15, **options: Any
) -> Iterator[StubServer]:
    """A running stub server with a :class:`PlateResponder`; ``options`` go to the state."""
    responder = PlateResponder(default_catalog(), truth or {}, p_wrong=p_wrong, seed=seed)
    state = StubState(responder, **options)
    with StubServer(state) as server:
        yield server


def backend(
    server: StubServer, cache: ResponseCache | None = None, **changes: Any
) -> OpenAIBackend:
    """An :class:`OpenAIBackend` on ``server`` with the fast config."""
    return OpenAIBackend(fast_config(server.base_url, **changes), default_catalog(), cache)
