"""Does the built-in simulator fail the way the paper's models did? Means over many seeds.

For seeds FIRST..FIRST+N-1 (default 0..199) this runs the protocol with the
baseline only (per module, no end-to-end) and prints, per target, the
paper's value, the mean over seeds, the 95% interval of that mean, and PASS
or FAIL against the target's band (see ``biteask.simulator.check`` for the targets
and how Table I gives the persistence ones). A profile is judged by these
means, never by one chosen seed.

Run: ``python benchmarks/simulator_profile.py [--seeds 200] [--first-seed 0]
[--profile PATH]``; exit code 1 if any target fails.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from biteask.backends.simulated import load_simulator_profile
from biteask.foods import default_catalog, load_dishes
from biteask.report.folder import paper_tables
from biteask.simulator.check import format_summary, measure_seeds, paper_targets, summarize


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=200, help="how many seeds (default 200)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--profile", type=Path, default=None, help="simulator profile TOML")
    args = parser.parse_args()
    catalog = default_catalog()
    profile = load_simulator_profile(catalog, args.profile)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    started = time.perf_counter()
    values = measure_seeds(catalog, load_dishes(catalog), seeds, profile)
    elapsed = time.perf_counter() - started
    summaries = summarize(paper_targets(paper_tables()), values)
    print(f"simulator profile: {args.profile or 'built-in'}; seeds {seeds.start}..{seeds.stop - 1}")
    print(format_summary(summaries, len(seeds)))
    print(f"{elapsed:.1f} s ({1000 * elapsed / len(seeds):.0f} ms per seed)")
    return 0 if all(s.passed for s in summaries) else 1


if __name__ == "__main__":
    sys.exit(main())
