"""Time ``biteask study`` and the metrics-only protocol at scale; measure peak memory.

(a) N seeds (default 1,000) of the paper's protocol on the built-in simulator,
    on the local process pool (every core), as ``biteask study`` runs them
    (its spec built by the CLI's own option handling): with the references
    ``random`` and ``oracle`` (the default of ``biteask study``) and without
    them (``biteask study --no-references``); seconds in all, per seed, seeds
    per second, and the **ratio** to one reproduce measured in the same run
    (``run_protocol`` + ``write_report`` in this process, plots included: what
    ``biteask reproduce`` does after start-up; the median of ``--repeats``
    runs, taken before, between and after the studies). On a machine shared
    with other work, the ratios mean more than the seconds. The same study on
    one worker for comparison (``--serial``).
(b) the metrics-only protocol (``run_protocol(keep_tables=False)``, what a
    study runs) on the scaled simulated benchmark of bench_protocol.py — the
    paper's dishes copied until the two splits hold N items — at 1k, 10k,
    100k and 1M items. Each size runs in a fresh process, and its peak
    resident memory (``VmHWM``, else ``ru_maxrss``) is that process's,
    imports included. The
    dishes are a lazy sequence, made as they are read, so a million items
    are never all in memory.

Run: ``python benchmarks/bench_study.py`` (``--quick``: 200 seeds, up to 100k
items; ``--sizes 1000,10000`` to choose; ``--skip-scale`` for (a) alone;
``--references only|none|both``). Targets on a 2-core machine: (a) 1,000
seeds with the references under 25 s and at most 30× one reproduce, without
them at most 25×; (b) at most 1 GB at 100k items, bounded memory and a flat
time per item up to 1M.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import overload

from biteask.foods import Dish, default_catalog, load_dishes, virtual_images
from biteask.study import StudySpec


class ScaledDishes(Sequence[Dish]):
    """The dishes of bench_protocol.scaled_dishes (same ids, same order), made when read.

    Copies of ``base`` (image ids ``…/copy-k/step-…``) until ``n_items``
    items; the last copy may stop part-way through the dish list.
    """

    def __init__(self, base: Sequence[Dish], n_items: int) -> None:
        self.base = tuple(base)
        sizes = [len(d.images) for d in self.base]
        per_copy = sum(sizes)
        full, rest = divmod(n_items, per_copy)
        count, total = 0, 0
        for size in sizes:
            if total >= rest:
                break
            count, total = count + 1, total + size
        self.n_dishes = full * len(self.base) + count
        self.n_items = full * per_copy + total

    def __len__(self) -> int:
        return self.n_dishes

    @overload
    def __getitem__(self, index: int) -> Dish: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[Dish]: ...

    def __getitem__(self, index: int | slice) -> Dish | Sequence[Dish]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        if not -len(self) <= index < len(self):
            raise IndexError(index)
        copy, k = divmod(index % len(self), len(self.base))
        dish = self.base[k]
        images = tuple(
            replace(img, image_id=img.image_id.replace("/step-", f"/copy-{copy}/step-"))
            for img in virtual_images(dish.name, dish.split, [i.target for i in dish.images])
        )
        return Dish(dish.name, dish.split, dish.description, images)

    def __iter__(self) -> Iterator[Dish]:
        return (self[i] for i in range(len(self)))


def study_spec(references: bool) -> StudySpec:
    """The spec ``biteask study`` runs by default (``--no-references``: without them)."""
    from biteask.cli.common import DEFAULT_RULES
    from biteask.cli.study import StudyOptions

    with tempfile.TemporaryDirectory() as tmp:
        options = StudyOptions(
            seeds="1",
            backend="simulated",
            out=Path(tmp) / "study",
            rules=DEFAULT_RULES,
            epsilons=None,
            n_batch=10,
            max_timesteps=5,
            profile="mobility_limited",
            foods=None,
            dishes=None,
            sim_difficulty=1.0,
            sim_temperature=1.0,
            sim_profile=None,
            tie_break="smallest",
            samples="shared",
            plots=False,
            end_to_end=True,
            workers=None,
            executor="local",
            ray_address=None,
            references=references,
        )
        spec, _, _ = options.setup()
    return spec


def seeds_benchmark(n_seeds: int, workers: int, references: bool = True) -> float:
    """Seconds for ``n_seeds`` seeds of the study's protocol on ``workers`` processes."""
    from biteask.study import StudyInfo, aggregate
    from biteask.study.executors import make_executor

    spec = study_spec(references)
    seeds = tuple(range(n_seeds))
    start = time.perf_counter()
    per_seed = make_executor("local", workers).run(spec, seeds, lambda _n: None)
    aggregate(StudyInfo(spec, seeds), per_seed)
    return time.perf_counter() - start


def reproduce_seconds() -> float:
    """One ``biteask reproduce`` after start-up: the protocol and its report folder, plots too."""
    from biteask.backends.simulated.backend import SimulatedBackend
    from biteask.protocol.run import ProtocolConfig, run_protocol
    from biteask.report.folder import write_report

    catalog = default_catalog()
    dishes = load_dishes(catalog)
    config = ProtocolConfig()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        result = run_protocol(SimulatedBackend(catalog, seed=config.seed), dishes, catalog, config)
        write_report(result, Path(tmp) / "report")
        return time.perf_counter() - start


def ratio_benchmark(n_seeds: int, workers: int, which: str, repeats: int) -> None:
    """(a): each study once per repeat, reproduces around them; the ratios of the medians."""
    reproduce_seconds()  # imports, fonts and caches, not timed
    variants = {"both": (True, False), "only": (True,), "none": (False,)}[which]
    reproduces = [reproduce_seconds() for _ in range(repeats)]
    studies: dict[bool, list[float]] = {v: [] for v in variants}
    for _ in range(repeats):
        for references in variants:
            studies[references].append(seeds_benchmark(n_seeds, workers, references))
            reproduces.extend(reproduce_seconds() for _ in range(repeats))
    one = statistics.median(reproduces)
    print(f"  one reproduce (protocol + report, plots): median {one:.3f} s (n={len(reproduces)})")
    for references in variants:
        times = studies[references]
        seconds = statistics.median(times)
        label = "with references   " if references else "without references"
        print(
            f"  {label} workers {workers}: {seconds:7.2f} s  "
            f"({1e3 * seconds / n_seeds:.1f} ms / seed, {n_seeds / seconds:.0f} seeds / s)  "
            f"= {seconds / one:5.1f} × one reproduce  "
            f"(runs: {', '.join(f'{t:.2f}' for t in times)} s)"
        )


def peak_mb() -> float:
    """Peak resident memory of this process, in MB.

    ``VmHWM`` where Linux has it: it belongs to the address space, which exec
    replaces, whereas ``ru_maxrss`` of a child starts at its parent's size
    at fork time.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def scale_child(n_items: int, keep_tables: bool) -> None:
    """One size of (b), in this process; prints a JSON line."""
    from biteask.backends.simulated.backend import SimulatedBackend
    from biteask.protocol.run import ProtocolConfig, run_protocol

    catalog = default_catalog()
    dishes = ScaledDishes(load_dishes(catalog), n_items)
    before = peak_mb()
    start = time.perf_counter()
    result = run_protocol(
        SimulatedBackend(catalog, seed=13),
        dishes,
        catalog,
        ProtocolConfig(),
        keep_tables=keep_tables,
    )
    seconds = time.perf_counter() - start
    peak = peak_mb()
    print(
        json.dumps(
            {
                "items": dishes.n_items,
                "seconds": seconds,
                "peak_mb": peak,
                "before_mb": before,
                "sr": result.results[("m1", "rule_1a", "test")].success_rate,
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="200 seeds; sizes up to 100k")
    parser.add_argument("--seeds", type=int, default=None, help="seeds for (a) (default 1000)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--serial", action="store_true", help="(a) on one worker as well")
    parser.add_argument("--sizes", default=None, help="comma-separated item counts for (b)")
    parser.add_argument("--keep-tables", action="store_true", help="(b) with decision tables")
    parser.add_argument("--skip-seeds", action="store_true")
    parser.add_argument("--skip-scale", action="store_true", help="(a) only")
    parser.add_argument(
        "--references",
        choices=("both", "only", "none"),
        default="both",
        help="(a) with the references random and oracle, without them, or both (default)",
    )
    parser.add_argument(
        "--repeats", type=int, default=1, help="(a): runs of each study (reproduce: 1 + this)"
    )
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        scale_child(args.child, args.keep_tables)
        return

    if not args.skip_seeds:
        n_seeds = args.seeds or (200 if args.quick else 1000)
        print(f"(a) {n_seeds} seeds of the paper protocol (simulator), local process pool")
        ratio_benchmark(n_seeds, args.workers, args.references, args.repeats)
        if args.serial and args.workers != 1:
            seconds = seeds_benchmark(n_seeds, 1, args.references != "none")
            print(
                f"  workers 1: {seconds:7.2f} s  "
                f"({1e3 * seconds / n_seeds:.1f} ms / seed, {n_seeds / seconds:.0f} seeds / s)"
            )
    if args.skip_scale:
        return

    default_sizes = "1000,10000,100000" if args.quick else "1000,10000,100000,1000000"
    sizes = [int(x) for x in (args.sizes or default_sizes).split(",")]
    mode = "keep_tables=True" if args.keep_tables else "keep_tables=False (metrics only)"
    print(f"\n(b) scaled simulated benchmark, run_protocol {mode}; a fresh process per size")
    print(
        f"  {'items':>9} {'seconds':>9} {'µs / item':>10} {'peak RSS MB':>12} {'at start MB':>12}"
    )
    for n in sizes:
        command = [sys.executable, __file__, "--child", str(n)]
        if args.keep_tables:
            command.append("--keep-tables")
        out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        per_item = 1e6 * row["seconds"] / row["items"]
        print(
            f"  {row['items']:>9} {row['seconds']:>9.2f} {per_item:>10.1f}"
            f" {row['peak_mb']:>12.0f} {row['before_mb']:>12.0f}"
        )


if __name__ == "__main__":
    main()
