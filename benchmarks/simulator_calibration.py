"""How close the simulator's calibration statistics land to the paper's, seed by seed.

The calibration set holds only 24 entries per module, so μ and σ move from
seed to seed. This prints, for seeds 0..N-1, the mean and spread of the eight
statistics, which seeds land within ±2 points of the paper on all eight, and
the default seed's values. The profile is tuned so that the *means* land
within ±2 (with the baseline SR and persistence targets too):
``benchmarks/simulator_profile.py`` checks that over 200 seeds.

Run: ``python benchmarks/simulator_calibration.py [--seeds 60]``
"""

from __future__ import annotations

import argparse

import numpy as np

from biteask.backends.base import action_vocabulary, label_vocabulary
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import default_catalog, load_dishes, split_dishes
from biteask.protocol.calibrate import build_calibration
from biteask.protocol.run import DEFAULT_SEED
from biteask.report.folder import paper_tables

NAMES = ("μ*", "σ*", "μ+", "σ+")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=60)
    args = parser.parse_args()
    catalog = default_catalog()
    images = [img for d in split_dishes(load_dishes(catalog), "calibration") for img in d.images]
    paper = paper_tables()["calibration_intervals"]
    target = np.array(
        [
            paper[m][k]
            for m in ("m1", "m2")
            for k in ("top_mean", "top_std", "second_mean", "second_std")
        ]
    )
    rows = []
    for seed in range(args.seeds):
        # The same draws as `biteask reproduce --seed SEED` makes for its calibration set.
        data = build_calibration(
            SimulatedBackend(catalog, seed=seed),
            images,
            np.random.default_rng(seed),
            label_vocabulary(catalog),
            action_vocabulary(catalog),
        )
        rows.append(
            [
                getattr(data.intervals(m), k)
                for m in ("m1", "m2")
                for k in ("top_mean", "top_std", "second_mean", "second_std")
            ]
        )
    stats = np.array(rows)
    within = np.all(np.abs(stats - target) <= 2.0, axis=1)
    print(f"{'':4} {'paper':>7} {'mean':>7} {'sd':>6}   (seeds 0..{args.seeds - 1})")
    for j, (module, name) in enumerate((m, n) for m in ("m1", "m2") for n in NAMES):
        print(
            f"{module} {name:2} {target[j]:7.2f} {stats[:, j].mean():7.2f} {stats[:, j].std():6.2f}"
        )
    print(f"seeds within ±2 on all eight: {np.flatnonzero(within).tolist()}")
    print(f"default seed {DEFAULT_SEED}: {np.round(stats[DEFAULT_SEED], 2).tolist()}")


if __name__ == "__main__":
    main()
