"""The image token rules of the OpenAI backend, ``image_tokens.toml`` (``biteask.image-tokens/1``).

::

    schema = "biteask.image-tokens/1"
    [models."gpt-4o-mini"]
    rule = "tiles"    # base + tile x (512 px tiles, high detail); base alone at low detail
    base = 2833
    tile = 5667
    [models."gpt-4.1-mini"]
    rule = "patches"  # 32 px patches (at most 1536) x multiplier
    multiplier = 1.62
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from biteask.formats.base import FileModel, Finite, check_schema, fail

IMAGE_TOKENS_SCHEMA = "biteask.image-tokens/1"


class ImageTokenRule(FileModel):
    """One ``[models.<name>]`` table: how the model counts an image's prompt tokens."""

    rule: Literal["tiles", "patches"]
    base: int = Field(default=0, ge=0)
    tile: int = Field(default=0, ge=0)
    multiplier: Finite = 1.0

    @model_validator(mode="after")
    def _fields_of_the_rule(self) -> ImageTokenRule:
        if self.rule == "tiles" and self.tile <= 0:
            fail(("tile",), "a `tiles` rule needs `tile` > 0 (tokens per 512 px tile)")
        if self.multiplier <= 0:
            fail(("multiplier",), f"must be > 0, got {self.multiplier:g}")
        return self


class ImageTokensFile(FileModel):
    """A whole ``image_tokens.toml``: at least one model."""

    schema_: str = Field(alias="schema")
    models: dict[str, ImageTokenRule] = Field(min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_schema(data, IMAGE_TOKENS_SCHEMA)
        return data
