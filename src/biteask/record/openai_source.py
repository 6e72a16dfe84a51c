"""The OpenAI-compatible backend as a :class:`~biteask.record.SampleSource` of ``biteask record``.

The recorder itself knows only the :class:`~biteask.record.SampleSource`
protocol. What only a paid model has reaches it through this adapter: many
samples of one question in one request (``n``), the spend meter and budget
stop, the format trust of a resumed recording, and the settings a resume must
not change (:func:`recording_settings`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any, cast

from biteask.backends.base import Answer
from biteask.backends.openai import BatchResult, OpenAIBackend, Sample
from biteask.record.manifest import ManifestImage
from biteask.record.source import SampleBatch, SampleId, Tally
from biteask.spec import M1, M2, Module


class OpenAISource:
    """:class:`~biteask.backends.openai.OpenAIBackend` as the recorder's sample source.

    The samples of one question on one image (calibration trial 0 and the
    simulation trials are draws of the same question) go out together, as
    few requests as ``n`` allows; each sample is named ``purpose/trial``.
    """

    def __init__(self, backend: OpenAIBackend) -> None:
        self.backend = backend
        self.name = backend.name
        self.model = backend.model

    def sample(
        self, image: ManifestImage, module: Module, upstream: str | None, ids: Sequence[SampleId]
    ) -> SampleBatch:
        """The samples ``ids`` of ``module`` on ``image`` (m2: about food ``upstream``)."""
        encoded = self.backend.image(image.path)  # memoised by the backend
        names = [f"{purpose}/{trial}" for purpose, trial in ids]
        if module.upstream is None:
            result = self.backend.detect(encoded, names)
        else:
            result = self.backend.select(encoded, upstream or "", names)
        return _batch(result, ids)

    @property
    def served_model(self) -> str | None:
        """The snapshot the server says it serves (every answer used comes from it)."""
        return self.backend.served_model

    def expect_served(self, snapshot: str, source: str) -> None:
        """Refuse answers from any other snapshot than ``snapshot`` (named by ``source``)."""
        self.backend.expect_served(snapshot, source)

    def prompt_sha256(self, module: Module) -> str:
        """The hash of the module's prompt with a placeholder for the plate image."""
        # cast: the backend names its modules by a Literal of their names.
        return self.backend.prompt_template_sha256(cast(Any, module.name))

    def trust_format(self, module: Module) -> None:
        """Skip the format check of ``module``: a resumed recording holds usable answers."""
        self.backend.trust_format(cast(Any, module.name))

    def tally(self) -> Tally:
        """Skipped samples, model failures and dropped items, from the backend's meter."""
        meter = self.backend.meter
        return Tally(Counter(meter.skipped), Counter(meter.failures), meter.dropped_items)


def _batch(result: BatchResult, ids: Sequence[SampleId]) -> SampleBatch:
    batch = SampleBatch(stopped=result.stopped)
    for purpose, trial in ids:
        name = f"{purpose}/{trial}"
        sample = result.samples.get(name)
        if sample is not None:
            batch.answers[(purpose, trial)] = Answer(sample.outputs, _usage(sample))
        elif name in result.skipped:
            batch.skipped[(purpose, trial)] = result.skipped[name]
    return batch


def _usage(sample: Sample) -> dict[str, float]:
    usage = dict(sample.usage)
    usage["cached"] = 1.0 if sample.cached else 0.0
    return usage


def recording_settings(backend: OpenAIBackend, keep_context_items: bool) -> dict[str, Any]:
    """What determines the answers of a recording: the same on every run that resumes it."""
    cfg = backend.config
    return {
        "backend": backend.name,
        "model": backend.model,
        "temperature": cfg.temperature,
        "top_logprobs_m1": cfg.top_logprobs_m1,
        "top_logprobs_m2": backend.selector.n_top,
        "max_tokens_m1": cfg.max_tokens_m1,
        "max_tokens_m2": cfg.max_tokens_m2,
        "max_image_side": cfg.max_image_side,
        "max_image_bytes": cfg.max_image_bytes,
        "prompt_sha256_m1": backend.prompt_template_sha256(M1),
        "prompt_sha256_m2": backend.prompt_template_sha256(M2),
        "context_items": keep_context_items,
    }
