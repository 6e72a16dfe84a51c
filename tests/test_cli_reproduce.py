"""The `biteask reproduce` and `biteask metrics` commands, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.io.decision_log import group_confusions, read_decision_log

runner = CliRunner()


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    result = runner.invoke(app, ["reproduce", "--out", str(out), "--compare-paper"])
    assert result.exit_code == 0, result.output
    return out


def test_reproduce_writes_the_report_folder(report: Path) -> None:
    names = {p.name for p in report.iterdir()}
    assert {
        "tables.md",
        "tables.csv",
        "results.json",
        "decisions.jsonl",
        "sweep.png",
        "tradeoff.png",
    } <= names
    tables = (report / "tables.md").read_text()
    assert "SIMULATED" in tables
    assert "Table I" in tables and "Table II" in tables
    # The paper's numbers are shown beside ours on request.
    assert "0, 18, 0, 13" in tables  # m1 baseline on the test dishes, Table I of the paper


def test_results_json_is_labelled_and_matches_the_decision_log(report: Path) -> None:
    results = json.loads((report / "results.json").read_text())
    # The schema names the file format; it is not a module path.
    assert results["schema"] == "biteask.results/1"
    assert results["simulated"] is True
    assert results["items"] == {"calibration": 14, "test": 16}
    records = read_decision_log(report / "decisions.jsonl")
    confusions = group_confusions(records)
    for module in ("m1", "m2"):
        for rule, row in results["modules"][module].items():
            eps = -1.0 if row["best_epsilon"] is None else row["best_epsilon"]
            for split in ("calibration", "test"):
                key = next(
                    k
                    for k in confusions
                    if (k.mode, k.module, k.rule, k.split, k.epsilon)
                    == ("module", module, rule, split, eps)
                )
                c = confusions[key]
                assert [c.fp, c.fn, c.tp, c.tn] == [row[split][x] for x in ("FP", "FN", "TP", "TN")]


def test_every_decision_line_is_labelled_as_simulated(report: Path) -> None:
    records = read_decision_log(report / "decisions.jsonl")
    assert records and all(r.simulated and r.backend == "simulated" for r in records)
    # The sweep is in the log: ten values of ε for Rule 1a on the calibration dishes.
    eps = {
        r.epsilon
        for r in records
        if r.rule == "rule_1a" and r.split == "calibration" and r.mode == "module"
    }
    assert len(eps) == 10


def test_same_seed_gives_byte_identical_tables_and_logs(tmp_path: Path) -> None:
    for name in ("a", "b"):
        result = runner.invoke(app, ["reproduce", "--out", str(tmp_path / name), "--no-plots"])
        assert result.exit_code == 0, result.output
    for file in ("tables.md", "tables.csv", "results.json", "decisions.jsonl"):
        assert (tmp_path / "a" / file).read_bytes() == (tmp_path / "b" / file).read_bytes(), file
    other = runner.invoke(
        app, ["reproduce", "--out", str(tmp_path / "c"), "--no-plots", "--seed", "3"]
    )
    assert other.exit_code == 0
    assert (tmp_path / "a" / "decisions.jsonl").read_bytes() != (
        tmp_path / "c" / "decisions.jsonl"
    ).read_bytes()


def test_metrics_command_prints_every_group(report: Path) -> None:
    result = runner.invoke(app, ["metrics", str(report / "decisions.jsonl")])
    assert result.exit_code == 0, result.output
    assert "rule_1a" in result.output and "0.50" in result.output and "nMCC" in result.output


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--rules", "rule_9"], "--rules: unknown rule 'rule_9'"),
        (["--backend", "gpt5"], "--backend: unknown backend 'gpt5'"),
        (["--epsilons", "0.2,1.5"], "--epsilons: epsilon must be in (0, 1], got 1.5"),
        (["--epsilons", "0"], "--epsilons: epsilon must be in (0, 1], got 0.0"),
        (["--epsilons", "abc"], "--epsilons: 'abc' is not a number"),
        (["--n-batch", "0"], "--n-batch: N_batch must be >= 1, got 0"),
        (["--max-timesteps", "0"], "--max-timesteps: T must be >= 1, got 0"),
        (["--profile", "athlete"], "--profile: unknown profile 'athlete'"),
        (["--backend", "replay:missing.jsonl"], "missing.jsonl: cannot read the recording"),
    ],
)
def test_bad_options_exit_non_zero_with_a_clear_message(
    tmp_path: Path, args: list[str], expected: str
) -> None:
    result = runner.invoke(app, ["reproduce", "--out", str(tmp_path / "r"), "--no-plots", *args])
    assert result.exit_code == 2
    assert expected in result.output
    assert "Traceback" not in result.output


def test_dishes_without_calibration_split_are_rejected(tmp_path: Path) -> None:
    dishes = tmp_path / "dishes.toml"
    dishes.write_text(
        'schema = "biteask.dishes/1"\n'
        '[[dishes]]\nname = "salad"\nsplit = "test"\nitems = ["lettuce"]\n'
    )
    result = runner.invoke(
        app, ["reproduce", "--out", str(tmp_path / "r"), "--dishes", str(dishes)]
    )
    assert result.exit_code == 2
    assert "no calibration dishes" in result.output


def test_bad_decision_log_names_file_and_line(tmp_path: Path) -> None:
    log = tmp_path / "decisions.jsonl"
    log.write_text('{"schema": "biteask.decisions/1"}\n')
    result = runner.invoke(app, ["metrics", str(log)])
    assert result.exit_code == 2
    assert f"{log}:1: field `module`: Field required" in result.output
