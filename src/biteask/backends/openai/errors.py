"""What stops an OpenAI-backend run: each error names the server and the problem."""

from __future__ import annotations

from biteask.errors import BiteaskInputError


class OpenAIBackendError(BiteaskInputError):
    """The server or its answers are not usable (names the server and the problem)."""


class BackendCapabilityError(OpenAIBackendError):
    """The server does not give what the protocol needs (token logprobs)."""


class AnswerFormatError(OpenAIBackendError):
    """A module's first answers all name nothing from its list: a systematic format problem."""


class QuotaExhausted(OpenAIBackendError):
    """The account has no quota left (HTTP 429 ``insufficient_quota``); retrying cannot help."""


class BudgetExhausted(Exception):
    """A call would exceed ``max_calls`` or ``max_cost`` (a clean stop, not an error)."""


#: Which servers and settings give token logprobs: added to every capability error.
FIX_HINT = (
    "Servers that usually work: OpenAI gpt-4o / gpt-4o-mini / gpt-4.1 (not reasoning models "
    "such as o1/o3/gpt-5, which refuse logprobs); vLLM started with `--max-logprobs 20` "
    "(a lower cap cuts top_logprobs); a recent llama.cpp llama-server whose "
    "/v1/chat/completions maps `logprobs`/`top_logprobs` (older builds and llamafile drop "
    "them; their native `n_probs` / `--n-probs` is not read by the OpenAI endpoint); "
    "Ollama 0.12.11 or newer (older versions drop logprobs)."
)
