"""Rules by name: resolve_rule checks a rule when it is named, not after the protocol ran."""

from __future__ import annotations

import dataclasses
import pickle
import textwrap
from pathlib import Path

import numpy as np
import pytest

from biteask.calibration import ConfidenceIntervals
from biteask.cli.common import parse_rules
from biteask.errors import BiteaskInputError
from biteask.outputs import Candidate, FloatArray, ModuleOutput
from biteask.protocol.run import ProtocolConfig, progress_steps
from biteask.rules import (
    RULE_TITLES,
    NotFittedError,
    Rule,
    Rule1a,
    Rule1b,
    Rule2,
    TimestepFeatures,
    Verdicts,
    describe_rule,
    resolve_rule,
    rule_takes_epsilon,
)

M1 = ConfidenceIntervals(93.62, 12.51, 5.82, 11.66)


class Echo(Rule):
    """Asks iff w < ε (a rule that takes ε)."""

    name = "echo"
    title = "ECHO"
    colour = "tab:cyan"
    takes_epsilon = True

    def __init__(self, epsilon: float = 0.5) -> None:
        self.epsilon = epsilon

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert self.epsilon is not None
        return Verdicts(workload < self.epsilon, self.common(workload))


def test_built_in_rules_carry_their_display_on_the_class() -> None:
    assert (Rule1a.title, Rule1a.colour, Rule1a.marker) == ("RULE 1A", "tab:blue", "o")
    assert describe_rule("rule_1b") == describe_rule(Rule1b.name)
    assert describe_rule("rule_2").takes_epsilon and not describe_rule("baseline").takes_epsilon
    # A name no class is known by: its name in capitals, black, a dot.
    unknown = describe_rule("from_a_log")
    assert (unknown.title, unknown.colour, unknown.marker) == ("FROM A LOG", "black", ".")
    assert RULE_TITLES["rule_2"] == "RULE 2" and RULE_TITLES["from_a_log"] == "FROM A LOG"


def test_resolve_by_name_class_and_module_path() -> None:
    assert resolve_rule("rule_2") is Rule2
    assert resolve_rule("biteask.rules:Rule1a") is Rule1a
    assert resolve_rule(Echo) is Echo
    assert describe_rule("echo").title == "ECHO" and rule_takes_epsilon("echo")


def test_fit_learns_the_intervals_with_a_trailing_underscore() -> None:
    rule = Rule1a(epsilon=0.4)
    with pytest.raises(NotFittedError, match="fit"):
        rule.decide([ModuleOutput((Candidate("banana", 50.0),))], 0.3)

    class Calibration:  # what fit reads of a ModuleCalibration
        intervals = M1

    fitted = rule.fit(Calibration())  # type: ignore[arg-type]
    assert fitted is rule and rule.intervals_ is M1
    assert rule.decide([ModuleOutput((Candidate("banana", 81.10),))], 0.35).queried is True


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("rule_9", "unknown rule 'rule_9'"),
        ("no_such_module_xyz:Rule", "cannot import 'no_such_module_xyz'"),
        ("biteask.rules:NoSuchRule", "module 'biteask.rules' has no class 'NoSuchRule'"),
        ("biteask.rules:RULE_NAMES", "is not a class"),
        ("biteask.calibration:ConfidenceIntervals", "is not a rule: it has no name, title"),
        (":Rule", "is not module:Class"),
        ("missing/file.py:Rule", "no rule file missing/file.py"),
    ],
)
def test_bad_rules_fail_when_named(spec: str, problem: str) -> None:
    with pytest.raises(BiteaskInputError, match="--rules") as info:
        parse_rules(f"baseline,{spec}")
    assert problem in str(info.value)


def test_a_rule_may_not_take_a_built_in_name() -> None:
    class Impostor(Echo):
        name = "rule_2"

    with pytest.raises(BiteaskInputError, match="the name of the built-in Rule2"):
        resolve_rule(Impostor)
    with pytest.raises(BiteaskInputError, match=r"title must be a non-empty string"):
        resolve_rule(type("Untitled", (Echo,), {"name": "untitled", "title": ""}))


def test_a_rule_in_a_file_by_path(tmp_path: Path) -> None:
    (tmp_path / "my_half_rule.py").write_text(
        textwrap.dedent(
            """
            import numpy as np
            from biteask.rules import Rule, Verdicts

            class Half(Rule):
                name = "half"
                title = "HALF"
                colour = "tab:brown"

                def decide_many(self, features, workload):
                    return Verdicts(np.arange(len(workload)) % 2 == 0, self.common(workload))
            """
        )
    )
    (cls,) = parse_rules(f"{tmp_path / 'my_half_rule.py'}:Half")
    assert cls.name == "half" and describe_rule("half").colour == "tab:brown"
    zeros, ids = np.zeros(3), np.zeros(3, dtype=np.int64)
    features = TimestepFeatures(zeros, zeros, zeros, zeros, zeros, zeros, ids, ids)
    verdicts = cls().decide_many(features, zeros)
    assert verdicts.queried.tolist() == [True, False, True]


def test_config_holds_names_and_classes() -> None:
    config = ProtocolConfig(rules=("baseline", Echo), epsilons=(0.1, 0.2, 0.3))
    assert config.rules == config.rule_names == ("baseline", "echo")
    assert config.rule_classes[1] is Echo
    assert config.grid("echo") == (0.1, 0.2, 0.3) and config.grid("baseline") == (None,)
    # 3 + 2 modules × ((1 + 1) + (3 + 1)) + 2 rules end to end.
    assert progress_steps(config) == 3 + 2 * (2 + 4) + 2
    again = dataclasses.replace(config, seed=5)
    assert (again.rules, again.rule_classes, again.seed) == (config.rules, config.rule_classes, 5)
    assert pickle.loads(pickle.dumps(config)) == config
    assert hash(again) != hash(config)
    with pytest.raises(ValueError, match="more than once: echo"):
        ProtocolConfig(rules=(Echo, "echo"))
    with pytest.raises(BiteaskInputError, match="rules: unknown rule 'rule_9'"):
        ProtocolConfig(rules=("rule_9",))
