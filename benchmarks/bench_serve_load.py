"""Load on ``biteask serve``: N sessions answered through whole meals at once, and the latencies.

The load test's clients (``tests/test_web_load.py``) on one real server
(``--rule-m1 always --rule-m2 always``, the simulated robot moving
``--motion-seconds`` per attempt): every session is opened through the JSON
API and answered by its own client at the same time. Once every meal has
ended the server is stopped and the logs are checked against what the
clients were told. Printed: sessions, answers (accepted), double presses
refused, STOPs sent during motion, lost and misapplied answers, answers in a log that were never
accepted, meals not ended, and answer latency p50/p95/max in ms, both the
answer POST's round trip and the time from sending an answer to reading the
next question from the state (the clients poll every ``POLL_S`` when no
question is shown, so that figure is up to that much late), and the wall
time. Run:
``python benchmarks/bench_serve_load.py [--sessions 20] [--motion-seconds 0.05] [--seed 0]``
(``--sessions 1,20 --stop-share 0.5,0.2``: both loads in the same run, one after the
other, each on a fresh server and folder, its own stop share; then both STOP POST p95s and
their ratio, as the goal "p95 with 20 meals at most twice the one with 1, in the same run"
is worded)
(``--stop-share 0.2``: the share of the rounds in motion in which a client presses STOP,
for more STOP figures: the STOP POST's round trip p50/p95/max, which answers once the
cancel is sent; the server's own time from reading the press to the cancel sent, from
the logs' ``cancel_ms``; the click to the robot's cancel, from the client's send to the
logs' ``cancel_at``, both by this machine's wall clock; and the clients' own event-loop
lag, which every round trip they time includes)
(``--raw FILE``: append the run's STOP figures to FILE as one JSON line, to pool
several runs' STOPs into one p95: ``benchmarks/stop_pool.py FILE``)
(``--kills N``: SIGKILL the server N times mid-meal, every ``--kill-every`` accepted
answers, restarting it on the same folder each time)
(``--client-loop asyncio``: the load clients on asyncio's own loop, as before
2026-12-25; the default, uvloop, lags less. The server runs on uvloop either way
where it is installed)
(``--probe``: during each load, one more meal's STOP is pressed every 50–150 ms from a
process of its own, ``benchmarks/stop_probe.py``, as a person's browser on its own device
would: its round trips carry none of the load clients' own loop lag. Printed per load,
and with several loads the ratio of its p95s too; the load's own figures leave its meal out).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Coroutine
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from biteask.live.log import SessionLog
from test_web_load import (
    POLL_S,
    Audit,
    Limits,
    MealRun,
    Meanwhile,
    audit,
    percentile,
    run_meals,
    wait_for_answers,
)
from web_server import ServeProcess


def _latency(name: str, values: list[float]) -> str:
    if not values:
        return f"{name:<28} (none)"
    figures = (percentile(values, 0.5), percentile(values, 0.95), max(values))
    return f"{name:<28} p50 {figures[0]:7.1f}  p95 {figures[1]:7.1f}  max {figures[2]:7.1f}"


PROBE = Path(__file__).resolve().parent / "stop_probe.py"


def cancel_ms(folder: Path, runs: list[MealRun]) -> list[float]:
    """Each STOP's ``cancel_ms`` from the load's logs: the press read to the cancel sent."""
    found = []
    for db in (folder / f"{run.sid}.db" for run in runs):
        with SessionLog.open(db) as log:
            stops = log.events("stop_pressed")
            # A server from before cancel_ms was logged has none: then the line says "(none)".
            found += [float(e.data["cancel_ms"]) for e in stops if "cancel_ms" in e.data]
    return found


def click_to_cancel(folder: Path, runs: list[MealRun]) -> list[float]:
    """Ms from each STOP's click (the client's send) to the robot's cancel (``cancel_at``).

    Both are ``time.time()`` on this machine. A client's STOPs are answered
    one at a time and logged in order, so its n-th click is its log's n-th
    ``stop_pressed``; a session whose counts differ (a STOP sent as the server
    died) is left out rather than paired wrongly.
    """
    found = []
    for run in runs:
        with SessionLog.open(folder / f"{run.sid}.db") as log:
            stops = [e.data for e in log.events("stop_pressed")]
        if len(stops) != len(run.stop_sent) or not all("cancel_at" in d for d in stops):
            continue
        pairs = zip(stops, run.stop_sent, strict=True)
        found += [(data["cancel_at"] - sent) * 1000 for data, sent in pairs]
    return found


async def with_lag(meals: Awaitable[list[MealRun]]) -> tuple[list[MealRun], list[float]]:
    """The meals, and the clients' own event-loop lag meanwhile (ms late on a 10 ms sleep).

    The clients share one process: when its loop is late, every round trip it
    times is late by as much, whatever the server did.
    """
    lag: list[float] = []
    done = asyncio.Event()

    async def watch() -> None:
        while not done.is_set():
            started = time.perf_counter()
            await asyncio.sleep(0.01)
            lag.append((time.perf_counter() - started - 0.01) * 1000)

    watcher = asyncio.ensure_future(watch())
    try:
        return await meals, lag
    finally:
        done.set()
        await watcher


def report(
    runs: list[MealRun],
    found: Audit,
    wall: float,
    cancels: tuple[list[float], list[float]],
    lag: list[float],
) -> None:
    """Print the figures of one load run."""
    refused = sum(len(run.refused) for run in runs)
    print(f"sessions                     {len(runs)}")
    print(f"answers (accepted)           {found.answers}")
    kinds = sum((run.kinds for run in runs), Counter[str]())
    print("  by kind: " + ", ".join(f"{kind} {n}" for kind, n in sorted(kinds.items())))
    print(f"double presses refused (409) {refused}")
    print(f"STOPs sent during motion     {sum(run.stops for run in runs)}")
    print(f"answers held (423, < window) {sum(run.held for run in runs)}")
    print(f"lost answers                 {len(found.lost)}")
    print(f"misapplied answers           {len(found.misapplied)}")
    print(f"logged but never accepted    {len(found.unaccepted)}")
    print(f"meals not ended              {len(found.not_ended)}")
    print("answer latency, ms:")
    print("  " + _latency("POST round trip", [p for run in runs for p in run.post_ms]))
    print("  " + _latency("answer -> next question", [p for run in runs for p in run.next_ms]))
    print("STOP latency, ms (POST round trip, the cancel sent before it answers):")
    print("  " + _latency("STOP POST round trip", [p for run in runs for p in run.stop_ms]))
    print("  " + _latency("press read -> cancel sent", cancels[0]))
    print("  " + _latency("click -> robot's cancel", cancels[1]))
    print("  " + _latency("clients' own loop lag", lag))
    print(f"wall time                    {wall:.1f} s")
    print(f"log events (one commit each) {found.events} ({found.events / wall:.0f}/s)")
    if any(run.outages for run in runs):
        uncertain = sum(len(run.uncertain) for run in runs)
        print(f"rounds without a server      {sum(run.outages for run in runs)}")
        print(f"answers sent as it died      {uncertain} (applied or not: no reply came)")
    problems = found.lost + found.misapplied + found.unaccepted + found.not_ended
    for problem in problems + found.stops_unlogged:
        print(f"  problem: {problem}")


def _killer(server: ServeProcess, kills: int, every: int) -> Meanwhile:
    """Kill the server (SIGKILL) ``kills`` times, every ``every`` answers, restarting it."""

    async def kill(answered: Callable[[], int]) -> None:
        for number in range(1, kills + 1):
            await wait_for_answers(answered, number * every, timeout=300.0)
            await asyncio.to_thread(server.kill)
            await asyncio.to_thread(server.restart)

    return kill


def _counts(text: str, name: str) -> list[str]:
    parts = [part.strip() for part in text.split(",")]
    if not all(parts):
        raise SystemExit(f"{name}: expected a value or a comma-separated list, got {text!r}")
    return parts


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sessions",
        default="20",
        help="meals at once; a list (1,20) runs each load in turn, each on a fresh server",
    )
    parser.add_argument("--motion-seconds", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--deadline", type=float, default=300.0, help="seconds per meal, at most")
    parser.add_argument(
        "--kills", type=int, default=0, help="SIGKILL and restart the server N times"
    )
    parser.add_argument("--kill-every", type=int, default=200, help="answers between kills")
    parser.add_argument(
        "--stop-share",
        default="0.1",
        help="share of the motions seen that are stopped; a list gives one per --sessions",
    )
    parser.add_argument(
        "--poll-ms",
        type=float,
        default=POLL_S * 1000,
        help="ms between a client's state reads while no question is shown (the load test's"
        " 20 by default; the page itself is told of changes on its event stream, and beats"
        " once a second)",
    )
    parser.add_argument(
        "--probe",
        action="store_true",
        help="time STOPs of one more meal from a process of its own (benchmarks/stop_probe.py)",
    )
    parser.add_argument(
        "--client-loop",
        choices=("asyncio", "uvloop"),
        default="uvloop",
        help="the load clients' event loop (uvloop, C, lags less behind 20 meals' clients; "
        "asyncio: as before 2026-12-25)",
    )
    parser.add_argument(
        "--raw",
        type=Path,
        default=None,
        help="append each load's STOP figures (ms, one JSON line) to this file, to pool runs",
    )
    args = parser.parse_args()
    try:
        args.loads = [int(n) for n in _counts(args.sessions, "--sessions")]
        shares = [float(x) for x in _counts(args.stop_share, "--stop-share")]
    except ValueError as exc:
        raise SystemExit(f"--sessions or --stop-share: {exc}") from None
    if len(shares) == 1:
        shares *= len(args.loads)
    if len(shares) != len(args.loads) or min(args.loads) < 1:
        raise SystemExit("--stop-share: one value, or one per --sessions (each at least 1)")
    args.shares = shares
    return args


def _run_clients(
    name: str, clients: Coroutine[Any, Any, tuple[list[MealRun], list[float]]]
) -> tuple[list[MealRun], list[float]]:
    """Run the load clients on ``asyncio.run`` or ``uvloop.run`` (``--client-loop``)."""
    if name == "uvloop":
        import uvloop

        return uvloop.run(clients)
    return asyncio.run(clients)


class Probe:
    """``stop_probe.py`` on a server, from its start to :meth:`result`."""

    def __init__(self, base: str, folder: Path, seed: int) -> None:
        self.out = folder.parent / f"{folder.name}.probe.json"
        command = [sys.executable, str(PROBE), base, str(self.out), "--seed", str(seed)]
        self.process = subprocess.Popen(command)

    def result(self) -> list[float]:
        """Stop it; its STOP round trips (ms)."""
        self.process.terminate()
        if self.process.wait(timeout=60) != 0:
            raise SystemExit(f"stop_probe.py exited {self.process.returncode}")
        timed: list[float] = json.loads(self.out.read_text(encoding="utf-8"))
        self.out.unlink()
        return timed


def run_load(
    args: argparse.Namespace, sessions: int, stop_share: float
) -> tuple[list[float], list[float], bool]:
    """One load on a fresh server: print its figures; its STOP POST round trips, the probe's
    (``--probe``; else empty), and whether every answer was kept (none lost or misapplied,
    every meal ended, every STOP logged)."""
    serve_args = ["--rule-m1", "always", "--rule-m2", "always"]
    serve_args += ["--motion-seconds", str(args.motion_seconds)]
    print(f"biteask serve {' '.join(serve_args)}; clients poll every {args.poll_ms:g} ms")
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        server = ServeProcess.start(folder, *serve_args)
        probe = Probe(server.base, folder, args.seed) if args.probe else None
        try:
            started = time.perf_counter()
            limits = Limits(max_iterations=100_000, deadline_s=args.deadline)
            meanwhile = _killer(server, args.kills, args.kill_every) if args.kills else None
            meals = run_meals(
                server.base, sessions, limits, args.seed, meanwhile, stop_share, args.poll_ms / 1000
            )
            runs, lag = _run_clients(args.client_loop, with_lag(meals))
            wall = time.perf_counter() - started
            probed = [] if probe is None else probe.result()
        finally:
            server.stop()
        found = audit(folder, runs)
        cancels = (cancel_ms(folder, runs), click_to_cancel(folder, runs))
    report(runs, found, wall, cancels, lag)
    if probe is not None:
        print("  " + _latency("probe's STOP POST (own loop)", probed))
    stop_post = [p for run in runs for p in run.stop_ms]
    if args.raw is not None:
        line = {"sessions": sessions, "seed": args.seed, "poll_ms": args.poll_ms}
        line["client_loop"] = args.client_loop
        line["stop_post_ms"] = stop_post
        line["click_to_cancel_ms"] = cancels[1]
        if probe is not None:
            line["probe_stop_post_ms"] = probed
        with args.raw.open("a", encoding="utf-8") as out:
            out.write(json.dumps(line) + "\n")
    problems = found.lost + found.misapplied + found.unaccepted + found.not_ended
    return stop_post, probed, not problems and not found.stops_unlogged


def main() -> int:
    """Run each load once and print its figures; 1 when an answer was lost or misapplied."""
    args = _arguments()
    p95: dict[int, float] = {}
    probe_p95: dict[int, float] = {}
    kept = True
    for number, (sessions, share) in enumerate(zip(args.loads, args.shares, strict=True)):
        if number:
            print()
        stop_post, probed, ok = run_load(args, sessions, share)
        kept = kept and ok
        if stop_post:
            p95[sessions] = percentile(stop_post, 0.95)
        if probed:
            probe_p95[sessions] = percentile(probed, 0.95)
    if len(args.loads) > 1:
        # The goal's own wording: both loads in the same run, one after the other.
        print()
        figures = ", ".join(f"{n} sessions {p95[n]:.1f}" for n in args.loads if n in p95)
        print(f"STOP POST p95, ms: {figures}")
        low, high = min(args.loads), max(args.loads)
        if low in p95 and high in p95 and low != high:
            print(f"STOP POST p95 ratio, {high} sessions over {low}: {p95[high] / p95[low]:.2f}")
        if low in probe_p95 and high in probe_p95 and low != high:
            figures = f"{low} sessions {probe_p95[low]:.1f}, {high} sessions {probe_p95[high]:.1f}"
            print(f"probe's STOP POST p95, ms (its meal beside the load's): {figures}")
            print(
                f"probe's STOP POST p95 ratio, {high} sessions over {low}: "
                f"{probe_p95[high] / probe_p95[low]:.2f}"
            )
    return 0 if kept else 1


if __name__ == "__main__":
    raise SystemExit(main())
