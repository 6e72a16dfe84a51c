"""The offline simulation of Section IV-A.

For every dish, item by item, for up to T timesteps: the module is run (one
trial for Rule 1a and the baseline, N_batch trials for Rules 1b and 2), the
rule decides whether to ask, and

* a query always succeeds (the person answers correctly);
* not asking and being right is a success (for batch rules: the majority top
  token matches the ground truth);
* not asking and being wrong is a failure, and the module is rerun on the same
  item at the next timestep; after T timesteps the item fails.

Every decision is kept in a :class:`DecisionTable` (one row per module,
item and timestep), which is what metrics and reports read.

Samples are drawn once per split and shared by every rule and ε (trial
``(t−1)·N_batch + j`` is batch trial j of timestep t; single-trial rules use
j = 0), so rules are compared on the same model answers.

The simulation advances all dishes of a split in lockstep, item position by
item position and timestep by timestep, so its cost is linear in the number
of items with a small constant; each dish is one workload session (its query
history starts empty). :func:`simulate_runs` goes further and advances many
*runs* (rules, ε values) in the same lockstep: a lane is one (run, dish)
pair, so a whole ε sweep costs one pass instead of one pass per ε.

Samples are asked for in chunks of whole dishes (at most ``chunk_items``
instances each, :func:`chunk_dishes`), so memory stays flat at any scale; a
split that fits in one chunk is asked in one request per module, as before
chunking existed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from biteask.outputs import IntArray
from biteask.protocol.collection import (
    DETECTION_CHUNK,
    chunk_dishes,
    collect_split_samples,
    dish_layout,
    iter_dish_chunks,
    pipeline_vocabularies,
    resolve_instance_outputs,
    split_trial_blocks,
)
from biteask.protocol.decision_table import DECISION_COLUMNS, DecisionTable, RunOutcome
from biteask.protocol.engine import Stage, simulate_runs
from biteask.protocol.samples import (
    ModuleFeatures,
    ModuleSamples,
    SimulationSettings,
    SplitFeatures,
    SplitSamples,
)
from biteask.rules import QueryRule
from biteask.rules.reference import module_draws
from biteask.spec import MODULES as MODULE_SPECS
from biteask.workload import WorkloadModel

#: The paper's modules' names, upstream first (as written in logs and tables).
MODULES: tuple[str, ...] = tuple(module.name for module in MODULE_SPECS)

__all__ = [
    "DECISION_COLUMNS",
    "DETECTION_CHUNK",
    "MODULES",
    "DecisionTable",
    "ModuleFeatures",
    "ModuleSamples",
    "RunOutcome",
    "SimulationSettings",
    "SplitFeatures",
    "SplitSamples",
    "Stage",
    "chunk_dishes",
    "collect_split_samples",
    "dish_layout",
    "end_to_end_stages",
    "iter_dish_chunks",
    "pipeline_vocabularies",
    "resolve_instance_outputs",
    "simulate_end_to_end",
    "simulate_module",
    "simulate_runs",
    "simulate_stages",
    "split_features",
    "split_trial_blocks",
    "with_draws",
]


def simulate_module(
    layout: IntArray,
    module_features: ModuleFeatures,
    rule: QueryRule,
    workload_model: WorkloadModel,
    module: str,
    split: str,
    max_timesteps: int,
) -> DecisionTable:
    """Run one rule on one module over every dish of a split (all dishes in lockstep)."""
    stage = Stage(module, rule, module_features)
    (table,) = simulate_stages(layout, [stage], workload_model, split, max_timesteps, "module")
    return table


def simulate_end_to_end(
    samples: SplitSamples | SplitFeatures,
    rules: dict[str, QueryRule],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
) -> tuple[DecisionTable, ...]:
    """Every module in order at every timestep; an item succeeds only if all end up right.

    m1 decides first; each later module then hears its upstream's truth if
    the upstream asked, else the upstream's own answer. Every question counts
    in the same workload session. Returns the modules' decision tables (mode
    ``end_to_end``), upstream first; their rows pair up.
    """
    features = samples if isinstance(samples, SplitFeatures) else samples.simulation_features()
    return tuple(
        simulate_stages(
            features.layout,
            end_to_end_stages(features, rules),
            workload_model,
            split,
            max_timesteps,
            "end_to_end",
        )
    )


def end_to_end_stages(features: SplitFeatures, rules: dict[str, QueryRule]) -> list[Stage]:
    """The stages of an end-to-end run, upstream first (each told the truth after a query)."""
    missing = [m.name for m in features.modules if m.name not in rules]
    if missing:
        raise ValueError(f"no rule for module {missing[0]} of the pipeline")
    return [
        Stage(module, rules[module.name], told, after)
        for module, told, after in zip(
            features.modules, features.told, features.on_truth, strict=True
        )
    ]


def simulate_stages(
    layout: IntArray,
    stages: Sequence[Stage],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
    mode: str,
) -> list[DecisionTable]:
    """One run of the simulation engine (see :func:`simulate_runs`); its decision tables."""
    (outcome,) = simulate_runs(layout, [stages], workload_model, split, max_timesteps, mode)
    return list(outcome.tables)


def split_features(
    samples: SplitSamples, candidates: bool = False, draw_seed: int | None = None
) -> SplitFeatures:
    """What the simulation reads of ``samples``; with ``candidates``, also conformal inputs.

    ``candidates`` adds, per instance and timestep, the first trial's ranked
    confidences (see :class:`~biteask.rules.TimestepFeatures`), which rules
    tagged ``uses_candidates`` read, and, for the engine alone, the truth's
    rank and confidence among them. Without it this is
    :meth:`SplitSamples.simulation_features`.
    """
    features = samples.simulation_features()
    if candidates:
        features = replace(
            features,
            told=tuple(
                _with_candidates(f, m) for f, m in zip(features.told, samples.told, strict=True)
            ),
            on_truth=tuple(
                None if f is None or m is None else _with_candidates(f, m)
                for f, m in zip(features.on_truth, samples.on_truth, strict=True)
            ),
        )
    if draw_seed is None:
        return features
    return with_draws(features, samples, draw_seed)


def with_draws(features: SplitFeatures, samples: SplitSamples, seed: int) -> SplitFeatures:
    """``features`` with every decision's seeded draw (rules tagged ``uses_draw``).

    A draw depends on (seed, module, dish, item, timestep) only, not on the
    chunk, the lane or the run, so the metrics-only run, a run keeping its
    tables and any worker see the same draws; a module draws the same
    whatever it was told.
    """
    dishes = [image.dish for image in samples.instances]
    items = [image.instance_id for image in samples.instances]
    steps = samples.told[0].settings.max_timesteps

    def drawn(module: ModuleFeatures, draws: np.ndarray) -> ModuleFeatures:
        return replace(module, features=replace(module.features, draw=draws))

    draws = [module_draws(seed, m.name, dishes, items, steps) for m in features.modules]
    return replace(
        features,
        told=tuple(drawn(f, d) for f, d in zip(features.told, draws, strict=True)),
        on_truth=tuple(
            None if f is None else drawn(f, d)
            for f, d in zip(features.on_truth, draws, strict=True)
        ),
    )


def _with_candidates(features: ModuleFeatures, samples: ModuleSamples) -> ModuleFeatures:
    """``features`` with the first trial's candidates of every timestep (the truth's aside)."""
    batches = samples.batches()
    tokens = batches.token_ids[:, :, 0, :]
    confidences = batches.confidences[:, :, 0, :].copy()  # its own array: the samples may go
    match = tokens == samples.truth[:, None, None]
    found = np.where(match, np.nan_to_num(confidences, nan=0.0), 0.0)
    truth = found.max(axis=-1) if found.shape[-1] else np.zeros(tokens.shape[:2])
    rank = (
        np.where(match.any(axis=-1), match.argmax(axis=-1), -1)
        if match.shape[-1]
        else (np.full(tokens.shape[:2], -1))
    )
    return replace(
        features,
        features=replace(features.features, candidates=confidences),
        truth_rank=rank.astype(np.int64),
        truth_confidence=truth,
    )
