"""The one JSON Lines reader and the one validation-error formatter of biteask's files.

Every JSON Lines format (recordings, decision logs) is a pydantic model per
line; every TOML format is a pydantic model per file. Their errors all read
``error: WHERE: PROBLEM``, where WHERE is ``file:line`` and PROBLEM names the
field:

>>> from pydantic import BaseModel
>>> class Point(BaseModel):
...     x: int
>>> try:
...     Point.model_validate({"x": "a"})
... except Exception as exc:
...     print(describe_validation(exc))  # type: ignore[arg-type]
field `x`: Input should be a valid integer, unable to parse string as an integer
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from biteask.errors import BiteaskInputError
from biteask.paths import decode_utf8, load_json_line

Model = TypeVar("Model", bound=BaseModel)


def describe_validation(exc: ValidationError, prefix: str = "") -> str:
    """Each problem as "field `a.b`: message", joined by "; ".

    ``prefix`` goes before the field path (a TOML table such as ``foods.tofu``).
    """
    parts = []
    for error in exc.errors():
        path = ".".join(str(p) for p in error["loc"])
        loc = ".".join(p for p in (prefix, path) if p) or "line"
        message = error["msg"].removeprefix("Value error, ")
        parts.append(f"field `{loc}`: {message}")
    return "; ".join(parts)


def validate(
    model: type[Model], raw: object, where: str, prefix: str = "", context: object = None
) -> Model:
    """``raw`` as ``model``; a problem is a :class:`BiteaskInputError` naming ``where``.

    ``context`` reaches the model's validators (a catalog to check labels against).
    """
    try:
        return model.model_validate(raw, context=context)
    except ValidationError as exc:
        raise BiteaskInputError(where, describe_validation(exc, prefix)) from None


def iter_jsonl(
    path: Path, model: type[Model], what: str, *, torn_tail_hint: str | None = None
) -> Iterator[tuple[int, Model]]:
    """(line number, parsed line) for every non-blank line of ``path``.

    ``what`` names the format ("a recording"). Bad JSON names the line and
    column, a bad field names the line and field, a file that is not UTF-8
    names the offset of its first bad byte. With ``torn_tail_hint``, a last
    line without its newline (a write cut off by a crash) is refused with that
    hint instead of being read.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BiteaskInputError(str(path), f"cannot read {what} ({exc.strerror})") from None
    text = decode_utf8(data, str(path), f"{what} (JSON Lines)")
    # split("\n"), not splitlines(): JSON strings written with ensure_ascii=False
    # may hold U+2028, which splitlines() would cut at.
    lines = text.split("\n")
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{path}:{number}"
        if torn_tail_hint is not None and number == len(lines):
            raise BiteaskInputError(where, torn_tail_hint)
        yield number, validate(model, load_json_line(line, where), where)
