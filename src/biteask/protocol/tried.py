"""What the robot acted on at an item's failed attempts: a repeated answer is a known miss.

After a failed attempt the robot knows what it tried. When a module, told the
same upstream answers, gives the answer it acted on at an earlier failed
attempt of the same item, acting again repeats what already failed: with one
module alone that answer is wrong for sure (the item has not changed); in a
pipeline the bite fails again unless the fault was another module's and that
one changes or asks. A module that gives a new answer after a failure is a
new try. ``repeats_failure`` in :class:`~biteask.rules.TimestepFeatures` says
which, per decision; the truth is not in it, only the robot's own answers and
the reported failures.

Each stage's *key* is its own answer chained onto the answers the upstream
stages acted on (the person's label where a stage asked), so m2's "skewer" for
a banana and for a grape are different tries.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from biteask.outputs import BoolArray, IntArray

#: Keys chain answers as base-``_BASE`` digits in unsigned 64-bit arithmetic (it
#: wraps): a collision needs two different answer chains of one item to agree mod 2⁶⁴.
_BASE = np.uint64(1_000_003)
#: The key of nothing upstream (the first stage), and of an attempt the stage asked at.
ROOT = np.uint64(1)
NOT_TRIED = np.uint64(0)
KeyArray = np.ndarray[Any, np.dtype[np.uint64]]


def roots(n: int) -> KeyArray:
    """The key before the first stage, for ``n`` lanes."""
    return np.full(n, ROOT, dtype=np.uint64)


def chain(prefix: KeyArray, answer: IntArray) -> KeyArray:
    """The key of ``answer`` (a token id, -1 for none) after the upstream chain ``prefix``.

    >>> chain(roots(2), np.array([3, 4])).tolist()
    [1000008, 1000009]
    >>> a, b = (chain(chain(roots(1), np.array([x])), np.array([y])) for x, y in ((3, 1), (1, 3)))
    >>> bool(a[0] != b[0])
    True
    """
    digit = (np.asarray(answer, dtype=np.int64) + 2).astype(np.uint64)
    key: KeyArray = prefix * _BASE + digit
    return key


class TriedAnswers:
    """Per stage and lane, the key each stage acted on at each timestep of the current item.

    Row ``t`` of a lane holds what it tried at timestep ``t`` of the item it is
    on; a lane reaches timestep ``t`` only after failing at every earlier one,
    so rows ``0 … t − 1`` are all failed attempts of that item (rows of an
    earlier item are overwritten before they are read).
    """

    def __init__(self, n_stages: int, n_lanes: int, max_timesteps: int) -> None:
        self.keys = np.full((n_stages, n_lanes, max(max_timesteps, 1)), NOT_TRIED, dtype=np.uint64)

    def repeats(self, k: int, lanes: IntArray, t: int, key: KeyArray) -> BoolArray:
        """Whether stage ``k`` acted on ``key`` at an earlier (failed) timestep of the item."""
        if t == 0:
            return np.zeros(lanes.size, dtype=bool)
        found: BoolArray = (self.keys[k, lanes, :t] == key[:, None]).any(axis=1)
        return found

    def note(self, k: int, lanes: IntArray, t: int, key: KeyArray, acted: BoolArray) -> None:
        """Stage ``k`` acted on ``key`` at timestep ``t`` where ``acted`` (else it asked)."""
        self.keys[k, lanes, t] = np.where(acted, key, NOT_TRIED)
