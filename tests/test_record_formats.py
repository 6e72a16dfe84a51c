"""`biteask record` on answers a real chat-completions server gives: quoted, bracketed,
single-quoted; refusals and off-list answers; a format that never parses; no quota.

Confidences are computed by hand: the server sends probabilities p, the recording
holds p · 100 with two decimals.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from biteask import cli as main_cli
from biteask.cli import record as cli_record
from biteask.foods import default_catalog
from biteask.record.lines import read_recording
from chat_server import (
    FAILURES,
    PlateResponder,
    ScriptedResponder,
    StubChoice,
    StubServer,
    StubState,
    is_m2_request,
    last_image_sha256,
    scripted_choice,
)
from openai_testkit import run_record, three_plates, truth_of

# m1 says "banana" with ban 0.90 (logprob -0.105360516 → 90.00) and chicken's
# first piece "chick" 0.10 (→ chicken 10.00); m2 says "skewer", sk 0.85, sc 0.15.
M1 = scripted_choice([[("ban", 0.90), ("chick", 0.10)], [("ana", 1.0)]])
M2 = scripted_choice([[("sk", 0.85), ("sc", 0.15)], [("ewer", 1.0)]])
SMALL = ["-T", "1", "--batch", "2", "--test-dish", "pasta"]


@pytest.fixture
def plates(tmp_path: Path) -> Path:
    return three_plates(tmp_path)


@pytest.fixture
def server(plates: Path) -> Iterator[StubServer]:
    with StubServer(StubState(PlateResponder(default_catalog(), truth_of(plates), seed=5))) as s:
        yield s


@pytest.mark.parametrize("style", ["quoted", "json_list", "single_quoted", "markdown", "bold"])
def test_wrapped_answers_record_the_labels_confidence(
    plates: Path, tmp_path: Path, style: str
) -> None:
    out = tmp_path / "rec.jsonl"
    with StubServer(StubState(ScriptedResponder(M1, M2), style=style)) as server:
        code, output = run_record(server, plates, out, *SMALL)
        calls = len(server.state.requests)
    assert code == 0 and "complete." in output, output
    samples = read_recording(out)
    m1 = [s for s in samples if s.module == "m1"]
    m2 = [s for s in samples if s.module == "m2"]
    assert m1 and m2
    for s in m1:
        # Not 99.50, the probability of the quote/bracket/marker token.
        assert [(c.token, c.confidence) for c in s.outputs[0]] == [
            ("banana", 90.0),
            ("chicken", 10.0),
        ]
    for s in m2:
        assert [(c.token, c.confidence) for c in s.outputs[0]] == [
            ("skewer", 85.0),
            ("scoop", 15.0),
        ]
    # One m1 request per image (3 samples each) and one m2 request per image and label:
    # nothing was skipped and asked again.
    m2_questions = {(s.instance.split("#")[0], s.input_label) for s in m2}
    assert calls == 3 + len(m2_questions)


def test_a_format_that_never_parses_stops_before_the_budget_goes(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    server.state.default_fault = "prose"
    code, output = run_record(server, plates, out, *SMALL, "--max-calls", "100")
    assert code == 1, output
    assert len(server.state.requests) == 1  # the first m1 request (n=3) tells
    assert "m1's first 3 answers name no food of the vocabulary" in output
    assert "The model answered: 'The plate holds several foods.'" in output
    assert "Expected: food labels from the vocabulary, one per line" in output
    assert out.read_text() == ""  # nothing of them was recorded


def test_an_m2_format_problem_stops_after_m1_is_recorded(plates: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec.jsonl"
    sentence = scripted_choice([[("It", 0.75), ("sk", 0.25)], [(" depends.", 1.0)]])
    with StubServer(StubState(ScriptedResponder(M1, sentence))) as server:
        code, output = run_record(server, plates, out, *SMALL)
        calls = len(server.state.requests)
    assert code == 1 and "m2's first 3 answers name no action of the action space" in output
    assert "'It depends.'" in output and "exactly one action of skewer, scoop, twirl" in output
    assert calls == 2  # m1 of the first image, then m2's first question (n=3)
    assert {s.module for s in read_recording(out)} == {"m1"}


def test_off_list_answers_and_refusals_are_recorded_as_other_and_replay(
    plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    plate = PlateResponder(default_catalog(), truth_of(plates), seed=5)
    second = list(truth_of(plates))[1]  # digests in manifest order

    def responder(body: dict[str, Any], index: int) -> StubChoice:
        # On the second plate m1 names a food outside the vocabulary, and m2 refuses
        # to say how to pick up "banana"; everything else is the usual make-believe VLM.
        if last_image_sha256(body) == second:
            if not is_m2_request(body):
                return FAILURES["off_list"][0]
            if "Food item: banana" in json.dumps(body["messages"][-1]):
                return FAILURES["refusal"][1]
        return plate(body, index)

    with StubServer(StubState(responder)) as server:
        code, output = run_record(server, plates, out, *SMALL)
        assert code == 0 and "complete." in output, output
        # Never asked again: a rerun costs nothing.
        calls = len(server.state.requests)
        code, again = run_record(server, plates, out, *SMALL)
        assert code == 0 and " 0 calls" in again and len(server.state.requests) == calls
    # dessert/2.png: 3 m1 samples off the list; m2 on banana (its truth): 3 refusals.
    assert "model failures kept as 'other': off_list × 3, refusal × 3" in output
    samples = read_recording(out)
    m1 = [s for s in samples if s.module == "m1" and s.instance == "dessert/2.png#banana"]
    assert len(m1) == 3  # calibration 0, simulation 0 and 1
    for s in m1:
        # dragon 0.70 + kiwi 0.10 name no food of the vocabulary: other 80.00; ban 0.20.
        assert [(c.token, c.confidence) for c in s.outputs[0]] == [
            ("other", 80.0),
            ("banana", 20.0),
        ]
    refused = [
        s
        for s in samples
        if s.module == "m2" and s.instance == "dessert/2.png#banana" and s.input_label == "banana"
    ]
    # "I" 0.90 + "Sorry" 0.06 → other 96.00; "sk" 0.04 → skewer 4.00.
    assert len(refused) == 3
    assert all(
        [(c.token, c.confidence) for c in s.outputs[0]] == [("other", 96.0), ("skewer", 4.0)]
        for s in refused
    )
    # m2 was asked about `other` too, as the replay will ask it.
    assert any(s.module == "m2" and s.input_label == "other" for s in samples)
    report = tmp_path / "report"
    result = CliRunner().invoke(
        main_cli.app,
        [
            "reproduce",
            "--backend",
            f"replay:{out}",
            "--n-batch",
            "2",
            "--max-timesteps",
            "1",
            "--out",
            str(report),
            "--no-plots",
        ],
    )
    assert result.exit_code == 0, result.output


def test_a_resumed_recording_is_not_stopped_by_the_format_check(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    code, _ = run_record(server, plates, out, *SMALL, "--max-calls", "3")
    assert code == cli_record.EXIT_BUDGET
    # From now on every answer is off the list; the recording already shows that the
    # format works, so these are the model's failures, not a format problem.
    server.state.default_fault = "off_list"
    code, output = run_record(server, plates, out, *SMALL)
    assert code == 0 and "model failures kept as 'other': off_list × " in output, output


def test_insufficient_quota_stops_at_once_and_shows_the_message(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    server.state.faults.extend(["ok", "quota"])
    code, output = run_record(server, plates, out, *SMALL, "--retries", "5")
    assert code == 1, output
    assert len(server.state.requests) == 2  # no retry
    assert "HTTP 429 insufficient_quota: You exceeded your current quota" in output
    assert read_recording(out)  # what was answered is kept
