"""What `biteask record` books against what the server served, over many SIGKILLs.

A recorder runs in its own process against the local test server
(``tests/chat_server.py``, which counts the tokens of every answer it sends,
also of answers the client never read). It is killed (SIGKILL) after a
seeded number of further requests, with requests in flight, and restarted;
a recording that finishes is followed by a new one. At the end the spend the
state files hold is compared with the tokens the server served.

Run: ``python benchmarks/record_kills.py [--kills 33] [--seed 0] [--src PATH]``
(``--src`` names the ``src`` folder of the biteask the recorder runs, e.g.
another checkout's). A negative difference is spend lost to kills, which lets
``--max-cost`` be exceeded; the target is a difference of at least 0.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from biteask.record import RecordState, companion
from chat_server import StubServer
from openai_testkit import FAST, REPO, stub, three_plates, truth_of

OPTIONS = ["-T", "2", "--batch", "3", "--max-n", "1", "--test-dish", "pasta"]


def booked(folder: Path) -> tuple[int, float]:
    """Tokens and cost the state files of every recording in ``folder`` hold."""
    tokens, cost = 0, 0.0
    for out in sorted(folder.glob("rec*.jsonl")):
        state = RecordState.load(companion(out, ".state.json"))
        if state is not None:
            tokens += state.spent.prompt_tokens + state.spent.completion_tokens
            cost += state.spent.cost_usd
    return tokens, cost


def wait(condition: Callable[[], bool], seconds: float = 60.0) -> None:
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)


def run_and_kill(srv: StubServer, command: list[str], env: dict[str, str], after: int) -> bool:
    """Start a recorder, SIGKILL it ``after`` requests on; False if it finished first."""
    process = subprocess.Popen(
        command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    target = len(srv.state.requests) + after
    wait(lambda: len(srv.state.requests) >= target or process.poll() is not None)
    if process.poll() is not None:
        return False
    process.kill()
    process.wait()
    wait(lambda: srv.state.in_flight == 0)  # the server answers what was in flight
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--kills", type=int, default=33)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--latency", type=float, default=0.2)
    parser.add_argument("--src", type=Path, default=REPO / "src")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    env = {**os.environ, "PYTHONPATH": str(args.src.resolve())}
    folder = Path(tempfile.mkdtemp(prefix="biteask-kills-"))
    plates = three_plates(folder)
    number, kills = 0, 0
    with stub(truth_of(plates), seed=args.seed, latency=args.latency) as srv:
        while kills < args.kills:
            out = folder / f"rec{number}.jsonl"
            command = [sys.executable, "-m", "biteask.cli.record", "record", str(plates)]
            command += ["--out", str(out), "--base-url", srv.base_url, *OPTIONS, *FAST]
            if run_and_kill(srv, command, env, rng.randint(1, 8)):
                kills += 1
            else:
                number += 1  # finished before the kill: the next run starts a new recording
        served = srv.state.served_prompt_tokens + srv.state.served_completion_tokens
        requests = len(srv.state.requests)
    tokens, cost = booked(folder)
    print(f"kills {kills}, requests served {requests}, recordings {number + 1}")
    print(f"tokens served {served:,}, booked {tokens:,}: {100 * (tokens - served) / served:+.1f} %")
    print(f"cost booked ${cost:.4f}")


if __name__ == "__main__":
    main()
