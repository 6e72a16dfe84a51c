"""Shared helpers of the openai/record/cache tests: images, a stub server, a fast backend."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer
from PIL import Image
from typer.testing import CliRunner

from biteask.backends.cache import ResponseCache
from biteask.backends.openai import OpenAIBackend, OpenAIConfig, encode_image
from biteask.cli import record as cli_record
from biteask.foods import FoodCatalog, default_catalog
from chat_server import PlateResponder, StubServer, StubState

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


#: Options that make `biteask record` fast in tests.
FAST = ["--timeout", "2", "--retries", "2", "--backoff", "0.01", "--no-progress"]


def record_app() -> typer.Typer:
    """A throwaway app with only the ``record`` command."""
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """Throwaway app for the tests."""

    cli_record.register(app)
    return app


def run_record(server: StubServer, manifest: Path, out: Path, *extra: str) -> tuple[int, str]:
    """Run ``biteask record`` against ``server``; its exit code and output on one line."""
    result = CliRunner().invoke(
        record_app(),
        ["record", str(manifest), "--out", str(out), "--base-url", server.base_url, *FAST, *extra],
    )
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, " ".join(result.output.split())  # undo rich's line wrapping


def three_plates(folder: Path) -> Path:
    """A manifest of three plates (two dishes, a context-only sauce) with their images."""
    entries: list[dict[str, Any]] = [
        {
            "file": "images/dessert/1.png",
            "dish": "dessert",
            "items": {"brownie": "skewer", "banana": "skewer", "chocolate sauce": "dip"},
        },
        {"file": "images/dessert/2.png", "dish": "dessert", "items": {"banana": "skewer"}},
        {
            "file": "images/pasta/3.png",
            "dish": "pasta",
            "items": {"fettuccine": "twirl", "chicken": "skewer", "broccoli": "skewer"},
        },
    ]
    for i, entry in enumerate(entries):
        make_png(folder / entry["file"], color=(40 + 60 * i, 90, 30))
    return write_manifest(folder / "manifest.json", entries)


@dataclass
class Recorder:
    """`biteask record` running in its own process, so that a test can SIGKILL it."""

    args: list[str]
    env: dict[str, str]
    process: subprocess.Popen[bytes]

    def wait_until(self, ready: Callable[[], bool], interval: float = 0.005) -> None:
        """Poll ``ready`` until it holds, the process ends, or 30 s pass."""
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and self.process.poll() is None:
            if ready():
                return
            time.sleep(interval)

    def kill(self) -> None:
        """SIGKILL, as a crash would: nothing gets to clean up."""
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()

    def rerun(self) -> subprocess.CompletedProcess[str]:
        """The same command again, to its end."""
        return subprocess.run(self.args, env=self.env, capture_output=True, text=True, timeout=60)


def start_recorder(manifest: Path, out: Path, base_url: str, *options: str) -> Recorder:
    """Start ``python -m biteask.cli.record record MANIFEST --out OUT`` with ``options``."""
    args = [
        sys.executable,
        "-m",
        "biteask.cli.record",
        "record",
        str(manifest),
        "--out",
        str(out),
        "--base-url",
        base_url,
        *options,
        *FAST,
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    process = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return Recorder(args, env, process)
