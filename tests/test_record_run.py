"""`biteask record` end to end: a stub server on 127.0.0.1, real images, the real SDK."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from biteask import cli as main_cli
from biteask.backends.replay import ReplayBackend
from biteask.cli import record as cli_record
from biteask.foods import default_catalog
from biteask.record import load_manifest
from biteask.record.lines import RecordedSample, SampleKey, read_recording
from chat_server import StubServer
from openai_testkit import (
    FLAIR,
    FLAIR_MISSING,
    make_png,
    run_record,
    start_recorder,
    stub,
    three_plates,
    truth_of,
    write_manifest,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

CATALOG = default_catalog()
record = run_record


def expected_keys(
    manifest: Path,
    samples: Sequence[RecordedSample],
    timesteps: int,
    batch: int,
    test_dishes: Sequence[str] = (),
) -> set[SampleKey]:
    """Every key the protocol needs, given the m1 answers in the recording."""
    named: dict[tuple[str, str, int], set[str]] = {}
    for s in samples:
        if s.module == "m1":
            tops = {o[0].token for o in s.outputs}
            image = s.instance.rsplit("#", 1)[0]
            # Every instance of an image holds the same m1 answer of a trial.
            assert named.setdefault((image, s.purpose, s.trial), tops) == tops
    keys: set[SampleKey] = set()
    for inst in load_manifest(manifest, CATALOG, test_dishes).instances:
        for purpose, trials in (("calibration", [0]), ("simulation", range(timesteps * batch))):
            for t in trials:
                keys.add((inst.instance_id, "m1", purpose, t, ""))
                for label in named[(inst.image_id, purpose, t)] | {inst.target.label}:
                    keys.add((inst.instance_id, "m2", purpose, t, label))
    return keys


@pytest.fixture
def plates(tmp_path: Path) -> Path:
    return three_plates(tmp_path)


@pytest.fixture
def server(plates: Path) -> Iterator[StubServer]:
    with stub(truth_of(plates), seed=7) as running:
        yield running


def test_a_recording_is_complete_consistent_and_a_rerun_is_free(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    code, output = record(server, plates, out, "-T", "2", "--batch", "2", "--test-dish", "pasta")
    assert code == 0, output
    samples = read_recording(out)
    keys = expected_keys(plates, samples, 2, 2, ["pasta"])
    assert {s.key for s in samples} == keys and len(samples) == len(keys)
    assert "complete." in output and "n choices" in output
    by_instance = {s.instance for s in samples}
    assert by_instance == {
        "dessert/1.png#brownie",
        "dessert/1.png#banana",
        "dessert/2.png#banana",
        "pasta/3.png#fettuccine",
        "pasta/3.png#chicken",
        "pasta/3.png#broccoli",
    }
    for s in samples:
        assert s.image.path is not None
        assert (
            s.image.sha256
            == hashlib.sha256((plates.parent / s.image.path).read_bytes()).hexdigest()
        )
        assert s.split == ("test" if s.dish == "pasta" else "calibration")
        # Context items stay on the plate but are never targets.
        on_plate = {i.label for i in s.items}
        assert ("chocolate sauce" in on_plate) == s.instance.startswith("dessert/1.png")
        assert s.target.label != "chocolate sauce"
        assert s.usage is not None and s.usage["prompt_tokens"] > 0
        assert s.backend == "openai" and s.model == "gpt-4o" and len(s.prompt_sha256) == 64
    calls = len(server.state.requests)
    # One m1 request per image (calibration trial 0 and the 4 simulation trials: n=5);
    # m2 one request per image and label, its calibration and simulation trials together.
    m2_questions = {(s.instance.split("#")[0], s.input_label) for s in samples if s.module == "m2"}
    assert calls == len(m2_questions) + 3
    code, output = record(server, plates, out, "-T", "2", "--batch", "2", "--test-dish", "pasta")
    assert code == 0 and "0 samples written" in output and "0 calls" in output
    assert len(server.state.requests) == calls and read_recording(out) == samples


def test_replay_and_reproduce_read_the_recording(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert record(server, plates, out, "-T", "1", "--batch", "2", "--test-dish", "pasta")[0] == 0
    dishes = ReplayBackend(out, CATALOG).dishes()
    assert [(d.name, d.split, len(d.images)) for d in dishes] == [
        ("dessert", "calibration", 3),
        ("pasta", "test", 3),
    ]
    report = tmp_path / "report"
    args = [
        "reproduce",
        "--backend",
        f"replay:{out}",
        "--n-batch",
        "2",
        "--max-timesteps",
        "1",
        "--out",
        str(report),
    ]
    first = CliRunner().invoke(main_cli.app, args)
    assert first.exit_code == 0, first.output
    tables = (report / "tables.md").read_text()
    again = CliRunner().invoke(main_cli.app, args)
    assert again.exit_code == 0 and (report / "tables.md").read_text() == tables


def test_context_items_are_kept_unless_dropped(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ctx.jsonl"
    code, _ = record(server, plates, out, "-T", "1", "--batch", "1")
    assert code == 0
    first = read_recording(out)[0]
    assert [(i.label, i.action) for i in first.items] == [
        ("brownie", "skewer"),
        ("banana", "skewer"),
        ("chocolate sauce", "dip"),
    ]
    dropped = tmp_path / "dropped.jsonl"
    code, _ = record(server, plates, dropped, "-T", "1", "--batch", "1", "--drop-context-items")
    assert code == 0
    assert [i.label for i in read_recording(dropped)[0].items] == ["brownie", "banana"]


def test_budget_stop_keeps_everything_and_a_rerun_finishes(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    args = ["-T", "1", "--batch", "3"]
    code, output = record(server, plates, out, *args, "--max-calls", "4")
    assert code == cli_record.EXIT_BUDGET
    assert "budget reached: 4 calls (--max-calls 4)" in output
    partial = read_recording(out)
    assert partial and len(server.state.requests) == 4
    code, output = record(server, plates, out, *args)
    assert code == 0 and f"resuming: {len(partial)} samples" in output
    samples = read_recording(out)
    assert samples[: len(partial)] == partial
    assert {s.key for s in samples} == expected_keys(plates, samples, 1, 3)


def test_max_cost_stops_cleanly(server: StubServer, plates: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec.jsonl"
    # One m1 request of these images costs about $0.004 at gpt-4o prices.
    code, output = record(server, plates, out, "-T", "1", "--batch", "1", "--max-cost", "0.001")
    assert code == cli_record.EXIT_BUDGET and len(server.state.requests) == 1
    assert "(--max-cost 0.001)" in output and "Everything answered is kept" in output
    # Calibration trial 0 and simulation trial 0 (one request), for both dessert/1 targets.
    assert [s.module for s in read_recording(out)] == ["m1"] * 4


def test_a_torn_last_line_is_repaired_and_rewritten(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    assert record(server, plates, out, "-T", "1", "--batch", "1")[0] == 0
    whole = out.read_bytes()
    out.write_bytes(whole[:-40])  # a write killed midway through the last line
    calls = len(server.state.requests)
    code, output = record(server, plates, out, "-T", "1", "--batch", "1")
    assert code == 0 and "cut a torn last line" in output
    assert out.read_bytes() == whole  # the same answer again, from the cache
    assert len(server.state.requests) == calls


def test_unreadable_answers_are_skipped_then_asked_again(
    server: StubServer, plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    # The 3rd request (m2's second question, after its capability probe) comes back
    # with too few top_logprobs: a transport problem, not the model's answer.
    server.state.faults.extend(["ok", "ok", "short_top"])
    code, output = record(server, plates, out, "-T", "1", "--batch", "1")
    assert code == cli_record.EXIT_INCOMPLETE and "short_top_logprobs × " in output, output
    assert "rerun the same command" in output
    code, _ = record(server, plates, out, "-T", "1", "--batch", "1")
    samples = read_recording(out)
    assert code == 0 and {s.key for s in samples} == expected_keys(plates, samples, 1, 1)


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ({"drop_logprobs": True}, "--max-logprobs"),
        ({"force_status": 401}, "check the API key"),
    ],
)
def test_server_problems_exit_1_with_the_reason(
    plates: Path, tmp_path: Path, option: dict[str, Any], message: str
) -> None:
    out = tmp_path / "rec.jsonl"
    with stub(**option) as srv:
        code, output = record(srv, plates, out, "-T", "1", "--batch", "1")
    assert code == 1 and message in output
    assert not out.exists() or out.read_text() == ""


def test_an_unknown_target_food_exits_2_naming_the_entry(tmp_path: Path) -> None:
    make_png(tmp_path / "a.png")
    manifest = write_manifest(
        tmp_path / "m.json", [{"file": "a.png", "dish": "d", "items": {"kiwi": "skewer"}}]
    )
    with stub() as srv:
        code, output = record(srv, manifest, tmp_path / "r.jsonl")
    assert code == cli_record.EXIT_BAD_INPUT
    assert "entry 0 (a.png): items.kiwi: unknown food 'kiwi'" in output
    assert srv.state.requests == []


@pytest.mark.skipif(not FLAIR.is_dir(), reason=FLAIR_MISSING)
def test_record_the_real_flair_images(tmp_path: Path) -> None:
    manifest = FLAIR / "manifest.json"
    out = tmp_path / "flair.jsonl"
    with stub(truth_of(manifest), seed=11) as srv:
        code, output = record(
            srv, manifest, out, "-T", "1", "--batch", "2", "--test-dish", "noodles"
        )
    assert code == 0, output
    samples = read_recording(out)
    assert {s.key for s in samples} == expected_keys(manifest, samples, 1, 2, ["noodles"])
    assert len({s.instance for s in samples}) == 146
    digests = {str(s.image.path): s.image.sha256 for s in samples}
    for path, digest in list(digests.items())[::15]:
        assert hashlib.sha256((FLAIR / path).read_bytes()).hexdigest() == digest
    assert {s.dish for s in samples if s.split == "test"} == {"noodles"}
    assert "5 images have no target item" in output
    # The recording runs through the whole protocol.
    report = tmp_path / "report"
    args = ["reproduce", "--backend", f"replay:{out}", "--n-batch", "2", "--max-timesteps", "1"]
    result = CliRunner().invoke(main_cli.app, [*args, "--out", str(report), "--no-plots"])
    assert result.exit_code == 0, result.output
    results = json.loads((report / "results.json").read_text())
    assert results["simulated"] is False and results["backend"] == "replay"
    assert results["items"]["test"] == len({s.instance for s in samples if s.split == "test"})


def test_killed_midway_the_rerun_finishes_with_every_sample_once(
    plates: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rec.jsonl"
    with stub(truth_of(plates), seed=3, latency=0.01) as srv:
        recorder = start_recorder(
            plates, out, srv.base_url, "-T", "2", "--batch", "3", "--max-n", "2"
        )
        recorder.wait_until(lambda: out.exists() and out.read_bytes().count(b"\n") >= 25)
        assert recorder.process.poll() is None, "the recording finished before it could be killed"
        recorder.kill()
        killed_lines = out.read_bytes().count(b"\n")
        finish = recorder.rerun()
    assert finish.returncode == 0, finish.stderr
    assert f"resuming: {killed_lines} samples" in " ".join(finish.stderr.split())
    samples = read_recording(out)  # rejects a repeated key
    keys = expected_keys(plates, samples, 2, 3)
    assert [s.key for s in samples if s.key in keys] == [s.key for s in samples]
    assert {s.key for s in samples} == keys and len(samples) == len(keys)
