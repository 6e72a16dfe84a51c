"""Does the built-in simulator fail the way the paper's models did? Means over many seeds.

For seeds FIRST..FIRST+N-1 (default 0..199) this runs the protocol with the
baseline (per module, no end-to-end), and Rules 1a and 2 at the paper's ε,
and prints, per target, the paper's value, the mean over seeds, the 95%
interval of that mean, and PASS or FAIL against the target's band (see
``biteask.backends.simulated.check`` for the targets). A profile is judged by these
means, never by one chosen seed.

Without ``--profile``: every target on the default profile (``paper``), then
the AUROC targets of the other built-in profiles, each against the band it is
made for (``confident-errors`` 0.45–0.55, ``informative`` at least 0.85).
With ``--profile NAME|PATH``: every target on that profile (a built-in
name's own AUROC band).

Run: ``python benchmarks/simulator_profile.py [--seeds 200] [--first-seed 0]
[--profile NAME|PATH]``; exit code 1 if any target fails.
"""

from __future__ import annotations

import argparse
import sys
import time

from biteask.backends.simulated.backend import load_simulator_profile
from biteask.backends.simulated.check import (
    AUROC_BAND,
    AUROC_BANDS,
    auroc_targets,
    format_summary,
    measure_seeds,
    paper_targets,
    summarize,
)
from biteask.backends.simulated.profile import BUILTIN_PROFILES, DEFAULT_PROFILE
from biteask.foods import default_catalog, load_dishes
from biteask.report.folder import paper_tables


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=200, help="how many seeds (default 200)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--profile", default=None, help="built-in profile name or TOML file")
    args = parser.parse_args()
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    name = args.profile or DEFAULT_PROFILE
    started = time.perf_counter()
    profile = load_simulator_profile(catalog, name)
    values = measure_seeds(catalog, dishes, seeds, profile)
    summaries = summarize(paper_targets(paper_tables(), AUROC_BANDS.get(name, AUROC_BAND)), values)
    print(f"simulator profile: {name}; seeds {seeds.start}..{seeds.stop - 1}")
    print(format_summary(summaries, len(seeds)))
    passed = all(s.passed for s in summaries)
    if args.profile is None:
        for other in (n for n in BUILTIN_PROFILES if n != DEFAULT_PROFILE):
            other_values = measure_seeds(
                catalog, dishes, seeds, load_simulator_profile(catalog, other), cells=False
            )
            other_summaries = summarize(auroc_targets(*AUROC_BANDS[other]), other_values)
            print(f"\nsimulator profile: {other} (its AUROC band only)")
            print(format_summary(other_summaries, len(seeds)))
            passed = passed and all(s.passed for s in other_summaries)
    elapsed = time.perf_counter() - started
    print(f"{elapsed:.1f} s ({1000 * elapsed / len(seeds):.0f} ms per seed)")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
