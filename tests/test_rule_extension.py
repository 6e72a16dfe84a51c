"""Adding a rule is one file: a rule class defined here goes through every table and plot.

The rule: ask iff c* < 60 (no ε, one trial per timestep), in tab:purple. On
the hand-worked scripted backend of tests/test_oracle_protocol.py (T = 3,
N_batch = 1; every calibration answer is the truth at 90, so nothing is asked
on the calibration dish and every module has TN = 2 there):

  m1 test: A t1 "grape" 60 (right; 60 is not < 60: silent) → TN
           B t1 "apple" 90 (wrong, silent) → FN; t2 "apple" 50 (asks) → TP
           → FP 0, FN 1, TP 1, TN 1; N_q 1; SR = (TP + FP + TN)/n = 2/3
  m2 test (on m1's labels, every answer at 90, never < 60): as the baseline,
           FP 0, FN 3, TP 0, TN 2
  end to end, test: A t1 m1 silent and right, m2 "scoop" 90 silent and wrong → fail
           A t2 both right → ok
           B t1 both silent and wrong → fail
           B t2 m1 asks (50); m2 hears "pea", answers "scoop" 40 < 60, asks → ok
           → 4 timesteps, 2 successes, SR 0.50; N_q 1 timestep, questions 2;
             TP 1 (B t2), FN 2 (A t1, B t1), TN 1 (A t2), FP 0

examples/low_confidence_rule.py (docs/extending.md's example) is the same rule with
a threshold parameter, and must give the same numbers.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import matplotlib
import pytest
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from typer.testing import CliRunner

from biteask.cli import app
from biteask.outputs import FloatArray
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.simulation import SimulationSettings
from biteask.report import write_report
from biteask.report.results import from_protocol
from biteask.rules import Rule, TimestepFeatures, Verdicts, describe_rule
from biteask.spec import Mode
from biteask.workload import DecayingWorkload
from test_oracle_protocol import CATALOG, DISHES, ScriptedBackend

matplotlib.use("Agg")

EXAMPLE = Path(__file__).parents[1] / "examples" / "low_confidence_rule.py"


class Purple(Rule):
    """Ask iff c* < 60."""

    name = "purple"
    title = "PURPLE 60"
    colour = "tab:purple"
    marker = "P"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        return Verdicts(
            features.c_star < 60.0, {"c_star": features.c_star, **self.common(workload)}
        )


def load_example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("low_confidence_rule", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(rule: object, keep_tables: bool = True) -> ProtocolResult:
    config = ProtocolConfig(
        rules=("baseline", rule, "rule_1a"),  # type: ignore[arg-type]
        epsilons=(0.5, 1.0),
        settings=SimulationSettings(max_timesteps=3, n_batch=1),
        seed=0,
    )
    return run_protocol(
        ScriptedBackend(), DISHES, CATALOG, config, DecayingWorkload(), keep_tables=keep_tables
    )


def counts(result: ProtocolResult, module: str, rule: str, split: str) -> tuple[int, int, int, int]:
    c = result.confusion(module, rule, split)
    return (c.fp, c.fn, c.tp, c.tn)


@pytest.fixture(scope="module")
def result() -> ProtocolResult:
    return run(Purple)


@pytest.mark.parametrize("keep_tables", [True, False], ids=["tables", "metrics-only"])
@pytest.mark.parametrize("source", ["test class", "example file"])
def test_the_new_rule_gives_the_hand_worked_numbers(source: str, keep_tables: bool) -> None:
    rule = Purple if source == "test class" else load_example().LowConfidence
    got = run(rule, keep_tables)
    name = rule.name
    assert got.config.rules == ("baseline", name, "rule_1a")
    assert got.config.rule_classes[1] is rule
    assert counts(got, "m1", name, "test") == (0, 1, 1, 1)
    m1 = got.confusion("m1", name, "test")
    assert m1.n_queries == 1
    assert m1.success_rate == pytest.approx(2 / 3)
    assert counts(got, "m2", name, "test") == (0, 3, 0, 2)
    for module in ("m1", "m2"):
        assert counts(got, module, name, "calibration") == (0, 0, 0, 2)
        assert got.best(module, name) is None  # no ε: not swept
        assert [p.epsilon for p in got.sweep_of(module, name)] == [None]
    e = got.end_to_end_of(name, "test")
    assert (e.timesteps, e.successes, e.success_rate) == (4, 2, 0.5)
    assert (e.n_queries, e.questions) == (1, 2)
    assert (e.confusion.fp, e.confusion.fn, e.confusion.tp, e.confusion.tn) == (0, 2, 1, 1)
    # The built-in rules around it are untouched (tests/test_oracle_protocol.py's numbers).
    assert counts(got, "m1", "rule_1a", "test") == (1, 1, 1, 0)


def test_rows_list_every_module_rule_and_split(result: ProtocolResult) -> None:
    # Per module and rule, the chosen ε's calibration row and the test row.
    rows = [r for r in from_protocol(result).rows if r.mode == Mode.MODULE and r.best]
    assert len(rows) == 2 * 3 * 2
    purple = [r for r in rows if r.rule == "purple" and r.split == "test"]
    assert [(r.module, r.confusion.tp) for r in purple] == [("m1", 1), ("m2", 0)]


@pytest.fixture
def legends(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, list[tuple[str, str]]]]:
    """(label, colour) of every legend entry of every figure saved, by file name."""
    seen: dict[str, list[tuple[str, str]]] = {}
    save = Figure.savefig

    def spy(fig: Figure, path: Any, *args: Any, **kwargs: Any) -> Any:
        found = list(fig.legends)
        found += [legend for ax in fig.axes if (legend := ax.get_legend()) is not None]
        entries = seen.setdefault(Path(str(path)).name, [])
        for legend in found:
            for text, handle in zip(legend.get_texts(), legend.legend_handles, strict=True):
                entries.append((text.get_text(), _colour(handle)))
        return save(fig, path, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    yield seen


def _colour(handle: Any) -> str:
    if hasattr(handle, "get_color"):
        return to_hex(handle.get_color())
    return to_hex(handle.get_facecolor()[0])


def test_the_new_rule_is_in_every_table_and_plot(
    result: ProtocolResult, tmp_path: Path, legends: dict[str, list[tuple[str, str]]]
) -> None:
    written = {p.name: p for p in write_report(result, tmp_path)}
    for table in ("tables.md", "tables.tex"):
        assert "PURPLE 60" in written[table].read_text(encoding="utf-8"), table
    # The CSV keys rules by name: FP, FN, TP, TN = 0, 1, 1, 1 and N_q 1 (docstring).
    csv_lines = written["tables.csv"].read_text(encoding="utf-8").splitlines()
    assert any(line.startswith("m1,purple,-,test,0,1,1,1,1,") for line in csv_lines)
    doc = json.loads(written["results.json"].read_text(encoding="utf-8"))
    assert doc["modules"]["m1"]["purple"]["test"]["TP"] == 1
    assert doc["end_to_end"]["purple"]["test"]["questions"] == 2
    logged = [json.loads(line) for line in written["decisions.jsonl"].read_text().splitlines()]
    mine = [d for d in logged if d.get("rule") == "purple"]
    # Alone: m1 decides 2 times on the calibration dish and 3 on the test dish
    # (TN + FN + TP), m2 2 + 5; end to end each module decides 2 + 4 times.
    assert len([d for d in mine if d["mode"] == "module"]) == (2 + 3) + (2 + 5)
    assert len([d for d in mine if d["mode"] == "end_to_end"]) == 2 * (2 + 4)
    assert all(d["quantities"].keys() == {"c_star", "w"} for d in mine)
    purple = to_hex("tab:purple")
    for plot in ("sweep.png", "tradeoff.png"):
        assert plot in written
        entries = legends[plot]
        assert any(label.startswith("PURPLE 60") and c == purple for label, c in entries), entries


def test_describe_rule_knows_a_resolved_class(result: ProtocolResult) -> None:
    info = describe_rule("purple")
    assert (info.title, info.colour, info.marker, info.takes_epsilon) == (
        "PURPLE 60",
        "tab:purple",
        "P",
        False,
    )


STUDY_ARGS = ["--seeds", "3", "--epsilons", "0.2,0.4", "--n-batch", "2", "--max-timesteps", "2"]
STUDY_ARGS += ["--no-plots", "--no-end-to-end"]


def study(tmp_path: Path, rules: str, *extra: str) -> dict[str, Any]:
    out = tmp_path / "study"
    done = CliRunner().invoke(
        app, ["study", "--rules", rules, "--out", str(out), *STUDY_ARGS, *extra]
    )
    assert done.exit_code == 0, done.output
    doc: dict[str, Any] = json.loads((out / "study.json").read_text(encoding="utf-8"))
    return doc


def test_biteask_study_runs_a_rule_named_by_its_file(tmp_path: Path) -> None:
    doc = study(tmp_path, f"baseline,{EXAMPLE}:LowConfidence", "--executor", "serial")
    # The references run beside the rules in every study.
    references = ["random", "oracle", "thinned_oracle", "perfect_blame"]
    assert doc["settings"]["rules"] == ["baseline", "low_confidence", *references]
    test = doc["modules"]["m1"]["low_confidence"]["test"]
    # It asks whenever c* < 60, so it asks at least as often as the baseline (never).
    assert test["Nq"]["mean"] >= doc["modules"]["m1"]["baseline"]["test"]["Nq"]["mean"]


@pytest.mark.slow
def test_process_workers_get_the_users_rule(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(EXAMPLE.parent))
    rules = "baseline,low_confidence_rule:LowConfidence"
    serial = study(tmp_path / "serial", rules, "--executor", "serial")
    pooled = study(tmp_path / "pool", rules, "--executor", "process", "--workers", "2")
    # Spawned workers import the rule's module by name and give the same numbers.
    assert pooled["modules"] == serial["modules"]
    assert "low_confidence" in pooled["modules"]["m2"]


@pytest.mark.slow
def test_a_test_file_rule_reaches_process_workers(tmp_path: Path) -> None:
    # This module is importable by name in a spawned worker (pytest put its
    # folder on sys.path, which spawned processes inherit).
    assert __name__ in sys.modules
    rules = f"baseline,{__name__}:Purple"
    serial = study(tmp_path / "serial", rules, "--executor", "serial")
    pooled = study(tmp_path / "pool", rules, "--executor", "process", "--workers", "2")
    assert pooled["modules"]["m1"]["purple"] == serial["modules"]["m1"]["purple"]


def test_the_extending_page_shows_the_example_file_whole() -> None:
    page = (EXAMPLE.parents[1] / "docs" / "extending.md").read_text(encoding="utf-8")
    section = page[page.index("## Adding a rule") :]
    shown = section.split("```py\n", 1)[1].split("```", 1)[0]
    assert shown == EXAMPLE.read_text(encoding="utf-8")
    assert f"{EXAMPLE.parent.name}/{EXAMPLE.name}:LowConfidence" in section


@pytest.mark.slow
def test_ray_workers_get_the_users_rule(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    rules = f"baseline,{EXAMPLE}:LowConfidence"
    serial = study(tmp_path / "serial", rules, "--executor", "serial")
    on_ray = study(tmp_path / "ray", rules, "--executor", "ray", "--workers", "2")
    assert on_ray["modules"] == serial["modules"]
