"""The price table of the OpenAI backend, ``prices.toml`` (schema ``biteask.prices/1``).

::

    schema = "biteask.prices/1"
    [models."gpt-4o"]
    input = 2.50      # US$ per million prompt tokens
    output = 10.00    # US$ per million completion tokens
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, field_validator, model_validator

from biteask.formats.base import FileModel, Finite, check_schema

PRICES_SCHEMA = "biteask.prices/1"


class ModelPrice(FileModel):
    """One ``[models.<name>]`` table: what a million tokens cost, in and out."""

    input: Finite
    output: Finite

    @field_validator("input", "output")
    @classmethod
    def _not_negative(cls, value: float) -> float:
        if value < 0:
            raise ValueError(f"must be >= 0, got {value:g}")
        return value


class PricesFile(FileModel):
    """A whole ``prices.toml``: at least one model."""

    schema_: str = Field(alias="schema")
    models: dict[str, ModelPrice] = Field(min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_schema(data, PRICES_SCHEMA)
        return data
