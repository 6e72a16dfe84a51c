"""Requests and wall time per Rule-2 decision (N_batch = 10 samples) against a slow server.

A local OpenAI-compatible stub adds a fixed latency to every request (200 ms by
default). One decision needs 10 samples of m1 for one image; they are asked
three ways:

* ``n=10``: one request with ``n=10`` (what the backend does by default);
* concurrent singles: 10 requests with ``n=1`` at once (the fallback for
  servers that refuse ``n > 1``);
* sequential singles: 10 requests one after another.

Run: ``python benchmarks/bench_openai_latency.py [--latency 0.2] [--repeats 5]``.
Target: one request and at most 1.3× the latency of a single call.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

from biteask.backends.openai import OpenAIBackend, OpenAIConfig, encode_image
from biteask.foods import default_catalog

# The local chat-completions server is a test tool (tests/chat_server.py), not in the package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from chat_server import PlateResponder, StubServer, StubState


def decision_time(
    backend: OpenAIBackend, server: StubServer, image_path: Path, samples: int, tag: str
) -> tuple[float, int]:
    """Wall time and request count of one decision's samples (fresh ids: no cache)."""
    image = backend.image(image_path)
    before = len(server.state.requests)
    start = time.perf_counter()
    result = backend.detect(image, [f"{tag}/{i}" for i in range(samples)])
    elapsed = time.perf_counter() - start
    assert len(result.samples) == samples, result.skipped
    return elapsed, len(server.state.requests) - before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--latency", type=float, default=0.2, help="seconds added per request")
    parser.add_argument("--samples", type=int, default=10, help="samples per decision")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    catalog = default_catalog()
    with tempfile.TemporaryDirectory() as tmp:
        image_path = Path(tmp) / "plate.png"
        Image.new("RGB", (640, 480), (180, 120, 60)).save(image_path)
        truth = {encode_image(image_path).sha256: ["banana", "brownie"]}
        state = StubState(PlateResponder(catalog, truth, seed=0), latency=args.latency)
        with StubServer(state) as server:

            def make(use_n: bool = True, concurrency: int = args.samples) -> OpenAIBackend:
                config = OpenAIConfig(
                    model="gpt-4o",
                    base_url=server.base_url,
                    timeout=10.0,
                    use_n=use_n,
                    concurrency=concurrency,
                )
                return OpenAIBackend(config, catalog)

            scenarios = [
                ("single call (n=1)", make(), 1),
                (f"n={args.samples} in one request", make(), args.samples),
                (f"{args.samples} concurrent single requests", make(use_n=False), args.samples),
                (
                    f"{args.samples} sequential single requests",
                    make(use_n=False, concurrency=1),
                    args.samples,
                ),
            ]
            rows: list[tuple[str, int, float]] = []
            for name, backend, samples in scenarios:
                decision_time(backend, server, image_path, samples, "warmup")  # probe, connect
                times, requests = [], 0
                for rep in range(args.repeats):
                    elapsed, requests = decision_time(
                        backend, server, image_path, samples, f"rep{rep}"
                    )
                    times.append(elapsed)
                rows.append((name, requests, statistics.median(times)))
    single = rows[0][2]
    print(
        f"latency per request: {args.latency * 1000:.0f} ms; median of {args.repeats} "
        f"decisions of {args.samples} samples"
    )
    print(f"{'scenario':38} {'requests':>8} {'wall ms':>9} {'× single':>9}")
    for name, requests, wall in rows:
        print(f"{name:38} {requests:>8} {wall * 1000:>9.1f} {wall / single:>9.2f}")


if __name__ == "__main__":
    main()
