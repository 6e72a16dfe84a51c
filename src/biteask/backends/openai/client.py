"""The SDK client and the settings of an OpenAI-compatible backend.

The official ``openai`` SDK is imported only when a backend is made, so the
rest of biteask works without it (``pip install 'biteask[openai]'``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from biteask.backends.openai.images import MAX_IMAGE_BYTES, MAX_IMAGE_SIDE
from biteask.backends.openai.pricing import DEFAULT_PRICES, Prices
from biteask.errors import BiteaskInputError

if TYPE_CHECKING:
    from openai import OpenAI

#: The API's limit on ``top_logprobs``.
MAX_TOP_LOGPROBS = 20


def sdk() -> Any:
    """The ``openai`` module, or a clear error saying how to install it."""
    try:
        import openai
    except ImportError:
        raise BiteaskInputError(
            "backend openai",
            "the `openai` package is not installed; run: pip install 'biteask[openai]'",
        ) from None
    return openai


@dataclass(frozen=True)
class OpenAIConfig:
    """Where to send requests and how.

    ``api_key_env`` names the environment variable with the key; local servers
    accept any value (``OPENAI_API_KEY=dummy``). ``max_n`` caps ``n`` per
    request; ``use_n=False`` asks one sample per request from the start;
    ``concurrency`` caps the requests in flight at once, over the whole
    backend. Backoff waits ``backoff_base * 2**attempt`` seconds (at most
    ``backoff_max``), or longer when the server asks (``retry-after-ms``,
    ``Retry-After``); a server that asks for more than ``max_retry_wait``
    seconds stops the run. ``format_check``: stop with
    :class:`~biteask.backends.openai.errors.AnswerFormatError` when a
    module's first this-many fresh answers all name nothing from its list
    (0: never).
    """

    model: str = "gpt-4o"
    base_url: str | None = None
    api_key_env: str = "OPENAI_API_KEY"
    timeout: float = 60.0
    max_retries: int = 5
    backoff_base: float = 1.0
    backoff_max: float = 30.0
    max_retry_wait: float = 120.0
    temperature: float = 1.0
    max_tokens_m1: int = 60
    max_tokens_m2: int = 5
    top_logprobs_m1: int = 5
    top_logprobs_m2: int | None = None
    max_n: int = 10
    use_n: bool = True
    concurrency: int = 8
    max_image_side: int = MAX_IMAGE_SIDE
    max_image_bytes: int = MAX_IMAGE_BYTES
    prices: Prices = field(default_factory=lambda: dict(DEFAULT_PRICES))
    max_calls: int | None = None
    max_cost: float | None = None
    format_check: int = 3

    def __post_init__(self) -> None:
        for name in ("top_logprobs_m1", "top_logprobs_m2"):
            value = getattr(self, name)
            if value is not None and not 1 <= value <= MAX_TOP_LOGPROBS:
                raise BiteaskInputError(
                    f"option {name}", f"must be 1..{MAX_TOP_LOGPROBS}, got {value}"
                )
        if self.max_n < 1 or self.concurrency < 1:
            raise BiteaskInputError("options max_n/concurrency", "must be at least 1")

    @property
    def where(self) -> str:
        """The server and model, as errors name them."""
        return f"server {self.base_url or 'api.openai.com'} (model {self.model})"


def make_client(config: OpenAIConfig) -> OpenAI:
    """An SDK client for ``config``: its key, base URL and timeout.

    The SDK's own retries are off (``max_retries=0``): biteask retries in
    :mod:`biteask.backends.openai.retries`, where each attempt is counted
    against the budget, logged, and told apart from an exhausted quota.
    """
    openai = sdk()
    key = os.environ.get(config.api_key_env)
    if not key:
        if config.base_url is None:
            raise BiteaskInputError(
                f"environment variable {config.api_key_env}",
                "is not set; put your OpenAI API key there (any value works for a local "
                "server given with --base-url)",
            )
        key = "sk-no-key"  # local servers accept anything
    client: OpenAI = openai.OpenAI(
        api_key=key, base_url=config.base_url, timeout=config.timeout, max_retries=0
    )
    return client
