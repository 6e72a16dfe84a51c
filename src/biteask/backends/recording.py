"""Recording as a wrapper around any backend: every answer it gives becomes a recording line.

:class:`RecordingBackend` speaks the per-request protocol (``ask``,
``ask_many``) of the backend it wraps and, when that backend has the
vectorised fast path (the simulator's ``detect_foods``/``select_actions``),
that fast path too, so the protocol runs exactly as it would on the inner
backend. Each answer is appended to a
:class:`~biteask.record.store.RecordingWriter` as it comes (one line per
(instance, module, purpose, trial, input label), fsynced once per response
or fast-path call; a key already there is not written twice), so a run
killed midway keeps what it was answered.

An answer whose ``problem`` is set is no answer and is not written. The lines
name the inner backend and model, carry its ``simulated`` flag (which a replay
presents again, see :class:`~biteask.backends.replay.ReplayBackend`) and the
hash of its prompt when it has one (``prompt_template_sha256``).

>>> from biteask.backends.simulated.backend import SimulatedBackend
>>> from biteask.foods import default_catalog
>>> from biteask.record.store import RecordingWriter
>>> import tempfile, pathlib
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> writer = RecordingWriter(folder / "rec.jsonl")
>>> wrapped = RecordingBackend(SimulatedBackend(default_catalog()), writer)
>>> wrapped.name, wrapped.simulated, callable(getattr(wrapped, "detect_foods", None))
('simulated', True, True)
>>> writer.close()
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from biteask.backends.base import (
    ActionRequests,
    Answer,
    Backend,
    BatchedBackend,
    DetectionRequests,
    Query,
)
from biteask.backends.batching import ask_all
from biteask.foods import FoodItem, PlateImage
from biteask.outputs import NO_TOKEN, OutputArrays, Vocabulary
from biteask.record.lines import RECORDING_SCHEMA, RecordedSample
from biteask.spec import M1, M2, Module

if TYPE_CHECKING:  # the writer lives with `biteask record`, which imports this module
    from biteask.record.store import RecordingWriter

DetectFoods = Callable[[DetectionRequests, Vocabulary], OutputArrays]
SelectActions = Callable[[ActionRequests, Vocabulary], OutputArrays]


def recorded_sample(
    instance: PlateImage,
    module: Module,
    purpose: str,
    trial: int,
    input_label: str | None,
    answer: Answer,
    *,
    backend: str,
    model: str,
    prompt_sha256: str,
    image_path: str | None = None,
    items: Sequence[FoodItem] | None = None,
    simulated: bool | None = None,
    served_model: str | None = None,
) -> RecordedSample:
    """One recording line: ``answer`` to ``module`` about ``instance`` (the one line builder).

    ``items`` defaults to every item on the plate, ``image_path`` to none
    (the built-in dishes have no files).
    """
    return RecordedSample.model_validate(
        {
            "schema": RECORDING_SCHEMA,
            "instance": instance.instance_id,
            "dish": instance.dish,
            "split": instance.split,
            "image": {"path": image_path, "sha256": instance.sha256},
            "items": [
                {"label": it.label, "action": it.action}
                for it in (instance.items if items is None else items)
            ],
            "target": {"label": instance.target.label, "action": instance.target.action},
            "module": module.name,
            "purpose": purpose,
            "trial": trial,
            "input_label": input_label,
            "prompt_sha256": prompt_sha256,
            "backend": backend,
            "model": model,
            "served_model": served_model,
            "simulated": simulated,
            "outputs": [
                [{"token": c.token, "confidence": c.confidence} for c in o.candidates]
                for o in answer.outputs
            ],
            "usage": answer.usage,
        }
    )


def prompt_sha256_of(backend: Backend, module: Module) -> str:
    """``backend.prompt_template_sha256(module name)`` when it has one, else ``""``."""
    template = getattr(backend, "prompt_template_sha256", None)
    return str(template(module.name)) if callable(template) else ""


class RecordingBackend:
    """``inner``'s answers, each also written to ``writer`` as one recording line.

    ``name``, ``model`` and ``simulated`` are the inner backend's. The fast
    path (``detect_foods``, ``select_actions``) is there exactly when the
    inner backend has it: ``getattr`` finds no such attribute otherwise, so
    the protocol packs this backend's per-request answers as it would the
    inner one's.
    """

    def __init__(self, inner: Backend, writer: RecordingWriter) -> None:
        self.inner = inner
        self.writer = writer
        self.name = inner.name
        self.model = inner.model
        self.simulated = inner.simulated
        #: Lines this wrapper wrote; answers with a problem it left out.
        self.written = 0
        self.problems = 0
        self._prompts = {m.name: prompt_sha256_of(inner, m) for m in (M1, M2)}

    def _prompt_sha256(self, module: Module) -> str:
        """The inner backend's prompt digest of ``module`` (a later module's, asked once)."""
        if module.name not in self._prompts:
            self._prompts[module.name] = prompt_sha256_of(self.inner, module)
        return self._prompts[module.name]

    # ------------------------------------------------ per-request protocol --

    def ask(self, query: Query) -> list[Answer]:
        """The inner backend's answers to ``query``, each written as it comes."""
        answers = self.inner.ask(query)
        self._keep(query, answers)
        return answers

    def ask_many(self, queries: Sequence[Query]) -> list[list[Answer]]:
        """The inner backend's answers to ``queries`` (its ``ask_many`` when it has one)."""
        answers = ask_all(self.inner, queries)
        for query, got in zip(queries, answers, strict=True):
            self._keep(query, got)
        return answers

    def _keep(self, query: Query, answers: Sequence[Answer]) -> None:
        with self.writer.batch():  # one response's trials: one fsync
            for trial, answer in zip(query.trials, answers, strict=True):
                self.write(query.image, query.module, query.purpose, trial, query.upstream, answer)

    def write(
        self,
        instance: PlateImage,
        module: Module,
        purpose: str,
        trial: int,
        upstream: str | None,
        answer: Answer,
    ) -> None:
        """Append one answer (none when it has a problem, or when its key is there)."""
        if answer.problem is not None or (not module.per_item and len(answer.outputs) != 1):
            # No answer (or none a line can hold): a replay will say it is missing.
            self.problems += 1
            return
        sample = recorded_sample(
            instance,
            module,
            purpose,
            trial,
            upstream,
            answer,
            backend=self.name,
            model=self.model,
            prompt_sha256=self._prompt_sha256(module),
            image_path=str(instance.path) if instance.path is not None else None,
            simulated=self.simulated,
        )
        if sample.key not in self.writer:
            self.writer.write(sample)
            self.written += 1

    # ----------------------------------------------------------- fast path --

    @property
    def detect_foods(self) -> DetectFoods:
        """The inner fast path for m1, recording every (instance, trial) it answers."""
        inner = _fast_path(self.inner)

        def detect(requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays:
            out = inner.detect_foods(requests, vocabulary)
            with self.writer.batch():  # one call's answers: one fsync
                for i, image in enumerate(requests.images):
                    for t in range(requests.n_trials):
                        found = [
                            out.output((i, t, d))
                            for d in range(out.token_ids.shape[2])
                            if out.token_ids[i, t, d, 0] != NO_TOKEN
                        ]
                        self.write(image, M1, requests.purpose, t, None, Answer(tuple(found)))
            return out

        return detect

    @property
    def select_actions(self) -> SelectActions:
        """The inner fast path for m2 (or a later module), recording every request it answers."""
        inner = _fast_path(self.inner)

        def select(requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
            out = inner.select_actions(requests, vocabulary)
            with self.writer.batch():  # one call's answers: one fsync
                for r in range(len(requests)):
                    image = requests.images[int(requests.image_index[r])]
                    target = image.items[int(requests.target_index[r])]
                    instance = image if image.target == target else replace(image, target=target)
                    answer = (
                        Answer((out.output(r),)) if out.token_ids[r, 0] != NO_TOKEN else Answer(())
                    )
                    trial = int(requests.trials[r])
                    self.write(
                        instance,
                        requests.module,
                        requests.purpose,
                        trial,
                        requests.label(r),
                        answer,
                    )
            return out

        return select


def _fast_path(inner: Backend) -> BatchedBackend:
    """``inner`` when it has the vectorised fast path; AttributeError (no such path) if not."""
    if callable(getattr(inner, "detect_foods", None)) and callable(
        getattr(inner, "select_actions", None)
    ):
        return inner  # type: ignore[return-value]
    raise AttributeError(f"backend {inner.name!r} has no vectorised fast path")
