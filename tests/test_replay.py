"""Replay of recordings: a recording of the simulator replays to the same results."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from biteask.backends.recording import RecordingBackend
from biteask.backends.replay import ReplayBackend
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, default_catalog, load_dishes
from biteask.outputs import NO_TOKEN
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.protocol.simulation import SimulationSettings
from biteask.record.lines import read_recording
from biteask.record.store import RecordingWriter

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out


def _record(catalog: FoodCatalog, path: Path, seed: int) -> None:
    # The protocol's own sampling, recorded by the wrapper (what `biteask record
    # --backend simulated` runs); a key asked twice is written once.
    writer = RecordingWriter(path)
    wrapped = RecordingBackend(SimulatedBackend(catalog, seed=seed), writer)
    run_protocol(wrapped, load_dishes(catalog), catalog, ProtocolConfig(seed=seed))
    writer.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "recording.jsonl"
    _record(default_catalog(), path, seed=13)
    return path


def test_replaying_a_recording_of_the_simulator_gives_the_same_tables(recording: Path) -> None:
    catalog = default_catalog()
    # The recording holds the answers the protocol asks for at seed 13 (its
    # substitute draws decide which labels m2 is asked about).
    config = ProtocolConfig(seed=13)
    direct = run_protocol(SimulatedBackend(catalog, seed=13), load_dishes(catalog), catalog, config)
    replay = ReplayBackend(recording, catalog)
    replayed = run_protocol(replay, replay.dishes(), catalog, config)
    assert replayed.results == direct.results
    assert replayed.best_epsilon == direct.best_epsilon
    assert replayed.calibration.m1 == direct.calibration.m1
    assert (replayed.backend_name, replayed.simulated) == ("simulated", True)
    assert [d.name for d in replay.dishes()] == [d.name for d in load_dishes(catalog)]


def test_replay_through_the_cli_is_identical_on_every_run(recording: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    for name in ("a", "b"):
        result = runner.invoke(
            app,
            [
                "reproduce",
                "--backend",
                f"replay:{recording}",
                "--seed",
                "13",
                "--out",
                str(tmp_path / name),
                "--no-plots",
            ],
        )
        assert result.exit_code == 0, result.output
        # A recording of the simulator replays as the simulator: its answers are simulated.
        assert "SIMULATED backend" in result.output
    assert (tmp_path / "a" / "decisions.jsonl").read_bytes() == (
        tmp_path / "b" / "decisions.jsonl"
    ).read_bytes()
    first = json.loads((tmp_path / "a" / "decisions.jsonl").read_text().splitlines()[0])
    assert first["backend"] == "simulated" and first["simulated"] is True
    assert first["model"] == SimulatedBackend(default_catalog(), seed=13).model


def test_a_recording_without_the_flag_replays_as_replay(recording: Path, tmp_path: Path) -> None:
    def unflag(raw: dict[str, object]) -> None:
        del raw["simulated"]

    plain = tmp_path / "plain.jsonl"
    _rewrite(recording, plain, unflag)
    replay = ReplayBackend(plain, default_catalog())
    assert (replay.name, replay.simulated) == ("replay", False)
    assert (
        replay.model
        == f"plain.jsonl (simulated:{SimulatedBackend(default_catalog(), seed=13).model})"
    )


def test_a_recording_without_enough_trials_names_the_missing_sample(recording: Path) -> None:
    catalog = default_catalog()
    replay = ReplayBackend(recording, catalog)
    with pytest.raises(
        BiteaskInputError, match=r"no m1 simulation sample for instance .* trial 50"
    ):
        run_protocol(
            replay,
            replay.dishes(),
            catalog,
            ProtocolConfig(settings=SimulationSettings(6, 10), seed=13),
        )


def _lines(recording: Path) -> list[str]:
    return recording.read_text().splitlines(keepends=True)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda line: "{not json\n", "is not valid JSON"),
        (lambda line: line.replace('"module": "m1"', '"module": "m3"'), "field `module`"),
        (lambda line: line.replace('"trial": 0', '"trial": -1'), "field `trial`"),
        (
            lambda line: re.sub(r'"confidence": [0-9.]+', '"confidence": 1000.0', line, count=1),
            "field `outputs",
        ),
        (
            lambda line: line.replace('"schema": "biteask.recording/1"', '"schema": "other/9"'),
            "field `schema`",
        ),
    ],
)
def test_malformed_recording_lines_name_file_and_line(
    recording: Path, tmp_path: Path, mutate: Callable[[str], str], message: str
) -> None:
    lines = _lines(recording)
    lines[2] = mutate(lines[2])
    bad = tmp_path / "bad.jsonl"
    bad.write_text("".join(lines))
    with pytest.raises(BiteaskInputError, match=rf"{bad}:3: .*{message}"):
        read_recording(bad)


def test_truncated_and_duplicated_recordings_are_rejected(recording: Path, tmp_path: Path) -> None:
    lines = _lines(recording)
    cut = tmp_path / "cut.jsonl"
    cut.write_text("".join(lines[:5]) + lines[5][:40])
    with pytest.raises(BiteaskInputError, match=r"cut.jsonl:6: the last line is cut off"):
        read_recording(cut)
    twice = tmp_path / "twice.jsonl"
    twice.write_text("".join(lines[:5]) + lines[1])
    with pytest.raises(BiteaskInputError, match=r"twice.jsonl:6: repeats the sample of line 2"):
        read_recording(twice)
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n")
    with pytest.raises(BiteaskInputError, match="holds no samples"):
        read_recording(empty)


def test_recorded_outputs_round_trip(recording: Path) -> None:
    samples = read_recording(recording)
    assert {s.module for s in samples} == {"m1", "m2"}
    m2 = next(s for s in samples if s.module == "m2")
    (output,) = m2.module_outputs()
    assert output.top.confidence >= (output.second.confidence if output.second else 0.0)
    assert np.isclose(sum(c.confidence for c in output.candidates), 100.0, atol=5.0)


def _rewrite(recording: Path, target: Path, change: Callable[[dict[str, object]], None]) -> None:
    lines = []
    for line in _lines(recording):
        raw = json.loads(line)
        change(raw)
        lines.append(json.dumps(raw) + "\n")
    target.write_text("".join(lines))


def test_context_items_outside_the_action_space_replay_unchanged(
    recording: Path, tmp_path: Path
) -> None:
    def add_sauce(raw: dict[str, object]) -> None:
        items = raw["items"]
        assert isinstance(items, list)
        items.append({"label": "chocolate sauce", "action": "dip"})

    saucy = tmp_path / "saucy.jsonl"
    _rewrite(recording, saucy, add_sauce)
    catalog = default_catalog()
    plain, with_sauce = ReplayBackend(recording, catalog), ReplayBackend(saucy, catalog)
    assert with_sauce.dishes()[0].images[0].labels[-1] == "chocolate sauce"
    assert (
        run_protocol(with_sauce, with_sauce.dishes(), catalog, ProtocolConfig(seed=13)).results
        == run_protocol(plain, plain.dishes(), catalog, ProtocolConfig(seed=13)).results
    )


def test_a_target_with_an_action_outside_the_space_is_rejected(
    recording: Path, tmp_path: Path
) -> None:
    def dip(raw: dict[str, object]) -> None:
        target = raw["target"]
        assert isinstance(target, dict)
        for item in raw["items"]:  # type: ignore[attr-defined]
            if item == target:
                item["action"] = "dip"
        target["action"] = "dip"

    bad = tmp_path / "dip.jsonl"
    _rewrite(recording, bad, dip)
    with pytest.raises(
        BiteaskInputError, match="the target's action 'dip' is not in the action space"
    ):
        ReplayBackend(bad, default_catalog())


def test_a_trial_where_m1_named_nothing_counts_as_wrong_and_m2_is_not_asked(
    recording: Path, tmp_path: Path
) -> None:
    first_test = next(
        s
        for s in read_recording(recording)
        if s.split == "test" and s.module == "m1" and s.purpose == "simulation"
    )

    def blank(raw: dict[str, object]) -> None:
        if (raw["instance"], raw["module"], raw["purpose"], raw["trial"]) == (
            first_test.instance,
            "m1",
            "simulation",
            0,
        ):
            raw["outputs"] = []

    blanked = tmp_path / "blank.jsonl"
    _rewrite(recording, blanked, blank)
    catalog = default_catalog()
    replay = ReplayBackend(blanked, catalog)
    result = run_protocol(
        replay, replay.dishes(), catalog, ProtocolConfig(end_to_end=False, seed=13)
    )
    test = result.samples["test"]
    i = next(k for k, inst in enumerate(test.instances) if inst.instance_id == first_test.instance)
    assert not test.m1.correct[i, 0]
    assert test.m1.outputs.top_ids[i, 0] == NO_TOKEN
    assert test.m2.outputs.top_ids[i, 0] == NO_TOKEN  # m2 had no label to act on
    assert not test.m2.correct[i, 0]
