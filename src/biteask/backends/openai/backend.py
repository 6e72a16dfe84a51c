"""The OpenAI-compatible backend: m1 and m2 asked of a chat-completions model.

:class:`OpenAIBackend` speaks the per-request protocol
(:meth:`~OpenAIBackend.ask`, :meth:`~OpenAIBackend.ask_many`) and, for
``biteask record``, the question verbs :meth:`~OpenAIBackend.detect` and
:meth:`~OpenAIBackend.select` (answers by sample id, with skips and the
budget stop). The work is done by the package's modules: the request and its
cache key (:mod:`.requests`), the samples with n-fallback and probe
(:mod:`.sampler`), retries (:mod:`.retries`), cost and budget (:mod:`.meter`,
:mod:`.reserve`), the shape of a body (:mod:`.shape`), the served snapshot
(:mod:`.snapshot`), the format check (:mod:`.formatcheck`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from biteask.backends.base import Answer, Query
from biteask.backends.cache import ResponseCache
from biteask.backends.openai.client import MAX_TOP_LOGPROBS, OpenAIConfig, make_client
from biteask.backends.openai.errors import BudgetExhausted
from biteask.backends.openai.formatcheck import FormatCheck
from biteask.backends.openai.images import EncodedImage, encode_image
from biteask.backends.openai.meter import Ledger, Meter, Spend
from biteask.backends.openai.pricing import price_of
from biteask.backends.openai.requests import ChatRequest, PreparedRequest, prepare, prompt_sha256
from biteask.backends.openai.responses import content_tokens, refusal_of, text_of
from biteask.backends.openai.retries import Transport
from biteask.backends.openai.sampler import Sampler
from biteask.backends.openai.samples import (
    BatchResult,
    Sample,
    misread,
    sample_from_cache,
    sample_to_cache,
)
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, PlateImage
from biteask.modules import (
    OTHER,
    ActionSelector,
    AnswerProblem,
    Example,
    FoodDetector,
    chat_messages,
)
from biteask.spec import M1, M2, Module, module_named

if TYPE_CHECKING:
    from openai import OpenAI
    from openai.types.chat.chat_completion import Choice

log = logging.getLogger("biteask.openai")

Reader = FoodDetector | ActionSelector


class OpenAIBackend:
    """A :class:`~biteask.backends.base.Backend` whose m1 and m2 are a chat-completions model.

    ``config.concurrency`` is the most requests it has in flight at once,
    over every question it is asked at the same time (one semaphore).
    ``cache`` keeps every fresh answer under the key of exactly the request
    sent (see :meth:`cache_key`); :class:`~biteask.backends.cache.CachingBackend`
    does the same around any backend.
    """

    name = "openai"
    simulated = False

    def __init__(
        self,
        config: OpenAIConfig,
        catalog: FoodCatalog,
        cache: ResponseCache | None = None,
        client: OpenAI | None = None,
        m1_examples: Sequence[Example] = (),
        m2_examples: Sequence[Example] = (),
    ) -> None:
        self.config = config
        self.model = config.model
        self.catalog = catalog
        self.cache = cache
        self.detector = FoodDetector(catalog, tuple(m1_examples), config.top_logprobs_m1)
        self.selector = ActionSelector(catalog, tuple(m2_examples), config.top_logprobs_m2)
        if self.selector.n_top > MAX_TOP_LOGPROBS:
            raise BiteaskInputError(
                "option top_logprobs_m2",
                f"|A_h| = {self.selector.n_top} exceeds {MAX_TOP_LOGPROBS}",
            )
        self._readers: dict[str, Reader] = {M1.name: self.detector, M2.name: self.selector}
        self._max_tokens = {M1.name: config.max_tokens_m1, M2.name: config.max_tokens_m2}
        self.meter = Meter()
        price = price_of(config.model, config.prices)
        self.ledger = Ledger(self.meter, price, config.max_calls, config.max_cost)
        self._client = client if client is not None else make_client(config)
        #: Every HTTP request of this backend holds one slot while in flight.
        self.slots = threading.BoundedSemaphore(config.concurrency)
        self.sampler = Sampler(Transport(self._client, config, self.ledger, self.slots))
        self.format_check = FormatCheck(config.format_check, config.where)
        self._images: dict[Path, EncodedImage] = {}
        self._images_lock = threading.Lock()
        if price is None:
            self.meter.note(f"no price known for model {config.model!r}: its cost is counted as 0")

    @property
    def n_mode(self) -> Literal["n", "single"]:
        """ "n": samples come as n choices of one request; "single": one request per sample."""
        return self.sampler.n_mode

    @property
    def served_model(self) -> str | None:
        """The snapshot the server says it serves (a response's ``model``), once one said."""
        return self.sampler.served.snapshot

    def expect_served(self, snapshot: str, source: str) -> None:
        """Refuse answers of any snapshot but ``snapshot`` (the lines of a resumed recording)."""
        self.sampler.served.expect(snapshot, source)

    @property
    def on_spend(self) -> Callable[[Spend], None] | None:
        """Called with :attr:`Meter.total` whenever it changes (``biteask record`` saves it)."""
        return self.ledger.on_spend

    @on_spend.setter
    def on_spend(self, hook: Callable[[Spend], None] | None) -> None:
        self.ledger.on_spend = hook

    # -------------------------------------------------------------- images ---

    def image(self, path: Path) -> EncodedImage:
        """The encoded image at ``path`` (memoised)."""
        with self._images_lock:
            found = self._images.get(path)
        if found is None:
            found = encode_image(path, self.config.max_image_side, self.config.max_image_bytes)
            with self._images_lock:
                self._images[path] = found
        return found

    def _plate_image(self, image: PlateImage) -> EncodedImage:
        if image.path is None:
            raise BiteaskInputError(
                f"image {image.image_id}", "has no file; the openai backend needs real plate images"
            )
        return self.image(image.path)

    # ------------------------------------------------------ Backend protocol ---

    def ask(self, query: Query) -> list[Answer]:
        """One answer per trial of ``query`` (trial ``t`` is sample ``"{purpose}/{t}"``).

        A sample that could not be read is an answer with ``problem`` set;
        :class:`BudgetExhausted` is raised when the budget stops the question.
        """
        sample_ids = [f"{query.purpose}/{t}" for t in query.trials]
        image = self._plate_image(query.image)
        result = self._question(query.module, image, query.upstream, sample_ids)
        if result.stopped is not None:
            raise BudgetExhausted(result.stopped)
        return [result.answer(sid) for sid in sample_ids]

    def ask_many(self, queries: Sequence[Query]) -> list[list[Answer]]:
        """Every query's answers, asked concurrently within the backend's one semaphore.

        The first query runs alone: it settles the capability probe and
        ``n``, so a server that cannot serve the protocol costs one request.
        """
        if not queries:
            return []
        first = self.ask(queries[0])
        rest = list(queries[1:])
        workers = min(self.config.concurrency, len(rest))
        if workers <= 1:
            return [first, *(self.ask(q) for q in rest)]
        with ThreadPoolExecutor(workers, thread_name_prefix="biteask-query") as pool:
            return [first, *pool.map(self.ask, rest)]

    def cache_key(self, query: Query, trial: int) -> str:
        """The cache key of one trial: the hash of the request body sent for it, and its id."""
        image = self._plate_image(query.image)
        return self._prepare(query.module, image, query.upstream).key(f"{query.purpose}/{trial}")

    # ----------------------------------------------------------- questions ---

    def detect(self, image: EncodedImage, sample_ids: Sequence[str]) -> BatchResult:
        """m1's answers for one image, one sample per id (e.g. ``"simulation/7"``)."""
        return self._question(M1, image, None, sample_ids)

    def select(self, image: EncodedImage, label: str, sample_ids: Sequence[str]) -> BatchResult:
        """m2's answers for food ``label`` on one image, one sample per id."""
        return self._question(M2, image, label, sample_ids)

    def trust_format(self, module: Module | str) -> None:
        """Let ``module`` skip the format check: its answers were usable before.

        ``biteask record`` calls this when a resumed recording already holds
        a usable answer of the module, so that a run that starts on hard
        images is not stopped for them.
        """
        self.format_check.trust(module_named(module))

    def prompt_template_sha256(self, module: Module | str) -> str:
        """SHA-256 of a module's prompt with a placeholder for the plate image.

        Example images count by their digest, so the hash is stable across runs.
        """
        spec = module_named(module)
        upstream = "{label}" if spec.upstream is not None else None
        messages = self._messages(spec, "data:image/png;base64,PLATE", upstream)
        return hashlib.sha256(json.dumps(messages, sort_keys=True).encode()).hexdigest()

    def close(self) -> None:
        """Let the request threads go (the backend can still be used after)."""
        self.sampler.close()

    # -------------------------------------------------------------- engine ---

    def _messages(self, module: Module, url: str, upstream: str | None) -> list[dict[str, object]]:
        reader = self._readers.get(module.name)
        if reader is None:
            # Its answers are read by a parser per module (labels, actions): no other one.
            raise BiteaskInputError(
                "--modules", f"the openai backend answers m1 and m2 only, not {module.name}"
            )
        return chat_messages(module, self.catalog, reader.examples, url, upstream)

    def _prepare(
        self, module: Module, image: EncodedImage, upstream: str | None
    ) -> PreparedRequest:
        request = ChatRequest(
            module,
            self._messages(module, image.url, upstream),
            self._readers[module.name].n_top,
            self._max_tokens[module.name],
        )
        return prepare(self.config, request)

    def _question(
        self, module: Module, image: EncodedImage, upstream: str | None, sample_ids: Sequence[str]
    ) -> BatchResult:
        prepared = self._prepare(module, image, upstream)
        prompt_sha = prompt_sha256(prepared.request.messages, [image])
        result = BatchResult()
        missing = self._from_cache(prepared, prompt_sha, dict.fromkeys(sample_ids), result)
        if missing:
            _Question(self, prepared, prompt_sha, result).fetch(missing)
        return result

    def _from_cache(
        self,
        prepared: PreparedRequest,
        prompt_sha: str,
        sample_ids: Sequence[str] | dict[str, None],
        result: BatchResult,
    ) -> list[str]:
        """Fill ``result`` with the cached samples; the ids still to ask for."""
        missing: list[str] = []
        for sid in sample_ids:
            stored = self.cache.get(prepared.key(sid)) if self.cache is not None else None
            if stored is not None and misread(stored):
                stored = None  # asked again: the old parser read it wrong
            if stored is None:
                missing.append(sid)
                continue
            sample = sample_from_cache(stored, prompt_sha)
            self.sampler.served.check(sample.served_model)  # a cache shared by recordings
            result.samples[sid] = sample
            with self.ledger.lock:
                self.meter.samples_cached += 1
            if sample.usable:
                self.trust_format(prepared.request.module)  # it passed the check when kept
        return missing


class _Question:
    """The fresh answers of one question: parsed, format-checked, kept and cached."""

    def __init__(
        self,
        backend: OpenAIBackend,
        prepared: PreparedRequest,
        prompt_sha: str,
        result: BatchResult,
    ) -> None:
        self.backend = backend
        self.prepared = prepared
        self.module = prepared.request.module
        self.reader = backend._readers[self.module.name]
        self.prompt_sha = prompt_sha
        self.result = result
        # Unusable answers wait here until the format check has passed (then
        # they are kept) or failed (then they are dropped, never cached).
        self.held: list[tuple[str, Sample]] = []

    def fetch(self, missing: list[str]) -> None:
        """Ask for ``missing`` and keep what comes back."""
        check = self.backend.format_check
        self.backend.sampler.fetch(
            self.prepared, missing, self.store, self.result, lambda: check.passed(self.module)
        )
        # The question ended before the check could tell: these are answers like any.
        for sid, sample in self.held:
            self.keep(sid, sample)

    def store(self, sid: str, choice: Choice, usage: dict[str, float], served: str | None) -> None:
        """Parse one choice into a sample and pass it through the format check."""
        try:
            parsed = self.reader.parse(content_tokens(choice), refusal_of(choice))
        except AnswerProblem as problem:
            self.backend.sampler.skip(self.result, sid, problem.kind, problem.detail)
            return
        text = text_of(choice) or parsed.text
        sample = Sample(
            parsed.outputs,
            text,
            self.prompt_sha,
            usage,
            False,
            parsed.dropped,
            parsed.failure,
            served,
        )
        expected = (self.reader.names_nothing, self.reader.expected_format)
        for ready in self.backend.format_check.admit(self.module, expected, sid, sample, self.held):
            self.keep(*ready)

    def keep(self, sid: str, sample: Sample) -> None:
        """Count, log and cache one fresh sample."""
        backend = self.backend
        self.result.samples[sid] = sample
        with backend.ledger.lock:
            backend.meter.samples_fresh += 1
            backend.meter.dropped_items += len(sample.dropped)
            if sample.failure is not None:
                backend.meter.failures[sample.failure] += 1
        if sample.dropped:
            log.info("m1 named items outside the vocabulary or twice, dropped: %s", sample.dropped)
        if sample.failure is not None:
            log.info(
                "%s answered %s, kept as %r: %r",
                self.module.name,
                sample.failure,
                OTHER,
                sample.text[:120],
            )
        if backend.cache is not None:
            backend.cache.put(self.prepared.key(sid), sample_to_cache(sample))
