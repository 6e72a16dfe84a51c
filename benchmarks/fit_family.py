"""Does `biteask fit-simulator` give back the profile it fits? On profiles drawn from a family.

For each of K profiles of a family (``family:K``: profile k is drawn by
``numpy.random.default_rng(family_seed(NAME, k))``, docs/simulator.md "A
family of profiles"), this records R runs of the protocol (seeds 0..R-1, as
``biteask record --backend simulated --seed s`` does, through
``record_protocol``), fits them pooled as ``biteask fit-simulator`` does, and
measures the true and the fitted profile at the same study seeds (0..S-1):
baseline SR on the test dishes of m1, m2 and end to end, and the
first-attempt AUROC of −c* for "wrong" of m1 and m2 (means over the seeds).

Per profile it prints the truth, the fit, |fit − truth| and whether that is
within the tolerance (0.03), then the worst difference per statistic. The
**noise floor** beside it: the truth measured on the recording seeds alone
(what the recordings show) against the study seeds; a fit can give back
only what its recordings show, so a miss as large as that is noise, not
bias. With ``--ratios`` it also runs a small study of each (true and
fitted) profile and prints the best rule's ratio to random end to end
(questions to reach the target SR along the rule's frontier over random's,
``study.json`` ``family``), a slower reading.

Run (about 5 minutes for K = 5 on a loaded 2-core machine; ``--ratios`` adds
about 3 more per profile)::

    PYTHONPATH=src python benchmarks/fit_family.py --profiles 5 [--recordings 8]
        [--first-recording-seed 0] [--study-seeds 30] [--family default]
        [--first-profile 0] [--json out.json]
        [--ratios --ratio-seeds 10 --ratio-rules expected_cost,expected_cost_bite]

Exit code 1 if any difference exceeds the tolerance.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.backends.simulated.check import measure_result
from biteask.backends.simulated.family import Family, draw_profile, load_family
from biteask.backends.simulated.fit import fit_recordings
from biteask.backends.simulated.profile import SimulatorProfile, profile_to_toml
from biteask.cli.record_protocol import record_protocol
from biteask.foods import Dish, FoodCatalog, default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.spec import Split

#: The statistics compared, and the tolerance of issue 25 on each.
STATISTICS = ("m1.sr.test", "m2.sr.test", "e2e.sr.test", "m1.auroc.test", "m2.auroc.test")
TOLERANCE = 0.03
RATIO_TOLERANCE = 0.05


def measure(
    catalog: FoodCatalog, dishes: Sequence[Dish], profile: SimulatorProfile, seeds: range
) -> dict[str, float]:
    """Each statistic's mean over ``seeds`` (the baseline, end to end included)."""
    rows: dict[str, list[float]] = {key: [] for key in STATISTICS}
    for seed in seeds:
        backend = SimulatedBackend(catalog, profile, seed=seed)
        result = run_protocol(
            backend, dishes, catalog, ProtocolConfig(rules=("baseline",), seed=seed)
        )
        got = measure_result(result)
        got["e2e.sr.test"] = result.end_to_end_of("baseline", Split.TEST).success_rate
        for key in STATISTICS:
            rows[key].append(got[key])
    return {key: float(np.nanmean(values)) for key, values in rows.items()}


def record_and_fit(
    catalog: FoodCatalog,
    dishes: Sequence[Dish],
    profile: SimulatorProfile,
    recordings: range,
    folder: Path,
) -> SimulatorProfile:
    """Protocol runs of ``profile`` recorded at the seeds ``recordings``, fitted pooled."""
    paths = []
    for seed in recordings:
        path = folder / f"{profile.name}-seed{seed}.jsonl"
        backend = SimulatedBackend(catalog, profile, seed=seed)
        record_protocol(backend, dishes, catalog, ProtocolConfig(seed=seed), path)
        paths.append(path)
    return fit_recordings(paths, catalog).profile


def best_ratios(
    truth: SimulatorProfile, fitted: SimulatorProfile, seeds: int, rules: str, folder: Path
) -> tuple[float | None, float | None]:
    """(truth, fit): the smallest end-to-end ratio to random over ``rules`` (``biteask study``
    of both profiles at seeds 0..seeds-1, read as ``study.json`` ``family`` reads it)."""
    from biteask.study.family import _ratios

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, profile in (("truth", truth), ("fit", fitted)):
        path = folder / f"{name}.toml"
        path.write_text(profile_to_toml(replace(profile, name=name)), encoding="utf-8")
        paths.append(str(path))
    command = [sys.executable, "-m", "biteask.cli", "study", "--seeds", str(seeds)]
    command += ["--sim-profile", ",".join(paths), "--rules", rules, "--no-plots"]
    command += ["--workers", "1", "--out", str(folder / "study")]
    subprocess.run(command, check=True, capture_output=True)
    document = json.loads((folder / "study" / "study.json").read_text(encoding="utf-8"))
    out = []
    for name in ("truth", "fit"):
        _, cells = _ratios(document["profiles"][name], "end_to_end")
        ratios = [c["ratio"] for r, c in cells.items() if r in rules.split(",") and c["ratio"]]
        out.append(min(ratios) if ratios else None)
    return out[0], out[1]


def _row(name: str, truth: Mapping[str, float], fit: Mapping[str, float]) -> str:
    cells = []
    for key in STATISTICS:
        diff = abs(fit[key] - truth[key])
        mark = "" if diff <= TOLERANCE else "!"
        cells.append(f"{truth[key]:.3f}/{fit[key]:.3f} {diff:.3f}{mark}")
    return f"{name:12} " + "  ".join(f"{c:>20}" for c in cells)


def _header() -> str:
    return f"{'profile':12} " + "  ".join(f"{k + ' t/f |d|':>20}" for k in STATISTICS)


def _print_summary(rows: Sequence[dict[str, Any]], recordings: range) -> bool:
    """The worst difference per statistic, the noise floor beside it; True if all within."""
    print(f"\nworst |fit − truth| per statistic (tolerance {TOLERANCE}), and the noise floor:")
    print(
        f"  noise = |truth on the recording seeds {recordings.start}..{recordings.stop - 1}"
        " − truth on the study seeds|"
    )
    ok = True
    for key in STATISTICS:
        diffs = [abs(r["fit"][key] - r["truth"][key]) for r in rows]
        noise = [abs(r["truth_recorded"][key] - r["truth"][key]) for r in rows]
        faithful = [abs(r["fit"][key] - r["truth_recorded"][key]) for r in rows]
        worst = int(np.argmax(diffs))
        ok &= diffs[worst] <= TOLERANCE
        print(
            f"  {key:14} worst {diffs[worst]:.3f} ({rows[worst]['name']}),"
            f" mean {np.mean(diffs):.3f};"
            f" noise mean {np.mean(noise):.3f}, max {max(noise):.3f};"
            f" |fit − truth on rec. seeds| mean {np.mean(faithful):.3f}"
        )
    ratios = [
        r for r in rows if r.get("ratio_truth") is not None and r.get("ratio_fit") is not None
    ]
    for r in ratios:
        diff = abs(r["ratio_fit"] - r["ratio_truth"])
        ok &= diff <= RATIO_TOLERANCE
        print(
            f"  {r['name']}: best-rule ratio to random end to end, truth {r['ratio_truth']:.3f}, "
            f"fit {r['ratio_fit']:.3f}, |d| {diff:.3f}"
        )
    return ok


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Every profile: record, fit, measure (and with ``--ratios`` study) true and fitted."""
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    family: Family = load_family(catalog, args.family)
    seeds = range(args.study_seeds)
    recorded = range(args.first_recording_seed, args.first_recording_seed + args.recordings)
    indices = range(args.first_profile, args.first_profile + args.profiles)
    rows: list[dict[str, Any]] = []
    print(_header())
    with tempfile.TemporaryDirectory() as tmp, Progress(transient=True) as progress:
        task = progress.add_task("profiles", total=len(indices))
        for k in indices:
            truth_profile = draw_profile(family, k)
            fitted = record_and_fit(catalog, dishes, truth_profile, recorded, Path(tmp))
            row: dict[str, Any] = {
                "name": truth_profile.name,
                "truth": measure(catalog, dishes, truth_profile, seeds),
                "truth_recorded": measure(catalog, dishes, truth_profile, recorded),
                "fit": measure(catalog, dishes, fitted, seeds),
            }
            if args.ratios:
                row["ratio_truth"], row["ratio_fit"] = best_ratios(
                    truth_profile, fitted, args.ratio_seeds, args.ratio_rules, Path(tmp) / str(k)
                )
            progress.console.print(_row(row["name"], row["truth"], row["fit"]))
            rows.append(row)
            progress.advance(task)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--profiles", type=int, default=5, help="K drawn profiles (default 5)")
    parser.add_argument("--first-profile", type=int, default=0)
    parser.add_argument("--recordings", type=int, default=8, help="recordings per profile (8)")
    parser.add_argument(
        "--first-recording-seed", type=int, default=0, help="recordings at seeds FIRST.. (0)"
    )
    parser.add_argument("--study-seeds", type=int, default=30, help="measurement seeds (30)")
    parser.add_argument("--family", default="default", help="built-in family or family file")
    parser.add_argument("--json", type=Path, default=None, help="write every number here")
    parser.add_argument("--ratios", action="store_true", help="also the best-rule ratio (slow)")
    parser.add_argument("--ratio-seeds", type=int, default=10)
    parser.add_argument("--ratio-rules", default="expected_cost,expected_cost_bite")
    args = parser.parse_args()
    if min(args.profiles, args.recordings, args.study_seeds, args.ratio_seeds) < 1:
        parser.error("--profiles, --recordings, --study-seeds and --ratio-seeds must be >= 1")
    started = time.perf_counter()
    rows = run(args)
    ok = _print_summary(
        rows, range(args.first_recording_seed, args.first_recording_seed + args.recordings)
    )
    print(f"{len(rows)} profiles, {time.perf_counter() - started:.0f} s")
    if args.json is not None:
        clean = json.loads(json.dumps(rows, default=lambda x: None))
        args.json.write_text(json.dumps(clean, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    return 0 if ok and all(math.isfinite(r["fit"][k]) for r in rows for k in STATISTICS) else 1


if __name__ == "__main__":
    sys.exit(main())
