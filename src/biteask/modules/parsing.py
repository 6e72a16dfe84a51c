"""From one answer's token logprobs to ranked candidates: the reading of m1 and m2 answers.

See :mod:`biteask.modules` for the answer formats and the steps from tokens
to candidates. :func:`parse_labels` reads an m1 answer (one ranked list per
food item named), :func:`parse_action` an m2 answer (exactly one ranked
list). Nothing here talks to a server.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from biteask.foods import FoodCatalog, normalise_token
from biteask.outputs import Candidate, ModuleOutput, confidence_from_logprob

#: The token alternatives go to when they name no label (or no single label).
OTHER = "other"

ProblemKind = Literal["unparseable", "short_top_logprobs", "no_logprobs"]
#: Why an answer was recorded as ``other``: the model declined, or named nothing from its list.
FailureKind = Literal["refusal", "off_list"]

#: Confidence given to a refusal that arrives without any token logprobs (the
#: API's content filter): the model's answer is known, its probability is not,
#: and nothing else was on offer.
UNSCORED_REFUSAL_CONFIDENCE = 100.0

# Openings of answers that decline the task; such an answer is not a food list.
_REFUSAL = re.compile(
    r"^\s*(i['’]?m sorry|i am sorry|sorry\b|i can(?:['’]?t|not)\b|i am unable|i['’]?m unable|"
    r"unfortunately\b|as an ai\b|i won['’]?t\b)",
    re.IGNORECASE,
)
# What ends an item: a newline, a comma, a semicolon, or a closing markup tag, so that
# adjacent tags ("<food>banana</food><food>brownie</food>") are one item each.
_ITEM_SEPARATORS = re.compile(r"[\n,;]|</[A-Za-z][\w-]*>")
# What may stand in front of a label: white space, quotes, brackets, backticks,
# list and markdown markers ("-", "*", "**", "•", "#", ">", "1.", "2)"), and
# markup tags ("<answer>").
_LEAD = re.compile(r"(?:[\s\"'`*_#>+~\[\](){}“”‘’«»•·-]|\d+[.)](?!\d)|</?[A-Za-z][\w-]*>)*")
# What may follow it: closing quotes and brackets, markers, full stops, closing tags.
_TRAIL = re.compile(r"(?:[\s\"'`*_\[\](){}“”‘’«».!?:;]|</?[A-Za-z][\w-]*>)+$")
# A remark after the label: "banana (sliced)", "banana [ripe]".
_REMARK = re.compile(r"\s*[(\[][^()\[\]]*[)\]]?$")
# A value that says the key before it is absent: '{"banana": false}', "Banana: no".
_ABSENT = re.compile(r"(?:false|no|none|null|0|absent|not present)", re.IGNORECASE)


class AnswerProblem(ValueError):
    """An answer that cannot be read (the caller skips it, counts it and asks again)."""

    def __init__(self, kind: ProblemKind, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind}: {detail}")


@dataclass(frozen=True, slots=True)
class TopLogprob:
    """One alternative the model weighed at a position."""

    token: str
    logprob: float


@dataclass(frozen=True, slots=True)
class TokenLogprob:
    """One generated token with its log-probability and the alternatives at its position."""

    token: str
    logprob: float
    top_logprobs: tuple[TopLogprob, ...] = ()

    @property
    def text(self) -> str:
        """The token's text."""
        return self.token


@dataclass(frozen=True, slots=True)
class ParsedAnswer:
    """One answer read into ranked outputs (m1: one per item named; m2: exactly one).

    ``failure`` is ``None`` when the model named something from its list;
    ``"refusal"`` or ``"off_list"`` when it did not, and ``outputs`` then
    holds one output whose top token is (nearly always) :data:`OTHER`, with
    the confidence of the answer's first content token. ``dropped`` lists m1
    items left out of a usable answer (foods outside the vocabulary, repeats).
    """

    outputs: tuple[ModuleOutput, ...]
    text: str
    dropped: tuple[str, ...] = ()
    failure: FailureKind | None = None

    @property
    def usable(self) -> bool:
        """Whether the answer names something from the module's list."""
        return self.failure is None


def _field(obj: Any, name: str) -> Any:
    return obj.get(name) if isinstance(obj, Mapping) else getattr(obj, name, None)


def _token_text(obj: Any) -> str:
    # `bytes` is the exact UTF-8 of the token; `token` may hold an escaped
    # placeholder for a partial character. Prefer bytes when they decode.
    raw = _field(obj, "bytes")
    if isinstance(raw, list) and raw and all(isinstance(b, int) and 0 <= b < 256 for b in raw):
        try:
            return bytes(raw).decode("utf-8")
        except UnicodeDecodeError:
            pass
    token = _field(obj, "token")
    return token if isinstance(token, str) else ""


def _logprob(obj: Any) -> float:
    value = _field(obj, "logprob")
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise AnswerProblem("unparseable", f"a token has no numeric logprob ({value!r})")
    return min(float(value), 0.0)


def token_logprobs(content: Iterable[Any]) -> list[TokenLogprob]:
    """Convert ``choices[i].logprobs.content`` (SDK objects or dicts) to :class:`TokenLogprob`."""
    tokens: list[TokenLogprob] = []
    for entry in content:
        tops = _field(entry, "top_logprobs") or []
        tokens.append(
            TokenLogprob(
                _token_text(entry),
                _logprob(entry),
                tuple(TopLogprob(_token_text(t), _logprob(t)) for t in tops),
            )
        )
    return tokens


# ------------------------------------------------------------ token mapping ---


@dataclass(frozen=True)
class TokenMapper:
    """Maps a token (a whole answer or its first piece) to a vocabulary entry.

    ``canonical`` maps a whole spelling ("Fettucine", "bananas") to an entry;
    ``spellings`` lists every normalised spelling (entries and aliases) with
    its entry, for prefix matches of first pieces ("fett" → fettuccine).
    """

    canonical: Callable[[str], str | None]
    spellings: Mapping[str, str]
    _prefix_cache: dict[str, str | None] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def for_labels(cls, catalog: FoodCatalog) -> TokenMapper:
        """The mapper of m1: food labels, their aliases and plurals."""
        spellings = {label: label for label in catalog.labels}
        spellings.update(catalog.aliases)
        return cls(catalog.canonical_label, spellings)

    @classmethod
    def for_actions(cls, catalog: FoodCatalog) -> TokenMapper:
        """The mapper of m2: the action space."""
        return cls(catalog.canonical_action, {a: a for a in catalog.actions})

    def whole(self, text: str) -> str | None:
        """The entry a complete answer spells out, or ``None``."""
        norm = normalise_token(text)
        return self.canonical(norm) if norm else None

    def piece(self, text: str) -> str | None:
        """The entry a first piece of an answer leads to, or ``None`` when undecidable."""
        norm = normalise_token(text)
        if not norm:
            return None
        if norm in self._prefix_cache:
            return self._prefix_cache[norm]
        found = self.canonical(norm)
        if found is None:
            # Pieces carry no trailing space, so " green" must match "green beans".
            matches = {
                entry for spelling, entry in self.spellings.items() if spelling.startswith(norm)
            }
            found = matches.pop() if len(matches) == 1 else None
        self._prefix_cache[norm] = found
        return found


def merge_alternatives(
    sampled: TokenLogprob, sampled_entry: str | None, mapper: TokenMapper, skip_prefix: str = ""
) -> ModuleOutput:
    """Ranked candidates from the alternatives at one decision token.

    ``sampled_entry`` is what the sampled token turned out to spell (from the
    whole item); other alternatives are mapped by :meth:`TokenMapper.piece`
    after any quote, bracket or list marker in front of them is removed.
    ``skip_prefix`` is text the sampled token holds before the label starts
    (a newline, a comma or a quote glued to the label); it is removed from
    alternatives that share it.
    """
    probs: dict[str, float] = {}
    seen_sampled = False
    alternatives = list(sampled.top_logprobs)
    if not any(alt.token == sampled.token for alt in alternatives):
        # A sample drawn from outside the top list still counts with its own logprob.
        alternatives.append(TopLogprob(sampled.token, sampled.logprob))
    for alt in alternatives:
        if alt.token == sampled.token and not seen_sampled:
            seen_sampled = True
            entry = sampled_entry
        else:
            text = alt.token
            if skip_prefix and text.startswith(skip_prefix):
                text = text[len(skip_prefix) :]
            entry = mapper.piece(_strip_lead(text))
        key = entry if entry is not None else OTHER
        probs[key] = probs.get(key, 0.0) + math.exp(alt.logprob)
    candidates = [
        Candidate(token, confidence_from_logprob(math.log(min(p, 1.0))))
        for token, p in probs.items()
        if p > 0.0
    ]
    if not candidates:
        raise AnswerProblem("unparseable", "every alternative has probability 0")
    return ModuleOutput.ranked(candidates)


def _strip_lead(text: str) -> str:
    return text[_lead_end(text, 0) :]


def _lead_end(text: str, pos: int) -> int:
    match = _LEAD.match(text, pos)
    return match.end() if match else pos


# ------------------------------------------------------------------- items ---


@dataclass(frozen=True, slots=True)
class _Item:
    text: str  # the label as written: quotes, brackets, markers and lead-ins stripped
    token_index: int  # the token holding its first letter
    skip_prefix: str  # text of that token before the first letter


def _token_at(tokens: Sequence[TokenLogprob], starts: Sequence[int], char: int) -> int:
    return next(i for i, tok in enumerate(tokens) if starts[i] <= char < starts[i] + len(tok.text))


def _items(tokens: Sequence[TokenLogprob], mapper: TokenMapper) -> list[_Item]:
    starts: list[int] = []
    pos = 0
    for tok in tokens:
        starts.append(pos)
        pos += len(tok.text)
    text = "".join(tok.text for tok in tokens)
    items: list[_Item] = []
    for part, part_start in _parts(text):
        found = _item_in(part, mapper)
        if found is None:
            continue
        body, lead = found
        first = part_start + lead
        index = _token_at(tokens, starts, first)
        items.append(_Item(body, index, text[starts[index] : first]))
    return items


def _parts(text: str) -> list[tuple[str, int]]:
    """The pieces of ``text`` between item separators, each with where it starts."""
    parts: list[tuple[str, int]] = []
    start = 0
    for sep in _ITEM_SEPARATORS.finditer(text):
        parts.append((text[start : sep.start()], start))
        start = sep.end()
    parts.append((text[start:], start))
    return parts


def _item_in(part: str, mapper: TokenMapper) -> tuple[str, int] | None:
    """The label one item of an answer writes, and where it starts; ``None`` for none.

    After a colon comes the label of a lead-in ("Foods: banana", '{"foods":
    ["banana"'); when what follows the colon is no entry but what precedes it
    is, the label is the key ('{"banana": true}', "Banana: yes"), unless the
    value says it is absent ('{"banana": false}'). A remark in brackets after
    the label ("banana (sliced)") is left out.
    """
    start = _lead_end(part, 0)
    colon = part.rfind(":")
    if colon < start:
        return _written(part[start:], start, mapper)
    after = _lead_end(part, colon + 1)
    value = _written(part[after:], after, mapper)
    if value is not None and mapper.whole(value[0]) is not None:
        return value
    key = _written(part[start:colon], start, mapper)
    if key is not None and mapper.whole(key[0]) is not None:
        return None if _ABSENT.fullmatch(_TRAIL.sub("", part[after:])) else key
    return value


def _written(text: str, lead: int, mapper: TokenMapper) -> tuple[str, int] | None:
    """``text`` without what may follow a label (and a remark, if that leaves an entry)."""
    body = _TRAIL.sub("", text)
    if not body:
        return None
    if mapper.whole(body) is None:
        shorter = _TRAIL.sub("", _REMARK.sub("", body))
        if shorter and mapper.whole(shorter) is not None:
            return shorter, lead
    return body, lead


def _first_content(tokens: Sequence[TokenLogprob], items: Sequence[_Item]) -> _Item:
    """Where an answer starts: its first item, else its first token with any visible text."""
    if items:
        return items[0]
    index = next((i for i, tok in enumerate(tokens) if tok.text.strip()), 0)
    return _Item(tokens[index].text.strip(), index, "")


def answer_text(tokens: Sequence[TokenLogprob]) -> str:
    """The answer the tokens spell."""
    return "".join(tok.text for tok in tokens)


def is_refusal(text: str, refusal: str | None = None) -> bool:
    """Whether the model declined to answer (the API's ``refusal`` field, or "I'm sorry…")."""
    return bool(refusal) or _REFUSAL.match(_strip_lead(text)) is not None


def _check_top(tok: TokenLogprob, expected: int) -> None:
    if len(tok.top_logprobs) < expected:
        raise AnswerProblem(
            "short_top_logprobs",
            f"token {tok.token!r} has {len(tok.top_logprobs)} top_logprobs, {expected} were asked",
        )


def _failed(
    tokens: Sequence[TokenLogprob],
    items: Sequence[_Item],
    mapper: TokenMapper,
    expected_top: int,
    kind: FailureKind,
    text: str,
) -> ParsedAnswer:
    """A refusal or an off-list answer: the alternatives at its first content token.

    The sampled token counts as :data:`OTHER` (it named nothing usable); the
    other alternatives are mapped as usual, so a model that weighed "banana"
    at 5 % before writing "I'm sorry" still shows banana 5.0.
    """
    start = _first_content(tokens, items)
    tok = tokens[start.token_index]
    _check_top(tok, expected_top)
    output = merge_alternatives(tok, None, mapper, start.skip_prefix)
    return ParsedAnswer((output,), text, failure=kind)


def _unscored_refusal(refusal: str) -> ParsedAnswer:
    output = ModuleOutput((Candidate(OTHER, UNSCORED_REFUSAL_CONFIDENCE),))
    return ParsedAnswer((output,), refusal, failure="refusal")


def _read(content: Iterable[Any], refusal: str | None) -> list[TokenLogprob] | ParsedAnswer:
    tokens = token_logprobs(content)
    if tokens:
        return tokens
    if refusal:
        return _unscored_refusal(refusal)
    raise AnswerProblem("no_logprobs", "the answer carries no token logprobs")


def _read_answer(
    content: Iterable[Any], refusal: str | None, mapper: TokenMapper, top_logprobs: int
) -> tuple[list[TokenLogprob], list[_Item], str] | ParsedAnswer:
    """An answer's tokens, items and text; or its :class:`ParsedAnswer` if it is a refusal.

    What both modules' parsers do first: read the content tokens (a refusal
    without logprobs is unscored), and take a refusal as a model failure.
    """
    tokens = _read(content, refusal)
    if isinstance(tokens, ParsedAnswer):
        return tokens
    text = answer_text(tokens)
    items = _items(tokens, mapper)
    if is_refusal(text, refusal):
        return _failed(tokens, items, mapper, top_logprobs, "refusal", text)
    return tokens, items, text


def parse_labels(
    content: Iterable[Any], refusal: str | None, mapper: TokenMapper, top_logprobs: int
) -> ParsedAnswer:
    """Ranked label candidates, one :class:`ModuleOutput` per item the model named.

    Items whose best candidate is ``other`` (a food outside the vocabulary)
    and repeats of a label already named are left out and listed in
    :attr:`ParsedAnswer.dropped`. A refusal, or an answer that names no label
    of the vocabulary, is a model failure: one output from its first content
    token, top token ``other``. Raises :class:`AnswerProblem` when the answer
    carries no logprobs, or fewer than ``top_logprobs`` at a decision token.
    """
    read = _read_answer(content, refusal, mapper, top_logprobs)
    if isinstance(read, ParsedAnswer):
        return read  # no content tokens, or a refusal
    tokens, items, text = read
    outputs: list[ModuleOutput] = []
    dropped: list[str] = []
    named: set[str] = set()
    for item in items:
        tok = tokens[item.token_index]
        _check_top(tok, top_logprobs)
        output = merge_alternatives(tok, mapper.whole(item.text), mapper, item.skip_prefix)
        if output.top.token == OTHER or output.top.token in named:
            dropped.append(item.text)
            continue
        named.add(output.top.token)
        outputs.append(output)
    if not outputs:
        return _failed(tokens, items, mapper, top_logprobs, "off_list", text)
    return ParsedAnswer(tuple(outputs), text, tuple(dropped))


def parse_action(
    content: Iterable[Any], refusal: str | None, mapper: TokenMapper, top_logprobs: int
) -> ParsedAnswer:
    """Ranked action candidates from one answer (exactly one output).

    The first content token of the first item is the decision point. An
    answer that names no action (``push``, a sentence) or declines is a model
    failure: top token ``other`` with that token's confidence. Raises
    :class:`AnswerProblem` when the answer carries no logprobs or fewer than
    ``top_logprobs``.
    """
    read = _read_answer(content, refusal, mapper, top_logprobs)
    if isinstance(read, ParsedAnswer):
        return read  # no content tokens, or a refusal
    tokens, items, text = read
    if not items:
        return _failed(tokens, items, mapper, top_logprobs, "off_list", text)
    item = items[0]
    tok = tokens[item.token_index]
    _check_top(tok, top_logprobs)
    output = merge_alternatives(tok, mapper.whole(item.text), mapper, item.skip_prefix)
    return ParsedAnswer((output,), text, failure="off_list" if output.top.token == OTHER else None)
