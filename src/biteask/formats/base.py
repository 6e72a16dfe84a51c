"""What every TOML input format shares: the base model, the reader, field types, errors.

Each file format is one pydantic model (frozen, no unknown fields). Checks
that involve several fields are validators on the model that holds them all,
and they report a problem at the field it is about with :func:`fail`, so every
message reads ``error: FILE: field `foods.strawberry.action`: PROBLEM``
(formatted by :func:`biteask.io.jsonl.validate`, the one formatter).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, NoReturn, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from biteask.errors import BiteaskInputError
from biteask.io.jsonl import validate
from biteask.paths import decode_utf8

Model = TypeVar("Model", bound=BaseModel)


def fail(loc: tuple[str | int, ...], problem: str) -> NoReturn:
    """Report ``problem`` at ``loc``, relative to the value the calling validator checks.

    A validator that checks a whole table (say ``foods``) can so blame the
    entry it is about (``foods.grape.aliases``), not the table: pydantic
    prefixes the location of a validation error raised inside a validator.
    """
    # "{problem}" as the template: a message holding braces is not a format string.
    error = PydanticCustomError("biteask", "{problem}", {"problem": problem})
    raise ValidationError.from_exception_data(
        "biteask", [InitErrorDetails(type=error, loc=loc, input=None)]
    )


class FileModel(BaseModel):
    """A table of an input file: frozen, and an unknown field is an error naming the known ones."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _a_table_of_known_fields(cls, data: Any) -> Any:
        if isinstance(data, BaseModel):
            return data
        if not isinstance(data, Mapping):
            raise ValueError(f"must be a table, got {data!r}")
        known = [field.alias or name for name, field in cls.model_fields.items()]
        for key in data:
            if key not in known:
                fail((key,), f"unknown field; expected one of {', '.join(sorted(known))}")
        return data


def check_schema(data: Any, expected: str) -> None:
    """The ``schema`` line first: another schema is another format, so nothing else is read."""
    if isinstance(data, Mapping) and data.get("schema") != expected:
        fail(("schema",), f'expected `schema = "{expected}"` at the top')


def _finite(value: Any) -> float:
    # TOML spells nan and inf; neither means anything as a logit or a
    # temperature, and either would silently poison every confidence. A
    # string ("1.5") is refused too: pydantic would read it as a number.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"must be a finite number, got {number}")
    return number


#: A finite number (an int is read as a float; nan, inf, booleans and strings are errors).
Finite = Annotated[float, BeforeValidator(_finite)]


def first_repeated(values: Iterable[str]) -> str | None:
    """The first value seen twice, or ``None``."""
    seen: set[str] = set()
    for value in values:
        if value in seen:
            return value
        seen.add(value)
    return None


def read_toml(path: Path | None, builtin: str) -> tuple[dict[str, Any], str]:
    """Parse a TOML file (or the built-in data file ``builtin``); returns (data, where)."""
    if path is None:
        text = resources.files("biteask.data").joinpath(builtin).read_text(encoding="utf-8")
        where = f"built-in {builtin}"
    else:
        where = str(path)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise BiteaskInputError(where, f"cannot read the file ({exc.strerror})") from None
        text = decode_utf8(raw, where, "a TOML file")
    try:
        return tomllib.loads(text), where
    except tomllib.TOMLDecodeError as exc:
        raise BiteaskInputError(where, f"is not valid TOML ({exc})") from None


def validate_file(
    model: type[Model], raw: object, where: str, context: Mapping[str, Any] | None = None
) -> Model:
    """``raw`` (a parsed file) as ``model``; a problem is a :class:`BiteaskInputError` at ``where``.

    ``context`` is what the validators need from outside the file (the food
    catalog a dish or a simulator profile is checked against).
    """
    return validate(model, raw, where, context=dict(context or {}))
