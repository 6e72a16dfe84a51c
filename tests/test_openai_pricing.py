"""The price table is a data file (biteask/data/prices.toml); bad entries name their field."""

from __future__ import annotations

import pytest

from biteask.backends.openai import DEFAULT_PRICES, load_prices, price_of
from biteask.backends.openai.pricing import cost_usd, parse_prices
from biteask.errors import BiteaskInputError


def test_the_built_in_table_is_the_data_file() -> None:
    assert load_prices() == DEFAULT_PRICES
    assert DEFAULT_PRICES["gpt-4o"] == (2.50, 10.00)
    assert price_of("gpt-4.1-mini-2025-04-14", DEFAULT_PRICES) == (0.40, 1.60)
    # 1 000 prompt tokens at $2.50/M and 200 completion tokens at $10/M: 0.0025 + 0.002.
    assert cost_usd((2.50, 10.00), 1000, 200) == pytest.approx(0.0045)
    assert cost_usd(None, 1000, 200) == 0.0


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('schema = "x"\n', 'field `schema`: expected `schema = "biteask.prices/1"`'),
        ('schema = "biteask.prices/1"\n', "field `models`: Field required"),
        ('schema = "biteask.prices/1"\nmodels = {}\n', "field `models`: Dictionary should have"),
        (
            'schema = "biteask.prices/1"\n[models.m]\ninput = "2.5"\noutput = 1\n',
            "field `models.m.input`: must be a number, got '2.5'",
        ),
        (
            'schema = "biteask.prices/1"\n[models.m]\ninput = 1\noutput = -1\n',
            "field `models.m.output`: must be >= 0, got -1",
        ),
        (
            'schema = "biteask.prices/1"\n[models.m]\ninput = 1\noutput = nan\n',
            "field `models.m.output`: must be a finite number, got nan",
        ),
        (
            'schema = "biteask.prices/1"\n[models.m]\ninput = 1\noutput = 1\ncached = 0.5\n',
            "field `models.m.cached`: unknown field; expected one of input, output",
        ),
        ("schema = \n", "is not valid TOML"),
    ],
)
def test_bad_price_tables_name_the_field(text: str, problem: str) -> None:
    with pytest.raises(BiteaskInputError) as info:
        parse_prices(text, "prices.toml")
    assert info.value.where == "prices.toml" and problem in info.value.problem, info.value.problem
