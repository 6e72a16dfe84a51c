"""The most one request can cost: reserved before it is sent, settled when it is answered.

A request's answer may never reach biteask (a kill, a timeout), yet the
server counts its tokens. So :class:`~biteask.backends.openai.meter.Ledger`
reserves :func:`request_bound` before each request, in the spend that the
state file keeps, and replaces it by the answer's own ``usage`` when the
answer comes back: a run killed at any moment leaves a spend that never
counts less than the server did.

The bound is generous on purpose. Prompt tokens: at most one per UTF-8 byte
of text (a token holds at least one byte, also for byte-fallback
tokenizers), plus :data:`TOKENS_PER_MESSAGE` per message for the chat
template, plus :func:`image_token_bound` per image. Completion tokens:
``max_tokens`` per choice, which servers do not exceed.
"""

from __future__ import annotations

import base64
import binascii
import io
import math
from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any

from PIL import Image, UnidentifiedImageError

from biteask.backends.openai.meter import Spend
from biteask.backends.openai.pricing import cost_usd

#: Tokens a chat template adds around one message (role markers, separators).
TOKENS_PER_MESSAGE = 16
#: The fewest tokens an image is reserved (servers count a small image as a fixed
#: block: OpenAI's low detail 85, gpt-4o-mini's 2833).
MIN_IMAGE_TOKENS = 3000
#: Pixels per image token at most: ViT patches of 14 × 14 px without merging give
#: 1/196; OpenAI's tiles (gpt-4o-mini counts each 512 px tile as 5667) stay below 1/28.
PIXELS_PER_TOKEN = 28


@lru_cache(maxsize=256)
def image_token_bound(url: str) -> int:
    """The most tokens one image (a base64 data URL) is counted as."""
    try:
        data = base64.b64decode(url.split(",", 1)[1], validate=False)
        with Image.open(io.BytesIO(data)) as image:
            width, height = image.size
    except (IndexError, binascii.Error, OSError, UnidentifiedImageError):
        # Not an image biteask can size (a remote URL): its bytes as the bound.
        return max(MIN_IMAGE_TOKENS, len(url))
    return max(MIN_IMAGE_TOKENS, math.ceil(width * height / PIXELS_PER_TOKEN))


def prompt_token_bound(messages: Sequence[Mapping[str, Any]]) -> int:
    """The most prompt tokens ``messages`` can be counted as (see the module docstring)."""
    tokens = 0
    for message in messages:
        tokens += TOKENS_PER_MESSAGE
        content = message.get("content")
        parts = content if isinstance(content, list) else [content]
        for part in parts:
            if isinstance(part, str):
                tokens += len(part.encode("utf-8"))
            elif isinstance(part, Mapping) and part.get("type") == "image_url":
                tokens += image_token_bound(str(part.get("image_url", {}).get("url", "")))
            elif isinstance(part, Mapping):
                tokens += len(str(part.get("text", "")).encode("utf-8"))
    return tokens


def request_bound(
    prompt_bound: int, max_tokens: int, n: int, price: tuple[float, float] | None
) -> Spend:
    """What one request of ``n`` choices may cost at most (its ``calls`` is 0)."""
    completion = max_tokens * max(1, n)
    return Spend(0, prompt_bound, completion, cost_usd(price, prompt_bound, completion))
