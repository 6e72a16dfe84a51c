"""A rule that breaks the run's contract mid-meal ends that meal plainly, not the server.

``serve`` runs each meal as a task of its hub: a :class:`RuleFault` raised there
(here: a rule whose verdicts have one row too few) was not caught, so the task
died with a traceback nobody saw and the person's page kept its last screen.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

pytest.importorskip("fastapi")

from biteask.live.session_data import SessionSettings
from biteask.web.hub import HubSettings, SessionHub
from test_rule_runtime import SHORT  # a rule whose verdicts have one row too few


def test_a_bad_rule_ends_the_meal_with_a_plain_screen_and_a_logged_fault(tmp_path: Path) -> None:
    rule_file = tmp_path / "short_rule.py"
    rule_file.write_text(SHORT)
    meals = tmp_path / "meals"
    meals.mkdir()
    hub = SessionHub(meals, HubSettings(settings=SessionSettings(rule_m1=f"{rule_file}:Short")))
    live = hub.get(hub.open_new())
    ended: list[str] = []
    hub.on_end = lambda done: ended.append(done.sid)
    try:
        asyncio.run(asyncio.wait_for(hub._run(live), 30))
        screen = live.front.screen
        faults = [event.data for event in live.engine.log.events("rule_fault")]
    finally:
        hub._close(live)
    assert ended == [live.sid]  # the hub hears that the meal ended, as for any end
    assert screen.kind == "ended"
    assert screen.message is not None and "Nothing you answered is lost" in screen.message
    assert len(faults) == 1
    assert faults[0]["rule"] == "short"
    assert faults[0]["file"] == str(rule_file)
    assert "row" in faults[0]["problem"] or "shape" in faults[0]["problem"]
