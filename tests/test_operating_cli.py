"""``--target-sr`` and ``--operating`` on ``reproduce`` and ``study``: outputs and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.operating.settings import OperatingSettings
from biteask.protocol.run import ProtocolConfig
from biteask.protocol.simulation import SimulationSettings
from biteask.spec import END_TO_END, Scope
from biteask.study import StudyInfo, StudySpec, aggregate
from biteask.study.executors import SerialExecutor
from biteask.study.targets import questions_at

runner = CliRunner()
#: Small streams, so that a test runs in seconds.
SMALL = ("--calibration-rounds", "1", "--stream-rounds", "2", "--holdout-items", "14")


def test_reproduce_with_a_target_keeps_tables_and_adds_operating_json(tmp_path: Path) -> None:
    plain, aimed = tmp_path / "plain", tmp_path / "aimed"
    assert runner.invoke(app, ["reproduce", "--no-plots", "--out", str(plain)]).exit_code == 0
    result = runner.invoke(
        app,
        [
            "reproduce",
            *("--no-plots", "--out", str(aimed)),
            *("--target-sr", "m1=0.64,end_to_end=0.5", "--operating", "ltt,adaptive", *SMALL),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "Operating points" in result.output
    # Tables I and II and the log are the paper's protocol, byte for byte.
    for name in ("tables.md", "results.json", "decisions.jsonl"):
        assert (plain / name).read_bytes() == (aimed / name).read_bytes(), name
    assert not (plain / "operating.json").exists()
    records = json.loads((aimed / "operating.json").read_text())["records"]
    keys = {(r["scope"], r["rule"], r["method"], r["split"]) for r in records}
    # The paper's rules with ε, in both targeted scopes, both methods, both splits.
    assert ("m1", "rule_2", "ltt", "test") in keys and (
        "end_to_end",
        "rule_1a",
        "adaptive",
        "holdout",
    ) in keys
    assert not any(scope == "m2" for scope, *_ in keys)
    assert not any(rule == "baseline" for _, rule, *_ in keys)
    for r in records:
        assert 0.0 <= r["sr"] <= 1.0 and r["target"] in (0.64, 0.5)
        assert r["rounds"] == (2 if r["split"] == "test" else 1)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--operating", "ltt"], "--operating: needs --target-sr"),
        (["--target-sr", "m3=0.5"], "--target-sr: expected SCOPE=SR with SCOPE one of m1, m2"),
        (["--target-sr", "m1=1.5"], "must be in (0, 1)"),
        (["--target-sr", "m1=0.6", "--operating", "bandit"], "--operating: expected ltt or"),
        (["--target-sr", "m1=0.6", "--delta", "0"], "--delta"),
        (["--target-sr", "end_to_end=0.6", "--no-end-to-end"], "SCOPE one of m1, m2,"),
    ],
)
def test_bad_operating_options_exit_2_naming_the_option(
    tmp_path: Path, args: list[str], words: str
) -> None:
    result = runner.invoke(app, ["reproduce", "--no-plots", "--out", str(tmp_path / "r"), *args])
    assert result.exit_code == 2
    assert words in " ".join(result.output.split())


def test_a_recording_cannot_be_operated_on(tmp_path: Path) -> None:
    recording = tmp_path / "rec.jsonl"
    recording.write_text("")
    result = runner.invoke(
        app,
        [
            "study",
            *("--backend", f"replay:{recording}", "--seeds", "2", "--out", str(tmp_path / "s")),
            *("--target-sr", "m1=0.6"),
        ],
    )
    assert result.exit_code == 2
    assert "operating points need the simulator" in " ".join(result.output.split())


def test_study_json_operating_cells_are_the_per_seed_outcomes_summarised() -> None:
    settings = OperatingSettings(
        targets=(("m2", 0.58), ("end_to_end", 0.5)),
        methods=("ltt", "adaptive"),
        calibration_rounds=1,
        stream_rounds=2,
        holdout_items=14,
    )
    config = ProtocolConfig(
        rules=("rule_2", "random"),
        epsilons=(0.1, 0.5),
        settings=SimulationSettings(3, 4),
        operating=settings,
    )
    spec = StudySpec(config=config)
    seeds = (0, 1, 2)
    per_seed = SerialExecutor().run(spec, seeds, lambda _n: None)
    document = aggregate(StudyInfo(spec, seeds), per_seed)
    section = document["operating"]
    assert section["settings"]["targets"] == {"m2": 0.58, "end_to_end": 0.5}
    assert set(section) == {"settings", "frontier", "m2", "end_to_end"}
    for scope in ("m2", "end_to_end"):
        for rule in ("rule_2", "random"):
            for split in ("holdout", "test"):
                for method in ("ltt", "adaptive"):
                    cell = section[scope][rule][split][method]
                    key = (END_TO_END if scope == "end_to_end" else Scope.of(scope), rule)
                    found = [
                        m.operating.outcomes[(*key, method, split)]
                        for m in per_seed
                        if m.operating is not None
                    ]
                    assert cell["target"] == found[0].target and cell["method"] == method
                    share = sum(o.sr >= found[0].target for o in found) / len(found)
                    assert cell["met_share"] == round(share, 4)
                    assert cell["sr"]["mean"] == pytest.approx(
                        sum(o.sr for o in found) / len(found), abs=1e-6
                    )
                    curve = section["frontier"][scope][rule][split]
                    expected = questions_at(curve, float(cell["sr"]["mean"]))
                    assert cell["frontier_questions"] == (
                        None if expected is None else round(expected, 4)
                    )
    # random's stream frontier runs from never (p = 0) to always (p = 1) asking.
    curve = section["frontier"]["m2"]["random"]["test"]
    assert curve[0]["knob"] == 0.0 and curve[0]["questions"]["mean"] == 0.0
    assert curve[-1]["knob"] == 1.0 and curve[-1]["sr"]["mean"] == 1.0


def test_a_study_without_a_target_has_no_operating_section() -> None:
    spec = StudySpec(
        config=ProtocolConfig(rules=("rule_2",), epsilons=(0.1,), settings=SimulationSettings(3, 4))
    )
    per_seed = SerialExecutor().run(spec, (0,), lambda _n: None)
    assert "operating" not in aggregate(StudyInfo(spec, (0,)), per_seed)
