"""Time ``biteask fit-simulator`` on pooled recordings of the built-in ``paper`` profile.

The recordings are what ``biteask record --backend simulated --seed s`` writes
for seeds 0..N-1 (default 24, as ``tests/test_simulator_fit_pooled.py`` pools
them), made once in a temporary folder. Then ``fit-simulator`` runs on them in
a fresh process each time (``--repeats``, default 3), as a user runs it, its
report and posterior check included; the CPU seconds (user + system, the
child's own, from ``os.wait4``) and the wall seconds of each run, and their
medians, are printed. CPU time is what a machine shared with other work keeps
steady; wall time is not. Each run's peak resident memory is printed too.
``--collector-running`` also runs the fit with Python's cycle collector left
running (``gc.disable`` made a no-op, so
``backends/simulated/gcpause.py`` pauses nothing): what pausing it saves.

Run: ``python benchmarks/bench_fit.py`` (``--seeds 8`` for a quicker one;
``--keep DIR`` to keep the recordings and the fitted profile there).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile
from biteask.cli.record_protocol import record_protocol
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig


def record(folder: Path, seeds: int) -> list[Path]:
    """One recording per seed of the ``paper`` profile, as ``biteask record`` writes it."""
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    profile = load_simulator_profile(catalog, "paper")
    paths = []
    for seed in range(seeds):
        path = folder / f"seed{seed}.jsonl"
        backend = SimulatedBackend(catalog, profile, seed=seed)
        record_protocol(backend, dishes, catalog, ProtocolConfig(seed=seed), path)
        paths.append(path)
    return paths


#: ``python -c`` body of a fit with the cycle collector left running: ``gc.disable`` made a
#: no-op, so ``cycle_collection_paused`` pauses nothing (what pausing it saves).
_COLLECTOR_RUNNING = (
    "import gc, sys; gc.disable = lambda: None; "
    "from biteask.cli import main; sys.argv = ['biteask', *sys.argv[1:]]; main()"
)


def fit_once(paths: list[Path], out: Path, collector_running: bool = False) -> Run:
    """CPU seconds, wall seconds and peak memory of one ``biteask fit-simulator`` process."""
    fit = ["fit-simulator", *map(str, paths), "-o", str(out)]
    head = ["-c", _COLLECTOR_RUNNING] if collector_running else ["-m", "biteask.cli"]
    start = time.perf_counter()
    process = subprocess.Popen([sys.executable, *head, *fit], stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        raise SystemExit(f"fit-simulator exited {process.returncode}")
    # ru_maxrss is in KiB on Linux.
    return Run(usage.ru_utime + usage.ru_stime, wall, usage.ru_maxrss / 1024**2)


@dataclass(frozen=True)
class Run:
    """One fit-simulator process: CPU and wall seconds, peak resident memory in GiB."""

    cpu: float
    wall: float
    peak_gib: float


def report(label: str, runs: list[Run]) -> None:
    """Each run and the medians."""
    for k, run in enumerate(runs, start=1):
        print(
            f"{label} run {k}: {run.cpu:.1f} s CPU, {run.wall:.1f} s wall, {run.peak_gib:.2f} GiB"
        )
    cpu = statistics.median(r.cpu for r in runs)
    wall = statistics.median(r.wall for r in runs)
    print(f"{label} median over {len(runs)}: {cpu:.1f} s CPU, {wall:.1f} s wall")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=24, help="recordings to pool")
    parser.add_argument("--repeats", type=int, default=3, help="fit-simulator runs")
    parser.add_argument("--keep", type=Path, help="keep the recordings and profile here")
    parser.add_argument(
        "--collector-running",
        action="store_true",
        help="also fit with the cycle collector left running (what pausing it saves)",
    )
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_fit_")) if args.keep is None else args.keep
    folder.mkdir(parents=True, exist_ok=True)
    try:
        started = time.process_time()
        paths = record(folder, args.seeds)
        print(f"recorded {args.seeds} seeds in {time.process_time() - started:.1f} s of CPU")
        out = folder / "fitted.toml"
        report("fit-simulator", [fit_once(paths, out) for _ in range(args.repeats)])
        if args.collector_running:
            runs = [fit_once(paths, out, collector_running=True) for _ in range(args.repeats)]
            report("collector running", runs)
    finally:
        if args.keep is None:
            shutil.rmtree(folder)


if __name__ == "__main__":
    main()
