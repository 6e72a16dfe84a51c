"""A server's own wait before a retry: ``retry-after-ms``, ``Retry-After`` in seconds or as
an HTTP date, honoured in full up to ``max_retry_wait``, and a clear stop beyond it."""

from __future__ import annotations

from collections import deque
from datetime import UTC, datetime, timedelta
from email.utils import format_datetime
from pathlib import Path

import pytest

from biteask.backends.openai import OpenAIBackendError, encode_image
from biteask.cli import record as cli_record
from openai_testkit import backend, make_png, run_record, stub, three_plates, truth_of


def waits_after_one_429(tmp_path: Path, headers: dict[str, str]) -> list[float]:
    """The waits the backend chose after one HTTP 429 with ``headers`` (then an answer)."""
    waits: list[float] = []
    with stub(faults=deque(["429"]), retry_headers=headers) as server:
        b = backend(server)
        b.sampler.transport.sleep = waits.append  # what it would sleep, recorded
        result = b.detect(encode_image(make_png(tmp_path / "plate.png")), ["simulation/0"])
        assert set(result.samples) == {"simulation/0"}  # answered after the wait
        assert len(server.state.requests) == 2
    return waits


@pytest.mark.parametrize(
    ("headers", "expected"),
    [
        ({"retry-after-ms": "1500"}, 1.5),
        ({"retry-after": "7"}, 7.0),
        ({"retry-after": "2.5"}, 2.5),
        # Milliseconds first, as the SDK reads them.
        ({"retry-after-ms": "250", "retry-after": "9"}, 0.25),
        # Longer than the backoff cap (backoff_max 0.05 s here): still honoured in full.
        ({"retry-after": "100"}, 100.0),
        # Nothing asked: the backoff (backoff_base 0.01 s · 2⁰).
        ({}, 0.01),
    ],
)
def test_the_servers_wait_is_honoured(
    tmp_path: Path, headers: dict[str, str], expected: float
) -> None:
    assert waits_after_one_429(tmp_path, headers) == [expected]


def test_retry_after_as_an_http_date(tmp_path: Path) -> None:
    when = datetime.now(UTC) + timedelta(seconds=90)
    [wait] = waits_after_one_429(tmp_path, {"retry-after": format_datetime(when, usegmt=True)})
    # The date has whole seconds, and a little time passes before it is read.
    assert 80.0 <= wait <= 90.0


def test_a_wait_longer_than_max_retry_wait_stops_with_the_reason(tmp_path: Path) -> None:
    waits: list[float] = []
    with stub(faults=deque(["429"]), retry_headers={"retry-after": "600"}) as server:
        b = backend(server)  # max_retry_wait: 120 s, as the SDK's own limit
        b.sampler.transport.sleep = waits.append
        with pytest.raises(OpenAIBackendError) as info:
            b.detect(encode_image(make_png(tmp_path / "plate.png")), ["simulation/0"])
        assert len(server.state.requests) == 1
    assert waits == []
    assert "asks to wait 600 s before a retry (Retry-After)" in str(info.value)
    assert "longer than --max-retry-wait 120 s" in str(info.value)


def test_record_exits_1_when_the_server_asks_too_long_a_wait(tmp_path: Path) -> None:
    plates = three_plates(tmp_path)
    out = tmp_path / "rec.jsonl"
    with stub(
        truth_of(plates), default_fault="429", retry_headers={"retry-after-ms": "45000"}
    ) as srv:
        code, output = run_record(srv, plates, out, "-T", "1", "--max-retry-wait", "30")
        assert len(srv.state.requests) == 1
    assert code == cli_record.EXIT_SERVER
    assert (
        "asks to wait 45 s before a retry (Retry-After), longer than --max-retry-wait 30 s"
        in output
    )
