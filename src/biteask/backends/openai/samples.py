"""One question's answers: :class:`Sample` per sample id, and how they are cached.

A cache entry holds the parsed candidates (not the logprobs), the answer's
text, its usage share, dropped items and failure kind, with the version of
the parser that read it (:data:`PARSER_VERSION`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from biteask.backends.base import Answer
from biteask.backends.cache import outputs_from_json, outputs_to_json
from biteask.modules import FailureKind
from biteask.outputs import ModuleOutput


@dataclass(frozen=True, slots=True)
class Sample:
    """One answer: ranked outputs (m1: one per item; m2: exactly one) and its usage share.

    ``failure`` says why a model failure (top token ``other``) was one: a
    ``"refusal"`` or an ``"off_list"`` answer; ``None`` for a usable answer.
    """

    outputs: tuple[ModuleOutput, ...]
    text: str
    prompt_sha256: str
    usage: dict[str, float]
    cached: bool
    dropped: tuple[str, ...] = ()
    failure: FailureKind | None = None
    #: The model the server says it served (the response's ``model``), if it said.
    served_model: str | None = None

    @property
    def usable(self) -> bool:
        """Whether the answer named something from the module's list."""
        return self.failure is None

    def answer(self) -> Answer:
        """This sample as a protocol :class:`~biteask.backends.base.Answer`.

        Its usage says whether it came from the cache (``cached`` 1.0) or
        was paid for now (0.0), as a recording's lines do.
        """
        return Answer(self.outputs, {**self.usage, "cached": 1.0 if self.cached else 0.0})


@dataclass
class BatchResult:
    """The samples of one question (one decision's batch), by sample id; skips with the reason.

    ``stopped`` holds the budget message when the budget ran out midway.
    ``calls``, tokens and ``cost_usd`` are what this question cost (0 when cached).
    """

    samples: dict[str, Sample] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    stopped: str | None = None
    calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0

    def answer(self, sample_id: str) -> Answer:
        """The protocol answer of ``sample_id``: its sample, else why it is missing."""
        sample = self.samples.get(sample_id)
        if sample is not None:
            return sample.answer()
        return Answer((), None, self.skipped.get(sample_id) or self.stopped or "not answered")


#: Version of the answer parser that wrote a cache entry (entries before it have none).
PARSER_VERSION = 4
# Before version 2 the decision token of a label was its first token, so an answer
# that opened with a quote or a bracket ('"banana"', '["banana"]', '`banana`',
# '(banana)') was stored with the quote's probability. The cache holds parsed
# candidates, not the logprobs, so such entries cannot be read again: they are
# asked again. Other old entries (plain lines, list markers, bold) parsed the same.
_MISREAD_BEFORE_V2 = re.compile(r"[\"`\[({“‘«]")


# Before version 3 a label written as a key ('{"banana": true}', "Banana: yes"), with a
# remark ("banana (sliced)") or in tags ("<answer>banana</answer>") was read as off the
# list: such off-list entries are asked again.
_MISREAD_BEFORE_V3 = re.compile(r"[:(\[<]")
# Before version 4 a closing tag did not end an item, so adjacent tags
# ("<food>banana</food><food>brownie</food>") read as one off-list item: entries
# whose answer has a letter after a closing tag within one item, and that were off
# the list or dropped an item, are asked again.
_MISREAD_BEFORE_V4 = re.compile(r"</[A-Za-z][\w-]*>[^\n,;]*?[A-Za-z]")


def misread(value: Mapping[str, Any]) -> bool:
    """Whether a cached answer was parsed by an older parser that read it wrong."""
    version = value.get("parser", 1)
    if version >= PARSER_VERSION:
        return False
    text = str(value.get("text", ""))
    if version < 2 and _MISREAD_BEFORE_V2.search(text):
        return True
    off_list = value.get("failure") == "off_list"
    if version < 3 and off_list and _MISREAD_BEFORE_V3.search(text):
        return True
    return (off_list or bool(value.get("dropped"))) and bool(_MISREAD_BEFORE_V4.search(text))


def sample_to_cache(sample: Sample) -> dict[str, Any]:
    """The cache entry of a fresh sample."""
    return {
        "parser": PARSER_VERSION,
        "outputs": outputs_to_json(sample.outputs),
        "text": sample.text,
        "usage": sample.usage,
        "dropped": list(sample.dropped),
        "failure": sample.failure,
        "served_model": sample.served_model,
    }


def sample_from_cache(value: Mapping[str, Any], prompt_sha: str) -> Sample:
    """The sample a cache entry holds (marked ``cached``)."""
    failure = value.get("failure")
    served = value.get("served_model")
    return Sample(
        outputs_from_json(value["outputs"]),
        str(value.get("text", "")),
        prompt_sha,
        dict(value.get("usage", {})),
        True,
        tuple(value.get("dropped", ())),
        failure if failure in ("refusal", "off_list") else None,
        served if isinstance(served, str) and served else None,
    )
