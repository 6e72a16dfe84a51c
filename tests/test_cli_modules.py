"""``--modules``: reproduce, report, study and record on a pipeline read from a file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app

runner = CliRunner()
EXAMPLE = Path(__file__).parent.parent / "examples" / "three_modules.toml"
FILES = ("results.json", "tables.md", "tables.csv", "tables.tex", "decisions.jsonl")


@pytest.fixture(scope="module")
def three(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("three") / "report"
    args = ["reproduce", "--modules", str(EXAMPLE), "--no-plots", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return out


def test_a_three_module_run_has_m3_rows_everywhere(three: Path) -> None:
    results = json.loads((three / "results.json").read_text())
    assert list(results["modules"]) == ["m1", "m2", "m3"]
    assert list(results["calibration_intervals"]) == ["m1", "m2", "m3"]
    assert set(results["modules"]["m3"]["rule_2"]) >= {"calibration", "test"}
    tables = (three / "tables.md").read_text()
    assert "## Table I — FP, FN, TP, TN: bite size selector m3" in tables
    assert "## End to end (all 3 modules, each at its best ε)" in tables
    lines = [json.loads(line) for line in (three / "decisions.jsonl").read_text().splitlines()]
    assert lines[0]["modules"][2] == {"name": "m3", "title": "bite size selector m3"}
    m3 = [x for x in lines[1:] if x["module"] == "m3"]
    assert {x["mode"] for x in m3} == {"module", "end_to_end"}
    # m3's answers and truths are bite sizes, read from the file's per-food table.
    assert {x["target"] for x in m3} <= {"small", "medium", "large"}
    assert any(x["instance"].endswith("#oatmeal") and x["target"] == "large" for x in m3)


def test_report_rebuilds_a_three_module_run_byte_for_byte(three: Path, tmp_path: Path) -> None:
    out = tmp_path / "rebuilt"
    args = ["report", str(three / "decisions.jsonl"), "--no-plots", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in FILES:
        assert (out / name).read_bytes() == (three / name).read_bytes(), name


def test_m1_alone(tmp_path: Path) -> None:
    modules = tmp_path / "m1.toml"
    modules.write_text('schema = "biteask.modules/1"\n[[modules]]\nbuiltin = "m1"\n')
    out = tmp_path / "report"
    result = runner.invoke(
        app, ["reproduce", "--modules", str(modules), "--no-plots", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    results = json.loads((out / "results.json").read_text())
    assert list(results["modules"]) == ["m1"]
    assert "m2" not in (out / "tables.md").read_text()


def test_a_bad_modules_file_exits_2_naming_file_and_field(tmp_path: Path) -> None:
    modules = tmp_path / "bad.toml"
    modules.write_text('schema = "biteask.modules/1"\n[[modules]]\nbuiltin = "m4"\n')
    result = runner.invoke(app, ["reproduce", "--modules", str(modules), "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "bad.toml" in result.output and "modules.0.builtin" in result.output


def test_a_two_module_rule_on_three_modules_exits_2(tmp_path: Path) -> None:
    args = ["reproduce", "--modules", str(EXAMPLE), "--rules", "which_module"]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "which_module plans a bite of m1 and m2 only, not of m1+m2+m3" in result.output


@pytest.mark.slow
def test_study_over_three_modules(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ["study", "--modules", str(EXAMPLE), "--seeds", "2", "--no-plots"]
    result = runner.invoke(app, [*args, "--executor", "serial", "--out", str(out)])
    assert result.exit_code == 0, result.output
    document = json.loads((out / "study.json").read_text())
    assert list(document["modules"]) == ["m1", "m2", "m3"]
    assert [m["name"] for m in document["pipeline"]] == ["m1", "m2", "m3"]
    assert "## bite size selector m3" in (out / "study.md").read_text()
    seeds = (out / "seeds.csv").read_text()
    assert ",m3," in seeds and "m1+m2+m3" in seeds


@pytest.mark.slow
def test_record_and_replay_a_three_module_run(three: Path, tmp_path: Path) -> None:
    recording = tmp_path / "recording.jsonl"
    args = ["record", "--backend", "simulated", "--modules", str(EXAMPLE)]
    result = runner.invoke(app, [*args, "--out", str(recording)])
    assert result.exit_code == 0, result.output
    lines = [json.loads(line) for line in recording.read_text().splitlines()]
    m3 = [x for x in lines if x["module"] == "m3"]
    # m3 is told m2's action: its input is an action, its answer a bite size.
    assert m3 and {x["input_label"] for x in m3} <= {"skewer", "scoop", "twirl"}
    assert {x["outputs"][0][0]["token"] for x in m3} <= {"small", "medium", "large"}
    out = tmp_path / "replayed"
    args = ["reproduce", "--backend", f"replay:{recording}", "--modules", str(EXAMPLE)]
    result = runner.invoke(app, [*args, "--no-plots", "--out", str(out)])
    assert result.exit_code == 0, result.output
    replayed = json.loads((out / "results.json").read_text())
    direct = json.loads((three / "results.json").read_text())
    assert replayed["modules"] == direct["modules"]
    assert replayed["end_to_end"] == direct["end_to_end"]


def test_the_openai_recorder_refuses_modules(tmp_path: Path) -> None:
    args = ["record", "--backend", "openai", "--modules", str(EXAMPLE)]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "r.jsonl")])
    assert result.exit_code == 2
    assert "--modules: the openai recorder records m1 and m2 only" in result.output


@pytest.mark.slow
def test_a_three_module_study_is_the_same_in_worker_processes(tmp_path: Path) -> None:
    """The modules reach spawned workers by reference (read again from their file)."""
    runs = {}
    for executor in ("serial", "process"):
        out = tmp_path / executor
        args = ["study", "--modules", str(EXAMPLE), "--seeds", "2", "--no-plots"]
        result = runner.invoke(
            app, [*args, "--executor", executor, "--workers", "2", "--out", str(out)]
        )
        assert result.exit_code == 0, result.output
        runs[executor] = (out / "study.json").read_bytes()
    assert runs["serial"] == runs["process"]


def test_the_docs_quote_the_three_module_run_of_seed_0(three: Path) -> None:
    # docs/extending.md's sentence on `reproduce --modules examples/three_modules.toml` (seed 0).
    ends = json.loads((three / "results.json").read_text(encoding="utf-8"))["end_to_end"]
    rules = ("baseline", "rule_1a", "rule_1b", "rule_2")
    sr = [f"{ends[rule]['test']['SR']:.2f}" for rule in rules]
    page = (EXAMPLE.parents[1] / "docs" / "extending.md").read_text(encoding="utf-8")
    words = " ".join(page.split())
    said = f"the end-to-end test SR is {sr[0]} for the baseline and {sr[1]}, {sr[2]}, {sr[3]} for"
    assert said in words


@pytest.mark.parametrize("name", ["end_to_end", "holdout", "test", "calibration", "module"])
@pytest.mark.parametrize("command", ["reproduce", "study"])
def test_a_reserved_module_name_exits_2_naming_file_and_field(
    tmp_path: Path, name: str, command: str
) -> None:
    # A module named "end_to_end" was read as the end-to-end scope (study.json's
    # coverage 0.5 where it is 1.0); split names share keys with modules too.
    text = EXAMPLE.read_text(encoding="utf-8").replace('name = "m3"', f'name = "{name}"')
    modules = tmp_path / "reserved.toml"
    modules.write_text(text, encoding="utf-8")
    args = [command, "--modules", str(modules), "--out", str(tmp_path / "out")]
    result = runner.invoke(app, [*args, *(["--seeds", "2"] if command == "study" else [])])
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert "reserved.toml" in text and "modules.2.name" in text
    assert f"{name!r} is reserved" in text
    assert not (tmp_path / "out" / "study.json").exists()
