"""How often what the meal teaches by food acted, end to end, over many seeds (docs/rules.md).

Runs the protocol with ``--memory`` and its decision tables kept, seed by
seed, and counts per rule, module and split the decisions where the food had
failed at an earlier item (``food_failed``: the module asked), how many of
those the module would have got wrong, and where m2 used the person's
earlier answer for the food (``food_recalled``) and was right.

    python scripts/meal_memory_counts.py --seeds 50 --rules baseline,rule_2,conformal
"""

from __future__ import annotations

import argparse
from collections import Counter

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, run_protocol


def counts(seeds: int, rules: tuple[str, ...]) -> Counter[tuple[str, str, str, str]]:
    """The counts over seeds 0 … ``seeds`` − 1, keyed (rule, module, split, what)."""
    catalog = default_catalog()
    found: Counter[tuple[str, str, str, str]] = Counter()
    for seed in range(seeds):
        result = run_protocol(
            SimulatedBackend(catalog, seed=seed),
            load_dishes(catalog),
            catalog,
            ProtocolConfig(rules=rules, memory=True),
            keep_tables=True,
        )
        for table in result.tables:
            if table.mode != "end_to_end":
                continue
            failed = table.quantities["food_failed"] == 1.0
            recalled = table.quantities["food_recalled"] == 1.0
            key = (table.rule, table.module, str(table.split))
            found[(*key, "decisions")] += len(table.queried)
            found[(*key, "food_failed")] += int(failed.sum())
            found[(*key, "food_failed_module_wrong")] += int((failed & ~table.correct).sum())
            found[(*key, "food_recalled")] += int(recalled.sum())
            found[(*key, "food_recalled_right")] += int((recalled & table.correct).sum())
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--rules", default="baseline,rule_1a,rule_1b,rule_2,random,conformal")
    args = parser.parse_args()
    found = counts(args.seeds, tuple(args.rules.split(",")))
    for (rule, module, split, what), n in sorted(found.items()):
        print(f"{rule}\t{module}\t{split}\t{what}\t{n}")


if __name__ == "__main__":
    main()
