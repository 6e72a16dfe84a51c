"""Learn-then-Test: a knob position chosen on calibration data, with a finite-sample guarantee.

Angelopoulos, Bates, Candès, Jordan and Lei, *Learn then Test: calibrating
predictive algorithms to achieve risk control* (2021). Each position u of a
rule's ladder (every rung, and ``mix_steps − 1`` mixes between two
neighbouring rungs) is a hypothesis H_u: "at u the SR is below the target".

**The loss.** SR counts decisions (an item's retries included), so the risk
is a ratio. Per item i with d_i decisions and f_i failures, let
L_i = f_i − α·d_i (α = 1 − target). Over the items' population,
E[L] ≤ 0 exactly when E[f]/E[d] ≤ α, i.e. when the population's SR is at
least the target. L lies in [−α, T(1 − α)] (T: timesteps per item), and is
rescaled to [0, 1]; a mix's per-item loss is its coin's expectation, the
weighted sum of its two rungs' (:mod:`biteask.operating.ladder`).

**The test.** Each H_u gets the Hoeffding–Bentkus p-value of LTT's
Proposition 3 from the mean loss of n items. Positions are tested in a
fixed order, most asking first; testing stops at the first p-value above δ
(fixed-sequence testing controls the family-wise error at δ without any
monotonicity). The choice is the least asking position rejected.

**The guarantee.** If the n calibration items and a new item are drawn
i.i.d. from one population, then with probability at least 1 − δ over the
calibration draw, the chosen position's SR on that population is at least
the target. It does **not** cover: a shift (the test dishes are not the
calibration dishes: the guarantee holds on the holdout, a fresh draw of the
calibration dishes, not on test); dependence between the items of one meal
(they share a workload session, and the analysis treats them as
independent); a short meal (it speaks of the population's SR, not one
meal's). When no position is rejected (too few items, or a target the top
rung misses), the choice is the top rung, marked ``certified=False``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from biteask.errors import BiteaskInputError

__all__ = ["DEFAULT_DELTA", "DEFAULT_MIX_STEPS", "KnobCounts", "LttChoice", "choose", "hb_p_value"]

DEFAULT_DELTA = 0.1
#: Mixes tested between two neighbouring rungs: u = i + j/4.
DEFAULT_MIX_STEPS = 4


@dataclass(frozen=True)
class KnobCounts:
    """What a rule did at one knob value on some items: items, decisions, failures, questions."""

    items: int
    decisions: int
    failures: int
    questions: float

    def mixed(self, other: KnobCounts, weight: float) -> tuple[float, float, float, float]:
        """The expected counts of a mix (``weight`` on ``other``), as floats."""
        keep = 1.0 - weight
        return (
            float(self.items),
            keep * self.decisions + weight * other.decisions,
            keep * self.failures + weight * other.failures,
            keep * self.questions + weight * other.questions,
        )


@dataclass(frozen=True)
class LttChoice:
    """The chosen position, whether a test certified it, and its p-value (1.0 if none)."""

    position: float
    certified: bool
    p_value: float
    tested: int


def _kl(a: float, b: float) -> float:
    """h₁(a, b) = a log(a/b) + (1 − a) log((1 − a)/(1 − b)), the Bernoulli KL divergence."""
    out = 0.0
    if a > 0.0:
        out += a * math.log(a / b)
    if a < 1.0:
        out += (1.0 - a) * math.log((1.0 - a) / (1.0 - b))
    return out


def hb_p_value(mean_loss: float, n: int, level: float) -> float:
    """The Hoeffding–Bentkus p-value of H₀: E[L] > ``level``, for n losses in [0, 1].

    min(exp(−n·h₁(min(R̂, level), level)), e·P(Binomial(n, level) ≤ ⌈n·R̂⌉)).

    >>> round(hb_p_value(0.0, 14, 0.1), 4)  # fourteen perfect items: not enough at δ = 0.1
    0.2288
    >>> hb_p_value(0.0, 22, 0.1) < 0.1
    True
    >>> hb_p_value(0.2, 50, 0.1)
    1.0
    """
    if n <= 0:
        return 1.0
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    # Imported here, not at the top: scipy.stats costs ~1 s of every CLI start.
    from scipy.stats import binom

    r_hat = min(max(mean_loss, 0.0), 1.0)
    hoeffding = math.exp(-n * _kl(min(r_hat, level), level))
    bentkus = math.e * float(binom.cdf(math.ceil(round(n * r_hat, 9)), n, level))
    return min(1.0, hoeffding, bentkus)


def positions(top: float, mix_steps: int) -> list[float]:
    """Every position tested, most asking first: top, top − 1/m, …, 0."""
    count = round(top * mix_steps)
    return [round((count - j) / mix_steps, 12) for j in range(count + 1)]


def _scaled_loss(
    counts: Sequence[KnobCounts], position: float, target: float, timesteps: int
) -> tuple[float, int]:
    """The mean rescaled loss at ``position`` and the number of items."""
    lower = min(math.floor(position), len(counts) - 1)
    weight = position - lower
    upper = counts[min(lower + 1, len(counts) - 1)]
    items, decisions, failures, _ = counts[lower].mixed(upper, weight)
    alpha = 1.0 - target
    span = timesteps * (1.0 - alpha) + alpha
    mean = (failures - alpha * decisions) / items if items else 0.0
    return (mean + alpha) / span, int(items)


def choose(
    counts: Sequence[KnobCounts],
    target: float,
    timesteps: int,
    delta: float = DEFAULT_DELTA,
    mix_steps: int = DEFAULT_MIX_STEPS,
) -> LttChoice:
    """The least asking position that fixed-sequence testing certifies (``counts`` per rung).

    ``counts[i]`` are rung i's counts on the calibration items (least asking
    rung first); ``timesteps`` is T, the attempts an item may take.
    """
    if not counts:
        raise ValueError("Learn-then-Test needs the counts of at least one rung")
    if not 0.0 < target < 1.0:
        raise BiteaskInputError("--target-sr", f"a target SR must be in (0, 1), got {target!r}")
    if not 0.0 < delta < 1.0:
        raise BiteaskInputError("--delta", f"δ must be in (0, 1), got {delta!r}")
    alpha = 1.0 - target
    level = alpha / (timesteps * (1.0 - alpha) + alpha)
    top = float(len(counts) - 1)
    chosen: LttChoice | None = None
    tested = 0
    for position in positions(top, mix_steps):
        mean, n = _scaled_loss(counts, position, target, timesteps)
        p = hb_p_value(mean, n, level)
        tested += 1
        if p > delta:
            break
        chosen = LttChoice(position, True, p, tested)
    if chosen is None:
        mean, n = _scaled_loss(counts, top, target, timesteps)
        return LttChoice(top, False, hb_p_value(mean, n, level), tested)
    return LttChoice(chosen.position, True, chosen.p_value, tested)
