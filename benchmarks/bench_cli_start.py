"""CPU of one start of the command line: what every ``biteask`` process pays before it works.

Runs each start ``--runs`` times in a fresh interpreter and prints the median
CPU (user + system, from ``getrusage`` of the finished children: machines
here are shared, and CPU time is less noisy than wall time) and wall time:

* ``import biteask.cli``: every command's registration;
* ``biteask --help``;
* ``import biteask.cli.serve, biteask.web.app``: what ``biteask serve`` loads
  before it listens.

Run: ``python benchmarks/bench_cli_start.py [--runs 7] [--src DIR]``
(``--src``: put DIR, another checkout's ``src``, first on the import path, to
measure it beside this one).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

STARTS: dict[str, list[str]] = {
    "import biteask.cli": ["-c", "import biteask.cli"],
    "biteask --help": ["-m", "biteask.cli", "--help"],
    "serve's imports": ["-c", "import biteask.cli.serve, biteask.web.app"],
}


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(argv: list[str], runs: int, env: dict[str, str]) -> tuple[float, float]:
    """Median (CPU s, wall s) of ``runs`` fresh interpreters running ``argv``."""
    cpu, wall = [], []
    for _ in range(runs):
        before, start = _children_cpu(), time.perf_counter()
        subprocess.run([sys.executable, *argv], check=True, capture_output=True, env=env)
        wall.append(time.perf_counter() - start)
        cpu.append(_children_cpu() - before)
    return statistics.median(cpu), statistics.median(wall)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--src", help="a checkout's src folder to import biteask from")
    args = parser.parse_args()
    env = dict(os.environ)
    if args.src:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [args.src, env.get("PYTHONPATH")]))
    print(f"{'start':<20} {'CPU s':>7} {'wall s':>7}   (median of {args.runs})")
    for name, argv in STARTS.items():
        cpu, wall = measure(argv, args.runs, env)
        print(f"{name:<20} {cpu:>7.2f} {wall:>7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
