"""What a request costs: the price table (``biteask/data/prices.toml``) and the model's price.

The prices are data, not code: US$ per million input and output tokens,
OpenAI list prices, one ``[models."NAME"]`` table each. A model matches its
exact name, else its longest listed prefix (``gpt-4o-2024-08-06`` →
``gpt-4o``); an unknown model costs 0, with a note.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources

from biteask.errors import BiteaskInputError
from biteask.formats.base import validate_file
from biteask.formats.prices import PRICES_SCHEMA, PricesFile

__all__ = ["PRICES_SCHEMA", "cost_usd", "load_prices", "parse_prices", "price_of"]
#: Where the built-in table lives, for error messages.
PRICES_FILE = "biteask/data/prices.toml"

Prices = Mapping[str, tuple[float, float]]


def parse_prices(text: str, where: str = PRICES_FILE) -> dict[str, tuple[float, float]]:
    """The price table in ``text`` (TOML), model → (input, output) US$ per million tokens."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BiteaskInputError(where, f"is not valid TOML ({exc})") from None
    table = validate_file(PricesFile, data, where)
    return {name: (price.input, price.output) for name, price in table.models.items()}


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
