"""The operating point live (``--target-sr`` on ``session``): the controller runs on the
person's own bites, every update is in the log, a resumed meal goes on from the last state.

The controller's law is ACI's (:mod:`biteask.operating.controller`): after an attempt with
f failures among d decisions, u ← clip(u + γ(f − α·d), 0, top), α = 1 − target.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.log import SessionLog
from biteask.live.operating import (
    END_TO_END,
    LiveOperating,
    OperatingPlan,
    asking_words,
    nudge,
    observe_attempt,
    restore,
    set_target,
)
from biteask.operating.controller import KnobController
from biteask.operating.ladder import KnobLadder
from biteask.operating.steered import Steering
from biteask.rules.builtin import Rule2


def _scope(scope: str, target: float, position: float) -> LiveOperating:
    ladder = KnobLadder.of(Rule2, "epsilon", (0.1, 0.2, 0.3, 0.4, 0.5))
    modules = ("m1", "m2") if scope == END_TO_END else (scope,)
    plan = OperatingPlan(scope, Rule2, modules, ladder, position, target)
    return LiveOperating(plan, Steering(ladder, KnobController(target, 1.0, position, top=4.0)))


def _decided(log: SessionLog, bite: int, timestep: int, module: str, queried: bool) -> None:
    """A steered decision of ``module`` as the session logs it."""
    log.append(
        "decision",
        {"queried": queried, "quantities": {"knob_value": 0.3, "position": 2.0}},
        key=f"bite-{bite}/t-{timestep}/{module}/decision",
    )


def test_a_module_fails_only_where_it_acted_and_the_bite_failed(tmp_path: Path) -> None:
    # Target 0.75, γ = 1: α = 0.25, a failure climbs 0.75, a success comes down 0.25.
    op = _scope("m1", 0.75, 2.0)
    path: list[float] = []
    with SessionLog.create(tmp_path / "m.db", {}) as log:
        for bite, (queried, got) in enumerate(
            [(False, False), (False, True), (True, False), (True, True), (False, False)], start=1
        ):
            _decided(log, bite, 1, "m1", queried)
            change = asyncio.run(observe_attempt(log, op, bite, 1, got))
            assert change is not None
            path.append(change["new_position"])
        events = log.events("knob_change")
    # acted and missed: +0.75; acted and got: −0.25; asked (missed or got): −0.25 each.
    assert path == [2.75, 2.5, 2.25, 2.0, 2.75]
    assert [e.data["failures"] for e in events] == [1, 0, 0, 0, 1]
    assert events[0].data["old_position"] == 2.0
    # Rule 2 asks more at a smaller ε: the ladder runs 0.5 (rung 0) … 0.1 (rung 4).
    assert events[0].data["old_value"] == 0.3 and events[0].data["new_value"] == 0.225


def test_end_to_end_fails_where_the_bite_failed_asked_or_not(tmp_path: Path) -> None:
    op = _scope(END_TO_END, 0.5, 1.0)
    with SessionLog.create(tmp_path / "m.db", {}) as log:
        _decided(log, 1, 1, "m1", True)
        _decided(log, 1, 1, "m2", True)
        first = asyncio.run(observe_attempt(log, op, 1, 1, False))
        second = asyncio.run(observe_attempt(log, op, 1, 2, True))
    assert first is not None and second is not None
    assert (first["decisions"], first["failures"], first["new_position"]) == (1, 1, 1.5)
    assert second["new_position"] == 1.0


def test_a_remembered_answer_is_no_decision_and_an_update_is_applied_once(
    tmp_path: Path,
) -> None:
    op = _scope("m2", 0.75, 2.0)
    with SessionLog.create(tmp_path / "m.db", {}) as log:
        # The rule was not consulted (a remembered answer): no quantities of its own.
        log.append("decision", {"queried": False, "quantities": {}}, key="bite-1/t-1/m2/decision")
        assert asyncio.run(observe_attempt(log, op, 1, 1, False)) is None
        _decided(log, 2, 1, "m2", False)
        assert asyncio.run(observe_attempt(log, op, 2, 1, False)) is not None
        # A resumed walk replays the attempt: the log has the update, nothing moves again.
        assert asyncio.run(observe_attempt(log, op, 2, 1, False)) is None
    assert op.controller.position == 2.75


def test_a_resumed_meal_takes_the_last_logged_state_of_each_scope(tmp_path: Path) -> None:
    op = _scope("m1", 0.75, 2.0)
    with SessionLog.create(tmp_path / "m.db", {}) as log:
        _decided(log, 1, 1, "m1", False)
        asyncio.run(observe_attempt(log, op, 1, 1, False))  # 2.0 → 2.75
        asyncio.run(set_target(log, op, 0.8, "person"))  # the counts start afresh at 2.75
        _decided(log, 2, 1, "m1", False)
        asyncio.run(observe_attempt(log, op, 2, 1, True))  # 2.75 − 0.2 = 2.55
        again = _scope("m1", 0.75, 2.0)  # a new process builds it at the default start
        restore(log, [again])
    assert again.controller.state() == op.controller.state()
    assert (again.controller.position, again.controller.target) == (2.55, 0.8)
    assert (again.controller.decisions, again.controller.failures) == (1, 0)


def test_ask_me_less_and_more_move_the_target_by_a_step_within_the_range() -> None:
    assert [nudge(0.64, "less"), nudge(0.64, "more")] == [0.59, 0.69]
    assert [nudge(0.05, "less"), nudge(0.95, "more"), nudge(0.93, "more")] == [0.05, 0.95, 0.95]
    assert "at most 36 wrong guesses in 100" in asking_words("m1", 0.64)
    assert "at most 50 missed bites in 100" in asking_words(END_TO_END, 0.5)


# ------------------------------------------------------------ the terminal ---


def _session(db: Path, *extra: str, replies: str = "1\n" * 300) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["session", "--db", str(db), *extra], input=replies)
    return result.exit_code, result.output


def _events(db: Path) -> dict[str, list[dict[str, Any]]]:
    with SessionLog.open(db) as log:
        out: dict[str, list[dict[str, Any]]] = {}
        for event in log.events():
            out.setdefault(event.kind, []).append({"key": event.key, **event.data})
        return out


def _outcome_failed(events: dict[str, list[dict[str, Any]]], bite: int, timestep: int) -> bool:
    (outcome,) = [o for o in events["outcome"] if o["bite"] == bite and o["timestep"] == timestep]
    return not outcome["succeeded"]


def test_a_terminal_meal_with_a_target_steers_m1_by_the_aci_law(tmp_path: Path) -> None:
    db = tmp_path / "meal.db"
    code, output = _session(db, "--target-sr", "m1=0.75", "--gamma", "0.5")
    assert code == 0, output
    events = _events(db)
    (start,) = events["knob_start"]
    # rule_2 at --epsilon-m1 0.4: rung 2 of the ε grid 0.5, 0.45, …, 0.05 (asking more down it).
    assert (start["from"], start["position"], start["value"]) == ("default", 2.0, 0.4)
    changes = events["knob_change"]
    assert len(changes) >= len(events["image"])  # one update per attempt at least
    decisions = {d["key"]: d for d in events["decision"]}
    position = 2.0
    for change in changes:
        bite, timestep = change["bite"], change["timestep"]
        decided = decisions[f"bite-{bite}/t-{timestep}/m1/decision"]
        failed = not decided["queried"] and _outcome_failed(events, bite, timestep)
        # The law, worked from the decision and the outcome events (not the update's own).
        expected = min(max(round(position + 0.5 * (failed - 0.25), 12), 0.0), 9.0)
        assert change["old_position"] == pytest.approx(position)
        assert change["new_position"] == pytest.approx(expected)
        position = expected
    # Each bite's rung is the one its position and coin give, and m1 decided at it.
    for item in events["operating_item"]:
        lower = int(np.floor(item["position"]))
        weight = item["position"] - lower
        assert item["rung"] == (lower + 1 if item["coin"] < weight else lower)
        m1 = decisions[f"bite-{item['bite']}/t-1/m1/decision"]
        assert m1["quantities"]["knob_value"] == item["knob_value"] == m1["epsilon"]
    with SessionLog.open(db) as log:
        assert log.meta["settings"]["targets"] == [["m1", 0.75]]


def test_end_to_end_steers_both_modules_at_one_rung_and_counts_each_attempt(
    tmp_path: Path,
) -> None:
    db = tmp_path / "meal.db"
    args = ("--rule-m1", "rule_1a", "--rule-m2", "rule_1a", "--target-sr", "end_to_end=0.7")
    code, output = _session(db, *args)
    assert code == 0, output
    events = _events(db)
    decisions = {d["key"]: d for d in events["decision"]}
    # One update per attempt the robot made, failed iff the attempt failed.
    assert [(c["bite"], c["timestep"]) for c in events["knob_change"]] == [
        (o["bite"], o["timestep"]) for o in events["outcome"]
    ]
    position = events["knob_start"][0]["position"]
    for change in events["knob_change"]:
        failed = _outcome_failed(events, change["bite"], change["timestep"])
        assert (change["decisions"], change["failures"]) == (1, int(failed))
        expected = min(max(round(position + (failed - 0.3), 12), 0.0), 9.0)
        assert change["new_position"] == pytest.approx(expected)
        position = expected
    # m2 runs at the rung m1's bite drew (the leader draws, both modules run it).
    for item in events["operating_item"]:
        for module in ("m1", "m2"):
            at = [
                d
                for k, d in decisions.items()
                if k.startswith(f"bite-{item['bite']}/") and d["module"] == module
            ]
            assert {d["quantities"]["knob_value"] for d in at} == {item["knob_value"]}


def test_a_meal_resumed_after_its_input_ended_goes_on_from_the_logged_state(
    tmp_path: Path,
) -> None:
    whole, cut = tmp_path / "whole.db", tmp_path / "cut.db"
    # m2 always asks (questions to end the input at); the simulated robot misses some bites.
    args = ("--target-sr", "m1=0.6", "--rule-m2", "always")
    assert _session(whole, *args)[0] == 0
    # The same meal, its input ending after 3 replies, then resumed to its end.
    code, output = _session(cut, *args, replies="1\n" * 3)
    assert code == 0 and "--resume continues" in output, output
    before = _events(cut).get("knob_change", [])
    assert _session(cut, "--resume")[0] == 0
    after = _events(cut)["knob_change"]
    strip = [{k: v for k, v in c.items() if k != "key"} for c in after]
    assert strip == [
        {k: v for k, v in c.items() if k != "key"} for c in _events(whole)["knob_change"]
    ]
    assert len(after) > len(before) >= 1
    assert any(c["failures"] for c in after)  # the robot's misses moved it up, too


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--target-sr", "m1"], "--target-sr: expected SCOPE=SR"),
        (["--target-sr", "m1=high"], "--target-sr: m1's target must be a number"),
        (["--target-sr", "m1=1.5"], "--target-sr: m1's target must be in (0, 1)"),
        (["--target-sr", "m9=0.5"], "--target-sr: expected SCOPE=SR with SCOPE one of m1, m2"),
        (["--target-sr", "m1=0.6,end_to_end=0.5"], "end_to_end steers every module"),
        (
            ["--target-sr", "m1=0.6", "--rule-m1", "always"],
            "m1's rule always (--rule-m1) has no knob",
        ),
        (["--target-sr", "m1=0.6", "--operating", "ltt"], "--operating: ltt does not run live"),
        (["--target-sr", "m1=0.6", "--operating", "fast"], "--operating: expected ltt or adaptive"),
        (["--target-sr", "m1=0.6", "--gamma", "0"], "--gamma: must be > 0"),
        (["--operating", "adaptive"], "--operating: steers the operating point --target-sr sets"),
        (
            ["--target-sr", "end_to_end=0.6", "--rule-m2", "rule_1a"],
            "end_to_end steers one rule on every module; m1 runs rule_2, m2 runs rule_1a",
        ),
        (["--target-sr", "m1=0.6", "--rule-m1", "random"], "--rule-m1: random is a reference"),
    ],
)
@pytest.mark.parametrize("command", ["session", "serve"])
def test_bad_live_operating_input_is_one_clear_line(
    tmp_path: Path, command: str, args: list[str], words: str
) -> None:
    where = ["--db", str(tmp_path / "m.db")] if command == "session" else ["--dir", str(tmp_path)]
    result = CliRunner().invoke(app, [command, *where, *args])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and words in " ".join(result.output.split()), result.output
    assert not (tmp_path / "m.db").exists() and not list(tmp_path.glob("*.db"))
