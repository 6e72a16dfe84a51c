"""The shape of a chat-completions body: the parts biteask reads, checked before any is read.

The SDK parses a body without validating it (``construct``): ``"choices":
"oops"`` stays a string and ``"choices": [null]`` a list holding ``None``, and
reading them would raise deep in the parser. :func:`shape_problem` checks the
JSON against the fields biteask reads (and only those: a server may add
fields, or leave out those biteask does not need), so that a body of the
wrong shape is a :class:`~biteask.backends.openai.responses.BadBody` like one
that is not JSON: retried, then its samples are skipped (exit code 4).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError


class _Shape(BaseModel):
    model_config = ConfigDict(extra="allow")


class _Alternative(_Shape):
    # `logprob` is checked by the parser, which names the token (an unparseable answer).
    token: str | None = None
    bytes: list[Any] | None = None


class _Token(_Alternative):
    top_logprobs: list[_Alternative] | None = None


class _Logprobs(_Shape):
    content: list[_Token] | None = None
    refusal: list[_Token] | None = None


class _Message(_Shape):
    # Some servers send content as a list of parts; biteask reads the logprobs then.
    content: str | list[Any] | None = None
    refusal: str | None = None


class _Choice(_Shape):
    # `index` and `finish_reason` are read whatever their type (a non-integer index
    # sorts as 0, an unknown finish reason is no content filter).
    message: _Message | None = None
    logprobs: _Logprobs | None = None


class _Usage(_Shape):
    prompt_tokens: int | float | None = None
    completion_tokens: int | float | None = None


class _Completion(_Shape):
    choices: list[_Choice] = Field(min_length=1)
    usage: _Usage | None = None
    model: str | None = None


def shape_problem(body: Any) -> str | None:
    """What is wrong with the shape of a parsed body (``None`` when biteask can read it).

    The problem names the first field that is wrong, e.g. ``choices: Input
    should be a valid list (got 'oops')``.
    """
    try:
        _Completion.model_validate(body)
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(part) for part in error["loc"]) or "the body"
        got = repr(error.get("input"))[:60]
        return f"{where}: {error['msg']} (got {got})"
    return None
