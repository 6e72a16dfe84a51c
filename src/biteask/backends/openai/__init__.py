"""m1 and m2 on a real model: any server that speaks OpenAI's chat-completions protocol.

GPT-4o on api.openai.com, or a local vLLM, llama.cpp or Ollama server
(``base_url``). The official ``openai`` SDK is the client; it is imported only
when a backend is made, so the rest of biteask works without it
(``pip install 'biteask[openai]'``).

One module per job:

* :mod:`.client`: the SDK client and :class:`OpenAIConfig`;
* :mod:`.images`: plate images as data URLs (EXIF orientation, size caps);
* :mod:`.pricing`: the price table (``biteask/data/prices.toml``) and cost;
* :mod:`.meter`: calls, tokens, cost and the budget;
* :mod:`.requests`: the one function that builds a request body and its cache key;
* :mod:`.responses`: reading the SDK's typed completions and errors;
* :mod:`.retries`: one completion, retried (timeouts, 429, 5xx, broken bodies);
* :mod:`.sampler`: n samples per request, the n-fallback and the capability probe;
* :mod:`.formatcheck`: stopping a run whose first answers never parse;
* :mod:`.samples`: the answers of one question and their cache entries;
* :mod:`.backend`: :class:`OpenAIBackend`, the per-request protocol.

Refusals and answers that name nothing from the module's list are *model*
failures, not transport failures: they are kept as the token ``other`` with
their confidence (see :mod:`biteask.modules`), counted in
``meter.failures``, cached and recorded like any answer.
"""

from __future__ import annotations

from biteask.backends.openai.backend import OpenAIBackend
from biteask.backends.openai.client import MAX_TOP_LOGPROBS, OpenAIConfig, make_client
from biteask.backends.openai.client import sdk as _sdk
from biteask.backends.openai.errors import (
    AnswerFormatError,
    BackendCapabilityError,
    BudgetExhausted,
    OpenAIBackendError,
    QuotaExhausted,
)
from biteask.backends.openai.images import (
    EXIF_ORIENTATION,
    MAX_IMAGE_BYTES,
    MAX_IMAGE_SIDE,
    EncodedImage,
    encode_image,
)
from biteask.backends.openai.meter import Meter, Spend
from biteask.backends.openai.pricing import DEFAULT_PRICES, load_prices, price_of
from biteask.backends.openai.requests import ChatRequest, PreparedRequest, prepare
from biteask.backends.openai.samples import PARSER_VERSION, BatchResult, Sample
from biteask.backends.openai.snapshot import ServedModelChanged

__all__ = [
    "DEFAULT_PRICES",
    "EXIF_ORIENTATION",
    "MAX_IMAGE_BYTES",
    "MAX_IMAGE_SIDE",
    "MAX_TOP_LOGPROBS",
    "PARSER_VERSION",
    "AnswerFormatError",
    "BackendCapabilityError",
    "BatchResult",
    "BudgetExhausted",
    "ChatRequest",
    "EncodedImage",
    "Meter",
    "OpenAIBackend",
    "OpenAIBackendError",
    "OpenAIConfig",
    "PreparedRequest",
    "QuotaExhausted",
    "Sample",
    "ServedModelChanged",
    "Spend",
    "_sdk",
    "encode_image",
    "load_prices",
    "make_client",
    "prepare",
    "price_of",
]
