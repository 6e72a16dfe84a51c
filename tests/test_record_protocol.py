"""`biteask record --backend simulated`: one sampling plan, replayed byte for byte.

The recording is made by the protocol's own sampling (a RecordingBackend
around the simulator), so `reproduce --backend replay:REC` with the same
options must write the very bytes `reproduce` writes. The manifest recorder
(the OpenAI path, per image) must record every key that sampling asks.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.backends.recording import RecordingBackend
from biteask.backends.replay import ReplayBackend
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli import app
from biteask.cli.common import have_matplotlib
from biteask.foods import Dish, PlateImage, default_catalog
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.protocol.simulation import SimulationSettings
from biteask.record import Manifest, load_manifest
from biteask.record.lines import SampleKey, read_recording
from biteask.record.store import RecordingWriter
from openai_testkit import run_record, stub, three_plates, truth_of

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

REPORT = ("tables.md", "tables.csv", "tables.tex", "results.json", "decisions.jsonl")


def _invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


def _same_report(a: Path, b: Path, names: tuple[str, ...]) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.mark.parametrize(
    "options",
    [
        ("--seed", "7"),
        # Fresh samples per rule: rule k reads trial block k, so the blocks must match too.
        ("--seed", "2", "--samples", "per-rule", "--rules", "baseline,rule_1b,rule_2"),
        ("--seed", "4", "--max-timesteps", "2", "--n-batch", "3"),
    ],
)
def test_a_recording_of_the_simulator_replays_to_the_same_bytes(
    tmp_path: Path, options: tuple[str, ...]
) -> None:
    rec = tmp_path / "rec.jsonl"
    said = _invoke("record", "--backend", "simulated", "--out", str(rec), *options)
    assert "samples written (0 were there)" in " ".join(said.split())
    direct, replay = tmp_path / "direct", tmp_path / "replay"
    _invoke("reproduce", *options, "--out", str(direct), "--no-plots")
    shown = _invoke(
        "reproduce", *options, "--backend", f"replay:{rec}", "--out", str(replay), "--no-plots"
    )
    _same_report(direct, replay, REPORT)
    # The replay says SIMULATED, as its answers are.
    assert "SIMULATED backend" in shown
    assert json.loads((replay / "results.json").read_text())["backend"] == "simulated"


@pytest.mark.skipif(not have_matplotlib(), reason="plots need matplotlib")
def test_the_plots_of_the_replay_are_the_same_bytes(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    _invoke("record", "--backend", "simulated", "--out", str(rec), "--seed", "1")
    _invoke("reproduce", "--seed", "1", "--out", str(tmp_path / "a"))
    _invoke("reproduce", "--seed", "1", "--backend", f"replay:{rec}", "--out", str(tmp_path / "b"))
    _same_report(tmp_path / "a", tmp_path / "b", (*REPORT, "sweep.png", "tradeoff.png"))


def test_the_old_flag_names_are_aliases(tmp_path: Path) -> None:
    new, old = tmp_path / "new.jsonl", tmp_path / "old.jsonl"
    _invoke(
        "record", "--backend", "simulated", "-o", str(new), "--max-timesteps", "2", "--n-batch", "2"
    )
    _invoke("record", "--backend", "simulated", "-o", str(old), "-T", "2", "--batch", "2")
    assert new.read_bytes() == old.read_bytes()
    trials = {s.trial for s in read_recording(new) if s.purpose == "simulation"}
    assert trials == {0, 1, 2, 3}  # T · N_batch = 2 · 2
    # The help box wraps its text: read it without the frame and the line breaks.
    shown = CliRunner().invoke(app, ["record", "--help"]).output.replace("│", " ")
    help_text = " ".join(shown.split())
    assert "-T and --timesteps: deprecated aliases" in help_text
    assert "--batch: deprecated alias" in help_text


def test_a_rerun_adds_nothing_and_another_seed_is_refused(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    args = ["record", "--backend", "simulated", "--out", str(rec), "--max-timesteps", "1"]
    _invoke(*args, "--n-batch", "2")
    before = rec.read_bytes()
    lines = before.count(b"\n")
    said = _invoke(*args, "--n-batch", "2")
    assert rec.read_bytes() == before
    assert f"0 samples written ({lines} were there)" in " ".join(said.split())
    other = CliRunner().invoke(app, [*args, "--n-batch", "2", "--seed", "9"])
    assert other.exit_code == 2
    assert "a recording holds one model" in " ".join(other.output.split())
    assert rec.read_bytes() == before


def test_a_manifest_is_refused_with_a_protocol_backend(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        ["record", str(tmp_path / "m.json"), "--backend", "simulated", "-o", str(tmp_path / "r")],
    )
    assert result.exit_code == 2
    assert "MANIFEST: only the openai backend records a manifest" in " ".join(result.output.split())


def _dishes(manifest: Manifest, known_only: bool = False) -> tuple[Dish, ...]:
    """The manifest's instances as dishes; ``known_only`` drops context items the
    catalog lacks (the simulator draws only foods it knows; ids stay the same)."""
    catalog = default_catalog()
    by_dish: dict[str, list[PlateImage]] = {}
    splits = {}
    for image in manifest.images:
        splits[image.dish] = image.split
        for inst in image.instances():
            if known_only:
                items = tuple(i for i in inst.items if i.label in catalog.labels)
                inst = replace(inst, items=items)
            by_dish.setdefault(image.dish, []).append(inst)
    return tuple(Dish(name, splits[name], "", tuple(images)) for name, images in by_dish.items())


def _protocol_keys(
    backend: object, dishes: tuple[Dish, ...], config: ProtocolConfig, out: Path
) -> set[SampleKey]:
    writer = RecordingWriter(out)
    run_protocol(RecordingBackend(backend, writer), dishes, default_catalog(), config)  # type: ignore[arg-type]
    writer.close()
    return {s.key for s in read_recording(out)}


def test_the_manifest_recorder_records_every_key_the_protocol_asks(tmp_path: Path) -> None:
    """The OpenAI path's plan (per image: m1 once, then m2 per label) ⊇ the protocol's plan."""
    plates = three_plates(tmp_path)
    catalog = default_catalog()
    manifest = load_manifest(plates, catalog, ["pasta"])
    settings = SimulationSettings(max_timesteps=2, n_batch=3)
    config = ProtocolConfig(settings=settings, seed=5)
    rec = tmp_path / "openai.jsonl"
    with stub(truth_of(plates), seed=5) as server:
        code, output = run_record(
            server, plates, rec, "--max-timesteps", "2", "--n-batch", "3", "--test-dish", "pasta"
        )
    assert code == 0, output
    recorded = {s.key for s in read_recording(rec)}
    dishes = _dishes(manifest)
    # The simulator on the same dishes: which (instance, module, purpose, trial) are asked.
    simulated = _protocol_keys(
        SimulatedBackend(catalog, seed=5), _dishes(manifest, True), config, tmp_path / "sim.jsonl"
    )
    assert {k[:4] for k in simulated} <= {k[:4] for k in recorded}
    # The model's own answers decide which labels m2 is asked about: the protocol run on
    # them (the replay) asks only keys the recording has, labels included.
    asked = _protocol_keys(ReplayBackend(rec, catalog), dishes, config, tmp_path / "asked.jsonl")
    assert asked <= recorded
    assert {k for k in asked if k[1] == "m2"}, "the protocol asked m2"
