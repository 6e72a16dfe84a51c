"""One guard window: the person's ``stop_guard_s`` holds the page's answers and the robot.

The page refuses answers for the person's window after STOP (front), and the
robot wrapper refuses to start a motion within a window of its own. Were the
two different, a person who set a longer window would see their answers held
while a motion could still start at the shorter default.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("fastapi")

from biteask.web.hub import HubSettings, SessionHub
from biteask.web.person import PersonSettings


def test_the_robots_window_is_the_persons(tmp_path: Path) -> None:
    hub = SessionHub(tmp_path, HubSettings())
    sid = hub.open_new()  # opened, not started: no event loop, no robot motion
    live = hub.get(sid)
    try:
        live.set_person(PersonSettings(stop_guard_s=12.5))
        assert live.front.stop_guard_s() == 12.5
        assert live.robot.guard_s() == 12.5
        live.set_person(PersonSettings(stop_guard_s=1.0))
        assert live.robot.guard_s() == 1.0
    finally:
        hub._close(live)
