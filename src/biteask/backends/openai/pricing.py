"""What a request costs: the price table (``biteask/data/prices.toml``) and the model's price.

The prices are data, not code: US$ per million input and output tokens,
OpenAI list prices, one ``[models."NAME"]`` table each. A model matches its
exact name, else its longest listed prefix (``gpt-4o-2024-08-06`` →
``gpt-4o``); an unknown model costs 0, with a note.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from importlib import resources
from typing import Any

from biteask.errors import BiteaskInputError

PRICES_SCHEMA = "biteask.prices/1"
#: Where the built-in table lives, for error messages.
PRICES_FILE = "biteask/data/prices.toml"

Prices = Mapping[str, tuple[float, float]]


def parse_prices(text: str, where: str = PRICES_FILE) -> dict[str, tuple[float, float]]:
    """The price table in ``text`` (TOML), model → (input, output) US$ per million tokens."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BiteaskInputError(where, f"is not valid TOML ({exc})") from None
    if data.get("schema") != PRICES_SCHEMA:
        raise BiteaskInputError(
            f"{where}: schema", f"must be {PRICES_SCHEMA!r}, got {data.get('schema')!r}"
        )
    models = data.get("models")
    if not isinstance(models, dict) or not models:
        raise BiteaskInputError(f"{where}: [models]", "must list at least one model")
    return {name: _price(entry, f"{where}: [models.{name!r}]") for name, entry in models.items()}


def _price(entry: Any, where: str) -> tuple[float, float]:
    if not isinstance(entry, dict):
        raise BiteaskInputError(where, "must be a table with `input` and `output`")
    values: list[float] = []
    for field in ("input", "output"):
        value = entry.get(field)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BiteaskInputError(f"{where}.{field}", f"must be a number, got {value!r}")
        if not math.isfinite(value) or value < 0:
            raise BiteaskInputError(f"{where}.{field}", f"must be finite and >= 0, got {value}")
        values.append(float(value))
    return values[0], values[1]


def load_prices() -> dict[str, tuple[float, float]]:
    """The built-in price table (a fresh copy)."""
    text = resources.files("biteask.data").joinpath("prices.toml").read_text(encoding="utf-8")
    return parse_prices(text)


#: US$ per million tokens (input, output), OpenAI list prices; longest prefix wins.
DEFAULT_PRICES: dict[str, tuple[float, float]] = load_prices()


def price_of(model: str, prices: Prices) -> tuple[float, float] | None:
    """Price per million (input, output) tokens: exact model name, else its longest prefix."""
    if model in prices:
        return prices[model]
    matches = [name for name in prices if model.startswith(name + "-")]
    return prices[max(matches, key=len)] if matches else None


def cost_usd(
    price: tuple[float, float] | None, prompt_tokens: int, completion_tokens: int
) -> float:
    """The estimated cost of one request (0 when the price is unknown)."""
    if price is None:
        return 0.0
    return (prompt_tokens * price[0] + completion_tokens * price[1]) / 1e6
