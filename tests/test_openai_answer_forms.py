"""Answers that name a label inside other words: a JSON key, "Label: yes", a remark in
brackets, markup tags. Each is read at the label's first token, with that token's
alternatives (hand-worked below); refusals and off-list answers stay ``other``."""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.backends.openai import Sample, encode_image
from biteask.outputs import ModuleOutput
from chat_server import Piece, ScriptedResponder, StubServer, StubState, scripted_choice
from openai_testkit import backend, make_png

# At the label's first token: "ban" 0.70, "app" 0.30 (only apple starts so) →
# banana 70.00, apple 30.00. Tokens around it (braces, quotes, tags, the value)
# are certain (p = 1.0) and must not be read as the label's confidence.
BANANA: list[Piece] = [[("ban", 0.70), ("app", 0.30)], [("ana", 1.0)]]
BANANA_EXPECTED = [("banana", 70.0), ("apple", 30.0)]
# m2: "sk" 0.80, "sc" 0.20 (only scoop) → skewer 80.00, scoop 20.00.
SKEWER: list[Piece] = [[("sk", 0.80), ("sc", 0.20)], [("ewer", 1.0)]]
SKEWER_EXPECTED = [("skewer", 80.0), ("scoop", 20.0)]


def certain(*tokens: str) -> list[Piece]:
    return [[(token, 1.0)] for token in tokens]


def forms(label: list[Piece]) -> dict[str, list[Piece]]:
    return {
        "json_key": [*certain('{"'), *label, *certain('":', " true", "}")],
        "key_yes": [*label, *certain(":", " yes")],
        "remark": [*label, *certain(" (", "sl", "iced", ")")],
        "tags": [*certain("<", "answer", ">"), *label, *certain("</", "answer", ">")],
    }


def ranked(outputs: tuple[ModuleOutput, ...]) -> list[list[tuple[str, float]]]:
    return [[(c.token, c.confidence) for c in o.candidates] for o in outputs]


def ask(tmp_path: Path, m1: list[Piece], m2: list[Piece]) -> tuple[Sample, Sample]:
    plate = encode_image(make_png(tmp_path / "plate.png"))
    responder = ScriptedResponder(scripted_choice(m1), scripted_choice(m2))
    with StubServer(StubState(responder)) as server:
        b = backend(server, format_check=0)
        detected = b.detect(plate, ["simulation/0"]).samples["simulation/0"]
        selected = b.select(plate, "banana", ["simulation/0"]).samples["simulation/0"]
    return detected, selected


@pytest.mark.parametrize("form", ["json_key", "key_yes", "remark", "tags"])
def test_a_label_inside_other_words_is_read_at_its_first_token(tmp_path: Path, form: str) -> None:
    m1, m2 = ask(tmp_path, forms(BANANA)[form], forms(SKEWER)[form])
    assert m1.failure is None and ranked(m1.outputs) == [BANANA_EXPECTED]
    assert m2.failure is None and ranked(m2.outputs) == [SKEWER_EXPECTED]
    assert (
        m1.text
        == {
            "json_key": '{"banana": true}',
            "key_yes": "banana: yes",
            "remark": "banana (sliced)",
            "tags": "<answer>banana</answer>",
        }[form]
    )


@pytest.mark.parametrize(
    ("m1", "failure", "expected"),
    [
        # A key the value says is absent names nothing: the first visible token '{"'
        # (p 1.0) names no food → other 100.00.
        ([*certain('{"'), *BANANA, *certain('":', " false", "}")], "off_list", [("other", 100.0)]),
        # Off the list with a remark: "dragon" 0.90 names nothing, "ban" 0.10 → banana.
        (
            [[("dragon", 0.90), ("ban", 0.10)], *certain(" fruit", " (", "sliced", ")")],
            "off_list",
            [("other", 90.0), ("banana", 10.0)],
        ),
        # Tags around a food outside the vocabulary.
        (
            [*certain("<", "answer", ">"), [("kiwi", 0.6), ("ban", 0.4)], *certain("</answer>")],
            "off_list",
            [("other", 60.0), ("banana", 40.0)],
        ),
        # A refusal in tags is a refusal: "I" 0.95 names nothing, "ban" 0.05.
        (
            [*certain("<answer>"), [("I", 0.95), ("ban", 0.05)], *certain("'m sorry")],
            "refusal",
            [("other", 95.0), ("banana", 5.0)],
        ),
    ],
)
def test_off_list_answers_and_refusals_stay_other(
    tmp_path: Path, m1: list[Piece], failure: str, expected: list[tuple[str, float]]
) -> None:
    detected, _ = ask(tmp_path, m1, SKEWER)
    assert detected.failure == failure
    assert ranked(detected.outputs) == [expected]


BROWNIE: list[Piece] = [[("brown", 0.90), ("ban", 0.10)], [("ie", 1.0)]]
BROWNIE_EXPECTED = [("brownie", 90.0), ("banana", 10.0)]
SCOOP: list[Piece] = [[("sc", 0.60), ("sk", 0.40)], [("oop", 1.0)]]


def tagged(tag: str, *labels: list[Piece], between: str = "") -> list[Piece]:
    pieces: list[Piece] = []
    for number, label in enumerate(labels):
        if number and between:
            pieces.extend(certain(between))
        pieces.extend([*certain("<", tag, ">"), *label, *certain("</", tag, ">")])
    return pieces


@pytest.mark.parametrize("between", ["", " "])
def test_adjacent_tags_are_one_item_each(tmp_path: Path, between: str) -> None:
    # m1: two tags name two foods, as two lines do; m2 has one decision: the first tag's.
    m1, m2 = ask(
        tmp_path,
        tagged("food", BANANA, BROWNIE, between=between),
        tagged("action", SKEWER, SCOOP, between=between),
    )
    assert m1.text == f"<food>banana</food>{between}<food>brownie</food>"
    assert m1.failure is None and ranked(m1.outputs) == [BANANA_EXPECTED, BROWNIE_EXPECTED]
    assert m2.failure is None and ranked(m2.outputs) == [SKEWER_EXPECTED]


def test_a_repeated_tag_is_dropped_like_a_repeated_line(tmp_path: Path) -> None:
    m1, _ = ask(tmp_path, tagged("food", BANANA, BANANA), SKEWER)
    assert ranked(m1.outputs) == [BANANA_EXPECTED] and m1.dropped == ("banana",)


@pytest.mark.parametrize(
    ("entry", "asked_again"),
    [
        ({"text": "<food>banana</food><food>brownie</food>", "failure": "off_list"}, True),
        ({"text": "apple\n<food>kiwi</food><food>pea</food>", "dropped": ["kiwi</food><f"]}, True),
        ({"text": "<answer>banana</answer>", "failure": None}, False),
        ({"text": "<answer>kiwi</answer>.", "failure": "off_list"}, False),
        ({"text": "dragon fruit", "failure": "off_list"}, False),
    ],
)
def test_cached_answers_version_3_misread_for_adjacent_tags_are_asked_again(
    entry: dict[str, object], asked_again: bool
) -> None:
    from biteask.backends.openai.samples import PARSER_VERSION, misread

    assert misread({"parser": 3, **entry}) is asked_again
    assert not misread({"parser": PARSER_VERSION, **entry})
