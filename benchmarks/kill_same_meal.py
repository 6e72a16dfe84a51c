"""The same meal after kills: a terminal meal SIGKILLed N times and resumed, against the meal never
killed, compared by their exported ``decisions.jsonl``.

The meal of ``tests/kill_meal.py`` (six bites, the rules "always", the default
``--outcome robot``, every answer "1"). ``--anywhere`` kills 0-50 ms after an
answer, wherever the meal is then; without it every kill lands while a question
waits. Printed: kills, decision lines of each export, lines equal, and whether the
files are the same bytes. Run:
``python benchmarks/kill_same_meal.py [--kills 20] [--seed 0] [--anywhere]``
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from kill_meal import dishes_file, exported, run_killed, run_whole


def main() -> None:
    """Run both meals and print how their decisions compare."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="the meal's seed and the kills'")
    parser.add_argument("--anywhere", action="store_true", help="kill just after answers")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        dishes = dishes_file(root)
        for name in ("whole", "killed"):
            (root / name).mkdir()
        run_whole(root / "whole" / "meal.db", dishes, args.seed)
        rng = random.Random(args.seed)
        kills = run_killed(
            root / "killed" / "meal.db", dishes, args.seed, args.kills, rng, args.anywhere
        )
        whole = exported(root / "whole" / "meal.db").splitlines()
        killed = exported(root / "killed" / "meal.db").splitlines()
    same = sum(a == b for a, b in zip(whole, killed, strict=False))
    print(
        f"kills {kills}; decisions: unkilled {len(whole)}, killed {len(killed)}, "
        f"equal lines {same}; same bytes: {whole == killed}"
    )


if __name__ == "__main__":
    main()
