"""Recording syncs once per piece of answers that came together, not once per line.

One fsync per line made recording the simulator's protocol 86 % fsync (3 seeds:
37 s of 43 s). Lines written inside :meth:`RecordingWriter.batch` are synced
once, when the block ends; outside a batch each line is synced as before.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli.record_protocol import record_protocol
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig
from biteask.record.lines import RecordedSample, iter_recording
from biteask.record.store import RecordingWriter

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out


@pytest.fixture
def fsyncs(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = os.fsync

    def counting(fd: int) -> None:
        calls.append(fd)
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    return calls


def _some_samples(tmp_path: Path, n: int) -> list[RecordedSample]:
    catalog = default_catalog()
    path = tmp_path / "source.jsonl"
    record_protocol(
        SimulatedBackend(catalog, seed=0), load_dishes(catalog), catalog, ProtocolConfig(), path
    )
    return [sample for _, sample in iter_recording(path)][:n]


def test_a_batch_syncs_once_and_keeps_every_line(tmp_path: Path, fsyncs: list[int]) -> None:
    samples = _some_samples(tmp_path, 25)
    fsyncs.clear()
    writer = RecordingWriter(tmp_path / "rec.jsonl")
    with writer.batch():
        for sample in samples:
            writer.write(sample)
        assert fsyncs == []  # nothing synced inside the block
    assert len(fsyncs) == 1
    writer.close()
    assert len(list(iter_recording(tmp_path / "rec.jsonl"))) == 25


def test_outside_a_batch_each_line_is_synced(tmp_path: Path, fsyncs: list[int]) -> None:
    samples = _some_samples(tmp_path, 5)
    fsyncs.clear()
    writer = RecordingWriter(tmp_path / "rec.jsonl")
    for sample in samples:
        writer.write(sample)
    writer.close()
    assert len(fsyncs) == 5


def test_recording_the_protocol_syncs_per_call_not_per_line(
    tmp_path: Path, fsyncs: list[int]
) -> None:
    catalog = default_catalog()
    path = tmp_path / "rec.jsonl"
    record_protocol(
        SimulatedBackend(catalog, seed=1), load_dishes(catalog), catalog, ProtocolConfig(), path
    )
    lines = len(list(iter_recording(path)))
    assert lines > 1000
    assert len(fsyncs) < lines / 20, (len(fsyncs), lines)
