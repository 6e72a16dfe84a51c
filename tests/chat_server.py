"""A small OpenAI-compatible chat-completions server for tests, benchmarks and demos.

A development tool, not part of the runtime package (it is not in the wheel):
the tests import it as ``chat_server`` (pytest puts ``tests/`` on the path),
the benchmarks add ``tests/`` to the path themselves.

It speaks just enough of ``POST /v1/chat/completions`` for
:class:`~biteask.backends.openai.OpenAIBackend`: ``n`` choices, each with
``logprobs.content`` in the shape OpenAI and vLLM return (tokens with leading
spaces, labels split over several tokens, ``bytes`` fields, ``top_logprobs``
lists), and ``usage``. What it answers comes from a *responder*; the default
:class:`PlateResponder` plays a plausible, seeded VLM that knows the ground
truth of the images it is shown and sometimes gets them wrong.

Faults can be queued to test clients: each request takes the next fault from
:attr:`StubState.faults`, or :attr:`StubState.default_fault` when the queue is
empty. Transport faults: ``"429"``, ``"quota"`` (429 ``insufficient_quota``,
as OpenAI sends it for an account out of credit), ``"500"``, ``"timeout"``,
``"malformed"``, ``"no_choices"``, ``"no_logprobs"``, ``"short_top"``, and
valid JSON of the wrong shape (:data:`WRONG_SHAPES`: ``"choices_string"``,
``"choices_null"``, ``"message_string"``). Model
failures (every choice of the request): ``"refusal"`` (the API's ``refusal``
field, its tokens in ``logprobs.refusal``), ``"refusal_text"`` ("I'm sorry…"
as the answer), ``"content_filter"`` (no text, no logprobs), ``"off_list"``
(m1 names a food outside the vocabulary, m2 says ``push``) and ``"prose"`` (a
sentence instead of a list). Any other name, e.g. ``"ok"``, is a normal
answer. Standing options refuse ``n > 1`` (400), ignore it (one choice),
reject ``logprobs`` (400, as reasoning models do) or drop them silently, and
:attr:`StubState.style` writes every answer in another format: quoted
(``"banana"``), single-quoted, a JSON list (``["banana", "brownie"]``), a
markdown list (``- banana``), a numbered list (``1. banana``) or bold
(``**banana**``), tokenised as a BPE tokenizer would (``["`` and ``",`` are
tokens of their own, a space is glued to the word after a list marker).

:attr:`StubState.in_flight` counts the requests being served right now and
:attr:`StubState.max_in_flight` the most there ever were at once, so a test
can check a client's concurrency limit. :attr:`StubState.served_prompt_tokens`
and :attr:`StubState.served_completion_tokens` count the tokens of every answer
it sent, so a test can check that a client killed midway booked no less.
:attr:`StubState.retry_headers` are the headers of a 429 (``Retry-After`` in
seconds or as an HTTP date, ``retry-after-ms``), :attr:`StubState.served_model`
the ``model`` it says it served.

Run ``python tests/chat_server.py --port 8011 --latency 0.2`` to serve one by
hand.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import math
import random
import re
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from biteask.foods import FoodCatalog, default_catalog

Json = dict[str, Any]
#: A responder turns (request body, choice index) into (answer pieces, per-piece alternatives).
Responder = Callable[[Json, int], "StubChoice"]

# How a real BPE tokenizer tends to split these labels at the start of a line.
SPLITS: dict[str, tuple[str, ...]] = {
    "mashed potatoes": ("m", "ashed", " potatoes"),
    "fettuccine": ("fett", "uccine"),
    "fettucine": ("fett", "uc", "ine"),
    "strawberry": ("str", "awberry"),
    "strawberries": ("str", "awberries"),
    "meatball": ("meat", "ball"),
    "meatballs": ("meat", "balls"),
    "spaghetti": ("sp", "aghetti"),
    "broccoli": ("bro", "ccoli"),
    "cantaloupe": ("cant", "al", "oupe"),
    "cherry tomato": ("cherry", " tomato"),
    "green beans": ("green", " beans"),
    "brownie": ("brown", "ie"),
    "brownies": ("brown", "ies"),
    "oatmeal": ("o", "atmeal"),
    "skewer": ("sk", "ewer"),
    "twirl": ("tw", "irl"),
}


def split_word(word: str) -> tuple[str, ...]:
    """The pieces ``word`` is tokenised into (a table for realistic labels, else whole)."""
    return SPLITS.get(word, (word,))


@dataclass(frozen=True)
class StubChoice:
    """One choice to send: its token pieces and, per piece, the alternatives ``(token, p)``.

    The first alternative of a piece should be the piece itself; probabilities
    are turned into logprobs. ``refusal`` makes the choice a refusal.
    """

    pieces: tuple[str, ...]
    alternatives: tuple[tuple[tuple[str, float], ...], ...]
    refusal: str | None = None


def choice_json(
    choice: StubChoice,
    index: int,
    top_n: int,
    with_logprobs: bool = True,
    finish_reason: str = "stop",
) -> Json:
    """The JSON of one chat-completion choice, with ``top_n`` alternatives per token.

    A refusal carries its tokens in ``logprobs.refusal`` and no ``content``, as OpenAI sends it.
    """
    content = []
    for piece, alts in zip(choice.pieces, choice.alternatives, strict=True):
        own = dict(alts).get(piece, 1.0)
        content.append(
            {
                "token": piece,
                "logprob": _lp(own),
                "bytes": list(piece.encode("utf-8")),
                "top_logprobs": [
                    {"token": t, "logprob": _lp(p), "bytes": list(t.encode("utf-8"))}
                    for t, p in alts[:top_n]
                ],
            }
        )
    text = "".join(choice.pieces)
    logprobs: Json | None = None
    if with_logprobs:
        logprobs = (
            {"content": None, "refusal": content}
            if choice.refusal
            else {"content": content, "refusal": None}
        )
    return {
        "index": index,
        "message": {
            "role": "assistant",
            "content": None if choice.refusal or not choice.pieces else text,
            "refusal": choice.refusal,
        },
        "logprobs": logprobs,
        "finish_reason": finish_reason,
    }


def _lp(p: float) -> float:
    return -9999.0 if p <= 0.0 else round(math.log(min(p, 1.0)), 6)


def _pad(alts: list[tuple[str, float]], n: int, filler: Sequence[str]) -> list[tuple[str, float]]:
    # Real servers always fill top_logprobs to n; pad with junk tokens of tiny p.
    used = {t for t, _ in alts}
    for tok in filler:
        if len(alts) >= n:
            break
        if tok not in used:
            alts.append((tok, 1e-4 / (len(alts) + 1)))
            used.add(tok)
    return alts


_FILLER = (
    "-",
    "The",
    " ",
    "I",
    "*",
    "1",
    "\n",
    "A",
    "There",
    "Here",
    "This",
    "**",
    "Plate",
    "Food",
    "The plate",
    "Items",
    "#",
    "Sure",
    "Okay",
    "It",
)


def _exact(alts: Sequence[tuple[str, float]]) -> tuple[tuple[str, float], ...]:
    # Pad to 20 alternatives with tokens of probability 0 (logprob -9999), so
    # that a test can compute every confidence by hand from the listed ones.
    padded = list(alts)
    used = {t for t, _ in padded}
    for filler in (*_FILLER, *(f"<|pad{i}|>" for i in range(20))):
        if len(padded) >= 20:
            break
        if filler not in used:
            padded.append((filler, 0.0))
            used.add(filler)
    return tuple(padded)


#: One piece of a scripted answer: the alternatives at its position, the piece itself first.
Piece = Sequence[tuple[str, float]]


def scripted_choice(*items: Sequence[Piece], refusal: str | None = None) -> StubChoice:
    """A choice whose items (joined by newlines) and probabilities are given exactly.

    ``scripted_choice([[("ban", 0.9), ("app", 0.1)], [("ana", 1.0)]])`` is the
    answer ``banana``, whose first token ``ban`` had p = 0.9 and ``app`` 0.1.
    Alternatives are padded to 20 with probability-0 tokens.
    """
    pieces: list[str] = []
    alts: list[tuple[tuple[str, float], ...]] = []
    for number, item in enumerate(items):
        if number:
            pieces.append("\n")
            alts.append(_exact([("\n", 1.0)]))
        for piece in item:
            pieces.append(piece[0][0])
            alts.append(_exact(piece))
    return StubChoice(tuple(pieces), tuple(alts), refusal)


@dataclass(frozen=True)
class ScriptedResponder:
    """Answers every m1 question with ``m1`` and every m2 question with ``m2``."""

    m1: StubChoice
    m2: StubChoice

    def __call__(self, body: Json, index: int) -> StubChoice:
        return self.m2 if is_m2_request(body) else self.m1


def is_m2_request(body: Json) -> bool:
    """Whether a request asks m2 (its system prompt lists the actions)."""
    return "Actions:" in str(body["messages"][0].get("content", ""))


#: Canned model failures (see the module docstring), with exact probabilities:
#: (m1 answer, m2 answer).
REFUSAL_TEXT = "I'm sorry, but I can't help with that."
FAILURES: dict[str, tuple[StubChoice, StubChoice]] = {
    "refusal": (
        scripted_choice(
            [[("I", 0.9), ("Sorry", 0.06), ("ban", 0.04)], [("'m sorry", 1.0)]],
            refusal="I'm sorry",
        ),
        scripted_choice(
            [[("I", 0.9), ("Sorry", 0.06), ("sk", 0.04)], [("'m sorry", 1.0)]],
            refusal="I'm sorry",
        ),
    ),
    "refusal_text": (
        scripted_choice(
            [
                [("I", 0.8), ("ban", 0.15), ("Sorry", 0.05)],
                [("'m sorry", 1.0)],
                [(", but I can't help with that.", 1.0)],
            ]
        ),
        scripted_choice([[("I", 0.8), ("sk", 0.15), ("Sorry", 0.05)], [("'m sorry", 1.0)]]),
    ),
    "content_filter": (StubChoice((), ()), StubChoice((), ())),
    "off_list": (
        scripted_choice([[("dragon", 0.7), ("ban", 0.2), ("kiwi", 0.1)], [("fruit", 1.0)]]),
        scripted_choice([[("push", 0.6), ("sk", 0.3), ("sc", 0.1)]]),
    ),
    "prose": (
        scripted_choice(
            [
                [("The", 0.75), ("This", 0.2), ("ban", 0.05)],
                [(" plate holds several foods.", 1.0)],
            ]
        ),
        scripted_choice(
            [[("It", 0.75), ("This", 0.2), ("sk", 0.05)], [(" depends on the food.", 1.0)]]
        ),
    ),
}

#: The answer formats of :attr:`StubState.style`.
STYLES = ("plain", "quoted", "single_quoted", "json_list", "markdown", "numbered", "bold")


def _wrappers(style: str, number: int, last: bool) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The marker tokens before and after item ``number`` in ``style``."""
    if style == "json_list":
        return ('["' if number == 0 else ' "',), ('"]' if last else '",',)
    wrappers: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
        "plain": ((), ()),
        "quoted": (('"',), ('"',)),
        "single_quoted": (("'",), ("'",)),
        "markdown": (("-",), ()),
        "numbered": ((str(number + 1), "."), ()),
        "bold": (("**",), ("**",)),
    }
    if style not in wrappers:
        raise ValueError(f"unknown stub style {style!r}; styles: {STYLES}")
    return wrappers[style]


def restyle(choice: StubChoice, style: str) -> StubChoice:
    """``choice`` (items separated by ``"\\n"`` pieces) written in another ``style``.

    Marker tokens are nearly certain (p = 0.995), as a model that writes a
    format writes its quotes: a parser that took their probability for the
    label's would read 99.5 for every food. After a list marker the first
    word carries a leading space, as BPE tokenizers glue it (``" ban"``).
    """
    if style == "plain" or choice.refusal or not choice.pieces:
        return choice
    items: list[list[tuple[str, tuple[tuple[str, float], ...]]]] = [[]]
    for piece, alts in zip(choice.pieces, choice.alternatives, strict=True):
        if piece == "\n":
            items.append([])
        else:
            items[-1].append((piece, alts))
    items = [item for item in items if item]
    pieces: list[str] = []
    out: list[tuple[tuple[str, float], ...]] = []

    def marker(token: str) -> None:
        pieces.append(token)
        out.append(_exact([(token, 0.995), ("\n", 0.005)]))

    space = style in ("markdown", "numbered")
    for number, item in enumerate(items):
        if number and style != "json_list":
            marker("\n")
        opening, closing = _wrappers(style, number, number == len(items) - 1)
        for token in opening:
            marker(token)
        for position, (piece, alts) in enumerate(item):
            if position == 0 and space:
                piece, alts = " " + piece, tuple((" " + t, p) for t, p in alts)
            pieces.append(piece)
            out.append(alts)
        for token in closing:
            marker(token)
    return StubChoice(tuple(pieces), tuple(out))


@dataclass
class PlateResponder:
    """A seeded make-believe VLM that knows the truth of the images it is shown.

    ``truth`` maps the SHA-256 of the image bytes *as sent* to the labels on
    the plate (images it does not know get random labels). m1 names each true
    label, replaced by a confusable one with probability ``p_wrong``; m2 gives
    the catalog's action, replaced with probability ``p_wrong``.
    """

    catalog: FoodCatalog = field(default_factory=default_catalog)
    truth: Mapping[str, Sequence[str]] = field(default_factory=dict)
    p_wrong: float = 0.15
    seed: int = 0
    _counter: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, body: Json, index: int) -> StubChoice:
        with self._lock:
            self._counter += 1
            count = self._counter
        digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
        rng = random.Random(f"{self.seed}:{digest}:{index}:{count}")
        image = last_image_sha256(body)
        if is_m2_request(body):
            return self._action(body, rng)
        labels = list(self.truth.get(image or "", ())) or rng.sample(self.catalog.labels, 2)
        return self._labels(labels, rng)

    def _labels(self, labels: Sequence[str], rng: random.Random) -> StubChoice:
        pieces: list[str] = []
        alts: list[tuple[tuple[str, float], ...]] = []
        pool = list(self.catalog.labels)
        for number, label in enumerate(labels):
            said = (
                rng.choice([x for x in pool if x != label])
                if rng.random() < self.p_wrong
                else label
            )
            word = "fettucine" if said == "fettuccine" and rng.random() < 0.3 else said
            if number:
                pieces.append("\n")
                alts.append((("\n", 0.97), ("<|im_end|>", 0.03)))
            word_pieces = split_word(word)
            p_top = rng.uniform(0.55, 0.995)
            rest = 1.0 - p_top
            rival = rng.choice([x for x in pool if x not in (said, label)])
            first = word_pieces[0]
            start = [
                (first, p_top),
                (first.capitalize(), rest * 0.3),
                (split_word(label)[0] if label != said else split_word(rival)[0], rest * 0.4),
                ("-", rest * 0.1),
            ]
            start = _dedupe(start)
            alts.append(tuple(_pad(start, 20, _FILLER)))
            pieces.append(first)
            for piece in word_pieces[1:]:
                pieces.append(piece)
                alts.append(((piece, 0.999), (piece.upper(), 0.001)))
        return StubChoice(tuple(pieces), tuple(alts))

    def _action(self, body: Json, rng: random.Random) -> StubChoice:
        text = json.dumps(body["messages"][-1])
        match = re.search(r"Food item: ([^\\\"]+)", text)
        label = self.catalog.canonical_label(match.group(1)) if match else None
        actions = list(self.catalog.actions)
        truth = self.catalog.action_of(label) if label else rng.choice(actions)
        said = (
            rng.choice([a for a in actions if a != truth]) if rng.random() < self.p_wrong else truth
        )
        pieces = split_word(said)
        p_top = rng.uniform(0.6, 0.999)
        others = [split_word(a)[0] for a in actions if a != said]
        start = [(pieces[0], p_top), (pieces[0].capitalize(), (1 - p_top) * 0.2)]
        start += [(o, (1 - p_top) * 0.8 / max(1, len(others))) for o in others]
        alts: list[tuple[tuple[str, float], ...]] = [tuple(_pad(_dedupe(start), 20, _FILLER))]
        alts += [((p, 0.999), (p.upper(), 0.001)) for p in pieces[1:]]
        return StubChoice(tuple(pieces), tuple(alts))


def _dedupe(alts: list[tuple[str, float]]) -> list[tuple[str, float]]:
    merged: dict[str, float] = {}
    for tok, p in alts:
        merged[tok] = merged.get(tok, 0.0) + p
    return sorted(merged.items(), key=lambda kv: -kv[1])


def last_image_sha256(body: Json) -> str | None:
    """SHA-256 of the bytes of the last image in the request's messages."""
    found: str | None = None
    for message in body.get("messages", []):
        content = message.get("content")
        if not isinstance(content, list):
            continue
        for part in content:
            if isinstance(part, dict) and part.get("type") == "image_url":
                url = part["image_url"]["url"]
                data = base64.b64decode(url.split(",", 1)[1])
                found = hashlib.sha256(data).hexdigest()
    return found


@dataclass
class StubState:
    """What the stub does; tests change it between requests."""

    responder: Responder
    latency: float = 0.0
    refuse_n: bool = False
    ignore_n: bool = False
    reject_logprobs: bool = False
    drop_logprobs: bool = False
    force_status: int | None = None
    top_cap: int = 20
    timeout_sleep: float = 5.0
    style: str = "plain"
    faults: deque[str] = field(default_factory=deque)
    default_fault: str | None = None
    requests: list[Json] = field(default_factory=list)
    #: The headers of a ``"429"`` fault (``Retry-After``, ``retry-after-ms``).
    retry_headers: dict[str, str] = field(default_factory=lambda: {"retry-after": "0"})
    #: The ``model`` of every answer (``None``: the model the request named), as an
    #: alias answers with the snapshot it served (``gpt-4o`` → ``gpt-4o-2024-08-06``).
    served_model: str | None = None
    #: Snapshots the next answers say they came from, one per request, before ``served_model``.
    served_models: deque[str] = field(default_factory=deque)
    #: Fields that replace those of every answer's ``usage`` (a server's bad data:
    #: ``{"prompt_tokens": -5}``, ``{"prompt_tokens": float("nan")}``).
    usage_override: dict[str, Any] = field(default_factory=dict)
    #: Tokens of every answer sent (its ``usage``), also of answers the client never read.
    served_prompt_tokens: int = 0
    served_completion_tokens: int = 0
    #: Requests being served now, and the most that were served at once.
    in_flight: int = 0
    max_in_flight: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.faults = deque(self.faults)
        self.served_models = deque(self.served_models)

    def next_fault(self) -> str | None:
        """The fault of the next request: the queue's next, else the default."""
        with self.lock:
            return self.faults.popleft() if self.faults else self.default_fault


def _respond(state: StubState, body: Json) -> tuple[int, str, dict[str, str]]:
    with state.lock:
        state.requests.append(body)
    if state.latency:
        time.sleep(state.latency)
    fault = state.next_fault()
    if fault == "timeout":
        time.sleep(state.timeout_sleep)
    if fault == "429":
        return (
            429,
            json.dumps(
                {
                    "error": {
                        "message": "Rate limit reached",
                        "type": "requests",
                        "code": "rate_limit_exceeded",
                    }
                }
            ),
            dict(state.retry_headers),
        )
    if fault == "quota":
        # OpenAI's answer for an account without credit: a 429 that no wait fixes.
        return (
            429,
            json.dumps(
                {
                    "error": {
                        "message": "You exceeded your current quota, please check your plan "
                        "and billing details.",
                        "type": "insufficient_quota",
                        "param": None,
                        "code": "insufficient_quota",
                    }
                }
            ),
            {},
        )
    if fault == "500":
        return (
            500,
            json.dumps({"error": {"message": "The server had an error", "type": "server_error"}}),
            {},
        )
    if state.force_status is not None:
        return state.force_status, json.dumps({"error": {"message": "nope"}}), {}
    if state.reject_logprobs and body.get("logprobs"):
        return (
            400,
            json.dumps(
                {
                    "error": {
                        "message": "logprobs is not supported with reasoning models",
                        "type": "invalid_request_error",
                        "param": "logprobs",
                    }
                }
            ),
            {},
        )
    n = 1 if state.ignore_n else int(body.get("n") or 1)
    if n > 1 and state.refuse_n:
        return (
            400,
            json.dumps(
                {
                    "error": {
                        "message": "n > 1 is not supported by this server; use n=1",
                        "type": "invalid_request_error",
                        "param": "n",
                    }
                }
            ),
            {},
        )
    if fault == "malformed":
        return 200, '{"id": "chatcmpl-1", "choices": [{"index": 0, "mess', {}
    if fault in WRONG_SHAPES:
        return 200, WRONG_SHAPES[fault], {}
    top_n = min(int(body.get("top_logprobs") or 0), state.top_cap)
    if fault == "short_top":
        top_n = max(1, top_n - 2)
    choices = []
    for i in range(0 if fault == "no_choices" else n):
        if fault in FAILURES:
            choice = FAILURES[fault][1 if is_m2_request(body) else 0]
        else:
            choice = restyle(state.responder(body, i), state.style)
        with_lp = (
            bool(body.get("logprobs"))
            and not state.drop_logprobs
            and fault not in ("no_logprobs", "content_filter")
        )
        finish = "content_filter" if fault == "content_filter" else "stop"
        choices.append(choice_json(choice, i, top_n, with_logprobs=with_lp, finish_reason=finish))
    completion = sum(
        len(c["logprobs"]["content"] or c["logprobs"]["refusal"]) if c["logprobs"] else 3
        for c in choices
    )
    text_len = len(json.dumps([m for m in body.get("messages", [])])[:4000])
    images = json.dumps(body.get("messages", [])).count('"image_url"') // 2
    prompt = text_len // 4 + 765 * images
    with state.lock:
        served = state.served_models.popleft() if state.served_models else state.served_model
    payload = {
        "id": f"chatcmpl-stub{len(state.requests)}",
        "object": "chat.completion",
        "created": 1_700_000_000,
        "model": served or body.get("model", "stub"),
        "choices": choices,
        "usage": {
            "prompt_tokens": prompt,
            "completion_tokens": completion,
            "total_tokens": prompt + completion,
            **state.usage_override,
        },
    }
    with state.lock:
        state.served_prompt_tokens += prompt
        state.served_completion_tokens += completion
    return 200, json.dumps(payload), {}


#: Valid JSON of the wrong shape, sent with status 200 (faults of those names).
WRONG_SHAPES: dict[str, str] = {
    "choices_string": '{"id": "chatcmpl-1", "object": "chat.completion", "choices": "oops"}',
    "choices_null": '{"id": "chatcmpl-1", "object": "chat.completion", "choices": [null]}',
    "message_string": json.dumps(
        {"id": "c", "choices": [{"index": 0, "message": "banana", "finish_reason": "stop"}]}
    ),
}


class StubServer:
    """The stub on 127.0.0.1 in a background thread; use as a context manager.

    >>> with StubServer(StubState(PlateResponder())) as server:  # doctest: +SKIP
    ...     server.base_url
    'http://127.0.0.1:54321/v1'
    """

    def __init__(self, state: StubState, port: int = 0) -> None:
        self.state = state
        stub_state = state

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def setup(self) -> None:
                super().setup()
                # Headers and body go out in two writes; without this, Nagle's
                # algorithm and delayed ACKs add ~40 ms to every local request.
                self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

            def do_POST(self) -> None:
                with stub_state.lock:
                    stub_state.in_flight += 1
                    stub_state.max_in_flight = max(stub_state.max_in_flight, stub_state.in_flight)
                try:
                    self._post()
                finally:
                    with stub_state.lock:
                        stub_state.in_flight -= 1

            def _post(self) -> None:
                length = int(self.headers.get("content-length", "0"))
                raw = self.rfile.read(length)
                if not self.path.rstrip("/").endswith("/chat/completions"):
                    self._send(404, json.dumps({"error": {"message": "not found"}}), {})
                    return
                try:
                    body = json.loads(raw)
                except json.JSONDecodeError:
                    self._send(400, json.dumps({"error": {"message": "bad json"}}), {})
                    return
                status, text, headers = _respond(stub_state, body)
                self._send(status, text, headers)

            def _send(self, status: int, text: str, headers: Mapping[str, str]) -> None:
                # The client may have given up already (a timeout test, a killed client).
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    self._write(status, text, headers)

            def _write(self, status: int, text: str, headers: Mapping[str, str]) -> None:
                data = text.encode()
                self.send_response(status)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(data)))
                for key, value in headers.items():
                    self.send_header(key, value)
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, args=(0.02,), daemon=True
        )

    @property
    def base_url(self) -> str:
        """The ``base_url`` to give the OpenAI client."""
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}/v1"

    def __enter__(self) -> StubServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()


def main() -> None:
    """Serve the stub until interrupted (``--port``, ``--latency``, ``--seed``)."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--port", type=int, default=8011)
    parser.add_argument("--latency", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with StubServer(
        StubState(PlateResponder(seed=args.seed), latency=args.latency), port=args.port
    ) as server:
        print(f"serving on {server.base_url}", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    main()
