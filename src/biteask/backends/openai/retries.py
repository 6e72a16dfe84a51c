"""One chat completion, retried: timeouts, 429s, 5xx, connection errors and broken bodies.

The SDK can retry by itself (``max_retries``), but not the way a recording
needs: it would send attempts the budget never sees, retry a 429
``insufficient_quota`` that no wait refills, give up on a body that is not
JSON without a retry, and wait its own backoff instead of ``--backoff``. So
the client is made with ``max_retries=0`` and this loop retries: every
attempt is charged against the budget before it is sent, logged and counted
(:attr:`Meter.retries`). It does use the SDK's typed errors to tell the
cases apart, and its typed responses (:func:`read_completion`).

A server's own wait (``retry-after-ms``, ``Retry-After`` in seconds or as an
HTTP date, read as the SDK reads them) is honoured in full when it is longer
than the backoff, up to ``max_retry_wait`` (``--max-retry-wait``, 120 s as the
SDK's own limit); a server that asks for longer stops the run with an error
that says so, as the SDK does not retry then either: a silently shortened
wait would only be refused again.

Every HTTP request holds one slot of the backend's semaphore while it is in
flight (not while it waits to retry), so ``concurrency`` is the most
requests a backend ever has open at once.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from biteask.backends.openai.client import OpenAIConfig, sdk
from biteask.backends.openai.errors import (
    FIX_HINT,
    BackendCapabilityError,
    OpenAIBackendError,
    QuotaExhausted,
)
from biteask.backends.openai.meter import Ledger, Spend
from biteask.backends.openai.responses import (
    LOGPROBS_REFUSED,
    N_REFUSED,
    BadBody,
    error_message,
    is_quota,
    read_completion,
    retry_after,
)

if TYPE_CHECKING:
    from openai import OpenAI
    from openai.types.chat import ChatCompletion

log = logging.getLogger("biteask.openai")


class NRefused(Exception):
    """The server refused ``n > 1`` (a 400/422 that names ``n``); ``why`` is its answer."""

    def __init__(self, why: str) -> None:
        self.why = why
        super().__init__(why)


@dataclass(frozen=True, slots=True)
class _Retry:
    problem: str
    retry_after: float | None = None


@dataclass
class Transport:
    """Sends request bodies for one backend: its client, settings, ledger and semaphore."""

    client: OpenAI
    config: OpenAIConfig
    ledger: Ledger
    slots: threading.BoundedSemaphore
    #: How a wait before a retry is spent (a test records the waits instead).
    sleep: Callable[[float], None] = time.sleep

    def send(self, body: Mapping[str, Any], bound: Spend | None = None) -> ChatCompletion:
        """One chat completion for ``body``, retried as the module docstring says.

        Each attempt reserves ``bound`` (the most it can cost) before it is
        sent; an attempt that fails gives it back when nothing was paid for
        (an HTTP error) and keeps it when the server may have counted tokens
        that never came back (a timeout, a broken body). The answer's own
        reservation is the caller's to settle (:meth:`Ledger.book`).
        """
        attempt = 0
        bound = bound or Spend()
        while True:
            self.ledger.charge_call(bound)
            try:
                with self.slots:
                    raw = self.client.chat.completions.with_raw_response.create(**body)
                return read_completion(raw)
            except BadBody as bad:
                self.ledger.keep(bound)  # answered 200: paid for, its usage unreadable
                if attempt >= self.config.max_retries:
                    raise
                retry = _Retry(f"{bad.kind}: {bad.detail}")
            except Exception as exc:  # the SDK's errors, sorted by _classify
                self._unreserve(exc, bound)
                retry = self._classify(exc, int(body.get("n", 1)))
            if attempt >= self.config.max_retries:
                raise OpenAIBackendError(
                    self.config.where, f"failed after {attempt + 1} attempts; last: {retry.problem}"
                )
            self._wait(retry, attempt)
            attempt += 1

    def _wait(self, retry: _Retry, attempt: int) -> None:
        cfg = self.config
        wait = min(cfg.backoff_max, cfg.backoff_base * 2**attempt)
        if retry.retry_after is not None:
            if retry.retry_after > cfg.max_retry_wait:
                # A shorter wait than asked would only be refused again (and counted).
                raise OpenAIBackendError(
                    cfg.where,
                    f"answered {retry.problem} and asks to wait {retry.retry_after:.0f} s before "
                    f"a retry (Retry-After), longer than --max-retry-wait {cfg.max_retry_wait:g} "
                    "s; rerun later to resume, or allow a longer wait",
                )
            wait = max(wait, retry.retry_after)
        self.ledger.retried()
        log.warning(
            "%s: %s; retry %d of %d in %.2f s",
            cfg.where,
            retry.problem,
            attempt + 1,
            cfg.max_retries,
            wait,
        )
        self.sleep(wait)

    def _unreserve(self, exc: Exception, bound: Spend) -> None:
        """Give back the bound of a request that failed with ``exc``, unless it may be paid."""
        if isinstance(exc, sdk().APIStatusError):
            self.ledger.release(bound)  # the server refused it: nothing was generated
        else:
            self.ledger.keep(bound)  # a timeout or a lost connection: it may have been

    def _classify(self, exc: Exception, n: int) -> _Retry:
        """What to retry after ``exc``; raises for what no retry can fix."""
        openai = sdk()
        if isinstance(exc, openai.RateLimitError):
            if is_quota(exc):
                # Waiting does not refill an account: retrying would only
                # spend the time of `retries` backoffs before the same stop.
                raise QuotaExhausted(
                    self.config.where,
                    f"answered HTTP 429 insufficient_quota: {error_message(exc)} "
                    "(not retried: add credit or raise the account's limit, then rerun "
                    "the same command to resume)",
                ) from None
            return _Retry(f"HTTP {exc.status_code}", retry_after(exc))
        if isinstance(exc, openai.InternalServerError):
            return _Retry(f"HTTP {exc.status_code}", retry_after(exc))
        if isinstance(exc, openai.APITimeoutError):
            return _Retry(f"timed out after {self.config.timeout} s")
        if isinstance(exc, openai.APIConnectionError):
            return _Retry(f"connection failed ({exc})")
        if isinstance(exc, openai.APIStatusError):
            raise self._status_error(exc, n) from None
        raise exc

    def _status_error(self, exc: Any, n: int) -> Exception:
        """The error for a 4xx answer: n refused, logprobs refused, or a clear error."""
        message = error_message(exc)
        status = exc.status_code
        if n > 1 and status in (400, 422) and N_REFUSED.search(message):
            return NRefused(f"HTTP {status}: {message}")
        if status in (400, 422) and LOGPROBS_REFUSED.search(message):
            return BackendCapabilityError(
                self.config.where, f"refuses logprobs (HTTP {status}: {message}). {FIX_HINT}"
            )
        return OpenAIBackendError(
            self.config.where,
            f"answered HTTP {status}: {message}"
            + (" (check the API key)" if status in (401, 403) else "")
            + (" (check --model and --base-url)" if status == 404 else ""),
        )
