"""Resuming `biteask record`: the same settings or a clear refusal, one recorder per
file, and a budget that holds for the whole recording, across runs and kills."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from biteask.cli import record as cli_record
from biteask.errors import BiteaskInputError
from biteask.record import RecordingBusy, RecordingLock, RecordState, companion
from biteask.record.lines import read_recording
from chat_server import StubServer
from openai_testkit import (
    make_png,
    run_record,
    start_recorder,
    stub,
    three_plates,
    truth_of,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SMALL = ["-T", "1", "--batch", "2", "--test-dish", "pasta"]


@pytest.fixture
def plates(tmp_path: Path) -> Path:
    return three_plates(tmp_path)


@pytest.fixture
def server(plates: Path) -> Iterator[StubServer]:
    with stub(truth_of(plates), seed=9) as running:
        yield running


def state_of(out: Path) -> RecordState:
    state = RecordState.load(companion(out, ".state.json"))
    assert state is not None
    return state


def examples_file(tmp_path: Path) -> Path:
    make_png(tmp_path / "ex.png", color=(1, 2, 3))
    path = tmp_path / "examples.json"
    path.write_text(json.dumps({"m1": [{"file": "ex.png", "answer": "banana"}]}))
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (["--temperature", "0.5"], "--temperature: 1.0 then, 0.5 now"),
        (["--top-logprobs-m1", "8"], "--top-logprobs-m1: 5 then, 8 now"),
        (["--top-logprobs-m2", "2"], "--top-logprobs-m2: 3 then, 2 now"),
        (["--examples", "EXAMPLES"], "the m1 prompt (instructions, vocabulary from --foods"),
        (["--test-dish", "dessert"], "the split of dish 'dessert': calibration then, test now"),
    ],
)
def test_resuming_with_other_settings_is_refused(
    server: StubServer, plates: Path, tmp_path: Path, change: list[str], message: str
) -> None:
    out = tmp_path / "rec.jsonl"
    code, _ = run_record(server, plates, out, *SMALL, "--max-calls", "3")
    assert code == cli_record.EXIT_BUDGET
    before, calls = out.read_bytes(), len(server.state.requests)
    change = [str(examples_file(tmp_path)) if c == "EXAMPLES" else c for c in change]
    code, output = run_record(server, plates, out, *SMALL, *change)
    assert code == cli_record.EXIT_BAD_INPUT, output
    assert "was recorded with other settings" in output and message in output
    assert "record into another file (--out)" in output
    assert out.read_bytes() == before and len(server.state.requests) == calls


def test_the_lines_alone_still_catch_a_changed_prompt_or_split(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL, "--max-calls", "3")[0] == cli_record.EXIT_BUDGET
    companion(out, ".state.json").unlink()  # an older recording, without a state file
    code, output = run_record(
        server, plates, out, "-T", "1", "--batch", "2", "--test-dish", "dessert"
    )
    assert code == cli_record.EXIT_BAD_INPUT
    assert "the split of dish 'dessert': calibration then, test now" in output
    code, output = run_record(
        server, plates, out, *SMALL, "--examples", str(examples_file(tmp_path))
    )
    assert code == cli_record.EXIT_BAD_INPUT and "the m1 prompt" in output
    # Same settings: it resumes, and says that earlier spend is unknown.
    code, output = run_record(server, plates, out, *SMALL)
    assert code == 0 and "has no state file" in output


def test_an_empty_recording_may_start_over_with_other_settings(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    server.state.default_fault = "prose"
    assert run_record(server, plates, out, *SMALL)[0] == cli_record.EXIT_SERVER
    server.state.default_fault = None
    code, output = run_record(server, plates, out, *SMALL, "--temperature", "0.7")
    assert code == 0, output
    assert state_of(out).settings["temperature"] == 0.7
    # The request the format check stopped on still counts for the recording.
    assert state_of(out).spent.calls == len(server.state.requests)


def test_max_calls_covers_the_whole_recording(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    code, output = run_record(server, plates, out, *SMALL, "--max-calls", "4")
    assert code == cli_record.EXIT_BUDGET and len(server.state.requests) == 4
    assert state_of(out).spent.calls == 4
    # The same budget again: already spent, so not one more request.
    code, output = run_record(server, plates, out, *SMALL, "--max-calls", "4")
    assert code == cli_record.EXIT_BUDGET and len(server.state.requests) == 4
    assert "budget reached: 4 calls, 4 of them in earlier runs (--max-calls 4)" in output
    # Two more allowed: exactly two more requests.
    code, output = run_record(server, plates, out, *SMALL, "--max-calls", "6")
    assert code == cli_record.EXIT_BUDGET and len(server.state.requests) == 6
    assert "the whole recording so far: 6 calls" in output
    code, _ = run_record(server, plates, out, *SMALL)
    assert code == 0 and state_of(out).spent.calls == len(server.state.requests)


def test_max_cost_covers_the_whole_recording(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    # At gpt-4o prices one m1 request of these images costs about $0.004: the
    # first run stops after it, and the rerun with the same budget sends nothing.
    code, _ = run_record(server, plates, out, *SMALL, "--max-cost", "0.001")
    assert code == cli_record.EXIT_BUDGET and len(server.state.requests) == 1
    spent = state_of(out).spent
    assert spent.calls == 1 and spent.cost_usd > 0.001 and spent.prompt_tokens > 0
    code, output = run_record(server, plates, out, *SMALL, "--max-cost", "0.001")
    assert code == cli_record.EXIT_BUDGET and len(server.state.requests) == 1
    assert f"budget reached: ${spent.cost_usd:.4f} spent, ${spent.cost_usd:.4f} of it" in output


def test_a_lock_stops_a_second_recorder_and_goes_with_its_process(
    plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    with stub(truth_of(plates), seed=3, latency=0.05) as srv:
        recorder = start_recorder(
            plates,
            out,
            srv.base_url,
            *("-T", "2", "--batch", "3", "--max-n", "1", "--concurrency", "1"),
            *("--test-dish", "pasta"),
        )
        proc = recorder.process
        recorder.wait_until(lambda: out.exists() and out.read_bytes().count(b"\n") >= 4, 0.01)
        assert proc.poll() is None, "the first recorder finished too early"
        code, output = run_record(
            srv, plates, out, "-T", "2", "--batch", "3", "--test-dish", "pasta"
        )
        assert code == cli_record.EXIT_BAD_INPUT
        assert f"another `biteask record` (pid {proc.pid}) is writing this recording" in output
        recorder.kill()  # a crash: nobody unlocks by hand
        code, output = run_record(
            srv, plates, out, "-T", "2", "--batch", "3", "--test-dish", "pasta"
        )
    assert code == 0, output
    samples = read_recording(out)  # each sample once: rejects a repeated key
    assert len({s.key for s in samples}) == len(samples)


def test_the_lock_is_exclusive_within_a_process_too(tmp_path: Path) -> None:
    out = tmp_path / "rec.jsonl"
    with RecordingLock(out):
        with pytest.raises(RecordingBusy) as info:
            RecordingLock(out).acquire()
        assert f"pid {os.getpid()}" in str(info.value)
        assert isinstance(info.value, BiteaskInputError)
    with RecordingLock(out):  # released on exit
        pass


def test_spend_survives_a_kill(plates: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec.jsonl"
    with stub(truth_of(plates), seed=4, latency=0.02) as srv:
        recorder = start_recorder(plates, out, srv.base_url, *SMALL, "--max-n", "1")
        recorder.wait_until(lambda: len(srv.state.requests) >= 12)
        recorder.kill()
        received = len(srv.state.requests)
        spent = state_of(out).spent
        # Counted before each is sent: every request the server saw is in the state
        # (a few more may have been on their way, up to --concurrency 8).
        assert received <= spent.calls <= received + 8
        code, output = run_record(srv, plates, out, *SMALL, "--max-calls", str(spent.calls))
    assert code == cli_record.EXIT_BUDGET and len(srv.state.requests) == received
    assert f"{spent.calls} of them in earlier runs" in output
