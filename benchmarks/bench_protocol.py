"""Time the paper's protocol, and its cost as the number of items grows.

(a) the whole ``biteask reproduce`` protocol on the built-in default
    (in-process: protocol alone, and protocol + report folder with plots;
    and the CLI as a subprocess, interpreter start-up included);
(b) the protocol on scaled simulated benchmarks: the paper's dishes replicated
    until the calibration and test splits together hold N items, for several N
    up to 100,000, with the time per item (a linear cost keeps it flat).

Run: ``python benchmarks/bench_protocol.py`` (``--quick`` for small sizes).
Targets on a 2-core machine: (a) under 2 s, (b) under 30 s at 100,000 items.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import Dish, default_catalog, load_dishes, virtual_images
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.report.folder import write_report


def scaled_dishes(dishes: tuple[Dish, ...], n_items: int) -> tuple[Dish, ...]:
    """Copies of ``dishes`` (new image ids, same foods and dish names) until ``n_items`` items."""
    out: list[Dish] = []
    total, copy = 0, 0
    while total < n_items:
        for dish in dishes:
            if total >= n_items:
                break
            items = [img.target for img in dish.images]
            images = tuple(
                replace(img, image_id=img.image_id.replace("/step-", f"/copy-{copy}/step-"))
                for img in virtual_images(dish.name, dish.split, items)
            )
            out.append(Dish(dish.name, dish.split, dish.description, images))
            total += len(images)
        copy += 1
    return tuple(out)


def best_of(repeats: int, action: object) -> list[float]:
    """Wall times of ``repeats`` runs of ``action()``."""
    assert callable(action)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="small sizes only (for a smoke run)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    catalog = default_catalog()
    dishes = load_dishes(catalog)
    config = ProtocolConfig()
    backend = SimulatedBackend(catalog, seed=config.seed)

    print("(a) the reproduce protocol on the built-in default")
    protocol = best_of(args.repeats, lambda: run_protocol(backend, dishes, catalog, config))
    with tempfile.TemporaryDirectory() as tmp:

        def with_report() -> None:
            result = run_protocol(backend, dishes, catalog, config)
            write_report(result, Path(tmp) / "report")

        report = best_of(args.repeats, with_report)
        cli = best_of(
            max(1, args.repeats // 2),
            lambda: subprocess.run(
                [sys.executable, "-m", "biteask.cli", "reproduce", "--out", str(Path(tmp) / "cli")],
                check=True,
                capture_output=True,
            ),
        )
    for label, times in (
        ("protocol only", protocol),
        ("protocol + report/plots", report),
        ("`biteask reproduce` CLI", cli),
    ):
        print(f"  {label:<24} median {statistics.median(times):7.3f} s  (n={len(times)})")
    print("  (the CLI time includes interpreter start-up and imports)")

    sizes = [1_000, 3_000, 10_000] if args.quick else [1_000, 10_000, 30_000, 100_000]
    print("\n(b) scaled simulated benchmark: calibration + test items; sweep of 10 ε,")
    print("    3 rules + baseline, 2 modules, end to end; T = 5, N_batch = 10")
    print(f"  {'items':>8} {'seconds':>9} {'µs / item':>10} {'decisions':>10}")
    per_item = []
    for n in sizes:
        scaled = scaled_dishes(dishes, n)
        n_items = sum(len(d.images) for d in scaled)
        start = time.perf_counter()
        result = run_protocol(SimulatedBackend(catalog, seed=config.seed), scaled, catalog, config)
        seconds = time.perf_counter() - start
        decisions = sum(len(t) for t in result.tables)
        per_item.append(seconds / n_items)
        print(f"  {n_items:>8} {seconds:>9.2f} {1e6 * seconds / n_items:>10.1f} {decisions:>10}")
    print(f"  time per item, largest / smallest size: {per_item[-1] / per_item[0]:.2f}x")


if __name__ == "__main__":
    main()
