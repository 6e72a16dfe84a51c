"""The one place that builds a chat-completions request body and its cache key.

:func:`prepare` makes the body of one question (model, messages, sampling
parameters) and hashes exactly that body. The cache key of a sample is the
hash of the body together with the sample id (:meth:`PreparedRequest.key`),
so a parameter added to the request is in the key by construction, and can
never give a stale cache hit. Only ``n`` is left out of the hash: it says how
many draws one request carries, and the sample id already says which draw an
answer is (``simulation/3`` is the same draw whether it came with ``n=10`` or
alone).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from biteask.backends.cache import cache_key
from biteask.backends.openai.reserve import prompt_token_bound
from biteask.modules import Message
from biteask.spec import Module

if TYPE_CHECKING:
    from biteask.backends.openai.client import OpenAIConfig
    from biteask.backends.openai.images import EncodedImage


@dataclass(frozen=True, slots=True)
class ChatRequest:
    """One question to a module: its messages, and how many alternatives and tokens to ask."""

    module: Module
    messages: list[Message]
    top_logprobs: int
    max_tokens: int


def sampling_params(config: OpenAIConfig, request: ChatRequest) -> dict[str, Any]:
    """The sampling parameters sent with every request of ``request``."""
    return {
        "temperature": config.temperature,
        "max_tokens": request.max_tokens,
        "logprobs": True,
        "top_logprobs": request.top_logprobs,
    }


def body_digest(body: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a request body, without its ``n``."""
    sent = {name: value for name, value in body.items() if name != "n"}
    text = json.dumps(sent, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True, slots=True)
class PreparedRequest:
    """A request body ready to send, and the digest its samples' cache keys are made of."""

    request: ChatRequest
    body: Mapping[str, Any]
    digest: str
    #: The most prompt tokens the body can be counted as (:mod:`.reserve`).
    prompt_bound: int = 0

    def key(self, sample_id: str) -> str:
        """The cache key of sample ``sample_id`` (``"simulation/3"``) of this request."""
        return cache_key({"request": self.digest, "sample": sample_id})

    def body_for(self, n: int) -> dict[str, Any]:
        """The body to send for ``n`` samples at once (``n`` only when above 1)."""
        return {**self.body, "n": n} if n > 1 else dict(self.body)


def prepare(config: OpenAIConfig, request: ChatRequest) -> PreparedRequest:
    """The body of ``request`` and its digest: one function, so the key is what is sent."""
    body = {
        "model": config.model,
        "messages": request.messages,
        **sampling_params(config, request),
    }
    bound = prompt_token_bound(request.messages, config.model)
    return PreparedRequest(request, body, body_digest(body), bound)


def prompt_sha256(messages: list[Message], images: Iterable[EncodedImage]) -> str:
    """SHA-256 of a prompt with every image replaced by the digest of its file."""
    text = json.dumps(messages, sort_keys=True)
    for img in images:  # hash the image digest, not its base64
        text = text.replace(img.url, f"sha256:{img.sha256}")
    return hashlib.sha256(text.encode()).hexdigest()
