"""Real-model answer formats over the real SDK and a local server: quoted, bracketed,
markdown answers read at their first content token; refusals and off-list answers kept
as wrong answers; a systematic format problem stopped before the budget goes.

Confidences are computed by hand from the probabilities the scripted server sends
(the confidence is exp(logprob) · 100 = p · 100, two decimals).
"""

from __future__ import annotations

import json
import sqlite3
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import pytest

from biteask.backends.cache import ResponseCache
from biteask.backends.openai import AnswerFormatError, QuotaExhausted, encode_image
from biteask.outputs import ModuleOutput
from chat_server import (
    STYLES,
    ScriptedResponder,
    StubServer,
    StubState,
    scripted_choice,
)
from openai_testkit import backend, make_png

# m1 answers "banana\nbrownie". At "ban": ban 0.90 (logprob -0.105360516), Ban 0.04
# (also banana: merged 0.94 → 94.00), app 0.06 (only apple starts so → 6.00). At
# "brown": brown 0.80 (logprob -0.223143551 → 80.00); "b" starts banana, brownie,
# broccoli, blueberry… (undecidable → other 20.00).
M1 = scripted_choice(
    [[("ban", 0.90), ("app", 0.06), ("Ban", 0.04)], [("ana", 1.0)]],
    [[("brown", 0.80), ("b", 0.20)], [("ie", 1.0)]],
)
M1_EXPECTED = [[("banana", 94.0), ("apple", 6.0)], [("brownie", 80.0), ("other", 20.0)]]
# m2 answers "skewer": sk 0.90 → 90.00, sc 0.10 (only scoop) → 10.00.
M2 = scripted_choice([[("sk", 0.90), ("sc", 0.10)], [("ewer", 1.0)]])
M2_EXPECTED = [("skewer", 90.0), ("scoop", 10.0)]


def ranked(outputs: tuple[ModuleOutput, ...]) -> list[list[tuple[str, float]]]:
    return [[(c.token, c.confidence) for c in o.candidates] for o in outputs]


@pytest.fixture
def plate(tmp_path: Path) -> Path:
    return make_png(tmp_path / "plate.png")


@pytest.fixture
def scripted() -> Iterator[StubServer]:
    with StubServer(StubState(ScriptedResponder(M1, M2))) as server:
        yield server


def ids(n: int) -> list[str]:
    return [f"simulation/{t}" for t in range(n)]


@pytest.mark.parametrize("style", STYLES)
def test_every_format_is_read_at_the_first_content_token(plate: Path, style: str) -> None:
    with StubServer(StubState(ScriptedResponder(M1, M2), style=style)) as server:
        b = backend(server)
        m1 = b.detect(encode_image(plate), ids(2))
        m2 = b.select(encode_image(plate), "banana", ids(2))
    expected_text = {
        "plain": "banana\nbrownie",
        "quoted": '"banana"\n"brownie"',
        "single_quoted": "'banana'\n'brownie'",
        "json_list": '["banana", "brownie"]',
        "markdown": "- banana\n- brownie",
        "numbered": "1. banana\n2. brownie",
        "bold": "**banana**\n**brownie**",
    }[style]
    for sample in m1.samples.values():
        assert sample.text == expected_text and sample.usable
        # Not 99.50: the quote, bracket or marker token (p = 0.995) says nothing about the food.
        assert ranked(sample.outputs) == M1_EXPECTED
    for sample in m2.samples.values():
        assert ranked(sample.outputs) == [M2_EXPECTED]
    assert not m1.skipped and not m2.skipped and not b.meter.failures


def test_a_quote_glued_to_the_label_is_cut_from_every_alternative(plate: Path) -> None:
    # One token '"ban' (p 0.70, logprob -0.356674944 → 70.00); alternatives '"app' 0.20
    # and '"Ban' 0.10 share the glued quote: apple 20.00, banana 70 + 10 = 80.00.
    glued = scripted_choice([[('"ban', 0.70), ('"app', 0.20), ('"Ban', 0.10)], [('ana"', 1.0)]])
    with StubServer(StubState(ScriptedResponder(glued, M2))) as server:
        sample = backend(server).detect(encode_image(plate), ids(1)).samples["simulation/0"]
    assert ranked(sample.outputs) == [[("banana", 80.0), ("apple", 20.0)]]


@pytest.mark.parametrize(
    ("fault", "failure", "m1_expected", "m2_expected"),
    [
        # Refusal field with tokens: "I" 0.90 + "Sorry" 0.06 name nothing → other 96.00;
        # "ban" 0.04 → banana 4.00 (m2: "sk" 0.04 → skewer 4.00).
        (
            "refusal",
            "refusal",
            [("other", 96.0), ("banana", 4.0)],
            [("other", 96.0), ("skewer", 4.0)],
        ),
        # "I'm sorry…" as text: "I" 0.80 + "Sorry" 0.05 → other 85.00, "ban" 0.15 → 15.00.
        (
            "refusal_text",
            "refusal",
            [("other", 85.0), ("banana", 15.0)],
            [("other", 85.0), ("skewer", 15.0)],
        ),
        # No text and no logprobs at all: the answer is certain, nothing else was on offer.
        ("content_filter", "refusal", [("other", 100.0)], [("other", 100.0)]),
        # m1 "dragonfruit": dragon 0.70 + kiwi 0.10 (outside the vocabulary) → other 80.00,
        # ban 0.20 → banana 20.00. m2 "push": push 0.60 → other 60.00, sk 0.30, sc 0.10.
        (
            "off_list",
            "off_list",
            [("other", 80.0), ("banana", 20.0)],
            [("other", 60.0), ("skewer", 30.0), ("scoop", 10.0)],
        ),
        # A sentence: "The" 0.75 + "This" 0.20 → other 95.00, "ban" 0.05 → banana 5.00.
        (
            "prose",
            "off_list",
            [("other", 95.0), ("banana", 5.0)],
            [("other", 95.0), ("skewer", 5.0)],
        ),
    ],
)
def test_refusals_and_off_list_answers_are_wrong_answers_with_their_confidence(
    plate: Path,
    tmp_path: Path,
    fault: str,
    failure: str,
    m1_expected: list[tuple[str, float]],
    m2_expected: list[tuple[str, float]],
) -> None:
    cache = ResponseCache(tmp_path / "cache.sqlite")
    with StubServer(StubState(ScriptedResponder(M1, M2))) as server:
        b = backend(server, cache)
        image = encode_image(plate)
        b.detect(image, ids(1))  # usable answers first: the format check passes
        b.select(image, "banana", ids(1))
        server.state.faults.extend([fault, fault])
        m1 = b.detect(image, ["simulation/5", "simulation/6"])
        m2 = b.select(image, "banana", ["simulation/5", "simulation/6"])
        calls = len(server.state.requests)
        rerun = backend(server, cache)
        again = rerun.detect(image, ["simulation/5", "simulation/6"])
        assert len(server.state.requests) == calls  # never asked again until "usable"
    assert not m1.skipped and not m2.skipped
    for sample in m1.samples.values():
        assert sample.failure == failure and ranked(sample.outputs) == [m1_expected]
    for sample in m2.samples.values():
        assert sample.failure == failure and ranked(sample.outputs) == [m2_expected]
    assert b.meter.failures[failure] == 4 and sum(b.meter.skipped.values()) == 0
    assert {k: s.outputs for k, s in again.samples.items()} == {
        k: s.outputs for k, s in m1.samples.items()
    }


def test_a_systematic_format_problem_stops_at_the_first_request(plate: Path) -> None:
    with StubServer(StubState(ScriptedResponder(M1, M2), default_fault="prose")) as server:
        b = backend(server)
        with pytest.raises(AnswerFormatError) as info:
            b.detect(encode_image(plate), ids(10))
        assert len(server.state.requests) == 1  # n=10 in one request, all ten unusable
    message = str(info.value)
    # The check decides at the third answer; the other seven of the request are not kept either.
    assert "m1's first 3 answers name no food of the vocabulary" in message
    assert "'The plate holds several foods.'" in message
    assert "Expected: food labels from the vocabulary, one per line" in message
    assert "None of them was recorded." in message
    assert b.meter.samples_fresh == 0 and b.meter.failures.total() == 0


def test_one_answer_per_request_the_check_stops_after_three(plate: Path, tmp_path: Path) -> None:
    cache = ResponseCache(tmp_path / "cache.sqlite")
    state = StubState(ScriptedResponder(M1, M2), refuse_n=True, default_fault="off_list")
    with StubServer(state) as server:
        b = backend(server, cache)
        with pytest.raises(AnswerFormatError) as info:
            b.select(encode_image(plate), "banana", ids(10))
        ns = [r.get("n", 1) for r in server.state.requests]
    # n=10 refused, then single requests one at a time (not 8 at once) until the check fails.
    assert ns == [10, 1, 1, 1]
    assert "m2's first 3 answers name no action of the action space" in str(info.value)
    assert "'push'; 'push'; 'push'" in str(info.value)
    assert "exactly one action of skewer, scoop, twirl" in str(info.value)
    assert len(cache) == 0  # held answers are dropped, never cached


def test_unusable_answers_before_a_usable_one_are_kept(plate: Path) -> None:
    state = StubState(ScriptedResponder(M1, M2), refuse_n=True)
    state.faults.extend(["ok", "off_list", "off_list", "ok"])  # the first is refused (n=4)
    with StubServer(state) as server:
        b = backend(server)
        result = b.detect(encode_image(plate), ids(4))
    assert sorted(result.samples) == ids(4)
    failures = [result.samples[sid].failure for sid in ids(4)]
    assert failures.count("off_list") == 2 and failures.count(None) == 2
    assert b.meter.failures["off_list"] == 2


def test_the_check_counts_across_questions_and_can_be_turned_off(plate: Path) -> None:
    with StubServer(StubState(ScriptedResponder(M1, M2), default_fault="off_list")) as server:
        b = backend(server)
        image = encode_image(plate)
        first = b.detect(image, ids(2))  # 2 unusable: the check cannot tell yet, so kept
        assert [s.failure for s in first.samples.values()] == ["off_list", "off_list"]
        with pytest.raises(AnswerFormatError) as info:
            b.detect(image, ["simulation/2"])
        assert "2 of them were recorded (as 'other') before the check could tell" in str(info.value)
        off = backend(server, format_check=0).detect(image, ids(5))
    assert len(off.samples) == 5


def test_insufficient_quota_stops_at_once_with_the_servers_message(plate: Path) -> None:
    with StubServer(StubState(ScriptedResponder(M1, M2), faults=deque(["quota"]))) as server:
        b = backend(server, max_retries=5)
        with pytest.raises(QuotaExhausted) as info:
            b.detect(encode_image(plate), ids(1))
        assert len(server.state.requests) == 1 and b.meter.retries == 0
    message = str(info.value)
    assert "HTTP 429 insufficient_quota: You exceeded your current quota" in message
    assert "not retried" in message


def test_cached_answers_the_old_parser_misread_are_asked_again(plate: Path, tmp_path: Path) -> None:
    path = tmp_path / "cache.sqlite"
    with StubServer(StubState(ScriptedResponder(M1, M2), style="quoted")) as server:
        backend(server, ResponseCache(path)).detect(encode_image(plate), ids(1))
        # Make the entry look like one written before parser version 2: no version,
        # and the quote's 99.50 as banana's confidence.
        db = sqlite3.connect(path)
        (raw,) = db.execute("SELECT value FROM answers").fetchone()
        old = json.loads(raw)
        del old["parser"], old["failure"]
        old["outputs"] = [[{"token": "banana", "confidence": 99.5}]]
        db.execute("UPDATE answers SET value = ?", (json.dumps(old),))
        db.commit()
        db.close()
        rerun = backend(server, ResponseCache(path)).detect(encode_image(plate), ids(1))
        assert len(server.state.requests) == 2  # asked again, not read from the cache
    assert ranked(rerun.samples["simulation/0"].outputs) == M1_EXPECTED
    # A plain old answer parsed the same then: it is still read from the cache.
    with StubServer(StubState(ScriptedResponder(M1, M2))) as server:
        cache = ResponseCache(tmp_path / "plain.sqlite")
        backend(server, cache).detect(encode_image(plate), ids(1))
        db = sqlite3.connect(tmp_path / "plain.sqlite")
        (raw,) = db.execute("SELECT value FROM answers").fetchone()
        old = json.loads(raw)
        del old["parser"]
        db.execute("UPDATE answers SET value = ?", (json.dumps(old),))
        db.commit()
        db.close()
        backend(server, ResponseCache(tmp_path / "plain.sqlite")).detect(
            encode_image(plate), ids(1)
        )
        assert len(server.state.requests) == 1
