"""The simulator's seeded draws: fixed per key, per batch of calls, and the ranked softmax.

What :mod:`biteask.backends.simulated.backend` draws with: a uniform or normal number
fixed by (seed, salt, key) alone (the persistent latents of an image-item),
the generator of one batch of calls (fixed by everything asked), the softmax
that ranks candidates, and the choice of the wrong label m1 sticks to.
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

from biteask.outputs import BoolArray, FloatArray, IntArray


def stable_uniform(seed: int, salt: str, keys: Sequence[str]) -> FloatArray:
    """A uniform number in (0, 1) per key, fixed by (seed, salt, key) alone."""
    out = np.empty(len(keys))
    for i, key in enumerate(keys):
        digest = hashlib.blake2b(f"{seed}|{salt}|{key}".encode(), digest_size=8).digest()
        out[i] = (int.from_bytes(digest, "little") + 0.5) / 2.0**64
    return out


def stable_normal(seed: int, salt: str, keys: Sequence[str]) -> FloatArray:
    result: FloatArray = ndtri(stable_uniform(seed, salt, keys))
    return result


def call_rng(
    seed: int, module: str, purpose: str, keys: Sequence[str], extra: Sequence[IntArray] = ()
) -> np.random.Generator:
    """The generator for one batch of calls: fixed by the seed and what is asked."""
    digest = zlib.crc32("\n".join(keys).encode())
    for array in extra:
        digest = zlib.crc32(np.ascontiguousarray(array, dtype=np.int64).tobytes(), digest)
    return np.random.default_rng(
        [seed, zlib.crc32(module.encode()), zlib.crc32(purpose.encode()), digest]
    )


def softmax_top(
    logits: FloatArray, rest: FloatArray, temperature: float, keep: int
) -> tuple[IntArray, FloatArray]:
    """Rank candidates by probability: (column order, confidence in %) of the top ``keep``."""
    # Softmax over the shown candidates and the rest mass, without building
    # a concatenated copy (this is the simulator's hot path).
    top = np.maximum(logits.max(axis=-1), rest)
    weights = np.exp((logits - top[..., None]) / temperature)
    rest_weight = np.exp((rest - top) / temperature)
    probs = weights / (weights.sum(axis=-1) + rest_weight)[..., None]
    order = np.argsort(-probs, axis=-1, kind="stable")[..., :keep]
    conf = np.round(np.take_along_axis(probs, order, axis=-1) * 100.0, 2)
    return order, conf


@dataclass(frozen=True)
class PersistentState:
    """What is fixed per (image, item) for one module: see the module docstring.

    ``u`` is the latent, ``stuck`` whether it is a systematic error (u < 0),
    ``error_logit`` the logit of the wrong answer where stuck, and ``pick`` a
    uniform number that chooses which wrong label m1 sticks to.
    """

    u: FloatArray
    stuck: BoolArray
    error_logit: FloatArray
    pick: FloatArray


def m1_wrong_column(
    live: BoolArray, ordinary: FloatArray, state: PersistentState
) -> tuple[IntArray, BoolArray]:
    """Per image-item: the column of the wrong label m1 sticks to, and whether it can err.

    The wrong label is chosen once per image-item, by the uniform ``state.pick``,
    with odds exp(its ordinary logit) among the live candidates but the truth.
    """
    odds = np.where(live, np.exp(ordinary), 0.0)
    odds[:, 0] = 0.0
    total = odds.sum(axis=1)
    can_err = state.stuck & (total > 0)
    cumulative = np.cumsum(odds, axis=1) / np.where(total > 0, total, 1.0)[:, None]
    reached = cumulative >= state.pick[:, None]
    # Rounding must not push the pick past the last live wrong label.
    last_live = odds.shape[1] - 1 - np.argmax(odds[:, ::-1] > 0, axis=1)
    reached[np.arange(len(live)), last_live] = True
    wrong_col: IntArray = np.argmax(reached, axis=1)
    return wrong_col, can_err
