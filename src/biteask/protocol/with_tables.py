"""A protocol run that keeps every split's samples and every decision table (reports, logs).

What ``run_protocol(..., keep_tables=True)`` does with a :class:`ProtocolRun`:
both splits' samples drawn whole, every module's sweep, choice and test, then
end to end, the frontier and the holdout split.
"""

from __future__ import annotations

from collections.abc import Sequence

from biteask.foods import Dish
from biteask.protocol.config import ProtocolResult, Tally, split_key
from biteask.protocol.frontier import add_frontier
from biteask.protocol.holdout import (
    keep_firsts,
    keep_sweep_firsts,
    run_holdout,
    stage_firsts,
)
from biteask.protocol.operating import run_operating
from biteask.protocol.runner import ProtocolRun
from biteask.protocol.simulation import SplitFeatures
from biteask.spec import END_TO_END, Mode, Module, Scope, Split

CALIBRATION, TEST = Split.CALIBRATION, Split.TEST


def run_with_tables(
    run: ProtocolRun, calibration_dishes: Sequence[Dish], test_dishes: Sequence[Dish]
) -> ProtocolResult:
    """Every split's samples and every decision table are kept (reports, logs)."""
    tally = Tally()
    features: dict[Split, dict[str, SplitFeatures]] = {}
    for split, group in ((CALIBRATION, calibration_dishes), (TEST, test_dishes)):
        tally.samples[split_key(split)], features[split] = run.draw(group, run.rng)
        run.tick(f"samples ({split})", 1)
    for module in run.modules:
        _module(run, module, features, tally)
    if run.config.end_to_end:
        _end_to_end(run, features, tally)
    if run.config.frontier:
        add_frontier(run, features[TEST], tally)
    tally.n_items = {split: len(s.instances) for split, s in tally.samples.items()}
    if run.config.holdout:
        run_holdout(run, calibration_dishes, tally)
    tally.operating = run_operating(run, calibration_dishes, test_dishes)
    return run.result(tally)


def _module(
    run: ProtocolRun, module: Module, features: dict[Split, dict[str, SplitFeatures]], tally: Tally
) -> None:
    """One module's sweep, choice and test, every decision table kept."""
    cal, test = features[CALIBRATION], features[TEST]
    swept = run.simulate(cal, run.sweep_runs(module, cal), CALIBRATION, Mode.MODULE, True)
    run.choose(module, [o.confusions[0] for o in swept], tally)
    keep_sweep_firsts(tally, run.config, module, stage_firsts(swept, 0))
    tested = run.simulate(test, run.test_runs(module, tally.best, test), TEST, Mode.MODULE, True)
    keep_firsts(tally, Scope.of(module), run.config.rules, TEST, stage_firsts(tested, 0))
    swept_tables = iter(o.tables[0] for o in swept)
    for name, outcome in zip(run.config.rules, tested, strict=True):
        # Table order as the report and log expect: a rule's sweep, then its test.
        tally.tables.extend(next(swept_tables) for _ in run.grid(name))
        tally.tables.append(outcome.tables[0])
        tally.results[(module.name, name, split_key(TEST))] = outcome.confusions[0]
        run.tick(f"test {module} {name}", 1)


def _end_to_end(
    run: ProtocolRun, features: dict[Split, dict[str, SplitFeatures]], tally: Tally
) -> None:
    """Every rule end to end on both splits, every decision table kept."""
    by_split = {
        split: run.simulate(
            features[split],
            run.end_to_end_runs(tally.best, features[split]),
            split,
            Mode.END_TO_END,
            True,
        )
        for split in Split
    }
    for k, name in enumerate(run.config.rules):
        for split in Split:
            outcome = by_split[split][k]
            tally.tables.extend(outcome.tables)
            tally.end_to_end[(name, split_key(split))] = outcome.end_to_end
            tally.first_step[(END_TO_END, name, split_key(split))] = outcome.first_step[-1]
        run.tick(f"end to end {name}", 1)
    for name in run.config.pipeline_names:
        # Its tables are not kept: a decision log keys end-to-end rows by one rule, and
        # this row's modules have rules of their own (results.json holds its numbers).
        for split in Split:
            runs = run.pipeline_runs(tally.best, features[split])
            (outcome,) = run.simulate(features[split], runs, split, Mode.END_TO_END, False)
            tally.end_to_end[(name, split_key(split))] = outcome.end_to_end
        run.tick(f"end to end {name}", 1)
