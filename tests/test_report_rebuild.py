"""`biteask report DECISIONS.jsonl --out DIR`: a report folder rebuilt from a decision log.

From a ``biteask.decisions/2`` log (what `biteask reproduce` writes: a run line,
then the decisions) the rebuilt folder is the same bytes, file for file, as the
one `biteask reproduce` wrote. From an old ``biteask.decisions/1`` log (no run
line) every file is the same bytes except where the log lacks something (the
calibration intervals, the seed, T, N_batch, the sample sharing), and there
exactly the lines that say so differ.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from biteask.cli import app
from biteask.report import tables_markdown
from biteask.report.from_log import from_decision_log

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

runner = CliRunner()

PLOTS: tuple[str, ...] = ("sweep.png", "tradeoff.png")
try:
    import matplotlib  # noqa: F401
except ImportError:  # pragma: no cover - the dev extra installs matplotlib
    PLOTS = ()


def _invoke(*args: str) -> Result:
    return runner.invoke(app, list(args))


def as_v1(text: str) -> str:
    """A decisions/2 log as biteask wrote it as decisions/1: no run line, the old schema."""
    lines = text.splitlines(keepends=True)
    assert json.loads(lines[0])["kind"] == "run"
    return "".join(lines[1:]).replace('"biteask.decisions/2"', '"biteask.decisions/1"')


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A reproduce folder A and the folder B rebuilt from the decisions/1 form of its log."""
    a = tmp_path_factory.mktemp("reproduced")
    base = tmp_path_factory.mktemp("base")
    b = base / "rebuilt"
    done = _invoke("reproduce", "--out", str(a))
    assert done.exit_code == 0, done.output
    old = base / "old" / "decisions.jsonl"
    old.parent.mkdir()
    old.write_text(as_v1((a / "decisions.jsonl").read_text(encoding="utf-8")), encoding="utf-8")
    done = _invoke("report", str(old), "--out", str(b))
    assert done.exit_code == 0, done.output
    assert "rebuilt from decisions.jsonl" in " ".join(done.output.split())
    return a, b


def _same_folders(a: Path, b: Path) -> None:
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    for path in a.iterdir():
        assert path.read_bytes() == (b / path.name).read_bytes(), path.name


def test_a_decisions_2_log_rebuilds_the_report_byte_for_byte(
    folders: tuple[Path, Path], tmp_path: Path
) -> None:
    a, _ = folders
    first = json.loads((a / "decisions.jsonl").read_text(encoding="utf-8").splitlines()[0])
    # The run line holds what the report shows besides the decisions.
    assert (first["schema"], first["kind"], first["seed"], first["max_timesteps"]) == (
        "biteask.decisions/2",
        "run",
        0,
        5,
    )
    assert (first["n_batch"], first["samples"], first["tie_break"]) == (10, "shared", "smallest")
    assert first["calibration_intervals"]["m1"]["n_entries"] == 24
    done = _invoke("report", str(a / "decisions.jsonl"), "--out", str(tmp_path / "b"))
    assert done.exit_code == 0, done.output
    _same_folders(a, tmp_path / "b")


def test_a_run_beyond_the_defaults_rebuilds_byte_for_byte(tmp_path: Path) -> None:
    # Every setting the run line keeps, away from its default: the seed, T, N_batch,
    # the sharing, the tie-break, the ε grid, α, memory and the conformal terms.
    a, b = tmp_path / "a", tmp_path / "b"
    run = ["--rules", "baseline,rule_2,conformal,which_module", "--memory", "--alpha", "0.2"]
    run += ["--seed", "3", "--max-timesteps", "4", "--n-batch", "7", "--samples", "per-rule"]
    run += ["--tie-break", "largest", "--epsilons", "0.1,0.3", "--no-plots"]
    assert _invoke("reproduce", "--out", str(a), *run).exit_code == 0
    done = _invoke("report", str(a / "decisions.jsonl"), "--out", str(b), "--no-plots")
    assert done.exit_code == 0, done.output
    _same_folders(a, b)
    ours = json.loads((a / "results.json").read_text(encoding="utf-8"))
    assert (ours["seed"], ours["max_timesteps"], ours["n_batch"]) == (3, 4, 7)
    assert (ours["alpha"], ours["memory"], ours["samples"]) == ("0.2", True, "per-rule")
    assert "conformal" in ours["conformal"]["m1"]
    # The run line says the tie-break: a --tie-break that contradicts it is refused.
    wrong = _invoke("report", str(a / "decisions.jsonl"), "--out", str(tmp_path / "c"))
    assert wrong.exit_code == 0, wrong.output  # left out: the log's own, largest
    refused = _invoke(
        "report",
        str(a / "decisions.jsonl"),
        "--out",
        str(tmp_path / "e"),
        "--tie-break",
        "smallest",
    )
    assert refused.exit_code == 2
    assert refused.output.startswith(
        "error: --tie-break: the log's run line says the run used the largest tie-break, "
        "not smallest"
    )


def test_tables_csv_log_and_plots_of_an_old_log_are_the_same_bytes(
    folders: tuple[Path, Path],
) -> None:
    a, b = folders
    for name in ("tables.csv", *PLOTS):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    # The copy of the log is the old log's own bytes.
    old = as_v1((a / "decisions.jsonl").read_text(encoding="utf-8"))
    assert (b / "decisions.jsonl").read_text(encoding="utf-8") == old
    assert {p.name for p in a.iterdir()} == {p.name for p in b.iterdir()}


def test_tables_md_differs_only_where_the_log_lacks_the_numbers(
    folders: tuple[Path, Path],
) -> None:
    a, b = folders
    ours = (a / "tables.md").read_text(encoding="utf-8")
    # The defaults of reproduce: T = 5, N_batch = 10, seed 0; the calibration
    # intervals of seed 0 (m1 from 24 entries, m2 from 24).
    settings = "T = 5, N_batch = 10, seed = 0; counts"
    intervals = (
        "| Module | μ* | σ* | μ+ | σ+ | entries |\n| --- | --- | --- | --- | --- | --- |\n"
        "| m1 | 92.52 | 13.98 | 6.45 | 12.03 | 24 |\n| m2 | 96.90 | 6.91 | 2.96 | 6.60 | 24 |"
    )
    assert settings in ours and intervals in ours
    expected = ours.replace(
        settings,
        "Rebuilt from the decision log decisions.jsonl; best ε by nMCC, then SR, then the "
        "smallest ε.\nT, N_batch and seed: not in the decision log; counts",
    ).replace(
        intervals,
        "The calibration intervals (μ*, σ*, μ+, σ+) are not in the decision log: they come "
        "from the calibration set, which the log does not hold. `biteask reproduce` writes them.",
    )
    assert (b / "tables.md").read_text(encoding="utf-8") == expected


def test_tables_tex_differs_only_in_the_seed_of_each_caption(folders: tuple[Path, Path]) -> None:
    a, b = folders
    ours = (a / "tables.tex").read_text(encoding="utf-8")
    assert ours.count("; seed 0.}") == 4  # Tables I and II, m1 and m2
    expected = ours.replace("; seed 0.}", "; seed not in the decision log.}")
    assert (b / "tables.tex").read_text(encoding="utf-8") == expected


def test_results_json_holds_null_for_what_the_log_lacks(folders: tuple[Path, Path]) -> None:
    a, b = folders
    ours = json.loads((a / "results.json").read_text(encoding="utf-8"))
    rebuilt = json.loads((b / "results.json").read_text(encoding="utf-8"))
    lacking = ["seed", "max_timesteps", "n_batch", "samples", "calibration_intervals"]
    assert rebuilt.pop("rebuilt_from") == "decisions.jsonl"
    assert rebuilt.pop("not_in_log") == lacking
    assert all(rebuilt[k] is None for k in lacking)
    assert ours["calibration_intervals"]["m1"]["n_entries"] == 24
    # Everything else, the sweep at every ε and end to end included, is the same.
    assert rebuilt == {**ours, **dict.fromkeys(lacking)}


def test_an_old_largest_tie_break_log_needs_the_option_and_then_matches(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    quick = ["--no-plots", "--rules", "baseline,rule_1a,rule_2", "--no-end-to-end"]
    assert _invoke("reproduce", "--out", str(a), "--tie-break", "largest", *quick).exit_code == 0
    log = tmp_path / "old.jsonl"
    log.write_text(as_v1((a / "decisions.jsonl").read_text(encoding="utf-8")), encoding="utf-8")
    refused = _invoke("report", str(log), "--out", str(b), "--no-plots")
    assert refused.exit_code == 2, refused.output
    # Seed 0's m1 Rule 1a sweep is flat at the top: smallest picks 0.05, largest 0.50.
    assert refused.output.startswith("error: --tie-break: the log's test decisions of m1 rule_1a")
    assert "pass --tie-break largest" in refused.output
    assert not b.exists()
    done = _invoke("report", str(log), "--out", str(b), "--no-plots", "--tie-break", "largest")
    assert done.exit_code == 0, done.output
    assert (a / "tables.csv").read_bytes() == (b / "tables.csv").read_bytes()
    assert "END TO END" not in done.output  # the run had no end to end: neither has the report


def test_a_rule_the_package_does_not_know_gets_into_every_table_and_plot(
    folders: tuple[Path, Path], tmp_path: Path
) -> None:
    a, _ = folders
    # The same log with Rule 2 renamed: a rule defined in someone's own file.
    text = as_v1((a / "decisions.jsonl").read_text(encoding="utf-8"))
    log = tmp_path / "decisions.jsonl"
    log.write_text(text.replace('"rule": "rule_2"', '"rule": "my_rule"'), encoding="utf-8")
    out = tmp_path / "out"
    done = _invoke("report", str(log), "--out", str(out))
    assert done.exit_code == 0, done.output
    assert "MY RULE" in done.output
    assert "| MY RULE | 0.05 |" in (out / "tables.md").read_text(encoding="utf-8")
    assert "m1,my_rule,0.05,test," in (out / "tables.csv").read_text(encoding="utf-8")
    assert "MY RULE & 0.05" in (out / "tables.tex").read_text(encoding="utf-8")
    for name in PLOTS:
        assert (out / name).stat().st_size > 0
    # Its rows are those of Rule 2 under another name.
    rows = from_decision_log(log)
    assert rows.best("m1", "my_rule", "test").confusion == (
        from_decision_log(a / "decisions.jsonl").best("m1", "rule_2", "test").confusion
    )
    assert tables_markdown(rows).count("MY RULE") == 5  # Tables I, II × m1, m2; end to end


def _bad(result: Result, start: str, out: Path) -> None:
    """Exit 2, one ``error: WHERE: PROBLEM`` line, nothing written."""
    assert result.exit_code == 2, result.output
    assert result.output.startswith(start), result.output
    assert "Traceback" not in result.output
    assert not out.exists()


def test_bad_logs_are_one_clear_line_and_exit_2(folders: tuple[Path, Path], tmp_path: Path) -> None:
    a, _ = folders
    good = (a / "decisions.jsonl").read_text(encoding="utf-8")
    lines = good.splitlines(True)
    out = tmp_path / "out"
    cases = {
        "empty.jsonl": ("", "the decision log holds no decisions"),
        # results.json is JSON, but not one object per line.
        "results.json": ((a / "results.json").read_text(), "results.json:1: is not valid JSON"),
        # A write cut off in the middle of line 3.
        "torn.jsonl": ("".join(good.splitlines(True)[:2]) + good[:50], "torn.jsonl:3: "),
        "recording.jsonl": ('{"schema": "biteask.recording/1"}\n', "recording.jsonl:1: field"),
        "no-test.jsonl": (
            "".join(line for line in good.splitlines(True) if '"split": "test"' not in line),
            "no-test.jsonl: no decisions on the test dishes (split = test)",
        ),
        "m3.jsonl": (good.replace('"module": "m2"', '"module": "m3"', 1), "m3.jsonl:"),
        "late-run.jsonl": (
            "".join([lines[1], lines[0], *lines[2:]]),
            "late-run.jsonl:2: a run line (kind run) may only be the first line",
        ),
        "bad-run.jsonl": (
            good.replace('"seed": 0,', '"seed": "zero",', 1),
            "bad-run.jsonl:1: field `seed`",
        ),
        "rules-run.jsonl": (
            good.replace('"rules": ["baseline",', '"rules": ["oracle",', 1),
            "rules-run.jsonl: the run line names the rules oracle, rule_1a, rule_1b, rule_2, "
            "the decisions baseline, rule_1a, rule_1b, rule_2: the log is not one protocol run",
        ),
    }
    for name, (text, expected) in cases.items():
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        result = _invoke("report", str(path), "--out", str(out))
        _bad(result, f"error: {path}", out)
        assert expected in result.output, (name, result.output)
    m3 = _invoke("report", str(tmp_path / "m3.jsonl"), "--out", str(out))
    assert "field `module`: 'm3' is not a module of the pipeline (m1, m2)" in m3.output


def test_out_is_checked_before_the_log_is_read(folders: tuple[Path, Path], tmp_path: Path) -> None:
    a, _ = folders
    log = str(a / "decisions.jsonl")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    result = _invoke("report", str(tmp_path / "missing.jsonl"), "--out", str(a_file))
    assert result.exit_code == 2 and result.output.startswith("error: --out: "), result.output
    # Writing into the log's own folder would overwrite the report it came from.
    result = _invoke("report", log, "--out", str(a))
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: --out: ") and "name another folder" in result.output
    result = _invoke("report", log, "--out", str(tmp_path / "x"), "--tie-break", "middle")
    _bad(result, "error: --tie-break: expected one of smallest, largest", tmp_path / "x")


def test_report_is_listed_by_biteask_help() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "biteask.cli", "--help"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "report" in done.stdout and "Rebuild a report folder" in done.stdout
