"""What a module says: ranked candidates with confidences, one by one or as arrays.

A *candidate* is one token (a food label for m1, an action for m2) with the
model's confidence in percent, rounded to two decimals as the paper does
(``exp(logprob) * 100``). A :class:`ModuleOutput` is the ranked list a module
gives for one instance in one trial, best first.

The simulation works on many outputs at once, so :class:`OutputArrays` holds the
same information as integer token ids and confidences in NumPy arrays; it
converts to and from :class:`ModuleOutput` losslessly.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Token id that marks "no candidate here" in :class:`OutputArrays`.
NO_TOKEN = -1


def confidence_from_logprob(logprob: float) -> float:
    """Turn a token log-probability into the paper's confidence in percent.

    >>> confidence_from_logprob(math.log(0.9))
    90.0
    """
    if math.isnan(logprob) or logprob > 1e-9:
        raise ValueError(f"a log-probability must be <= 0, got {logprob}")
    return round(math.exp(min(logprob, 0.0)) * 100.0, 2)


@dataclass(frozen=True, slots=True)
class Candidate:
    """One ranked answer of a module: a token and its confidence in percent.

    The confidence is rounded to two decimals on construction.

    >>> Candidate("banana", 93.623)
    Candidate(token='banana', confidence=93.62)
    """

    token: str
    confidence: float

    def __post_init__(self) -> None:
        if not isinstance(self.token, str) or not self.token.strip():
            raise ValueError(f"a candidate's token must be a non-empty string, got {self.token!r}")
        conf = float(self.confidence)
        if not math.isfinite(conf) or conf < 0.0 or conf > 100.0:
            raise ValueError(
                f"confidence of {self.token!r} must be a percentage in [0, 100], got {conf}"
            )
        object.__setattr__(self, "confidence", round(conf, 2))


@dataclass(frozen=True, slots=True)
class ModuleOutput:
    """The ranked candidates a module gives for one instance in one trial, best first.

    >>> out = ModuleOutput((Candidate("skewer", 91.0), Candidate("scoop", 8.5)))
    >>> out.top.token, out.second.confidence if out.second else None
    ('skewer', 8.5)
    """

    candidates: tuple[Candidate, ...]

    def __post_init__(self) -> None:
        cands = tuple(self.candidates)
        object.__setattr__(self, "candidates", cands)
        if not cands:
            raise ValueError("a module output needs at least one candidate")
        tokens = [c.token for c in cands]
        if len(set(tokens)) != len(tokens):
            raise ValueError(f"candidate tokens must be distinct, got {tokens}")
        for earlier, later in pairwise(cands):
            if later.confidence > earlier.confidence:
                raise ValueError(
                    "candidates must be ranked best first: "
                    f"{later.token!r} ({later.confidence}) follows {earlier.token!r} "
                    f"({earlier.confidence})"
                )

    @classmethod
    def ranked(cls, candidates: Iterable[Candidate]) -> ModuleOutput:
        """Build an output from candidates in any order (stable sort by confidence)."""
        return cls(tuple(sorted(candidates, key=lambda c: -c.confidence)))

    @property
    def top(self) -> Candidate:
        """The best candidate (the module's answer)."""
        return self.candidates[0]

    @property
    def second(self) -> Candidate | None:
        """The second-best candidate, or ``None`` when the module gave only one."""
        return self.candidates[1] if len(self.candidates) > 1 else None


def majority_token(outputs: Sequence[ModuleOutput]) -> str:
    """The token that is the top choice in most trials.

    Ties go to the tied token that was a top choice first (trial order), so the
    result never depends on hashing.

    >>> a = ModuleOutput((Candidate("scoop", 60.0),))
    >>> b = ModuleOutput((Candidate("skewer", 70.0),))
    >>> majority_token([a, b, b])
    'skewer'
    """
    if not outputs:
        raise ValueError("the majority token of an empty batch is undefined")
    counts = Counter(o.top.token for o in outputs)
    # Counter.most_common keeps first-insertion order among equal counts.
    return counts.most_common(1)[0][0]


def mean_top_confidence(outputs: Sequence[ModuleOutput]) -> float:
    """Mean of the top candidates' confidences over a batch of trials (Rule 1b's c̄*)."""
    if not outputs:
        raise ValueError("the mean top confidence of an empty batch is undefined")
    return float(np.mean([o.top.confidence for o in outputs]))


@dataclass
class Vocabulary:
    """A growing, ordered map between tokens and integer ids."""

    tokens: list[str] = field(default_factory=list)
    _ids: dict[str, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        initial, self.tokens, self._ids = list(self.tokens), [], {}
        for token in initial:
            self.id(token)

    def id(self, token: str) -> int:
        """The id of ``token``, adding it if new."""
        found = self._ids.get(token)
        if found is None:
            found = len(self.tokens)
            self._ids[token] = found
            self.tokens.append(token)
        return found

    def token(self, token_id: int) -> str:
        """The token for ``token_id``."""
        return self.tokens[token_id]

    def __len__(self) -> int:
        return len(self.tokens)


@dataclass(frozen=True)
class OutputArrays:
    """Many module outputs as arrays: ``token_ids[..., k]`` and ``confidences[..., k]``.

    The last axis is the rank (best first); missing candidates have id
    :data:`NO_TOKEN` and confidence NaN. The leading axes are the caller's
    (for example instance × trial).
    """

    vocabulary: Vocabulary
    token_ids: IntArray
    confidences: FloatArray

    def __post_init__(self) -> None:
        if self.token_ids.shape != self.confidences.shape:
            raise ValueError("token_ids and confidences must have the same shape")
        if self.token_ids.ndim < 1 or self.token_ids.shape[-1] < 1:
            raise ValueError("output arrays need a rank axis with at least one slot")

    @classmethod
    def from_outputs(
        cls, outputs: Sequence[ModuleOutput], vocabulary: Vocabulary, width: int | None = None
    ) -> OutputArrays:
        """Pack a flat sequence of outputs into arrays of shape ``(len(outputs), width)``."""
        return cls.pack(
            (((row,), output) for row, output in enumerate(outputs)),
            (len(outputs),),
            vocabulary,
            width,
        )

    @classmethod
    def pack(
        cls,
        cells: Iterable[tuple[tuple[int, ...], ModuleOutput]],
        shape: tuple[int, ...],
        vocabulary: Vocabulary,
        width: int | None = None,
    ) -> OutputArrays:
        """Outputs placed at positions of the leading axes ``shape``; the rest stays empty.

        The rank axis is ``width`` wide (default: the longest output, at least
        1); longer outputs are cut to it.
        """
        placed = list(cells)
        k = width or max((len(o.candidates) for _, o in placed), default=1) or 1
        ids = np.full((*shape, k), NO_TOKEN, dtype=np.int64)
        conf = np.full((*shape, k), np.nan, dtype=np.float64)
        for index, output in placed:
            for rank, cand in enumerate(output.candidates[:k]):
                ids[(*index, rank)] = vocabulary.id(cand.token)
                conf[(*index, rank)] = cand.confidence
        return cls(vocabulary, ids, conf)

    def output(self, index: tuple[int, ...] | int) -> ModuleOutput:
        """The :class:`ModuleOutput` at one position of the leading axes."""
        ids = self.token_ids[index]
        conf = self.confidences[index]
        return ModuleOutput(
            tuple(
                Candidate(self.vocabulary.token(int(i)), float(c))
                for i, c in zip(ids, conf, strict=True)
                if i != NO_TOKEN
            )
        )

    @property
    def top_ids(self) -> IntArray:
        """Top token ids, shape of the leading axes."""
        return self.token_ids[..., 0]

    @property
    def top_confidences(self) -> FloatArray:
        """Top confidences, shape of the leading axes."""
        return self.confidences[..., 0]

    @property
    def second_ids(self) -> IntArray:
        """Second token ids (``NO_TOKEN`` where there is none)."""
        if self.token_ids.shape[-1] < 2:
            return np.full(self.token_ids.shape[:-1], NO_TOKEN, dtype=np.int64)
        return self.token_ids[..., 1]

    @property
    def second_confidences(self) -> FloatArray:
        """Second confidences (NaN where there is none)."""
        if self.confidences.shape[-1] < 2:
            return np.full(self.confidences.shape[:-1], np.nan)
        return self.confidences[..., 1]
