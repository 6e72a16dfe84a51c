"""What the session log accepts as event data: a JSON object, checked before it is written.

``json.dumps`` fails deep inside with a ``TypeError`` that names a type but not
where it was; :func:`check_json_object` names the field instead
(``data.quantities.g: nan is not JSON``), so the engine's author sees which
value to convert.
"""

from __future__ import annotations

import math
from typing import Any

from biteask.errors import BiteaskInputError


def check_json_object(value: Any, where: str) -> None:
    """Raise :class:`BiteaskInputError` unless ``value`` is a dict that JSON holds exactly.

    Keys must be strings (JSON would turn ``1`` into ``"1"``), values
    ``None``, ``bool``, ``int``, finite ``float``, ``str``, lists, tuples (read
    back as lists) or such dicts. ``where`` names the object in the message.

    >>> check_json_object({"label": "banana", "top": [62.0, 30.0]}, "data")
    >>> check_json_object({"g": float("nan")}, "data")
    Traceback (most recent call last):
    ...
    biteask.errors.BiteaskInputError: data: field 'g' is nan, not a JSON number
    """
    if not isinstance(value, dict):
        raise BiteaskInputError(
            where, f"must be a JSON object (a dict), not {type(value).__name__}"
        )
    problem = _problem(value, "", depth=0)
    if problem is not None:
        raise BiteaskInputError(where, problem)


_MAX_DEPTH = 64


def _problem(value: Any, field: str, depth: int) -> str | None:
    """Why ``value`` (at ``field``) is not JSON, or ``None`` when it is."""
    if depth > _MAX_DEPTH:
        return f"field {field!r} nests deeper than {_MAX_DEPTH} levels (a cycle?)"
    if value is None or isinstance(value, bool | int | str):
        return None
    if isinstance(value, float):
        if math.isfinite(value):
            return None
        return f"field {field!r} is {value}, not a JSON number"
    if isinstance(value, dict):
        for name, item in value.items():
            if not isinstance(name, str):
                where = f"field {field!r} has" if field else "has"
                return f"{where} the key {name!r}; JSON keys are strings"
            problem = _problem(item, f"{field}.{name}" if field else name, depth + 1)
            if problem is not None:
                return problem
        return None
    if isinstance(value, list | tuple):
        for index, item in enumerate(value):
            problem = _problem(item, f"{field}[{index}]", depth + 1)
            if problem is not None:
                return problem
        return None
    return (
        f"field {field!r} is a {type(value).__name__} ({value!r:.60}); event data must be JSON "
        "(None, bool, int, float, str, list or dict)"
    )
