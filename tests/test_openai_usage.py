"""Usage a server reports that cannot be true (negative, NaN, infinite) is bad server data:
the request's reservation stands instead, with one warning, so the saved spend never
drops below what was sent and a resume is never refused for it."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from biteask.backends.openai.meter import BAD_USAGE_NOTE, Ledger, Meter, Spend
from biteask.cli import record as cli_record
from biteask.record import RecordState, companion
from chat_server import StubServer
from openai_testkit import run_record, stub, three_plates, truth_of

SMALL = ["-T", "1", "--batch", "2", "--test-dish", "pasta"]
BOUND = Spend(0, 12_000, 300, 0.0)


@pytest.mark.parametrize(
    ("prompt", "completion"),
    [(-5000, 9), (float("nan"), 9), (800, float("-inf")), (800, -1), ("12", 9), (True, 9)],
)
def test_bad_usage_keeps_the_reservation(prompt: object, completion: object) -> None:
    meter = Meter()
    ledger = Ledger(meter, (1.0, 2.0))
    ledger.charge_call(BOUND)
    share = ledger.book(prompt, completion, 2, BOUND)
    assert (meter.prompt_tokens, meter.completion_tokens) == (12_000, 300)
    assert meter.reserved == Spend()
    assert meter.cost_usd == pytest.approx((12_000 * 1.0 + 300 * 2.0) / 1e6)
    assert share["prompt_tokens"] == 6_000  # each of the 2 choices carries half
    assert meter.notes == [BAD_USAGE_NOTE]


def test_good_usage_still_replaces_the_reservation() -> None:
    meter = Meter()
    ledger = Ledger(meter, None)
    ledger.charge_call(BOUND)
    ledger.book(800, 9.0, 1, BOUND)
    assert (meter.prompt_tokens, meter.completion_tokens, meter.notes) == (800, 9, [])
    ledger.charge_call(BOUND)
    ledger.book(None, None, 1, BOUND)  # fields left out count 0, as no usage at all does
    assert (meter.prompt_tokens, meter.completion_tokens, meter.notes) == (800, 9, [])


@pytest.fixture
def plates(tmp_path: Path) -> Path:
    return three_plates(tmp_path)


@pytest.fixture
def server(plates: Path) -> Iterator[StubServer]:
    with stub(truth_of(plates), seed=9) as running:
        yield running


@pytest.mark.parametrize("bad", [-100_000, float("nan")])
def test_a_server_with_bad_usage_neither_undercounts_nor_blocks_a_resume(
    server: StubServer,
    plates: Path,
    tmp_path: Path,
    bad: float,
    caplog: pytest.LogCaptureFixture,
) -> None:
    server.state.usage_override = {"prompt_tokens": bad}
    out = tmp_path / "rec.jsonl"
    with caplog.at_level(logging.WARNING, logger="biteask.openai"):
        code, output = run_record(server, plates, out, *SMALL, "--max-calls", "3")
    assert code == cli_record.EXIT_BUDGET, output
    warnings = [r for r in caplog.records if r.getMessage() == BAD_USAGE_NOTE]
    assert len(warnings) == 1, "one warning for the run, not one per request"
    assert output.count("cannot be true") == 1
    state = RecordState.load(companion(out, ".state.json"))
    assert state is not None and state.spent.calls == 3
    # Each request counts at its reservation: the image alone reserves 3000 tokens.
    assert state.spent.prompt_tokens >= 3 * 3000
    assert state.spent.cost_usd > 0
    # The resume reads the state file and finishes (a negative spend was refused: exit 2).
    code, output = run_record(server, plates, out, *SMALL)
    assert code == 0, output
