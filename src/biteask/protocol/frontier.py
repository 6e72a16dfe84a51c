"""The frontier: every rule with a knob at every value of its grid on the test dishes.

The protocol judges a rule at the knob value it chose on the calibration
dishes. The frontier holds the knob fixed instead, at each value of the grid
(ε for Rules 1a, 1b and 2, p for ``random``, a rule's own knob), and runs it on
the test dishes, per module and end to end (both modules at that value): the
rule's whole trade-off of questions against success, not its one chosen point.
A study summarises it over seeds (``frontier`` of study.json) and compares
every rule with the random curve at the rule's own questions.

Its runs keep no decision tables (the logs hold the chosen values only), and a
run without ``ProtocolConfig.frontier`` computes none of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from biteask.metrics import Confusion, EndToEndOutcome
from biteask.protocol.config import ProtocolConfig, Tally
from biteask.protocol.simulation import SplitFeatures, Stage, end_to_end_stages
from biteask.spec import END_TO_END, Mode, Module, Scope, Split

if TYPE_CHECKING:  # the run reads this module: a cycle at run time
    from biteask.protocol.runner import ProtocolRun


def frontier_rules(config: ProtocolConfig) -> list[tuple[str, tuple[float, ...]]]:
    """Every rule with a swept knob, and its grid (in sweep order)."""
    out = []
    for name in config.rules:
        grid = tuple(v for v in config.grid(name) if v is not None)
        if config.knob(name) is not None and grid:
            out.append((name, grid))
    return out


def frontier_points(config: ProtocolConfig) -> list[tuple[str, float]]:
    """Every (rule, knob value) of the frontier, in sweep order."""
    return [(name, v) for name, grid in frontier_rules(config) for v in grid]


def module_frontier_runs(
    run: ProtocolRun, module: Module, features: dict[str, SplitFeatures]
) -> list[list[Stage]]:
    """One run of ``module`` per point of :func:`frontier_points`."""
    return [
        [Stage(module, run.rule(module, name, v), features[name].features(module.name))]
        for name, v in frontier_points(run.config)
    ]


def end_to_end_frontier_runs(
    run: ProtocolRun, features: dict[str, SplitFeatures]
) -> list[list[Stage]]:
    """One run of every module together per point of :func:`frontier_points`."""
    return [
        end_to_end_stages(
            features[name], {m.name: run.rule(m, name, v) for m in run.config.modules}
        )
        for name, v in frontier_points(run.config)
    ]


def add_module_frontier(
    tally: Tally, config: ProtocolConfig, module: str, found: Sequence[Confusion]
) -> None:
    """Add one chunk's confusions of ``module`` (one per frontier point) to the tally."""
    _add(tally.frontier, module, frontier_points(config), found)


def add_end_to_end_frontier(
    tally: Tally, config: ProtocolConfig, found: Sequence[EndToEndOutcome]
) -> None:
    """Add one chunk's end-to-end outcomes (one per frontier point) to the tally."""
    _add_outcomes(tally.frontier_end_to_end, frontier_points(config), found)


def beside(
    rules: Sequence[str],
    runs: Sequence[list[Stage]],
    points: Sequence[tuple[str, float]],
    extra: Sequence[list[Stage]],
) -> tuple[list[list[Stage]], list[int], list[int]]:
    """One rule's runs (one per rule) and the frontier's, interleaved to simulate as one.

    Each rule's frontier runs follow its own run, so runs of one rule that
    differ only in the knob stand next to each other and the engine decides
    them in one call (runs are independent: an outcome is the same in any
    company). Returns the runs and where ``runs`` and ``extra`` went in them.
    """
    together: list[list[Stage]] = []
    at_runs: list[int] = []
    at_extra = [0] * len(extra)
    for name, run in zip(rules, runs, strict=True):
        at_runs.append(len(together))
        together.append(run)
        for j, (point_rule, _) in enumerate(points):
            if point_rule == name:
                at_extra[j] = len(together)
                together.append(extra[j])
    return together, at_runs, at_extra


def add_frontier(run: ProtocolRun, features: dict[str, SplitFeatures], tally: Tally) -> None:
    """Every knob value of every rule with one, on these test dishes; added to the tally.

    Called once per chunk of test dishes (the counts add up over chunks). The
    metrics-only run simulates the same runs beside its test runs instead
    (:mod:`biteask.protocol.metrics_only`), in one pass of the engine.
    """
    if not frontier_points(run.config):
        return
    for module in run.config.modules:
        runs = module_frontier_runs(run, module, features)
        outcomes = run.simulate(features, runs, Split.TEST, Mode.MODULE, False)
        add_module_frontier(tally, run.config, module.name, [o.confusions[0] for o in outcomes])
    if run.config.end_to_end:
        runs = end_to_end_frontier_runs(run, features)
        outcomes = run.simulate(features, runs, Split.TEST, Mode.END_TO_END, False)
        add_end_to_end_frontier(tally, run.config, [o.end_to_end for o in outcomes])


def _add(
    into: dict[tuple[str, str], list[tuple[float, Confusion]]],
    scope: str,
    values: Sequence[tuple[str, float]],
    found: Sequence[Confusion],
) -> None:
    for (name, v), confusion in zip(values, found, strict=True):
        points = into.setdefault((scope, name), [])
        at = [k for k, (value, _) in enumerate(points) if value == v]
        if at:
            points[at[0]] = (v, points[at[0]][1] + confusion)
        else:
            points.append((v, confusion))


def _add_outcomes(
    into: dict[str, list[tuple[float, EndToEndOutcome]]],
    values: Sequence[tuple[str, float]],
    found: Sequence[EndToEndOutcome],
) -> None:
    for (name, v), outcome in zip(values, found, strict=True):
        points = into.setdefault(name, [])
        at = [k for k, (value, _) in enumerate(points) if value == v]
        if not at:
            points.append((v, outcome))
            continue
        old = points[at[0]][1]
        points[at[0]] = (
            v,
            EndToEndOutcome(
                old.confusion + outcome.confusion,
                old.successes + outcome.successes,
                old.questions + outcome.questions,
            ),
        )


def frontier_values(
    tally_frontier: dict[tuple[str, str], list[tuple[float, Confusion]]],
    tally_end_to_end: dict[str, list[tuple[float, EndToEndOutcome]]],
) -> dict[tuple[Scope, str], tuple[tuple[float, float, float], ...]]:
    """(scope, rule) → ((knob value, questions, SR), …) in grid order (each module, END_TO_END)."""
    out: dict[tuple[Scope, str], tuple[tuple[float, float, float], ...]] = {}
    for (module, name), points in tally_frontier.items():
        out[(Scope.of(module), name)] = tuple(
            (v, float(c.n_queries), float(c.success_rate)) for v, c in points
        )
    for name, outcomes in tally_end_to_end.items():
        out[(END_TO_END, name)] = tuple(
            (v, float(e.questions), float(e.success_rate)) for v, e in outcomes
        )
    return out
