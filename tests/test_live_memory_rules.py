"""The rules beyond the paper run live: the conformal rules, per module and for the whole bite.

The dish "tiny" (banana, strawberry; one bite each) is eaten with the
simulated backend and robot. ``conformal_joint`` is fitted with
``fit_bite`` on both modules' calibration data; before it was, ``biteask
session --rule-m1 conformal_joint`` failed with a ValueError.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.live.log import SessionLog
from biteask.live.questions import Question, Reply
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.rules import Conformal, ConformalJoint
from live_testkit import TINY
from test_live_session_stop import ScriptedFront

#: "tiny", and a calibration dish for the conformal rules to be fitted on.
DISHES = (
    TINY
    + """
[[dishes]]
name = "cal"
split = "calibration"
description = "Calibration."
items = ["banana", "strawberry", "oatmeal", "sausage"]
"""
)


#: Each bite's true food (m1) and action (m2).
TRUTH = {
    "bite-1": {"m1": "banana", "m2": "scoop"},
    "bite-2": {"m1": "strawberry", "m2": "skewer"},
}


class TruthFront(ScriptedFront):
    """Answers every question with the truth: bite 1 is the banana (scoop), bite 2 the
    strawberry (skewer); whatever the rules ask, and in whatever order."""

    def __init__(self) -> None:
        super().__init__([])

    async def ask(self, question: Question) -> Reply:
        self.asked.append(question)
        bite, _, module = question.id.split("/")[:3]
        return Reply(TRUTH[bite][module], 0.0, "script")


def _meal(tmp_path: Path, rule: str, alpha: float = 0.1) -> tuple[str, SessionLog, object]:
    tiny = tmp_path / "tiny.toml"
    tiny.write_text(DISHES, encoding="utf-8")
    settings = SessionSettings(rule_m1=rule, rule_m2=rule, alpha=alpha, max_timesteps=2)
    front = TruthFront()
    session = open_session(tmp_path / "meal.db", front, SessionSources(dishes=str(tiny)), settings)
    rules = session.rules
    reason = asyncio.run(session.run())
    return reason, session.log, rules


@pytest.mark.parametrize(
    ("rule", "cls"), [("conformal", Conformal), ("conformal_joint", ConformalJoint)]
)
def test_a_conformal_rule_runs_a_meal(tmp_path: Path, rule: str, cls: type[Conformal]) -> None:
    reason, log, rules = _meal(tmp_path, rule, alpha=0.2)
    assert reason == "finished"
    fitted = rules["m1"]  # type: ignore[index]
    assert isinstance(fitted, cls) and fitted.schedule.base == 0.2
    decision = log.find("bite-1/t-1/m1/decision")
    assert decision is not None and decision.data["rule"] == rule
    # The decision logs the conformal quantities: q̂ at α = 0.2, and the set's size.
    quantities = decision.data["quantities"]
    assert quantities["alpha"] == pytest.approx(0.2)
    assert 0.0 <= quantities["q_hat"] <= 1.0
    assert decision.data["queried"] == (quantities["set_size"] != 1)
    assert log.meta["settings"]["alpha"] == 0.2
    log.close()


def test_the_joint_rule_shares_one_calibration(tmp_path: Path) -> None:
    _, log, rules = _meal(tmp_path, "conformal_joint")
    m1, m2 = rules["m1"], rules["m2"]  # type: ignore[index]
    # One calibration for the bite: both modules' scores are the same max(m1, m2) scores.
    assert list(m1.scores_) == list(m2.scores_)
    assert not any(math.isnan(s) for s in m1.scores_)
    log.close()


def test_an_old_log_without_alpha_still_opens() -> None:
    old = SessionSettings().as_dict()
    for key in ("alpha", "memory", "memory_file"):
        old.pop(key)
    assert SessionSettings.from_dict(old).alpha == 0.1


def test_alpha_out_of_range_names_the_option() -> None:
    with pytest.raises(BiteaskInputError, match="--alpha"):
        SessionSettings(alpha=1.5).check()


def test_the_which_module_rule_runs_a_meal(tmp_path: Path) -> None:
    # fit_bite tells each instance its module; before, fit refused and the session failed.
    reason, log, rules = _meal(tmp_path, "which_module")
    assert reason == "finished"
    assert [r.module_.name for r in rules.values()] == ["m1", "m2"]  # type: ignore[attr-defined]
    decision = log.find("bite-1/t-1/m2/decision")
    assert decision is not None and set(decision.data["quantities"]) >= {"J_ask", "J_act"}
    log.close()
