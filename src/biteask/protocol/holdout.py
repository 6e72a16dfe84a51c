"""The protocol's parts beyond the paper: first-timestep metrics and the ``holdout`` split.

A conformal guarantee speaks about decisions exchangeable with the
calibration set. Two things give those here:

* **first-timestep decisions** (:class:`~biteask.metrics.FirstStep`): later
  timesteps of an item happen only after a wrong silent answer, so they are
  conditioned on failure; the engine counts each run's first decisions apart;
* **the holdout split** (:func:`holdout_dishes`): the calibration dishes again,
  every plate image under a new id, so the simulator draws them afresh (its
  latent of an image and item is keyed by the image id). That is an
  independent draw from the distribution the calibration set came from. The
  test dishes are not: they are in the wild, a shift in distribution.

The holdout split is simulated with its own random stream (``[seed, 2]``),
after the rest of the protocol, so the calibration and test splits are the
same bytes with and without it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from biteask.foods import Dish
from biteask.metrics import Confusion, FirstStep
from biteask.protocol.config import ProtocolConfig, Tally
from biteask.protocol.simulation import RunOutcome, iter_dish_chunks
from biteask.spec import END_TO_END, HOLDOUT_SPLIT, Mode, Module, Scope, Split

if TYPE_CHECKING:  # the run reads this module: a cycle at run time
    from biteask.protocol.runner import ProtocolRun

#: The split name of the independent draw of the calibration dishes.
HOLDOUT = HOLDOUT_SPLIT
#: The second word of the holdout's seed sequence ([seed, 2]); 1 is the bootstrap's.
HOLDOUT_STREAM = 2
#: What the holdout's image ids end with.
HOLDOUT_SUFFIX = "@holdout"
NO_FIRST = FirstStep(Confusion(0, 0, 0, 0))


def holdout_dishes(calibration_dishes: Iterable[Dish]) -> Iterable[Dish]:
    """The calibration dishes with every plate image renamed ``image@holdout`` (lazily)."""
    for dish in calibration_dishes:
        images = tuple(
            replace(image, image_id=image.image_id + HOLDOUT_SUFFIX) for image in dish.images
        )
        yield replace(dish, images=images)


def add_firsts(totals: Sequence[FirstStep], parts: Sequence[FirstStep]) -> list[FirstStep]:
    """Per-run first steps of two disjoint sets of dishes, together."""
    return [a + b for a, b in zip(totals, parts, strict=True)]


def stage_firsts(outcomes: Sequence[RunOutcome], stage: int) -> list[FirstStep]:
    """Each run's first steps of one stage (-1: all stages together)."""
    return [o.first_step[stage] for o in outcomes]


def keep_sweep_firsts(
    tally: Tally, config: ProtocolConfig, module: Module, firsts: Sequence[FirstStep]
) -> None:
    """The calibration split's first steps at each rule's best ε (``firsts`` in sweep order)."""
    found = iter(firsts)
    for name in config.rules:
        for epsilon in config.grid(name):
            first = next(found)
            if epsilon == tally.best[(module.name, name)]:
                tally.first_step[(Scope.of(module), name, Split.CALIBRATION.value)] = first


def keep_firsts(
    tally: Tally, scope: Scope, rules: Sequence[str], split: str, firsts: Sequence[FirstStep]
) -> None:
    """One split's first steps of every rule, in rule order (one module's, or end to end)."""
    for name, first in zip(rules, firsts, strict=True):
        tally.first_step[(scope, name, split)] = first


def run_holdout(run: ProtocolRun, calibration_dishes: Iterable[Dish], tally: Tally) -> None:
    """Every rule at its best ε on the holdout split: first steps per module and end to end."""
    config = run.config
    rng = np.random.default_rng([config.seed, HOLDOUT_STREAM])
    per_module = {m.name: [NO_FIRST] * len(config.rules) for m in config.modules}
    together = [NO_FIRST] * len(config.rules)
    for chunk in iter_dish_chunks(holdout_dishes(calibration_dishes), config.chunk_items):
        features = run.features(chunk, rng)
        for module in config.modules:
            runs = run.test_runs(module, tally.best, features)
            outcomes = run.simulate(features, runs, Split.CALIBRATION, Mode.MODULE, False)
            per_module[module.name] = add_firsts(per_module[module.name], stage_firsts(outcomes, 0))
        if config.end_to_end:
            runs = run.end_to_end_runs(tally.best, features)
            outcomes = run.simulate(features, runs, Split.CALIBRATION, Mode.END_TO_END, False)
            together = add_firsts(together, stage_firsts(outcomes, -1))
    for module in config.modules:
        keep_firsts(tally, Scope.of(module), config.rules, HOLDOUT, per_module[module.name])
    if config.end_to_end:
        keep_firsts(tally, END_TO_END, config.rules, HOLDOUT, together)
