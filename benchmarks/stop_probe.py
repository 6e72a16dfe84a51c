"""A STOP button on a device of its own: one meal, STOP pressed again and again, each timed.

``bench_serve_load.py --probe`` runs this beside its load, in a process of its
own: its event loop does nothing but this meal's STOPs, as a person's browser
on their own tablet does, so the round trips it times are the server's (and
the machine's), not the load clients' own lag, which every STOP the load's
clients send includes (they share one process and one loop; the benchmark
prints that lag). It opens one meal through the JSON API and presses its
STOP every 50–150 ms (uniform, seeded) until SIGTERM, then writes the round
trips in ms as a JSON list to OUT. A STOP is answered whatever the meal's
screen shows (``SessionHub.stop``), so the meal need not move.

Run: ``python benchmarks/stop_probe.py BASE_URL OUT [--seed 0]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import random
import signal
import time
from pathlib import Path

import httpx

#: Seconds between two presses: uniform in this range.
GAP_S = (0.05, 0.15)


async def probe(base: str, seed: int) -> list[float]:
    """Open a meal on ``base`` and time its STOPs until SIGTERM; the round trips in ms."""
    ended = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, ended.set)
    rng = random.Random(seed)
    timed: list[float] = []
    async with httpx.AsyncClient(base_url=base, timeout=30.0) as client:
        api = (await client.get("/api/csrf")).json()["csrf"]
        opened = await client.post(
            "/api/sessions", json={"seed": 10_000 + seed}, headers={"X-CSRF-Token": api}
        )
        opened.raise_for_status()
        sid, csrf = opened.json()["id"], opened.json()["csrf"]
        headers = {"X-CSRF-Token": csrf}
        while not ended.is_set():
            started = time.perf_counter()
            answer = await client.post(f"/api/sessions/{sid}/stop", headers=headers)
            if answer.status_code != 200:
                raise SystemExit(f"stop_probe: STOP answered {answer.status_code}")
            timed.append((time.perf_counter() - started) * 1000)
            with contextlib.suppress(TimeoutError):  # the gap passed: press again
                await asyncio.wait_for(ended.wait(), rng.uniform(*GAP_S))
    return timed


def main() -> None:
    """Parse the arguments, probe, write the round trips."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", help="the server's base URL (http://127.0.0.1:PORT)")
    parser.add_argument("out", type=Path, help="JSON file for the round trips (ms)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    timed = asyncio.run(probe(args.base, args.seed))
    args.out.write_text(json.dumps(timed), encoding="utf-8")


if __name__ == "__main__":
    main()
