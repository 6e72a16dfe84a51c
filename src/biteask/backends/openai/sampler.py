"""n samples of one question: in one request (``n``), or in single requests when refused.

All missing samples of one question go in requests of up to ``max_n``
choices. A server that refuses ``n > 1`` (a 400/422 naming ``n``) or silently
returns fewer choices is asked with single requests from then on
(:attr:`Sampler.n_mode` becomes ``"single"``, and the meter notes it once).

The first answer for each ``top_logprobs`` size is a capability probe: if
logprobs are missing or shorter than asked, :class:`BackendCapabilityError`
stops the run. Requests go one at a time until the probe and the format
check are settled, so that a server that cannot serve the protocol costs one
request, not ``concurrency`` of them; then the requests of a question run in
parallel on the backend's one request pool, and every one of them holds a
slot of the backend's semaphore while in flight.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Literal

from biteask.backends.openai.errors import FIX_HINT, BackendCapabilityError, BudgetExhausted
from biteask.backends.openai.meter import Spend
from biteask.backends.openai.requests import PreparedRequest
from biteask.backends.openai.reserve import request_bound
from biteask.backends.openai.responses import BadBody, content_tokens, refusal_of, top_counts
from biteask.backends.openai.retries import NRefused, Transport
from biteask.backends.openai.samples import BatchResult
from biteask.backends.openai.snapshot import ServedModel

if TYPE_CHECKING:
    from openai.types.chat import ChatCompletion
    from openai.types.chat.chat_completion import Choice

log = logging.getLogger("biteask.openai")

#: Called with (sample id, choice, the choice's usage share, the model the server says
#: it served) for every answer received.
Store = Callable[[str, "Choice", dict[str, float], str | None], None]


class Sampler:
    """Asks for the samples of one question at a time, for one backend (thread-safe)."""

    def __init__(self, transport: Transport) -> None:
        self.transport = transport
        config = transport.config
        #: The snapshot every answer must come from (the response's ``model``).
        self.served = ServedModel(config.where)
        #: "n": samples come as n choices of one request; "single": one request per sample.
        self.n_mode: Literal["n", "single"] = "n" if config.use_n else "single"
        self._probed: set[int] = set()
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None

    @property
    def meter_lock(self) -> threading.Lock:
        """The lock of the backend's meter (results are updated under it too)."""
        return self.transport.ledger.lock

    def fetch(
        self,
        prepared: PreparedRequest,
        sample_ids: Sequence[str],
        store: Store,
        result: BatchResult,
        settled: Callable[[], bool],
    ) -> None:
        """Ask for ``sample_ids``; ``settled`` says whether the format check is done."""
        top = prepared.request.top_logprobs
        pending = list(sample_ids)
        while pending and result.stopped is None and not (self.probed(top) and settled()):
            chunk = pending[: self._chunk_size(len(pending))]
            pending = self._run_chunk(prepared, chunk, store, result) + pending[len(chunk) :]
        while pending and result.stopped is None:
            size = self._chunk_size(len(pending))
            chunks = [pending[i : i + size] for i in range(0, len(pending), size)]
            pending = []
            for rest in self._map(lambda c: self._run_chunk(prepared, c, store, result), chunks):
                pending.extend(rest)

    def _map(
        self, run: Callable[[list[str]], list[str]], chunks: list[list[str]]
    ) -> list[list[str]]:
        # One shared pool per backend, never one per question: the semaphore
        # bounds the requests in flight, the pool only lends the threads.
        if len(chunks) == 1 or self.transport.config.concurrency == 1:
            return [run(chunk) for chunk in chunks]
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(
                    self.transport.config.concurrency, thread_name_prefix="biteask-openai"
                )
            pool = self._pool
        return list(pool.map(run, chunks))

    def _chunk_size(self, count: int) -> int:
        return 1 if self.n_mode == "single" else min(count, self.transport.config.max_n)

    def _run_chunk(
        self, prepared: PreparedRequest, chunk: list[str], store: Store, result: BatchResult
    ) -> list[str]:
        """Ask for ``len(chunk)`` samples in one request; return ids still to ask for."""
        if result.stopped is not None:
            return []
        ledger = self.transport.ledger
        bound = request_bound(
            prepared.prompt_bound, prepared.request.max_tokens, len(chunk), ledger.price
        )
        try:
            completion = self.transport.send(prepared.body_for(len(chunk)), bound)
        except BudgetExhausted as stop:
            with self.meter_lock:
                result.stopped = str(stop)
            return []
        except NRefused as refused:
            self.switch_to_single(refused.why)
            return chunk  # asked again, now one by one
        except BadBody as bad:
            for sid in chunk:
                self.skip(result, sid, bad.kind, bad.detail)
            return []
        # Booked first, in place of its reservation: whatever happens next, it is counted.
        usage = self._book(completion, result, bound)
        self._probe(completion, prepared.request.top_logprobs)
        choices = completion.choices
        # Paid for, but not used when it comes from another snapshot.
        served = completion.model if isinstance(completion.model, str) else None
        self.served.check(served)
        for sid, choice in zip(chunk, choices, strict=False):
            store(sid, choice, usage, served or None)
        if len(choices) < len(chunk):
            # The server ignores n (Ollama does): ask for the rest one by one.
            self.switch_to_single(f"asked for n={len(chunk)}, got {len(choices)} choices")
            return chunk[len(choices) :]
        return []

    def _book(
        self, completion: ChatCompletion, result: BatchResult, bound: Spend
    ) -> dict[str, float]:
        """Book the request's usage; each choice's share of it."""
        ledger = self.transport.ledger
        usage = completion.usage
        if usage is None:
            ledger.meter.note("the server reports no token usage; tokens and cost count as 0")
        n = len(completion.choices)
        share = ledger.book(
            usage.prompt_tokens if usage else 0, usage.completion_tokens if usage else 0, n, bound
        )
        with self.meter_lock:
            result.calls += 1
            result.prompt_tokens += round(share["prompt_tokens"] * n)
            result.completion_tokens += round(share["completion_tokens"] * n)
            result.cost_usd += share["cost_usd"] * n
        return share

    def skip(self, result: BatchResult, sid: str, kind: str, detail: str) -> None:
        """Count sample ``sid`` as skipped (asked again on a rerun), with why."""
        with self.meter_lock:
            self.transport.ledger.meter.skipped[kind] += 1
            result.skipped[sid] = f"{kind}: {detail}"
        log.warning("skipped sample %s: %s: %s", sid, kind, detail)

    def switch_to_single(self, why: str) -> None:
        """Use single requests from now on (noted once)."""
        with self._lock:
            if self.n_mode == "single":
                return
            self.n_mode = "single"
        self.transport.ledger.meter.note(
            f"server {self.transport.config.base_url or 'api.openai.com'} does not honour "
            f"n > 1 ({why}); using concurrent single requests instead"
        )

    def probed(self, top_logprobs: int) -> bool:
        """Whether answers with ``top_logprobs`` alternatives have passed the probe."""
        with self._lock:
            return top_logprobs in self._probed

    def _probe(self, completion: ChatCompletion, top_logprobs: int) -> None:
        """On the first answer for each top_logprobs size: are logprobs there, and complete?"""
        if self.probed(top_logprobs):
            return
        where = self.transport.config.where
        for choice in completion.choices:
            if refusal_of(choice):
                continue  # a refusal says nothing about capabilities
            if not content_tokens(choice):
                raise BackendCapabilityError(
                    where,
                    "answered without token logprobs (`choices[].logprobs.content` is "
                    f"missing) although logprobs=true was asked; with images some servers drop "
                    f"them silently. {FIX_HINT}",
                )
            tops = top_counts(choice)
            if not tops or max(tops) < top_logprobs:
                raise BackendCapabilityError(
                    where,
                    f"returns at most {max(tops, default=0)} top_logprobs per token, "
                    f"{top_logprobs} were asked. {FIX_HINT}",
                )
            with self._lock:
                self._probed.add(top_logprobs)
            return

    def close(self) -> None:
        """Let the request pool's threads go."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)
