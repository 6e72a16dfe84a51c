"""Refusals of `biteask record` that no name gets round and that leave nothing behind: a
hard link to a recording in use is refused like its own name, and a run refused before
it records creates no file and no folder."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from biteask.cli import record as cli_record
from biteask.record import RecordingBusy, RecordingLock, companion
from biteask.record.lines import read_recording
from chat_server import StubServer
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


def files_under(folder: Path) -> set[Path]:
    return set(folder.rglob("*"))


def test_a_hard_link_to_a_recording_in_use_is_refused(plates: Path, tmp_path: Path) -> None:
    real = tmp_path / "rec.jsonl"
    link = tmp_path / "link.jsonl"
    options = ("-T", "2", "--batch", "3", "--max-n", "1", "--concurrency", "1")
    with stub(truth_of(plates), seed=3, latency=0.05) as srv:
        first = start_recorder(plates, real, srv.base_url, *options, "--test-dish", "pasta")
        first.wait_until(lambda: real.exists() and real.read_bytes().count(b"\n") >= 4, 0.01)
        assert first.process.poll() is None, "the first recorder finished too early"
        os.link(real, link)  # a second name of the same file, which realpath does not see
        before = files_under(tmp_path)
        code, output = run_record(srv, plates, link, *options, "--test-dish", "pasta")
        assert code == cli_record.EXIT_BAD_INPUT, output
        assert f"another `biteask record` (pid {first.process.pid})" in output
        assert "is writing this recording" in output and "hard link" in output
        # Refused: no cache, state or lock file of its own name. (The first recorder goes on
        # writing meanwhile: its state file's ".partial" step may come and go.)
        mine = {p for p in files_under(tmp_path) ^ before if p.name.startswith(link.name)}
        assert mine == set(), mine
        assert {p for p in before if p.name.startswith(link.name)} == {link}
        first.kill()
        code, output = run_record(srv, plates, link, *options, "--test-dish", "pasta")
    assert code == 0, output
    samples = read_recording(real)  # each sample once: a repeat is refused
    assert len({s.key for s in samples}) == len(samples)


def test_the_lock_holds_across_hard_links_within_a_process(tmp_path: Path) -> None:
    real = tmp_path / "rec.jsonl"
    real.write_text("")
    link = tmp_path / "other" / "name.jsonl"
    link.parent.mkdir()
    os.link(real, link)
    with RecordingLock(real):
        with pytest.raises(RecordingBusy) as info:
            RecordingLock(link).acquire()
        assert f"pid {os.getpid()}" in str(info.value)
        assert info.value.where == str(link)
    with RecordingLock(link):  # released on exit
        pass


def bad_examples(tmp_path: Path) -> list[str]:
    path = tmp_path / "examples.json"
    path.write_text(json.dumps({"m1": [{"file": "ex.png"}]}))  # no `answer`
    return ["--examples", str(path)]


def not_a_cache(tmp_path: Path) -> list[str]:
    path = tmp_path / "cache.sqlite"
    path.write_text("not a database, " * 100)
    return ["--cache", str(path)]


@pytest.mark.parametrize(
    ("refusal", "message"),
    [
        (lambda tmp: ["--examples", str(tmp / "missing.json")], "missing.json"),
        (bad_examples, "needs string fields `file` and `answer`"),
        (not_a_cache, "is not a usable cache database"),
    ],
)
def test_a_refused_run_creates_no_file(
    server: StubServer, plates: Path, tmp_path: Path, refusal: object, message: str
) -> None:
    extra = refusal(tmp_path)  # type: ignore[operator]
    out = tmp_path / "new" / "folder" / "rec.jsonl"
    before = files_under(tmp_path)
    code, output = run_record(server, plates, out, *SMALL, *extra)
    assert code == cli_record.EXIT_BAD_INPUT, output
    assert message in output
    assert files_under(tmp_path) == before, "a refused run left files behind"
    assert not server.state.requests


def test_a_refused_resume_creates_no_file(server: StubServer, plates: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec.jsonl"
    assert run_record(server, plates, out, *SMALL, "--max-calls", "2")[0] == cli_record.EXIT_BUDGET
    companion(out, ".state.json").unlink()
    for cache in tmp_path.glob("rec.cache.sqlite*"):
        cache.unlink()
    before = files_under(tmp_path)
    # Without a state file the lines still hold the model; a wrong one is refused.
    code, output = run_record(server, plates, out, *SMALL, "--model", "gpt-4o-mini")
    assert code == cli_record.EXIT_BAD_INPUT, output
    assert files_under(tmp_path) == before, "a refused resume left files behind"
