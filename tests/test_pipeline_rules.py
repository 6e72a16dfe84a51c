"""``--rule MODULE=NAME`` in ``reproduce`` and ``study``: one rule per module, end to end.

The pipeline row runs each module under the rule named for it, at the ε that
rule was given for that module in the ordinary per-module pass. Checked by
hand: a pipeline of one rule is that rule's own row, and a pipeline whose m2
always asks succeeds exactly where m1 is right (m1's own per-module run).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.robot.execution import execution_of

runner = CliRunner()
RULES = "baseline,rule_2,always"
PIPELINE = ["--rule", "m1=always", "--rule", "m2=rule_2"]


def _run(seed: int, module_rules: dict[str, str], keep_tables: bool) -> ProtocolResult:
    catalog = default_catalog()
    config = ProtocolConfig(
        rules=("baseline", "rule_1a", "rule_2", "always"), seed=seed, module_rules=module_rules
    )
    backend = SimulatedBackend(catalog, seed=seed)
    return run_protocol(backend, load_dishes(catalog), catalog, config, keep_tables=keep_tables)


@pytest.mark.parametrize("keep_tables", [True, False])
@pytest.mark.parametrize("seed", [0, 3])
def test_a_pipeline_of_one_rule_is_that_rules_own_row(seed: int, keep_tables: bool) -> None:
    result = _run(seed, {"m2": "rule_2", "m1": "rule_2"}, keep_tables)
    name = result.config.pipeline_names[0]
    assert name == "m1=rule_2+m2=rule_2"  # modules in pipeline order, whatever the order given
    for split in ("calibration", "test"):
        mine, own = result.end_to_end[(name, split)], result.end_to_end[("rule_2", split)]
        assert mine.as_dict() == own.as_dict()
    # Keys in order: every rule's row (as without --rule), then the pipeline's.
    assert [rule for rule, _ in result.end_to_end][-2:] == [name, name]


@pytest.mark.parametrize("keep_tables", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 4])
def test_when_m2_always_asks_the_pipeline_succeeds_where_m1_is_right(
    seed: int, keep_tables: bool
) -> None:
    # m1 never asks; m2 asks at every timestep, and a question always succeeds.
    # So a timestep succeeds iff m1 (first stage, the image alone, as in its own
    # per-module run) is right: the timesteps and successes are m1's baseline run,
    # and there is exactly one question per timestep (N_q = questions = timesteps).
    result = _run(seed, {"m1": "baseline", "m2": "always"}, keep_tables)
    assert execution_of(SimulatedBackend(default_catalog(), seed=seed)) is None  # no slips
    for split in ("calibration", "test"):
        e = result.end_to_end[("m1=baseline+m2=always", split)]
        m1 = result.confusion("m1", "baseline", split)
        assert e.timesteps == m1.tp + m1.tn + m1.fp + m1.fn
        assert e.successes == m1.tn  # baseline never asks: its successes are right answers
        assert e.n_queries == e.questions == e.timesteps
        # And unlike either rule's own row: baseline never asks, always asks twice a step.
        assert result.end_to_end_of("baseline", split).questions == 0
        always = result.end_to_end_of("always", split)
        assert always.questions == 2 * always.timesteps


def test_when_m1_always_asks_only_m1_asks_and_every_timestep() -> None:
    result = _run(2, {"m1": "always", "m2": "baseline"}, False)
    for split in ("calibration", "test"):
        e = result.end_to_end[("m1=always+m2=baseline", split)]
        assert e.n_queries == e.questions == e.timesteps > 0


def test_the_rules_rows_do_not_change_when_a_pipeline_is_added() -> None:
    catalog = default_catalog()
    plain = run_protocol(
        SimulatedBackend(catalog, seed=5),
        load_dishes(catalog),
        catalog,
        ProtocolConfig(rules=("baseline", "rule_2"), seed=5),
    )
    piped = _run(5, {"m1": "rule_2", "m2": "baseline"}, True)
    for (rule, split), outcome in plain.end_to_end.items():
        assert piped.end_to_end[(rule, split)].as_dict() == outcome.as_dict()
    # The pipeline's decisions are not in the decision tables (a log keys by one rule).
    assert len(piped.tables) == len(_run(5, {}, True).tables)


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["--rule", "m3=always", "--rule", "m1=always", "--rule", "m2=always"], "unknown module"),
        (["--rule", "m1=always", "--rule", "m1=rule_2"], "given a rule twice"),
        (["--rule", "m1=rule_9", "--rule", "m2=always"], "unknown rule 'rule_9'"),
        (["--rule", "m1=rule_1b", "--rule", "m2=always"], "is not one of --rules"),
        (["--rule", "m1always"], "expected MODULE=NAME"),
        (["--rule", "=always"], "expected MODULE=NAME"),
        (["--rule", "m1="], "expected MODULE=NAME"),
        (["--rule", "m1=always"], "m2 has none"),
        ([*PIPELINE, "--samples", "per-rule"], "--samples shared"),
        ([*PIPELINE, "--no-end-to-end"], "--no-end-to-end"),
    ],
)
@pytest.mark.parametrize("command", ["reproduce", "study"])
def test_bad_rule_options_exit_2_with_one_line_naming_the_option(
    tmp_path: Path, command: str, args: list[str], problem: str
) -> None:
    out = tmp_path / "out"
    done = runner.invoke(app, [command, "--out", str(out), "--rules", RULES, "--no-plots", *args])
    assert done.exit_code == 2, done.output
    lines = done.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --rule: "), done.output
    assert problem in lines[0]
    assert not out.exists()


def test_a_rule_named_by_its_class_is_the_fitted_one() -> None:
    config = ProtocolConfig(
        rules=("baseline", "rule_1b"), module_rules={"m1": "biteask.rules:Rule1b", "m2": "baseline"}
    )
    assert config.module_rules == (("m1", "rule_1b"), ("m2", "baseline"))


def test_a_bite_rule_is_not_mixed_with_another() -> None:
    with pytest.raises(BiteaskInputError, match="--rule: which_module plans the bite"):
        ProtocolConfig(
            rules=("baseline", "which_module"),
            module_rules={"m1": "which_module", "m2": "baseline"},
        )


def test_reproduce_shows_the_pipeline_wherever_end_to_end_rows_are(tmp_path: Path) -> None:
    plain, piped = tmp_path / "plain", tmp_path / "piped"
    common = ["reproduce", "--rules", RULES, "--no-plots", "--seed", "2"]
    assert runner.invoke(app, [*common, "--out", str(plain)]).exit_code == 0
    done = runner.invoke(app, [*common, "--out", str(piped), *PIPELINE])
    assert done.exit_code == 0, done.output
    assert "m1=always+m2=rule_2" in done.output  # the console's end-to-end table
    before = json.loads((plain / "results.json").read_text())
    after = json.loads((piped / "results.json").read_text())
    row = after["end_to_end"].pop("m1=always+m2=rule_2")
    assert after == before  # everything else as without --rule
    # m1 always asks: a question at every timestep.
    assert row["test"]["Nq"] == row["test"]["timesteps"] > 0
    extra = set((piped / "tables.md").read_text().splitlines()) - set(
        (plain / "tables.md").read_text().splitlines()
    )
    assert len(extra) == 1 and extra.pop().startswith("| m1=always+m2=rule_2 | ")
    for name in ("decisions.jsonl", "tables.csv", "tables.tex"):
        assert (piped / name).read_bytes() == (plain / name).read_bytes()


def test_study_summarises_the_pipeline_and_its_gain_over_the_baseline(tmp_path: Path) -> None:
    plain, piped = tmp_path / "plain", tmp_path / "piped"
    common = ["study", "--seeds", "3", "--rules", RULES, "--no-plots", "--workers", "1"]
    assert runner.invoke(app, [*common, "--out", str(plain)]).exit_code == 0
    done = runner.invoke(app, [*common, "--out", str(piped), *PIPELINE])
    assert done.exit_code == 0, done.output
    name = "m1=always+m2=rule_2"
    before = json.loads((plain / "study.json").read_text())
    after = json.loads((piped / "study.json").read_text())
    assert "module_rules" not in before["settings"]
    assert after["settings"].pop("module_rules") == {name: {"m1": "always", "m2": "rule_2"}}
    cell = after["end_to_end"].pop(name)
    gain = after["differences_vs_baseline"]["end_to_end"].pop(name)
    assert after == before
    assert cell["test"]["Nq"]["n"] == 3
    baseline_sr = before["end_to_end"]["baseline"]["test"]["SR"]["mean"]
    assert gain["test"]["SR"]["mean"] == pytest.approx(
        cell["test"]["SR"]["mean"] - baseline_sr, abs=2e-6
    )
    assert f"| {name} | test |" in (piped / "study.md").read_text()
    assert sum(name in line for line in (piped / "seeds.csv").read_text().splitlines()) == 6


@pytest.mark.parametrize("command", ["reproduce", "study"])
def test_help_describes_the_rule_option(command: str) -> None:
    done = runner.invoke(app, [command, "--help"], env={"COLUMNS": "300"})
    assert done.exit_code == 0
    assert "--rule" in done.output and "MODULE=NAME" in done.output


def test_a_pipeline_of_three_modules_names_each(tmp_path: Path) -> None:
    example = Path(__file__).parent.parent / "examples" / "three_modules.toml"
    common = ["reproduce", "--modules", str(example), "--rules", RULES, "--no-plots"]
    three = ["--rule", "m1=always", "--rule", "m2=rule_2", "--rule", "m3=baseline"]
    done = runner.invoke(app, [*common, "--out", str(tmp_path / "a"), *three])
    assert done.exit_code == 0, done.output
    results = json.loads((tmp_path / "a" / "results.json").read_text())
    row = results["end_to_end"]["m1=always+m2=rule_2+m3=baseline"]
    # m1 asks at every timestep, m3 never; m2 at times (so N_q counts every timestep).
    assert row["test"]["Nq"] == row["test"]["timesteps"] <= row["test"]["questions"]
    done = runner.invoke(app, [*common, "--out", str(tmp_path / "b"), *three[:4]])
    assert done.exit_code == 2
    assert "error: --rule: every module needs a rule: m3 has none" in done.output
