"""What the rules beyond the paper cost in a study: 200 seeds, 2 worker processes.

Prints the wall time of ``biteask study --seeds 200`` (what the command runs:
the executor, the aggregation, no files) for the paper's four rules, for all
nine rules with the holdout split, and for the same with ``--memory``.

Run: ``python benchmarks/bench_rules.py`` (``--seeds N``, ``--workers N``).
"""

from __future__ import annotations

import argparse
import time

from biteask.protocol.run import ProtocolConfig
from biteask.rules import BEYOND_PAPER_RULES, PAPER_RULES
from biteask.study import StudyInfo, StudySpec, aggregate
from biteask.study.executors import make_executor


def timed(config: ProtocolConfig, seeds: tuple[int, ...], workers: int) -> float:
    """Seconds for one study of ``config`` over ``seeds`` (run and aggregated)."""
    spec = StudySpec(config=config)
    started = time.perf_counter()
    per_seed = make_executor("local", workers, None).run(spec, seeds, lambda _n: None)
    aggregate(StudyInfo(spec, seeds), per_seed)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seeds = tuple(range(args.seeds))
    every = (*PAPER_RULES, *BEYOND_PAPER_RULES)
    cases = {
        "the paper's four rules": ProtocolConfig(),
        f"all {len(every)} rules + holdout": ProtocolConfig(rules=every, holdout=True),
        f"all {len(every)} rules + holdout + memory": ProtocolConfig(
            rules=every, holdout=True, memory=True
        ),
    }
    print(f"| what ({args.seeds} seeds, {args.workers} workers) | time | per seed |")
    print("| --- | --- | --- |")
    for name, config in cases.items():
        seconds = timed(config, seeds, args.workers)
        print(f"| {name} | {seconds:.1f} s | {1000 * seconds / len(seeds):.1f} ms |")


if __name__ == "__main__":
    main()
