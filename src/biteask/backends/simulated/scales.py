"""A module's temperature and call noise, read off its ranked lists and freed of selection.

Both are read from the confidences (:mod:`biteask.backends.simulated.fit`):

* the **gap** ``median log(p2 / p3)`` over third candidates of at least
  0.5 % gives ``temperature = gap_logits / gap``, where ``gap_logits`` is
  the logit gap the model fixes between the second and third candidates;
* the **spread** ``sqrt(var / 2)`` of the signed lead ``± log(p1 / p2)``
  across one image-item's calls gives ``call_noise = temperature · spread``.

Each is read on the calls a recording lets one read, and which those are
depends on the noise being measured: a third candidate clears 0.5 % where
its own call noise pushed it up, so the gaps read are the small ones (a
temperature too high, by 12 % at a call noise of 0.42 on the family's
profiles), and a runner-up rounded away hides the largest leads. No closed
form undoes that for every answer space, so :func:`debias` does it by
simulation (indirect inference): the profile fitted with the raw scales is
simulated on the recording's own image-items with as many calls, its
statistics are read the same way, and each raw statistic is divided by the
factor the reading shrank or grew the simulated one by; twice, from the
corrected scales. The simulator's draws are seeded (:data:`DEBIAS_SEED`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from biteask.backends.simulated.backend import (
    CONFUSABLE_LOGITS,
    OTHER_ACTION_LOGIT,
    SimulatedBackend,
    SimulatorProfile,
)
from biteask.backends.simulated.observe import (
    ItemObservations,
    observe_answers,
    simulated_answers,
)
from biteask.foods import FoodCatalog, PlateImage
from biteask.spec import M1, M2, MODULES

__all__ = ["DEBIAS_ROUNDS", "SECOND_THIRD_GAP", "Scales", "debias", "raw_scales"]

#: The logit gap between the second and third candidates that the model fixes.
SECOND_THIRD_GAP = {
    M1.name: CONFUSABLE_LOGITS[0] - CONFUSABLE_LOGITS[1],
    M2.name: -OTHER_ACTION_LOGIT,
}
#: Rounds of :func:`debias`, simulated repeats per round and the first seed of the
#: simulator's draws (each repeat a seed of its own, so the simulated statistics
#: are those of many more image-items than the recording's).
DEBIAS_ROUNDS = 2
DEBIAS_REPEATS = 2
DEBIAS_SEED = 1_000_003


@dataclass(frozen=True)
class Scales:
    """What the calls show of one module: the median gap and the spread (in log units)."""

    gap: float | None
    spread: float | None

    def temperature(self, module: str) -> float | None:
        """``gap_logits / gap`` (None without a gap)."""
        return None if not self.gap else SECOND_THIRD_GAP[module] / self.gap

    def call_noise(self, temperature: float) -> float | None:
        """``temperature · spread`` (None without a spread)."""
        return None if self.spread is None else temperature * self.spread


def raw_scales(obs: Sequence[ItemObservations]) -> Scales:
    """The gap (over third candidates of at least 0.5 %) and the spread; None below 5 of each."""
    gaps = [t.wide_gap for o in obs for t in o.trials if math.isfinite(t.wide_gap)]
    if len(gaps) < 5:
        gaps = [t.gap for o in obs for t in o.trials if math.isfinite(t.gap) and t.gap > 0]
    gap = float(np.median(gaps)) if len(gaps) >= 5 else None
    squares, dof = 0.0, 0
    for o in obs:
        values = np.array([t.lead if t.correct else -t.lead for t in o.trials])
        if len(values) >= 2 and np.isfinite(values).all():
            squares += float(((values - values.mean()) ** 2).sum())
            dof += len(values) - 1
    spread = math.sqrt(squares / dof / 2.0) if dof >= 5 else None
    return Scales(gap, spread)


def _simulated(
    profile: SimulatorProfile, catalog: FoodCatalog, images: Sequence[PlateImage], n_trials: int
) -> dict[str, Scales]:
    """The scales ``profile`` shows on ``images`` with ``n_trials`` calls, over the repeats."""
    pooled: dict[str, list[ItemObservations]] = {m.name: [] for m in MODULES}
    for k in range(DEBIAS_REPEATS):
        backend = SimulatedBackend(catalog, profile, seed=DEBIAS_SEED + k)
        for module, obs in observe_answers(simulated_answers(backend, images, n_trials)).items():
            pooled[module].extend(obs)
    return {name: raw_scales(obs) for name, obs in pooled.items()}


def debias(
    profile: SimulatorProfile,
    raw: Mapping[str, Scales],
    catalog: FoodCatalog,
    images: Sequence[PlateImage],
    n_trials: int,
) -> dict[str, tuple[float, float]]:
    """Per module whose raw scales were read: (temperature, call_noise) freed of selection.

    ``profile`` is the one fitted with the raw scales; each round simulates
    it with the current scales, and sets each statistic to the raw one over
    the factor by which reading the simulation moved that statistic from the
    value simulated (module docstring).
    """
    current = {
        name: (scales.temperature(name), scales.call_noise(scales.temperature(name) or 0.0))
        for name, scales in raw.items()
    }
    done = {n: (t, c) for n, (t, c) in current.items() if t is not None and c is not None}
    for _ in range(DEBIAS_ROUNDS):
        modules = {
            name: replace(profile.module(name), temperature=t, call_noise=c)
            for name, (t, c) in done.items()
        }
        trial = replace(profile, **modules)  # type: ignore[arg-type]
        seen = _simulated(trial, catalog, images, n_trials)
        for name, (t, c) in list(done.items()):
            sim, data = seen[name], raw[name]
            if not (sim.gap and sim.spread and data.gap and data.spread):
                continue
            # The simulated truth is gap_logits / t and c / t; reading shrank them by these.
            gap_factor = sim.gap / (SECOND_THIRD_GAP[name] / t)
            spread_factor = sim.spread / (c / t)
            temperature = SECOND_THIRD_GAP[name] / (data.gap / gap_factor)
            done[name] = (temperature, temperature * data.spread / spread_factor)
    return done
