"""What a backend has spent and may spend: calls, tokens, cost, and the budget.

:class:`Meter` holds the counts of one run (plus what earlier runs of the
same recording spent, :attr:`Meter.prior`); :class:`Ledger` is the one place
that changes them, under one lock: it charges a call against the budget
before the call is sent and reserves the most it can cost
(:mod:`.reserve`), books a response's token usage and cost in place of that
reservation, and tells the ``on_spend`` hook the new totals, in order. The
totals count the reservations of requests in flight, so a run killed at any
moment has saved no less than the server counted.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from biteask.backends.openai.errors import BudgetExhausted
from biteask.backends.openai.pricing import cost_usd

log = logging.getLogger("biteask.openai")


@dataclass(frozen=True, slots=True)
class Spend:
    """Requests sent, tokens and estimated cost (US$), e.g. of a recording's earlier runs."""

    calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0


@dataclass
class Meter:
    """Calls, tokens, cost and problems of a backend over its life (one run).

    ``prior`` is what earlier runs of the same recording spent: the budget
    (``max_calls``, ``max_cost``) holds for :attr:`total`, this run and those
    together. ``skipped`` counts samples that could not be read (asked again on
    a rerun); ``failures`` counts fresh answers kept as the token ``other``
    (refusals, off-list answers); ``dropped_items`` counts m1 items left out of
    usable answers.
    """

    calls: int = 0
    retries: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0
    samples_fresh: int = 0
    samples_cached: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    failures: Counter[str] = field(default_factory=Counter)
    dropped_items: int = 0
    notes: list[str] = field(default_factory=list)
    prior: Spend = field(default_factory=Spend)
    #: The bound of every request in flight (:mod:`.reserve`): counted in :attr:`total`
    #: until its answer's own usage replaces it.
    reserved: Spend = field(default_factory=Spend)

    @property
    def tokens(self) -> int:
        """Prompt plus completion tokens."""
        return self.prompt_tokens + self.completion_tokens

    @property
    def total(self) -> Spend:
        """What the recording has cost so far: earlier runs, this one, and requests in flight."""
        prior, held = self.prior, self.reserved
        return Spend(
            prior.calls + self.calls,
            prior.prompt_tokens + self.prompt_tokens + held.prompt_tokens,
            prior.completion_tokens + self.completion_tokens + held.completion_tokens,
            prior.cost_usd + self.cost_usd + held.cost_usd,
        )

    def note(self, text: str) -> None:
        """Log a note once."""
        if text not in self.notes:
            self.notes.append(text)
            log.warning(text)


def _plus(held: Spend, bound: Spend, sign: int) -> Spend:
    """``held`` with ``bound`` added (``sign`` 1) or taken away (-1); never below 0."""
    return Spend(
        held.calls,
        max(0, held.prompt_tokens + sign * bound.prompt_tokens),
        max(0, held.completion_tokens + sign * bound.completion_tokens),
        max(0.0, held.cost_usd + sign * bound.cost_usd),
    )


#: Said once when a server's usage cannot be true: negative, not a number, infinite.
BAD_USAGE_NOTE = (
    "the server reported token usage that cannot be true (negative, not a number or "
    "infinite): such requests are counted at the most they could have cost, their "
    "reservation, not at what the server said"
)


def _tokens(value: Any) -> int | None:
    """A usage count as the server gave it; ``None`` when it cannot be true (bad server data).

    An absent count (``None``) is 0, as for a server that reports no usage.
    """
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    if not math.isfinite(value) or value < 0:
        return None
    return int(value)


class Ledger:
    """Books a backend's spending in its :class:`Meter`, thread-safe, against its budget."""

    def __init__(
        self,
        meter: Meter,
        price: tuple[float, float] | None,
        max_calls: int | None = None,
        max_cost: float | None = None,
    ) -> None:
        self.meter = meter
        self.price = price
        self.max_calls = max_calls
        self.max_cost = max_cost
        #: Called with :attr:`Meter.total` whenever it changes.
        self.on_spend: Callable[[Spend], None] | None = None
        #: Guards the meter; every thread that counts takes it.
        self.lock = threading.Lock()
        self._spend_lock = threading.Lock()

    def charge_call(self, bound: Spend | None = None) -> None:
        """Count one request about to be sent and reserve its ``bound``.

        Raises :class:`BudgetExhausted` if none is left: the budget holds for
        the total, in which the bounds of requests in flight count.
        """
        with self.lock:
            total, prior = self.meter.total, self.meter.prior
            if self.max_calls is not None and total.calls >= self.max_calls:
                earlier = f", {prior.calls} of them in earlier runs" if prior.calls else ""
                raise BudgetExhausted(
                    f"budget reached: {total.calls} calls{earlier} (--max-calls {self.max_calls})"
                )
            if self.max_cost is not None and total.cost_usd >= self.max_cost:
                earlier = f", ${prior.cost_usd:.4f} of it in earlier runs" if prior.calls else ""
                raise BudgetExhausted(
                    f"budget reached: ${total.cost_usd:.4f} spent{earlier} "
                    f"(--max-cost {self.max_cost})"
                )
            # Counted before it is sent: a run killed while waiting still paid for it.
            self.meter.calls += 1
            if bound is not None:
                self.meter.reserved = _plus(self.meter.reserved, bound, 1)
        self.spent()

    def release(self, bound: Spend) -> None:
        """A request that was not paid for (an HTTP error): its reservation goes."""
        with self.lock:
            self.meter.reserved = _plus(self.meter.reserved, bound, -1)
        self.spent()

    def keep(self, bound: Spend) -> None:
        """A request perhaps paid for, usage unknown (a timeout, a bad body): its bound counts."""
        with self.lock:
            self.meter.reserved = _plus(self.meter.reserved, bound, -1)
            self.meter.prompt_tokens += bound.prompt_tokens
            self.meter.completion_tokens += bound.completion_tokens
            self.meter.cost_usd += bound.cost_usd
        self.meter.note(
            "some requests were sent but their usage never came back (timeouts, broken "
            "bodies): each is counted at the most it could have cost"
        )
        self.spent()

    def retried(self) -> None:
        """Count one retry."""
        with self.lock:
            self.meter.retries += 1

    def book(
        self, prompt: Any, completion: Any, n_choices: int, bound: Spend | None = None
    ) -> dict[str, float]:
        """Book one response's tokens and cost in place of its ``bound``; each choice's share.

        The prompt is paid once per request, so each of its ``n_choices``
        samples carries ``1 / n_choices`` of the request's usage.
        """
        read = _tokens(prompt), _tokens(completion)
        if read[0] is None or read[1] is None:
            # Negative or NaN usage would lower the spend below what was sent, and a
            # negative total saved in the state file would refuse every resume: the
            # reservation stands instead, as for an answer whose usage never came.
            self.meter.note(BAD_USAGE_NOTE)
            held = bound or Spend()
            prompt_tokens, completion_tokens = held.prompt_tokens, held.completion_tokens
        else:
            prompt_tokens, completion_tokens = read[0], read[1]
        cost = cost_usd(self.price, prompt_tokens, completion_tokens)
        if bound is not None and (
            prompt_tokens > bound.prompt_tokens or completion_tokens > bound.completion_tokens
        ):
            self.meter.note(
                f"an answer counted {prompt_tokens} + {completion_tokens} tokens, more than the "
                f"{bound.prompt_tokens} + {bound.completion_tokens} reserved for it: a run "
                "killed while such a request is in flight counts less than the server"
            )
        with self.lock:
            if bound is not None:
                self.meter.reserved = _plus(self.meter.reserved, bound, -1)
            self.meter.prompt_tokens += prompt_tokens
            self.meter.completion_tokens += completion_tokens
            self.meter.cost_usd += cost
        self.spent()
        share = max(1, n_choices)
        return {
            "prompt_tokens": round(prompt_tokens / share, 3),
            "completion_tokens": round(completion_tokens / share, 3),
            "cost_usd": round(cost / share, 8),
        }

    def spent(self) -> None:
        """Tell the hook the new totals."""
        if self.on_spend is None:
            return
        # One at a time and read under the lock, so totals reach the hook in order.
        with self._spend_lock:
            with self.lock:
                total = self.meter.total
            self.on_spend(total)
