"""m1/m2 answer parsing: from realistic token logprobs to ranked, merged candidates."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biteask.foods import default_catalog
from biteask.modules import (
    OTHER,
    ActionSelector,
    AnswerProblem,
    Example,
    FoodDetector,
    TokenMapper,
)
from biteask.outputs import ModuleOutput

CATALOG = default_catalog()
DETECTOR = FoodDetector(CATALOG)
SELECTOR = ActionSelector(CATALOG)


def tok(
    token: str, p: float, alts: list[tuple[str, float]] | None = None, with_bytes: bool = True
) -> dict[str, Any]:
    """One entry of ``logprobs.content`` as the API sends it."""
    entry: dict[str, Any] = {
        "token": token,
        "logprob": math.log(p),
        "top_logprobs": [
            {"token": t, "logprob": math.log(q), "bytes": list(t.encode()) if with_bytes else None}
            for t, q in (alts or [(token, p)])
        ],
    }
    if with_bytes:
        entry["bytes"] = list(token.encode())
    return entry


def detect(content: list[Any], refusal: str | None = None) -> tuple[list[ModuleOutput], list[str]]:
    """m1's outputs and dropped items."""
    parsed = DETECTOR.parse(content, refusal)
    return list(parsed.outputs), list(parsed.dropped)


def select(content: list[Any], refusal: str | None = None) -> ModuleOutput:
    """m2's one output."""
    parsed = SELECTOR.parse(content, refusal)
    assert len(parsed.outputs) == 1
    return parsed.outputs[0]


def ranked(output: ModuleOutput) -> list[tuple[str, float]]:
    return [(c.token, c.confidence) for c in output.candidates]


def pad(alts: list[tuple[str, float]], n: int = 5) -> list[tuple[str, float]]:
    junk = ["<|x1|>", "<|x2|>", "<|x3|>", "<|x4|>"]
    return alts + [(junk[i], 1e-6) for i in range(n - len(alts))]


def test_label_split_over_three_tokens_with_ambiguous_and_unique_pieces() -> None:
    content = [
        tok("m", 0.80, [("m", 0.80), ("me", 0.07), ("straw", 0.05), ("M", 0.04), ("-", 0.02)]),
        tok("ashed", 0.99),
        tok(" potatoes", 0.99),
    ]
    outputs, dropped = detect(content)
    # "m" is what the model wrote: "mashed potatoes". "me" starts only "meatball";
    # "M" starts mashed potatoes, meatball, mango… (undecidable) and "-" nothing: both "other".
    assert ranked(outputs[0]) == [
        ("mashed potatoes", 80.0),
        ("meatball", 7.0),
        ("other", 6.0),
        ("strawberry", 5.0),
    ]
    # "str" starts "strawberry" and "string beans" (an alias of green beans): undecidable.
    assert TokenMapper.for_labels(CATALOG).piece("str") is None
    assert dropped == []


def test_spelling_variants_and_capitals_merge_into_one_label() -> None:
    content = [
        tok(
            "fett",
            0.70,
            [("fett", 0.70), ("Fett", 0.10), ("fet", 0.05), ("spag", 0.10), ("ling", 0.03)],
        ),
        tok("uc", 0.9),
        tok("ine", 0.9),  # "fettucine", the catalog's alias
    ]
    outputs, _ = detect(content)
    assert ranked(outputs[0]) == [("fettuccine", 85.0), ("spaghetti", 10.0), ("linguine", 3.0)]


def test_comma_separated_items_with_leading_spaces_and_plurals() -> None:
    content = [
        tok("ban", 0.9, pad([("ban", 0.9), ("Ban", 0.05), ("brown", 0.03)])),
        tok("ana", 0.99),
        tok(",", 0.95),
        tok(
            " Straw",
            0.6,
            pad([(" Straw", 0.6), (" straw", 0.2), (" Rasp", 0.15), (" Blueberries", 0.04)]),
        ),
        tok("berries", 0.99),
    ]
    outputs, _ = detect(content)
    assert [o.top.token for o in outputs] == ["banana", "strawberry"]
    assert ranked(outputs[0])[:2] == [("banana", 95.0), ("brownie", 3.0)]
    assert ranked(outputs[1]) == [
        ("strawberry", 80.0),
        ("raspberry", 15.0),
        ("blueberry", 4.0),
        ("other", 0.0),
    ]


def test_newline_glued_to_the_next_label_and_numbered_lists() -> None:
    content = [
        tok("1", 0.99),
        tok(".", 0.99),
        tok(" chicken", 0.9, pad([(" chicken", 0.9), (" tofu", 0.08)])),
        tok("\nbro", 0.7, pad([("\nbro", 0.7), ("\ncaul", 0.2), ("\n", 0.05)])),
        tok("ccoli", 0.99),
    ]
    outputs, _ = detect(content)
    assert ranked(outputs[0])[:2] == [("chicken", 90.0), ("tofu", 8.0)]
    # The newline in front of the label is stripped from every alternative.
    assert ranked(outputs[1])[:3] == [("broccoli", 70.0), ("cauliflower", 20.0), ("other", 5.0)]


def test_sample_outside_the_top_list_still_counts() -> None:
    # At temperature 1 the sampled token may not be among the top_logprobs.
    content = [
        tok(
            "grape",
            0.02,
            [("cherry", 0.6), ("Cherry", 0.2), ("olive", 0.1), ("-", 0.05), ("plum", 0.03)],
        )
    ]
    outputs, _ = detect(content)
    assert ranked(outputs[0]) == [("cherry", 80.0), ("olive", 10.0), ("other", 8.0), ("grape", 2.0)]


def test_bytes_rebuild_split_utf8_and_unknown_tokens_go_to_other() -> None:
    alts = [("lett", 0.55), ("\\xe2\\x80", 0.3), ("jal", 0.1), ("1", 0.03), ("*", 0.02)]
    content = [tok("lett", 0.55, alts), tok("uce", 0.99)]
    # A partial UTF-8 token: its `token` is an escape, its bytes do not decode alone.
    content[0]["top_logprobs"][1]["bytes"] = [0xE2, 0x80]
    outputs, _ = detect(content)
    assert ranked(outputs[0]) == [("lettuce", 55.0), ("other", 45.0)]


def test_an_item_whose_best_candidate_is_other_is_dropped() -> None:
    # The model wrote "lettuce", but most of the mass at that token names no food.
    content = [
        tok("lett", 0.2, [("lett", 0.2), ("I", 0.5), ("The", 0.2), ("x", 0.05), ("y", 0.05)]),
        tok("uce", 0.99),
        tok("\n", 0.99),
        tok("rice", 0.9, pad([("rice", 0.9)])),
    ]
    outputs, dropped = detect(content)
    assert [o.top.token for o in outputs] == ["rice"]
    assert dropped == ["lettuce"]


def test_items_outside_the_vocabulary_and_repeats_are_dropped() -> None:
    content = [
        tok("brown", 0.9, pad([("brown", 0.9)])),
        tok("ie", 0.99),
        tok("\n", 0.99),
        tok("chocolate", 0.9, pad([("chocolate", 0.9)])),
        tok(" sauce", 0.99),
        tok("\n", 0.99),
        tok("Brown", 0.9, pad([("Brown", 0.9)])),
        tok("ies", 0.99),
    ]
    outputs, dropped = detect(content)
    assert [o.top.token for o in outputs] == ["brownie"]
    assert dropped == ["chocolate sauce", "Brownies"]


@pytest.mark.parametrize(
    "text", ["I'm sorry, but I can't help with that.", "I cannot identify food in this image."]
)
def test_refusals_are_wrong_answers_with_their_confidence(text: str) -> None:
    # p("I…") = 0.9, p("ban") = 0.1: the refusal is `other` at 90.00, and what the
    # model weighed instead at that position stays a candidate (banana 10.00).
    parsed = DETECTOR.parse([tok(text, 0.9, pad([(text, 0.9), ("ban", 0.1)]))])
    assert parsed.failure == "refusal" and not parsed.usable
    assert [ranked(o) for o in parsed.outputs] == [[("other", 90.0), ("banana", 10.0)]]
    # The API's refusal field, with the refusal's tokens: p("x") = 0.9 → other 90.00.
    parsed = SELECTOR.parse([tok("x", 0.9, pad([("x", 0.9)], 3))], refusal="no")
    assert parsed.failure == "refusal" and ranked(parsed.outputs[0]) == [("other", 90.0)]
    # A refusal without any token (the content filter): the answer is known, its
    # probability is not, so it counts as certain.
    parsed = SELECTOR.parse([], refusal="the content filter stopped the answer")
    assert parsed.failure == "refusal" and ranked(parsed.outputs[0]) == [("other", 100.0)]


def test_an_answer_naming_no_label_is_off_list_and_short_top_logprobs_are_problems() -> None:
    # "Plate of food": p("Plate") = 0.9 → other 90.00 (nothing of the vocabulary).
    parsed = DETECTOR.parse(
        [tok("Plate", 0.9, pad([("Plate", 0.9)])), tok(" of", 0.9), tok(" food", 0.9)]
    )
    assert parsed.failure == "off_list" and parsed.text == "Plate of food"
    assert [ranked(o) for o in parsed.outputs] == [[("other", 90.0)]]
    with pytest.raises(AnswerProblem) as info:
        detect([tok("banana", 0.9, [("banana", 0.9), ("Banana", 0.05)])])
    assert info.value.kind == "short_top_logprobs"
    assert "2 top_logprobs, 5 were asked" in info.value.detail
    with pytest.raises(AnswerProblem) as info:
        detect([])
    assert info.value.kind == "no_logprobs"


def test_m2_actions_from_pieces() -> None:
    content = [tok("sk", 0.9, [("sk", 0.9), ("sc", 0.05), ("Sk", 0.03)]), tok("ewer", 0.99)]
    assert ranked(select(content)) == [("skewer", 93.0), ("scoop", 5.0)]
    # "s" starts skewer and scoop: undecidable, so "other".
    content = [tok("tw", 0.6, [("tw", 0.6), ("s", 0.3), ("Tw", 0.1)]), tok("irl", 0.99)]
    assert ranked(select(content)) == [("twirl", 70.0), ("other", 30.0)]
    content = [tok(" Scooping", 0.8, [(" Scooping", 0.8), (" sk", 0.15), ("push", 0.05)])]
    assert ranked(select(content)) == [("scoop", 80.0), ("skewer", 15.0), ("other", 5.0)]


def test_m2_a_wrong_word_and_a_sentence_are_both_wrong_answers() -> None:
    parsed = SELECTOR.parse([tok("push", 0.7, [("push", 0.7), ("sc", 0.2), ("sk", 0.1)])])
    assert parsed.failure == "off_list"
    assert ranked(parsed.outputs[0]) == [("other", 70.0), ("scoop", 20.0), ("skewer", 10.0)]
    # A sentence is what the model answered too: `other` at its first token, p("It") = 0.7.
    parsed = SELECTOR.parse(
        [
            tok("It", 0.7, [("It", 0.7), ("sc", 0.2), ("sk", 0.1)]),
            tok(" depends on the", 0.9),
            tok(" fork", 0.9),
        ]
    )
    assert parsed.failure == "off_list"
    assert ranked(parsed.outputs[0]) == [("other", 70.0), ("scoop", 20.0), ("skewer", 10.0)]


def test_sdk_objects_parse_like_dicts() -> None:
    from openai.types.chat.chat_completion_token_logprob import ChatCompletionTokenLogprob

    entries = [
        ChatCompletionTokenLogprob.model_validate(
            tok("sk", 0.9, [("sk", 0.9), ("sc", 0.06), ("tw", 0.04)])
        ),
        ChatCompletionTokenLogprob.model_validate(tok("ewer", 0.99)),
    ]
    assert ranked(select(entries)) == [("skewer", 90.0), ("scoop", 6.0), ("twirl", 4.0)]


def test_prompts_list_the_vocabulary_and_in_context_examples() -> None:
    examples = (Example("data:image/png;base64,AAA", "banana\nbrownie"),)
    detector = FoodDetector(CATALOG, examples)
    messages = detector.messages("data:image/png;base64,BBB")
    assert [m["role"] for m in messages] == ["system", "user", "assistant", "user"]
    assert "mashed potatoes" in messages[0]["content"]
    assert "one label per line" in messages[0]["content"]
    assert messages[2]["content"] == "banana\nbrownie"
    assert messages[-1]["content"][1]["image_url"]["url"] == "data:image/png;base64,BBB"
    m2 = ActionSelector(CATALOG, (Example("data:x", "twirl", "spaghetti"),)).messages(
        "data:y", "oatmeal"
    )
    assert "skewer, scoop, twirl" in m2[0]["content"]
    assert m2[1]["content"][0]["text"].startswith("Food item: spaghetti")
    assert m2[-1]["content"][0]["text"].startswith("Food item: oatmeal")
    assert SELECTOR.n_top == 3


@settings(max_examples=60, deadline=None)
@given(
    label=st.sampled_from(CATALOG.labels),
    space=st.booleans(),
    capital=st.booleans(),
    plural=st.booleans(),
)
def test_any_catalog_label_spelled_loosely_maps_back(
    label: str, space: bool, capital: bool, plural: bool
) -> None:
    text = label + ("s" if plural and not label.endswith("s") else "")
    text = (" " if space else "") + (text.capitalize() if capital else text)
    assert TokenMapper.for_labels(CATALOG).whole(text) == label


@settings(max_examples=60, deadline=None)
@given(
    labelled=st.lists(st.floats(0.35, 1.0), min_size=3, max_size=3),
    junk=st.lists(st.floats(0.001, 0.3), min_size=2, max_size=2),
)
def test_merged_confidences_add_up_to_the_probability_mass(
    labelled: list[float], junk: list[float]
) -> None:
    probs = labelled + junk  # banana's spellings outweigh the rest: banana stays the label
    total = sum(probs)
    norm = [p / total * 0.999 for p in probs]
    alts = list(zip(["banana", "Banana", " bananas", "str", "-"], norm, strict=True))
    out, _ = detect([tok("banana", norm[0], alts)])
    conf = dict(ranked(out[0]))
    assert set(conf) <= {"banana", "strawberry", OTHER}
    assert conf["banana"] == pytest.approx((norm[0] + norm[1] + norm[2]) * 100, abs=0.01)
    assert sum(conf.values()) == pytest.approx(99.9, abs=0.03)
