"""The references a study can run beside the rules: random, the oracle and two oracle policies.

Neither is for use with a person (``biteask session`` and ``serve`` refuse
them, tag ``reference``):

* ``Random`` — asks with probability ``p`` at each decision, whatever the
  confidence. Its coin is the decision's ``draw`` (a uniform number the engine
  derives from a stable hash of the run's seed, the module, the dish, the item
  and the timestep; :func:`decision_draws`), so a run gives the same bytes
  whatever executor or worker runs it, and a larger ``p`` asks at a superset
  of the first attempts a smaller one asks at. Its knob ``p`` is swept like ε.
* ``Oracle`` — asks exactly when the module is wrong. No rule sees the truth:
  the engine, honouring the tag ``oracle``, asks where its own correctness
  array says the answer is wrong (the rule's ``decide_many`` only says that
  everybody may be asked). With retries, its questions are the number of wrong
  attempts it meets, and its SR is 1.
* ``ThinnedOracle`` — the oracle as a policy with a knob ``f``: it asks only
  where the module is wrong, and there only where the decision's draw is
  below ``f`` (a fraction f of the wrong answers, at random; the same seeded
  draws as ``random``'s, which depend on no correctness). f = 0 is the
  baseline, f = 1 the oracle; its frontier over f is the curve the oracle's
  questions trace, where the oracle alone is one point.
* ``PerfectBlame`` — knows which module was at fault at the item's previous
  attempt (its answer, acted on, was wrong), never whether the answer now is:
  the engine (tag ``blame``) keeps its questions where this module was at
  fault at the last timestep, and, with its knob ``f``, where the draw is
  below f. Alone on one module a retry means the module was wrong: it asks
  at every retry (f = 1), the most the retry signal alone can give.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np

from biteask.outputs import BoolArray, FloatArray
from biteask.rules.base import Rule, RuleTags, TimestepFeatures, Verdicts

#: Random's p swept by default (0 and 1 are the baseline and "always", so the curve
#: spans every number of questions).
RANDOM_GRID: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0)
#: The f of the thinned oracle and of perfect_blame, swept by default: 0 (the baseline),
#: 0.05, …, 1 (the oracle; perfect blame at every retry).
FRACTION_GRID: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(21))

_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


def item_key(seed: int, module: str, dish: str, item: str) -> int:
    """A stable 64-bit key of (seed, module, dish, item): the same in every process."""
    text = f"{seed}\x1f{module}\x1f{dish}\x1f{item}".encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little")


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser, elementwise on uint64 (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        finished: np.ndarray = z ^ (z >> np.uint64(31))
        return finished


def decision_draws(keys: np.ndarray, timesteps: int) -> FloatArray:
    """Uniform draws in [0, 1) of shape ``(len(keys), timesteps)``: item key × timestep.

    >>> d = decision_draws(np.array([item_key(0, "m1", "dish", "img#a")], dtype=np.uint64), 3)
    >>> d.shape, bool(((d >= 0) & (d < 1)).all())
    ((1, 3), True)
    """
    base = np.asarray(keys, dtype=np.uint64)[:, None]
    steps = np.arange(1, timesteps + 1, dtype=np.uint64)[None, :]
    with np.errstate(over="ignore"):
        mixed = _splitmix64(base ^ _splitmix64(steps * np.uint64(0xD1B54A32D192ED03)))
    # The top 53 bits as a double in [0, 1).
    unit: FloatArray = (mixed >> np.uint64(11)).astype(np.float64) / float(2**53)
    return unit


def module_draws(
    seed: int, module: str, dishes: list[str], items: list[str], timesteps: int
) -> FloatArray:
    """The draws of every instance (its dish and item id) of one module, ``(n, T)``."""
    keys = np.array(
        [item_key(seed, module, d, i) for d, i in zip(dishes, items, strict=True)],
        dtype=np.uint64,
    ).reshape(-1)
    return decision_draws(keys, timesteps)


def _draws(features: TimestepFeatures, name: str) -> FloatArray:
    if features.draw is None:
        raise ValueError(
            f"{name} asks on the engine's seeded draws (features.draw), which only a study "
            "or reproduce run gives: it is a reference, not for use with a person"
        )
    return features.draw


class Random(Rule):
    """Ask with probability ``p`` at each decision, whatever the confidence (a reference).

    >>> from biteask.outputs import Candidate, ModuleOutput
    >>> from biteask.rules.history import ItemHistory
    >>> out = [ModuleOutput((Candidate("tofu", 99.0),))]
    >>> [Random(p=0.3).decide(out, 0.5, ItemHistory(draw=d)).queried for d in (0.29, 0.3)]
    [True, False]
    """

    name = "random"
    title = "RANDOM"
    colour = "darkslategray"
    marker = "x"
    tags = RuleTags(
        knob="p", knob_grid=RANDOM_GRID, knob_elementwise=True, uses_draw=True, reference=True
    )

    def __init__(self, p: float = 0.1) -> None:
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"random's p must be in [0, 1], got {p!r}")
        self.p = float(p)

    def decide_many(
        self, features: TimestepFeatures, workload: FloatArray, p: FloatArray | None = None
    ) -> Verdicts:
        """Ask where the decision's draw is below p.

        ``p`` (per instance) stands for ``self.p`` when the engine runs a sweep of
        p in one call (tag ``knob_elementwise``): the comparison is elementwise.
        """
        draw = _draws(features, self.name)
        return Verdicts(
            draw < (self.p if p is None else p),
            {"c_star": features.c_star, "draw": draw.astype(np.float64), **self.common(workload)},
        )


class Oracle(Rule):
    """Ask exactly when the module is wrong: the engine decides it from the truth.

    Its own ``decide_many`` says only that every instance may be asked; the
    engine (tag ``oracle``) keeps the questions where the module's answer is
    wrong. Alone, outside the engine, it would ask everybody.
    """

    name = "oracle"
    title = "ORACLE"
    colour = "gold"
    marker = "*"
    tags = RuleTags(reference=True, oracle=True)

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Everybody may be asked (the engine keeps the wrong ones)."""
        return Verdicts(
            np.ones(len(workload), dtype=bool),
            {"c_star": features.c_star, **self.common(workload)},
        )


class _Thinned(Rule):
    """Who may be asked: where the decision's draw is below the knob ``f``."""

    tags = RuleTags(
        knob="f", knob_grid=FRACTION_GRID, knob_elementwise=True, uses_draw=True, reference=True
    )

    def __init__(self, f: float = 1.0) -> None:
        if not 0.0 <= float(f) <= 1.0:
            raise ValueError(f"{self.name}'s f must be in [0, 1], got {f!r}")
        self.f = float(f)

    def decide_many(
        self, features: TimestepFeatures, workload: FloatArray, f: FloatArray | None = None
    ) -> Verdicts:
        """May ask where the draw is below f (``f`` per instance in a sweep; elementwise)."""
        draw = _draws(features, self.name)
        return Verdicts(
            draw < (self.f if f is None else f),
            {"c_star": features.c_star, "draw": draw.astype(np.float64), **self.common(workload)},
        )


class ThinnedOracle(_Thinned):
    """Ask where the module is wrong, at a random fraction ``f`` of those (a reference).

    Its ``decide_many`` says who may be asked (draw < f); the engine (tag
    ``oracle``) keeps the questions where the module's answer is wrong.

    >>> from biteask.outputs import Candidate, ModuleOutput
    >>> from biteask.rules.history import ItemHistory
    >>> out = [ModuleOutput((Candidate("tofu", 99.0),))]
    >>> [ThinnedOracle(f=0.5).decide(out, 0.5, ItemHistory(draw=d)).queried for d in (0.4, 0.6)]
    [True, False]
    """

    name = "thinned_oracle"
    title = "THINNED ORACLE"
    colour = "goldenrod"
    marker = "P"
    tags = replace(_Thinned.tags, oracle=True)


class PerfectBlame(_Thinned):
    """Ask a module where it was at fault at the item's last attempt, at a fraction ``f``.

    Its ``decide_many`` says who may be asked (draw < f); the engine (tag
    ``blame``) keeps the questions where this module's answer, acted on at
    the previous timestep of this item, was wrong. It never knows whether the
    answer it decides on now is right.
    """

    name = "perfect_blame"
    title = "PERFECT BLAME"
    colour = "sienna"
    marker = "X"
    tags = replace(_Thinned.tags, blame=True)


def oracle_questions(may_ask: BoolArray, correct: BoolArray) -> BoolArray:
    """The oracle's questions: where it may ask and the module is wrong."""
    result: BoolArray = may_ask & ~correct
    return result


def blame_questions(may_ask: BoolArray, at_fault: BoolArray) -> BoolArray:
    """Perfect blame's questions: where it may ask and the module failed last time."""
    result: BoolArray = may_ask & at_fault
    return result
