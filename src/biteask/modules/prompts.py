"""The chat messages of one question to m1 or m2, built from the :class:`~biteask.spec.Module` spec.

The system instructions and the question text come from the spec
(:attr:`~biteask.spec.Module.prompt`, :attr:`~biteask.spec.Module.question`),
so every layer asks a module the same way; in-context examples go before the
question as earlier user/assistant turns, each with its image.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from biteask.foods import FoodCatalog
from biteask.modules.parsing import ParsedAnswer, TokenMapper, parse_action, parse_labels
from biteask.spec import M1, M2, Module

#: One chat message as the API takes it.
Message = dict[str, Any]


@dataclass(frozen=True, slots=True)
class Example:
    """An in-context example: an image (as a data URL) and the answer the model should give.

    For m2, ``label`` is the food item the example asks about.
    """

    image_url: str
    answer: str
    label: str | None = None


def _user(text: str, image_url: str) -> Message:
    return {
        "role": "user",
        "content": [
            {"type": "text", "text": text},
            {"type": "image_url", "image_url": {"url": image_url}},
        ],
    }


def chat_messages(
    module: Module,
    catalog: FoodCatalog,
    examples: Sequence[Example],
    image_url: str,
    upstream: str | None = None,
) -> list[Message]:
    """The messages asking ``module`` about one plate image (after the in-context examples).

    ``upstream`` is what the module is told from upstream (m2: the food
    label); an m2 example's own label is its ``label`` ("" when it has none).
    """
    messages: list[Message] = [{"role": "system", "content": module.prompt(catalog)}]
    for example in examples:
        told = (example.label or "") if module.upstream is not None else None
        messages.append(_user(module.question(told), example.image_url))
        messages.append({"role": "assistant", "content": example.answer})
    messages.append(_user(module.question(upstream), image_url))
    return messages


@dataclass(frozen=True)
class FoodDetector:
    """m1: names the food items on a plate image, from a fixed label vocabulary."""

    catalog: FoodCatalog
    examples: tuple[Example, ...] = ()
    top_logprobs: int = 5

    #: The module spec this asks.
    module = M1

    @property
    def n_top(self) -> int:
        """How many alternatives to ask for at each token."""
        return self.top_logprobs

    @property
    def mapper(self) -> TokenMapper:
        """How tokens map to labels."""
        return TokenMapper.for_labels(self.catalog)

    @property
    def expected_format(self) -> str:
        """What an answer should look like, for error messages."""
        return (
            "food labels from the vocabulary, one per line (e.g. 'banana\\nbrownie'; quotes, "
            "brackets and list markers around them are fine)"
        )

    @property
    def names_nothing(self) -> str:
        """What an unusable answer fails to name, for error messages."""
        return "no food of the vocabulary"

    def instructions(self) -> str:
        """The system prompt: task, vocabulary and answer format (:func:`M1.prompt`)."""
        return M1.prompt(self.catalog)

    def messages(self, image_url: str) -> list[Message]:
        """Chat messages asking m1 about one plate image (after the in-context examples)."""
        return chat_messages(M1, self.catalog, self.examples, image_url)

    def parse(self, content: Iterable[Any], refusal: str | None = None) -> ParsedAnswer:
        """Ranked label candidates, one output per item named (see :func:`parse_labels`)."""
        return parse_labels(content, refusal, self.mapper, self.top_logprobs)


@dataclass(frozen=True)
class ActionSelector:
    """m2: picks the high-level action that acquires a named food item."""

    catalog: FoodCatalog
    examples: tuple[Example, ...] = ()
    top_logprobs: int | None = None

    #: The module spec this asks.
    module = M2

    @property
    def n_top(self) -> int:
        """How many alternatives to ask for: |A_h| unless set."""
        return self.top_logprobs if self.top_logprobs is not None else len(self.catalog.actions)

    @property
    def mapper(self) -> TokenMapper:
        """How tokens map to actions."""
        return TokenMapper.for_actions(self.catalog)

    @property
    def expected_format(self) -> str:
        """What an answer should look like, for error messages."""
        return f"exactly one action of {', '.join(self.catalog.actions)} (e.g. 'skewer')"

    @property
    def names_nothing(self) -> str:
        """What an unusable answer fails to name, for error messages."""
        return "no action of the action space"

    def instructions(self) -> str:
        """The system prompt: task, action space and answer format (:func:`M2.prompt`)."""
        return M2.prompt(self.catalog)

    @staticmethod
    def question(label: str) -> str:
        """The user question for one food label (:func:`M2.question`)."""
        return M2.question(label)

    def messages(self, image_url: str, label: str) -> list[Message]:
        """Chat messages asking m2 about ``label`` on one plate image."""
        return chat_messages(M2, self.catalog, self.examples, image_url, label)

    def parse(self, content: Iterable[Any], refusal: str | None = None) -> ParsedAnswer:
        """Ranked action candidates, exactly one output (see :func:`parse_action`)."""
        return parse_action(content, refusal, self.mapper, self.n_top)
