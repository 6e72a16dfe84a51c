"""The run checks every rule as it decides (as check_rule does), and names a bad one.

A rule whose verdicts have one row too few, or that writes into its
features, stops the run with exit 1 and one line naming the rule, its file
and what was wrong: in ``reproduce``, in ``study`` (in this process and in
worker processes) and in a single decision (what the live session calls).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.outputs import Candidate, ModuleOutput
from biteask.rules import resolve_rule
from biteask.rules.runtime import RuleFault

SHORT = """
from biteask.rules import Rule, Verdicts


class Short(Rule):
    name = "short"
    title = "SHORT"
    colour = "tab:red"

    def decide_many(self, features, workload):
        # One row too few.
        return Verdicts(features.c_star[1:] < 60.0, self.common(workload[1:]))
"""

WRITER = """
from biteask.rules import Rule, Verdicts


class Writer(Rule):
    name = "writer"
    title = "WRITER"
    colour = "tab:brown"

    def decide_many(self, features, workload):
        features.c_star[:] = 0.0  # writes into what the engine keeps
        return Verdicts(features.c_star < 60.0, self.common(workload))
"""

INTEGER = """
import numpy as np
from biteask.rules import Rule, Verdicts


class Integer(Rule):
    name = "integer"
    title = "INTEGER"
    colour = "tab:pink"

    def decide_many(self, features, workload):
        return Verdicts((features.c_star < 60.0).astype(np.int64), self.common(workload))
"""

CASES = [
    ("short_rule.py", SHORT, "Short", "short", "queried must be a bool array of shape"),
    ("writer_rule.py", WRITER, "Writer", "writer", "decide_many wrote into its features"),
    ("integer_rule.py", INTEGER, "Integer", "integer", "queried must be a bool array"),
]
IDS = [case[3] for case in CASES]
RUN = ["--epsilons", "0.2,0.4", "--n-batch", "2", "--max-timesteps", "2", "--no-plots"]


def rule_file(tmp_path: Path, file: str, text: str) -> Path:
    path = tmp_path / file
    path.write_text(text, encoding="utf-8")
    return path


def assert_named(output: str, path: Path, rule: str, problem: str) -> None:
    text = " ".join(output.split())
    assert f"error: rule '{rule}' ({path.resolve()}): {problem}" in text, output
    assert "could not broadcast" not in text and "Traceback" not in text


@pytest.mark.parametrize(("file", "text", "cls", "rule", "problem"), CASES, ids=IDS)
def test_reproduce_names_a_bad_rule(
    tmp_path: Path, file: str, text: str, cls: str, rule: str, problem: str
) -> None:
    path = rule_file(tmp_path, file, text)
    args = ["reproduce", "--rules", f"baseline,{path}:{cls}", *RUN, "--out", str(tmp_path / "r")]
    done = CliRunner().invoke(app, args)
    assert done.exit_code == 1, done.output
    assert_named(done.output, path, rule, problem)


@pytest.mark.parametrize("executor", ["serial", pytest.param("process", marks=pytest.mark.slow)])
@pytest.mark.parametrize(("file", "text", "cls", "rule", "problem"), CASES[:2], ids=IDS[:2])
def test_study_names_a_bad_rule(
    tmp_path: Path, executor: str, file: str, text: str, cls: str, rule: str, problem: str
) -> None:
    path = rule_file(tmp_path, file, text)
    args = ["study", "--rules", f"baseline,{path}:{cls}", "--seeds", "4", *RUN]
    args += ["--no-references", "--executor", executor, "--workers", "2"]
    done = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "s")])
    assert done.exit_code == 1, done.output
    assert_named(done.output, path, rule, problem)


@pytest.mark.parametrize(("file", "text", "cls", "rule", "problem"), CASES, ids=IDS)
def test_one_decision_is_checked_too(
    tmp_path: Path, file: str, text: str, cls: str, rule: str, problem: str
) -> None:
    # Rule.decide, which the live session calls for each decision.
    found = resolve_rule(f"{rule_file(tmp_path, file, text)}:{cls}")()
    outputs = [ModuleOutput((Candidate("banana", 40.0),))]
    with pytest.raises(RuleFault, match=problem) as caught:
        found.decide(outputs, 0.3)
    assert caught.value.rule == rule and caught.value.file.endswith(file)


def test_a_fault_pickles_whole() -> None:
    fault = RuleFault("short", "short_rule.py", "queried must be …")
    again = pickle.loads(pickle.dumps(fault))
    assert (again.rule, again.file, again.problem, str(again)) == (
        "short",
        "short_rule.py",
        "queried must be …",
        "rule 'short' (short_rule.py): queried must be …",
    )


def test_only_biteasks_own_rules_skip_the_read_only_views(tmp_path: Path) -> None:
    from biteask.rules import Rule2, with_retry
    from biteask.rules.runtime import shipped

    # biteask's rules (each passes check_rule in tests/test_rule_check.py) are
    # handed the arrays as they are; a user's rule, or a user's subclass of a
    # built-in, or a built-in wrapper around a user's rule, gets read-only views.
    user = resolve_rule(f"{rule_file(tmp_path, 'writer_rule.py', WRITER)}:Writer")
    subclass = type("Mine", (Rule2,), {"__module__": "my_rules"})
    assert shipped(Rule2) and shipped(with_retry(Rule2))
    assert not any(shipped(c) for c in (user, subclass, with_retry(user)))
