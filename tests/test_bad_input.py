"""Bad input through the command line: one clear line naming the file or option, exit 2.

Every case here was found by trying it; before the fix each one gave a
traceback, printed a mangled message, or was accepted silently.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner, Result

import biteask.cli.commands
from biteask.cli import app
from biteask.paths import check_output_dir

runner = CliRunner()

#: A quick protocol: one rule, one ε, no end to end, no plots.
QUICK = ["--no-plots", "--rules", "baseline,rule_1a", "--epsilons", "0.4", "--no-end-to-end"]


def _reproduce(*args: str) -> Result:
    return runner.invoke(app, ["reproduce", *args])


def _assert_bad_input(result: Result, *expected: str) -> None:
    """Exit code 2, every expected piece of text, no traceback."""
    assert result.exit_code == 2, result.output
    for text in expected:
        assert text in result.output, (text, result.output)
    assert "Traceback" not in result.output


@pytest.fixture
def protocol_never_runs(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """Replace the protocol with a spy: the test proves the check came first."""
    calls: list[bool] = []

    def spy(*args: Any, **kwargs: Any) -> None:
        calls.append(True)
        raise AssertionError("the protocol ran before --out was checked")

    monkeypatch.setattr(biteask.cli.commands, "run_protocol", spy)
    return calls


# ------------------------------------------------------------- --out ---


def test_out_naming_an_existing_file_fails_before_the_run(
    tmp_path: Path, protocol_never_runs: list[bool]
) -> None:
    existing = tmp_path / "report.txt"
    existing.write_text("keep me\n")
    result = _reproduce("--out", str(existing), *QUICK)
    _assert_bad_input(result, "--out", str(existing), "is a file, not a folder")
    assert protocol_never_runs == []
    assert existing.read_text() == "keep me\n"  # nothing lost


def test_out_under_a_file_fails_before_the_run(
    tmp_path: Path, protocol_never_runs: list[bool]
) -> None:
    existing = tmp_path / "notes.txt"
    existing.write_text("x\n")
    result = _reproduce("--out", str(existing / "report"), *QUICK)
    _assert_bad_input(result, "--out", f"{existing} is a file, not a folder")
    assert protocol_never_runs == []


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0,
    reason="root may write into a read-only folder; the /proc test covers root",
)
def test_out_under_a_read_only_folder_fails_before_the_run(
    tmp_path: Path, protocol_never_runs: list[bool]
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        result = _reproduce("--out", str(locked / "report"), *QUICK)
    finally:
        locked.chmod(0o755)
    _assert_bad_input(result, "--out", f"cannot write into {locked}", "Permission denied")
    assert protocol_never_runs == []
    assert not (locked / "report").exists()


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_out_where_not_even_root_can_create_a_folder(protocol_never_runs: list[bool]) -> None:
    # /proc refuses new entries to every user, root included; permission bits
    # alone (os.access) would say root may write there.
    result = _reproduce("--out", "/proc/biteask-report", *QUICK)
    _assert_bad_input(result, "--out", "cannot create the folder /proc/biteask-report")
    assert protocol_never_runs == []


def test_an_existing_report_folder_is_fine_and_no_probe_is_left(tmp_path: Path) -> None:
    out = tmp_path / "report"
    out.mkdir()
    assert check_output_dir(out) == out
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # nothing created
    assert list(out.iterdir()) == []


def test_a_report_that_cannot_be_written_after_the_run_is_a_clear_error(tmp_path: Path) -> None:
    out = tmp_path / "report"
    (out / "tables.md").mkdir(parents=True)  # a folder where the report writes a file
    result = _reproduce("--out", str(out), *QUICK)
    _assert_bad_input(result, "--out: cannot write the report to", "tables.md")


# ------------------------------------------------------- rich markup ---


def test_bracketed_toml_locations_survive_in_error_messages(tmp_path: Path) -> None:
    foods = tmp_path / "foods.toml"
    foods.write_text('schema = "biteask.foods/1"\n[foods.strawberry]\naction = "slurp"\n')
    result = _reproduce("--out", str(tmp_path / "r"), "--foods", str(foods), *QUICK)
    # The action space is a bracketed list too: rich must not read it as markup.
    _assert_bad_input(
        result,
        f"{foods}: field `foods.strawberry.action`: "
        "must be one of ['skewer', 'scoop', 'twirl'], got 'slurp'",
    )


def test_the_plots_skipped_hint_keeps_its_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # None in sys.modules makes `import matplotlib` raise ImportError, as
    # on an install without the [plots] extra.
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    args = [a for a in QUICK if a != "--no-plots"]
    result = _reproduce("--out", str(tmp_path / "r"), *args)
    assert result.exit_code == 0, result.output
    assert "pip install 'biteask[plots]'" in result.output
    assert not (tmp_path / "r" / "sweep.png").exists()


def test_metrics_prints_bracketed_names_from_the_log_literally(tmp_path: Path) -> None:
    log = tmp_path / "decisions.jsonl"
    # Short names: the table is narrow, and a long cell would be cut with "…".
    log.write_text(json.dumps(_record(rule="r[x]", split="[s]")) + "\n")
    result = runner.invoke(app, ["metrics", str(log)])
    assert result.exit_code == 0, result.output
    assert "r[x]" in result.output and "[s]" in result.output


# ------------------------------------------------ accepted silently ---


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--rules", "rule_1a,rule_1a"], "--rules: rule 'rule_1a' is listed twice"),
        (["--rules", "baseline, rule_2,baseline"], "--rules: rule 'baseline' is listed twice"),
        (["--epsilons", "0.1,0.10"], "--epsilons: epsilon 0.1 is listed twice"),
        (["--seed", "-1"], "--seed: must be >= 0, got -1"),
        (["--sim-difficulty", "nan"], "--sim-difficulty: must be a finite number >= 0, got nan"),
        (["--sim-difficulty", "-1"], "--sim-difficulty: must be a finite number >= 0, got -1.0"),
        (["--sim-temperature", "inf"], "--sim-temperature: must be a finite number > 0, got inf"),
        (["--sim-temperature", "0"], "--sim-temperature: must be a finite number > 0, got 0.0"),
        (["--tie-break", "middle"], "--tie-break: expected one of smallest, largest"),
        (["--samples", "some"], "--samples: expected one of shared, per-rule"),
    ],
)
def test_repeated_or_impossible_options_are_errors(
    tmp_path: Path, protocol_never_runs: list[bool], args: list[str], expected: str
) -> None:
    result = _reproduce("--out", str(tmp_path / "r"), "--no-plots", *args)
    _assert_bad_input(result, expected)
    assert protocol_never_runs == []


# ------------------------------------------------ JSON and encodings ---


def _record(**changes: Any) -> dict[str, Any]:
    """One valid decision-log line, as `biteask reproduce` writes it."""
    record: dict[str, Any] = {
        "schema": "biteask.decisions/1",
        "module": "m1",
        "rule": "rule_1a",
        "epsilon": 0.4,
        "split": "test",
        "mode": "module",
        "dish": "fruit_salad",
        "item": 1,
        "instance": "fruit_salad/step-1#watermelon",
        "target": "watermelon",
        "timestep": 1,
        "clock": 0,
        "queried": True,
        "correct": False,
        "answer": "cherry tomato",
        "workload": 0.35,
        "quantities": {"c_star": 62.1},
        "backend": "simulated",
        "model": "test",
        "simulated": True,
    }
    record.update(changes)
    return record


def test_bad_json_in_a_decision_log_names_file_line_and_column(tmp_path: Path) -> None:
    log = tmp_path / "decisions.jsonl"
    log.write_text(json.dumps(_record()) + '\n{"schema": "biteask.decisions/1",, }\n')
    result = runner.invoke(app, ["metrics", str(log)])
    _assert_bad_input(result, f"{log}:2: is not valid JSON at column 34")


def test_nan_in_a_decision_log_names_line_and_field(tmp_path: Path) -> None:
    log = tmp_path / "decisions.jsonl"
    # json.dumps writes the non-standard NaN token that json.loads accepts.
    log.write_text(json.dumps(_record()) + "\n" + json.dumps(_record(workload=math_nan())) + "\n")
    result = runner.invoke(app, ["metrics", str(log)])
    _assert_bad_input(result, f"{log}:2: field `workload`")


def math_nan() -> float:
    """NaN, spelled out so the reader sees where it comes from."""
    return float("nan")


def test_a_non_utf8_decision_log_names_the_file_and_byte(tmp_path: Path) -> None:
    log = tmp_path / "decisions.jsonl"
    good = (json.dumps(_record()) + "\n").encode()
    latin1 = json.dumps(_record(dish="caf\u00e9"), ensure_ascii=False).encode("latin-1")
    log.write_bytes(good + latin1 + b"\n")
    result = runner.invoke(app, ["metrics", str(log)])
    offset = len(good) + latin1.index(b"\xe9")
    _assert_bad_input(
        result, f"{log}: is not UTF-8 text", f"byte 0xe9 at byte offset {offset}, line 2"
    )


def test_a_decision_log_with_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    log = tmp_path / "decisions.jsonl"
    log.write_bytes(b"\xef\xbb\xbf" + (json.dumps(_record()) + "\r\n").encode())
    result = runner.invoke(app, ["metrics", str(log)])
    assert result.exit_code == 0, result.output
    assert "Metrics of decisions.jsonl" in result.output


@pytest.mark.parametrize("option", ["--foods", "--dishes", "--sim-profile"])
def test_a_non_utf8_toml_file_names_the_file_and_byte(
    tmp_path: Path, protocol_never_runs: list[bool], option: str
) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b"# made on an old editor\n# caf\xe9\n")
    result = _reproduce("--out", str(tmp_path / "r"), option, str(path), *QUICK)
    _assert_bad_input(
        result,
        f"{path}: is not UTF-8 text",
        "byte 0xe9 at byte offset 29, line 2",
        "expected a TOML file saved as UTF-8",
    )
    assert protocol_never_runs == []


def test_a_toml_file_with_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    foods = tmp_path / "foods.toml"
    foods.write_bytes(
        b'\xef\xbb\xbfschema = "biteask.foods/1"\n[foods.banana]\naction = "skewer"\n'
    )
    dishes = tmp_path / "dishes.toml"
    dishes.write_text(
        'schema = "biteask.dishes/1"\n'
        '[[dishes]]\nname = "a"\nsplit = "calibration"\nitems = ["banana"]\n'
        '[[dishes]]\nname = "b"\nsplit = "test"\nitems = ["banana"]\n'
    )
    result = _reproduce(
        "--out", str(tmp_path / "r"), "--foods", str(foods), "--dishes", str(dishes), *QUICK
    )
    assert result.exit_code == 0, result.output


# ----------------------------------------------------------- exit codes ---


@pytest.mark.parametrize(
    "args",
    [
        ["metrics", "no-such-log.jsonl"],
        ["reproduce", "--foods", "no-such-foods.toml"],
        ["reproduce", "--n-batch", "many"],  # typer's own usage error
        ["metrics"],  # missing argument
    ],
)
def test_input_errors_exit_2_in_every_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
