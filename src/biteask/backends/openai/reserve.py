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
template, plus :func:`image_token_bound` per image: the larger of a pixel
bound that holds for any server and what the model's published rule counts
(``biteask/data/image_tokens.toml``; gpt-4o-mini counts a 528 px plate as
four tiles, 2833 + 4 × 5667 = 25 501 tokens, far above the pixel bound).
Completion tokens: ``max_tokens`` per choice, which servers do not exceed.
"""

from __future__ import annotations

import base64
import binascii
import io
import math
import tomllib
from collections.abc import Mapping, Sequence
from functools import lru_cache
from importlib import resources
from typing import Any

from PIL import Image, UnidentifiedImageError

from biteask.backends.openai.meter import Spend
from biteask.backends.openai.pricing import cost_usd
from biteask.errors import BiteaskInputError
from biteask.formats.base import validate_file
from biteask.formats.image_tokens import ImageTokenRule, ImageTokensFile

#: Tokens a chat template adds around one message (role markers, separators).
TOKENS_PER_MESSAGE = 16
#: The fewest tokens an image is reserved (servers count a small image as a fixed
#: block: OpenAI's low detail 85, gpt-4o-mini's 2833).
MIN_IMAGE_TOKENS = 3000
#: Pixels per image token at most, for servers without a published rule: ViT
#: patches of 14 × 14 px without merging give 1/196. It does not hold for OpenAI's
#: tiles, which count a whole tile for a few pixels over 512 (gpt-4o-mini: a 528 px
#: image is four tiles, 25 501 tokens, 1/11 px): those models get their own rule.
PIXELS_PER_TOKEN = 28
#: Where the published image rules live, for error messages.
IMAGE_TOKENS_FILE = "biteask/data/image_tokens.toml"


def parse_image_rules(text: str, where: str = IMAGE_TOKENS_FILE) -> dict[str, ImageTokenRule]:
    """The image token rules in ``text`` (TOML), model → rule."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BiteaskInputError(where, f"is not valid TOML ({exc})") from None
    return dict(validate_file(ImageTokensFile, data, where).models)


def _load_image_rules() -> dict[str, ImageTokenRule]:
    text = resources.files("biteask.data").joinpath("image_tokens.toml").read_text("utf-8")
    return parse_image_rules(text)


#: OpenAI's published image rules, by model (longest prefix wins, as for prices).
IMAGE_RULES: dict[str, ImageTokenRule] = _load_image_rules()


def image_rule_of(model: str) -> ImageTokenRule | None:
    """The published image rule of ``model``: its exact name, else its longest prefix."""
    if model in IMAGE_RULES:
        return IMAGE_RULES[model]
    matches = [name for name in IMAGE_RULES if model.startswith(name + "-")]
    return IMAGE_RULES[max(matches, key=len)] if matches else None


def published_image_tokens(
    width: int, height: int, rule: ImageTokenRule, detail: str = "high"
) -> int:
    """The tokens ``rule`` counts a ``width`` × ``height`` image as (see image_tokens.toml)."""
    if rule.rule == "patches":
        patches = math.ceil(width / 32) * math.ceil(height / 32)
        return math.ceil(min(patches, 1536) * rule.multiplier)
    if detail == "low":
        return rule.base
    # Fit 2048 × 2048, then the shortest side to 768 px; only ever scaled down.
    scale = min(1.0, 2048 / max(width, height))
    w, h = width * scale, height * scale
    scale = min(1.0, 768 / min(w, h))
    w, h = w * scale, h * scale
    # Not rounded first: a side a hair over 512 px counts its second tile (a bound).
    tiles = math.ceil(w / 512 - 1e-9) * math.ceil(h / 512 - 1e-9)
    return rule.base + rule.tile * tiles


@lru_cache(maxsize=256)
def image_token_bound(url: str, rule: ImageTokenRule | None = None, detail: str = "high") -> int:
    """The most tokens one image (a base64 data URL) is counted as.

    The pixel bound holds for any server; with the model's published ``rule``
    the bound is never below what that rule counts.
    """
    try:
        data = base64.b64decode(url.split(",", 1)[1], validate=False)
        with Image.open(io.BytesIO(data)) as image:
            width, height = image.size
    except (IndexError, binascii.Error, OSError, UnidentifiedImageError):
        # Not an image biteask can size (a remote URL): its bytes as the bound.
        return max(MIN_IMAGE_TOKENS, len(url))
    pixels = max(MIN_IMAGE_TOKENS, math.ceil(width * height / PIXELS_PER_TOKEN))
    if rule is None or width <= 0 or height <= 0:
        return pixels
    return max(pixels, published_image_tokens(width, height, rule, detail))


def prompt_token_bound(messages: Sequence[Mapping[str, Any]], model: str = "") -> int:
    """The most prompt tokens ``messages`` can be counted as by ``model`` (module docstring)."""
    rule = image_rule_of(model) if model else None
    tokens = 0
    for message in messages:
        tokens += TOKENS_PER_MESSAGE
        content = message.get("content")
        parts = content if isinstance(content, list) else [content]
        for part in parts:
            if isinstance(part, str):
                tokens += len(part.encode("utf-8"))
            elif isinstance(part, Mapping) and part.get("type") == "image_url":
                image = part.get("image_url", {})
                detail = str(image.get("detail") or "high")  # "auto" may pick high
                tokens += image_token_bound(str(image.get("url", "")), rule, detail)
            elif isinstance(part, Mapping):
                tokens += len(str(part.get("text", "")).encode("utf-8"))
    return tokens


def request_bound(
    prompt_bound: int, max_tokens: int, n: int, price: tuple[float, float] | None
) -> Spend:
    """What one request of ``n`` choices may cost at most (its ``calls`` is 0)."""
    completion = max_tokens * max(1, n)
    return Spend(0, prompt_bound, completion, cost_usd(price, prompt_bound, completion))
