"""Where ``biteask record`` gets its answers: the :class:`SampleSource` protocol.

Any backend of the per-request protocol is a source through
:class:`ProtocolSource`; a model backend with extras (one request for many
samples, a budget, a spend meter) brings its own adapter
(:mod:`biteask.record.openai_source`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from biteask.backends.base import Answer, Backend, Query
from biteask.backends.batching import ask_all
from biteask.backends.recording import prompt_sha256_of
from biteask.record.manifest import ManifestImage
from biteask.spec import Module

#: A sample of one question: (purpose, trial).
SampleId = tuple[str, int]


@dataclass
class SampleBatch:
    """The answers to one question on one image, by sample id; skips with the reason.

    ``stopped`` holds the budget message when the budget ran out midway.
    """

    answers: dict[SampleId, Answer] = field(default_factory=dict)
    skipped: dict[SampleId, str] = field(default_factory=dict)
    stopped: str | None = None


@dataclass
class Tally:
    """A source's counts over its life: skipped samples, model failures, dropped items."""

    skipped: Counter[str] = field(default_factory=Counter)
    failures: Counter[str] = field(default_factory=Counter)
    dropped_items: int = 0


@runtime_checkable
class SampleSource(Protocol):
    """Where the recorder's answers come from: one module's samples of one image at a time."""

    name: str
    model: str

    @property
    def served_model(self) -> str | None:
        """The model snapshot the answers come from, when the server says (else ``None``)."""
        ...

    def expect_served(self, snapshot: str, source: str) -> None:
        """A resumed recording's lines came from ``snapshot``: refuse answers of another."""
        ...

    def sample(
        self, image: ManifestImage, module: Module, upstream: str | None, ids: Sequence[SampleId]
    ) -> SampleBatch:
        """``module``'s answer on ``image`` for each sample id (m2: about label ``upstream``)."""
        ...

    def prompt_sha256(self, module: Module) -> str:
        """The hash of ``module``'s prompt without the image ("" when there is none)."""
        ...

    def trust_format(self, module: Module) -> None:
        """``module``'s answers were usable before (a resumed recording): skip any format check."""
        ...

    def tally(self) -> Tally:
        """What was skipped, failed or dropped so far."""
        ...


class ProtocolSource:
    """A :class:`SampleSource` for any backend of the per-request protocol.

    The samples of one purpose are one :class:`~biteask.backends.base.Query`
    (asked through ``ask_many`` when the backend has it); an answer with a
    ``problem`` is skipped (a rerun asks again).
    """

    def __init__(self, backend: Backend) -> None:
        self.backend = backend
        self.name = backend.name
        self.model = backend.model
        self._tally = Tally()

    @property
    def served_model(self) -> str | None:
        """``None``: the per-request protocol does not say which snapshot answered."""
        return None

    def expect_served(self, snapshot: str, source: str) -> None:
        """Nothing to hold: a protocol backend does not say which snapshot answered."""

    def sample(
        self, image: ManifestImage, module: Module, upstream: str | None, ids: Sequence[SampleId]
    ) -> SampleBatch:
        """One query per purpose, about the image's first instance."""
        instance = image.instances()[0]
        purposes = list(dict.fromkeys(purpose for purpose, _ in ids))
        queries = [
            Query(instance, module, p, tuple(t for q, t in ids if q == p), upstream)  # type: ignore[arg-type]
            for p in purposes
        ]
        batch = SampleBatch()
        for query, answers in zip(queries, ask_all(self.backend, queries), strict=True):
            for trial, answer in zip(query.trials, answers, strict=True):
                if answer.problem is not None:
                    batch.skipped[(query.purpose, trial)] = answer.problem
                    self._tally.skipped[answer.problem] += 1
                else:
                    batch.answers[(query.purpose, trial)] = answer
        return batch

    def prompt_sha256(self, module: Module) -> str:
        """The backend's ``prompt_template_sha256`` when it has one."""
        return prompt_sha256_of(self.backend, module)

    def trust_format(self, module: Module) -> None:
        """Nothing to trust: a protocol backend has no format check."""

    def tally(self) -> Tally:
        """Problems seen so far, by their text."""
        return self._tally
