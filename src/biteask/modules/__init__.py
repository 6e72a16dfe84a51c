"""The paper's two modules as prompts and answer parsers: m1 FoodDetector, m2 ActionSelector.

Nothing here talks to a server. The package holds the prompts
(:mod:`biteask.modules.prompts`, built from the :class:`~biteask.spec.Module`
specs) and the answer reader (:mod:`biteask.modules.parsing`). A module
builds the chat messages for one question and turns one answer — the
``choices[i].logprobs.content`` list of a chat completion — into a :class:`ParsedAnswer`: ranked
:class:`~biteask.outputs.ModuleOutput` objects, and whether the model named
anything from its list at all.

Answer formats (what the prompts ask for):

* **m1** names the food items on the plate, **one label per line**, lower case,
  only labels from the given vocabulary, no numbering or other text. The
  parser is lenient: commas and semicolons also separate items; quotes,
  brackets, backticks, list and markdown markers (``-``, ``*``, ``**``, ``•``,
  ``1.``) around a label, a lead-in ending in a colon (``Foods: banana``) and
  trailing full stops are ignored, so ``["banana", "brownie"]``, ``'banana'``
  and ``- **banana**`` read as the labels they quote. A closing markup tag
  also ends an item, so adjacent tags ``<food>banana</food><food>brownie</food>``
  name two items, as two lines would.
* Several answers where one is asked are read as several lines are: for m1
  each is an item (one ranked list each, repeats dropped); for **m2**, which
  has exactly one decision, the first one counts, as the first line of a
  multi-line m2 answer does.
* **m2** answers **one word**, the action, from the given action space.

From tokens to candidates (Section II-A):

1. The answer text is rebuilt from the tokens (from their ``bytes`` where
   given, so split UTF-8 is rebuilt correctly) and split into items.
2. For each item, the token holding the first letter of its label — its
   first *content* token, after any quote, bracket or list marker — is the
   decision point; its ``top_logprobs`` are the alternatives the model
   weighed there. (The token of an opening quote is nearly certain, 99 %,
   whatever the label: its probability says nothing about the food.)
3. The sampled token maps to the label the whole item spells out
   (``"m" "ashed" " potatoes"`` → ``mashed potatoes``), through
   :meth:`~biteask.foods.FoodCatalog.canonical_label` (aliases, spelling
   variants such as *fettucine*, plurals, capitals, spaces).
4. Every other alternative is only the first piece of some answer, so it
   maps to a label by its text: first as a whole word (``" Bananas"`` →
   ``banana``); else, if exactly one label or alias *starts with* the piece
   (``"fett"`` → ``fettuccine``, ``"Straw"`` → ``strawberry``), to that
   label. A piece that starts several labels (``"m"``: mashed potatoes,
   meatball, mango) or none (``"-"``, ``"The"``) cannot be decided from one
   token and goes to the token ``other``.
5. Alternatives that map to the same token are merged by summing their
   probabilities; confidences are ``round(exp(log p) * 100, 2)``
   (:func:`~biteask.outputs.confidence_from_logprob`), ranked best first.

m2 does the same with the action space and
:meth:`~biteask.foods.FoodCatalog.canonical_action` (``"Sk"`` → ``skewer``).

**Model failures are answers.** A refusal ("I'm sorry, …", or the API's
``refusal`` field) and an answer that names nothing from the list (a food
outside the vocabulary, a sentence, ``push`` for m2) are what the model did,
so they are parsed like any answer and come out as the token ``other`` with
the confidence of their first content token (:attr:`ParsedAnswer.failure`
says which). Skipping and re-asking them would drop real m1/m2 failures and
make the model look better than it is. Only answers that cannot be read at
all — no token logprobs, fewer ``top_logprobs`` than asked, a token without
a numeric logprob — raise :class:`AnswerProblem`, so that the caller can
skip the sample and ask again.
"""

from __future__ import annotations

from biteask.modules.parsing import (
    OTHER,
    UNSCORED_REFUSAL_CONFIDENCE,
    AnswerProblem,
    FailureKind,
    ParsedAnswer,
    ProblemKind,
    TokenLogprob,
    TokenMapper,
    TopLogprob,
    answer_text,
    is_refusal,
    merge_alternatives,
    parse_action,
    parse_labels,
    token_logprobs,
)
from biteask.modules.prompts import (
    ActionSelector,
    Example,
    FoodDetector,
    Message,
    chat_messages,
)

__all__ = [
    "OTHER",
    "UNSCORED_REFUSAL_CONFIDENCE",
    "ActionSelector",
    "AnswerProblem",
    "Example",
    "FailureKind",
    "FoodDetector",
    "Message",
    "ParsedAnswer",
    "ProblemKind",
    "TokenLogprob",
    "TokenMapper",
    "TopLogprob",
    "answer_text",
    "chat_messages",
    "is_refusal",
    "merge_alternatives",
    "parse_action",
    "parse_labels",
    "token_logprobs",
]
