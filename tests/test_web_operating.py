"""The person's page with ``--target-sr``: "Ask me less / more", and one person's meals in a row.

A press moves every steered target by 0.05 (never past 0.05 or 0.95); the person's settings
keep the target and the controller's state after every update, and the folder's next meal
starts from them (``knob_start`` says ``carried``), also after the server restarts.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")

from biteask.errors import BiteaskInputError
from biteask.live.session_data import SessionSettings
from biteask.web.hub import HubSettings, SessionHub

STEERED = SessionSettings(rule_m1="rule_2", targets=(("m1", 0.64),))


def _hub(folder: Path, settings: SessionSettings = STEERED) -> SessionHub:
    return SessionHub(folder, HubSettings(settings=settings, motion_seconds=0.0))


def test_presses_move_the_target_and_the_persons_settings_keep_it(tmp_path: Path) -> None:
    hub = _hub(tmp_path)
    live = hub.get(hub.open_new())
    try:
        asyncio.run(live.ask("more"))
        asyncio.run(live.ask("more"))
        asyncio.run(live.ask("less"))
        assert live.engine.operating[0].controller.target == 0.69
        assert live.person.asking == {"m1": 0.69}
        targets = [
            (e.data["old_target"], e.data["new_target"])
            for e in live.engine.log.events("knob_target")
        ]
        assert targets == [(0.64, 0.69), (0.69, 0.74), (0.74, 0.69)]
        (level,) = live.asking_levels()
        assert "at most 31 wrong guesses in 100" in level["words"]
        with pytest.raises(BiteaskInputError, match="direction"):
            asyncio.run(live.ask("sideways"))
    finally:
        hub._close(live)


def test_a_press_at_the_end_of_the_range_changes_nothing(tmp_path: Path) -> None:
    hub = _hub(tmp_path, SessionSettings(rule_m1="rule_2", targets=(("m1", 0.94),)))
    live = hub.get(hub.open_new())
    try:
        asyncio.run(live.ask("more"))
        asyncio.run(live.ask("more"))  # 0.95 is the most: no event, the level says so
        assert [e.data["new_target"] for e in live.engine.log.events("knob_target")] == [0.95]
        assert live.asking_levels()[0]["most"] is True
    finally:
        hub._close(live)


def test_the_next_meal_starts_where_the_persons_last_one_ended(tmp_path: Path) -> None:
    hub = _hub(tmp_path)
    first = hub.get(hub.open_new())
    op = first.engine.operating[0]
    (start,) = first.engine.log.events("knob_start")
    assert (start.data["from"], start.data["position"]) == ("default", 2.0)
    asyncio.run(first.ask("more"))  # target 0.69: α = 0.31
    # One attempt where m1 acted and the bite failed, as the session tells its controller.
    op.controller.observe(np.array([True]))
    asyncio.run(first.kept_knob(op))
    assert first.person.operating["m1"]["state"]["position"] == pytest.approx(2.69)
    second = hub.get(hub.open_new())
    (carried,) = second.engine.log.events("knob_start")
    assert carried.data["from"] == "carried"
    assert carried.data["position"] == pytest.approx(2.69)
    assert carried.data["state"]["target"] == 0.69
    assert second.engine.settings.targets == (("m1", 0.69),)
    for live in (first, second):
        hub._close(live)

    # The server restarts on the folder: the meals resume, a third one carries on too.
    again = _hub(tmp_path)
    again.resume_all()
    third = again.get(again.open_new())
    try:
        (start3,) = third.engine.log.events("knob_start")
        assert (start3.data["from"], start3.data["state"]["target"]) == ("carried", 0.69)
        assert start3.data["position"] == pytest.approx(2.69)
    finally:
        for live in list(again.sessions.values()):
            again._close(live)


def test_a_carried_state_of_another_rule_is_not_taken(tmp_path: Path) -> None:
    hub = _hub(tmp_path)
    first = hub.get(hub.open_new())
    asyncio.run(first.ask("less"))
    hub._close(first)
    # The server now steers rule_1a on m1: rule_2's ladder means nothing to it.
    other = _hub(tmp_path, SessionSettings(rule_m1="rule_1a", targets=(("m1", 0.64),)))
    other.resume_all()
    live = other.get(other.open_new())
    try:
        (start,) = live.engine.log.events("knob_start")
        assert start.data["from"] == "default"
        assert (start.data["rule"], start.data["state"]["target"]) == ("rule_1a", 0.59)
    finally:
        for each in list(other.sessions.values()):
            other._close(each)


def test_a_meal_that_steers_nothing_has_no_asking_level(tmp_path: Path) -> None:
    hub = _hub(tmp_path, SessionSettings())
    live = hub.get(hub.open_new())
    try:
        assert live.asking_levels() == []
        assert live.engine.log.events("knob_start") == []
    finally:
        hub._close(live)


def test_the_asking_route_refuses_a_meal_that_steers_nothing_and_a_bad_direction(
    tmp_path: Path,
) -> None:
    from web_server import ServeProcess

    plain = ServeProcess.start(tmp_path / "plain", "--motion-seconds", "0.05")
    steered = ServeProcess.start(
        tmp_path / "steered", "--rule-m1", "rule_2", "--target-sr", "m1=0.64"
    )
    try:
        for server, direction, status in ((plain, "more", 409), (steered, "up", 422)):
            with server.api() as api:
                page = api.get("/s/meal-1/settings")
                token = page.text.split('name="csrf" value="', 1)[1].split('"', 1)[0]
                answer = api.post("/s/meal-1/asking", data={"csrf": token, "direction": direction})
                assert answer.status_code == status, answer.text
        with steered.api() as api:
            page = api.get("/s/meal-1/settings")
            assert page.text.count('class="asking-button"') == 2
            token = page.text.split('name="csrf" value="', 1)[1].split('"', 1)[0]
            moved = api.post("/s/meal-1/asking", data={"csrf": token, "direction": "less"})
            assert moved.status_code == 303
            assert moved.headers["location"] == "/s/meal-1/settings"
            assert "at most 41 wrong guesses in 100" in api.get("/s/meal-1/settings").text
            no_token = api.post("/s/meal-1/asking", data={"direction": "less"})
            assert no_token.status_code == 403
    finally:
        plain.stop()
        steered.stop()
