"""Reading the SDK's typed answers: choices, token logprobs, refusals, usage and errors.

Bodies are parsed by the SDK into :class:`openai.types.chat.ChatCompletion`
objects, once their shape is checked (:mod:`.shape`). A body that is not JSON,
holds no choices or has the wrong shape is a :class:`BadBody` (retried, then its
samples are skipped).
"""

from __future__ import annotations

import json
import math
import re
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import TYPE_CHECKING, Any

from biteask.backends.openai.shape import shape_problem

if TYPE_CHECKING:
    from openai.types.chat import ChatCompletion, ChatCompletionTokenLogprob
    from openai.types.chat.chat_completion import Choice

# How servers word "n > 1 is not supported" in a 400 or 422.
N_REFUSED = re.compile(
    r"(\bn\b\s*(must|should|>|=|is not|can ?not|only)|'n'|\"n\"|param(eter)?\s*n\b|"
    r"only one (completion )?choice|n > 1|n>1|multiple (choices|completions))",
    re.IGNORECASE,
)
LOGPROBS_REFUSED = re.compile(r"logprob", re.IGNORECASE)


class BadBody(Exception):
    """A response body that cannot be read: ``kind`` is the skip reason, ``detail`` what it held."""

    def __init__(self, kind: str, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind}: {detail}")


def read_completion(raw: Any) -> ChatCompletion:
    """The typed completion of a raw SDK response (``with_raw_response``), choices sorted."""
    try:
        completion = raw.parse()
    except ValueError as exc:  # json.JSONDecodeError: the body is cut off or not JSON
        text = str(raw.text)
        raise BadBody("malformed_body", f"the body is not JSON ({exc}): {text[:80]!r}") from None
    if not hasattr(completion, "choices"):
        raise BadBody("malformed_body", f"the body is not a completion: {str(raw.text)[:80]!r}")
    if not completion.choices:
        raise BadBody("no_choices", f"the answer holds no choices: {str(raw.text)[:120]!r}")
    problem = shape_problem(json.loads(raw.text))
    if problem is not None:
        raise BadBody("malformed_body", f"the body is not a completion: {problem}")
    completion.choices.sort(key=lambda c: c.index if isinstance(c.index, int) else 0)
    result: ChatCompletion = completion
    return result


def content_tokens(choice: Choice) -> list[ChatCompletionTokenLogprob]:
    """The answer's token logprobs; for a refusal, those of its ``refusal`` text."""
    logprobs = choice.logprobs
    if logprobs is None:
        return []
    for tokens in (logprobs.content, logprobs.refusal):
        if tokens:
            return list(tokens)
    return []


def refusal_of(choice: Choice) -> str | None:
    """Why the model declined (the API's ``refusal``, or the content filter); None if it did not."""
    refusal = choice.message.refusal if choice.message is not None else None
    if choice.finish_reason == "content_filter":
        return refusal or "the content filter stopped the answer"
    return refusal if isinstance(refusal, str) and refusal else None


def text_of(choice: Choice) -> str:
    """The answer's text ("" when it has none)."""
    content = choice.message.content if choice.message is not None else None
    return content if isinstance(content, str) else ""


def top_counts(choice: Choice) -> list[int]:
    """How many ``top_logprobs`` each token of the answer carries."""
    return [len(token.top_logprobs or []) for token in content_tokens(choice)]


def is_quota(exc: Any) -> bool:
    """A 429 that means the account is out of credit, not that it asks too fast."""
    return "insufficient_quota" in (getattr(exc, "code", None), getattr(exc, "type", None))


def error_message(exc: Any) -> str:
    """The server's own words in an error response (with the parameter it names)."""
    body = getattr(exc, "body", None)
    if isinstance(body, dict):
        err = body.get("error", body)
        if isinstance(err, dict) and err.get("message"):
            param = err.get("param")
            return str(err["message"]) + (f" (param {param})" if param else "")
        if body.get("message"):
            return str(body["message"])
    return str(getattr(exc, "message", exc))


def retry_after(exc: Any, now: datetime | None = None) -> float | None:
    """How long the server asks to wait before a retry, in seconds; ``None`` if it does not say.

    Read as the SDK reads it: ``retry-after-ms`` (milliseconds) first, then
    ``Retry-After`` in seconds, then ``Retry-After`` as an HTTP date (the
    time from ``now`` until then; a date in the past is 0).
    """
    response = getattr(exc, "response", None)
    headers = response.headers if response is not None else {}
    for header, unit in (("retry-after-ms", 1000.0), ("retry-after", 1.0)):
        value = headers.get(header)
        if value is None:
            continue
        try:
            seconds = float(value) / unit
        except ValueError:
            continue  # not a number: an HTTP date, read below
        if not math.isnan(seconds):
            return max(0.0, seconds)  # an infinite wait stays longer than any cap
    value = headers.get("retry-after")
    if value is None:
        return None
    try:
        when = parsedate_to_datetime(value)
    except (TypeError, ValueError, IndexError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)  # RFC 9110: HTTP dates are in GMT
    return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())
