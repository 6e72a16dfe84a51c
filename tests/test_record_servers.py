"""`biteask record` against servers that answer in ways the happy path does not: a wrong
--model on a recording without its state file, a second name (symlink) for a recording
in use, and valid JSON of the wrong shape."""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from biteask.backends.openai import DEFAULT_PRICES, Spend, price_of
from biteask.backends.openai.pricing import cost_usd
from biteask.backends.openai.shape import shape_problem
from biteask.cli import record as cli_record
from biteask.errors import BiteaskInputError
from biteask.record import RecordState, companion
from biteask.record.lines import read_recording
from chat_server import WRONG_SHAPES, StubServer
from openai_testkit import run_record, start_recorder, stub, three_plates, truth_of

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SMALL = ["-T", "1", "--batch", "2", "--test-dish", "pasta"]


@pytest.fixture
def plates(tmp_path: Path) -> Path:
    return three_plates(tmp_path)


@pytest.fixture
def server(plates: Path) -> Iterator[StubServer]:
    with stub(truth_of(plates), seed=9) as running:
        yield running


def test_a_wrong_model_writes_no_state_and_the_right_one_resumes(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL, "--max-calls", "3")[0] == cli_record.EXIT_BUDGET
    state = companion(out, ".state.json")
    state.unlink()  # a recording without its state file (an older biteask, a copy)
    before, calls = out.read_bytes(), len(server.state.requests)
    code, output = run_record(server, plates, out, *SMALL, "--model", "gpt-4o-mini")
    assert code == cli_record.EXIT_BAD_INPUT, output
    assert "was recorded with openai model 'gpt-4o', not openai model 'gpt-4o-mini'" in output
    assert "resume it with --model gpt-4o" in output
    assert not state.exists() and out.read_bytes() == before
    assert len(server.state.requests) == calls
    code, output = run_record(server, plates, out, *SMALL)
    assert code == 0, output


def test_a_symlink_to_a_recording_in_use_is_refused(plates: Path, tmp_path: Path) -> None:
    real = tmp_path / "rec.jsonl"
    link = tmp_path / "link.jsonl"
    link.symlink_to(real)
    options = ("-T", "2", "--batch", "3", "--max-n", "1", "--concurrency", "1")
    with stub(truth_of(plates), seed=3, latency=0.05) as srv:
        first = start_recorder(plates, real, srv.base_url, *options, "--test-dish", "pasta")
        first.wait_until(lambda: real.exists() and real.read_bytes().count(b"\n") >= 4, 0.01)
        assert first.process.poll() is None, "the first recorder finished too early"
        code, output = run_record(srv, plates, link, *options, "--test-dish", "pasta")
        assert code == cli_record.EXIT_BAD_INPUT, output
        assert f"another `biteask record` (pid {first.process.pid})" in output
        first.kill()
        code, output = run_record(srv, plates, link, *options, "--test-dish", "pasta")
    assert code == 0, output
    samples = read_recording(real)  # each sample once: a repeat is refused
    assert len({s.key for s in samples}) == len(samples)
    # One state file, the real recording's: what the first run spent is counted on.
    assert companion(real, ".state.json").exists()
    assert not companion(link, ".state.json").exists()


@pytest.mark.parametrize("shape", sorted(WRONG_SHAPES))
def test_valid_json_of_the_wrong_shape_skips_its_samples(
    server: StubServer, plates: Path, tmp_path: Path, shape: str
) -> None:
    server.state.default_fault = shape
    out = tmp_path / "rec.jsonl"
    code, output = run_record(server, plates, out, *SMALL)
    assert code == cli_record.EXIT_INCOMPLETE, output
    assert "Traceback" not in output
    assert "skipped: malformed_body" in output
    # Each request was tried 1 + --retries 2 times, then its samples were skipped.
    assert len(server.state.requests) % 3 == 0
    server.state.default_fault = None
    code, output = run_record(server, plates, out, *SMALL)
    assert code == 0, output


def snapshots(out: Path) -> list[str | None]:
    return [s.served_model for s in read_recording(out)]


def test_the_served_snapshot_is_recorded_on_every_line(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    server.state.served_model = "gpt-4o-2024-08-06"  # what an alias answers with
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL)[0] == 0
    assert set(snapshots(out)) == {"gpt-4o-2024-08-06"}
    line = json.loads(out.read_text(encoding="utf-8").splitlines()[0])
    assert list(line).index("served_model") == list(line).index("model") + 1


def test_older_lines_without_a_snapshot_keep_their_bytes(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL, "--max-calls", "2")[0] == cli_record.EXIT_BUDGET
    lines = out.read_text(encoding="utf-8").splitlines(keepends=True)
    old = [json.dumps({k: v for k, v in json.loads(t).items() if k != "served_model"}) + "\n"
           for t in lines]  # fmt: skip
    out.write_text("".join(old), encoding="utf-8")
    samples = read_recording(out)
    assert {s.served_model for s in samples} == {None}
    assert [s.to_line() for s in samples] == old
    code, output = run_record(server, plates, out, *SMALL)  # resumed: new lines say it
    assert code == 0, output
    assert set(snapshots(out)[len(old) :]) == {"gpt-4o"}


def test_resuming_on_a_new_snapshot_is_refused(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    server.state.served_model = "gpt-4o-2024-08-06"
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL, "--max-calls", "2")[0] == cli_record.EXIT_BUDGET
    before = out.read_bytes()
    server.state.served_model = "gpt-4o-2024-11-20"  # the alias moved
    code, output = run_record(server, plates, out, *SMALL)
    assert code == cli_record.EXIT_BAD_INPUT, output
    assert (
        f"now serves model 'gpt-4o-2024-11-20', but the lines of {out} came from "
        "'gpt-4o-2024-08-06'" in output
    )
    assert "record the new one into another file (--out)" in output
    assert out.read_bytes() == before  # the new snapshot's answers are not used


def test_a_snapshot_change_mid_run_stops_before_its_answers_are_used(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    server.state.served_models = deque(["gpt-4o-2024-08-06"] * 3)
    server.state.served_model = "gpt-4o-2024-11-20"  # from the fourth request on
    out = tmp_path / "rec.jsonl"
    code, output = run_record(server, plates, out, *SMALL, "--concurrency", "1")
    assert code == cli_record.EXIT_BAD_INPUT, output
    assert "now serves model 'gpt-4o-2024-11-20', but this run's first answer came from" in output
    assert len(server.state.requests) == 4
    assert snapshots(out) and set(snapshots(out)) == {"gpt-4o-2024-08-06"}


def test_sigkills_never_leave_less_spent_than_the_server_served(
    plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    price = price_of("gpt-4o", DEFAULT_PRICES)
    options = (*SMALL, "--max-n", "1")
    # Slow answers: at every kill some requests are in flight, and the server still
    # answers them (and counts their tokens) after the recorder is gone.
    with stub(truth_of(plates), seed=5, latency=0.3) as srv:
        seen = 0
        for kill in range(3):
            recorder = start_recorder(plates, out, srv.base_url, *options)
            wanted = seen + 2
            recorder.wait_until(
                lambda: srv.state.in_flight >= 1 and len(srv.state.requests) >= wanted  # noqa: B023
            )
            assert recorder.process.poll() is None, f"kill {kill}: the recorder finished first"
            recorder.kill()
            wait_for(lambda: srv.state.in_flight == 0)
            seen = len(srv.state.requests)
            spent = spent_of(out)
            served = (srv.state.served_prompt_tokens, srv.state.served_completion_tokens)
            assert spent.prompt_tokens >= served[0] and spent.completion_tokens >= served[1]
            assert spent.cost_usd >= cost_usd(price, *served) - 1e-9
        code, output = run_record(srv, plates, out, *options)
        assert code == 0, output
        spent = spent_of(out)
        assert spent.prompt_tokens >= srv.state.served_prompt_tokens
        assert spent.completion_tokens >= srv.state.served_completion_tokens


def spent_of(out: Path) -> Spend:
    state = RecordState.load(companion(out, ".state.json"))
    assert state is not None
    return state.spent


def wait_for(condition: Callable[[], bool], seconds: float = 60.0) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "the condition never held"
        time.sleep(0.01)


def test_a_recording_of_two_snapshots_is_refused(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    server.state.served_model = "gpt-4o-2024-08-06"
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL, "--max-calls", "2")[0] == cli_record.EXIT_BUDGET
    lines = out.read_text(encoding="utf-8").splitlines(keepends=True)
    lines[-1] = lines[-1].replace("gpt-4o-2024-08-06", "gpt-4o-2024-11-20")
    out.write_text("".join(lines), encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        read_recording(out)
    assert str(info.value) == (
        f"{out}:{len(lines)}: was answered by model snapshot 'gpt-4o-2024-11-20', but line 1 "
        "by 'gpt-4o-2024-08-06'; a recording holds the answers of one snapshot"
    )
    code, output = run_record(server, plates, out, *SMALL)  # nor is it resumed
    assert code == cli_record.EXIT_BAD_INPUT
    assert (
        "holds answers of two model snapshots, 'gpt-4o-2024-08-06' and 'gpt-4o-2024-11-20'"
        in output
    )


def test_the_shape_check_names_the_field_and_lets_extra_fields_through() -> None:
    assert shape_problem(json.loads(WRONG_SHAPES["choices_null"])) == (
        "choices.0: Input should be a valid dictionary or instance of _Choice (got None)"
    )
    assert shape_problem({"choices": "oops"}) == (
        "choices: Input should be a valid list (got 'oops')"
    )
    lenient = {  # fields biteask does not read, content as parts, no usage
        "choices": [{"index": "0", "message": {"content": [{"type": "text"}]}, "extra": 1}],
        "system_fingerprint": "fp",
    }
    assert shape_problem(lenient) is None
