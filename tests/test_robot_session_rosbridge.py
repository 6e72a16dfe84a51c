"""A whole session against the loopback robot speaking ada_feeding's names: goals go out, one at
a time, and a dropped link is settled (every goal cancelled) before "Try again?" is offered.

The dish "tiny" (banana, strawberry) with the rules "always": each bite asks the food and the
action, then the robot segments the plate and sends AcquireFood for ada_feeding's surest mask.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.live.log import SessionLog
from biteask.live.questions import Question, QuestionKind, Reply
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from live_testkit import TINY
from rosbridge_server import RosbridgeLoopback
from test_live_session_stop import ScriptedFront

TIMEOUT_S = 20.0


def _session(tmp_path: Path, port: int, front: ScriptedFront) -> Session:
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    sources = SessionSources(dishes=str(dishes), robot=f"rosbridge:127.0.0.1:{port}")
    settings = SessionSettings(rule_m1="always", rule_m2="always")
    return open_session(tmp_path / "meal.db", front, sources, settings)


def _goals(server: RosbridgeLoopback) -> list[str]:
    return [goal["action"] for goal in server.ops("send_action_goal")]


def test_a_session_against_ada_feeding_names_sends_acquire_food_goals(tmp_path: Path) -> None:
    with RosbridgeLoopback() as server:
        server.speak_ada_feeding()
        front = ScriptedFront(["banana", "scoop", "strawberry", "skewer"])
        session = _session(tmp_path, server.port, front)
        assert asyncio.run(asyncio.wait_for(session.run(), TIMEOUT_S)) == "finished"
        session.log.close()
    # On main biteask asked for item "bite-1": no mask has that name, no AcquireFood went out.
    assert _goals(server) == ["SegmentAllItems", "AcquireFood"] * 2
    acquired = [g["args"]["detected_food"]["item_id"] for g in server.ops("send_action_goal")[1::2]]
    assert acquired == ["food_id_0", "food_id_0"]  # ada_feeding's surest mask
    # SegmentAllItems (sriramk/semantic-labeling) is told the plate's foods as input_labels.
    labels = [g["args"]["input_labels"] for g in server.ops("send_action_goal")[::2]]
    with SessionLog.open(tmp_path / "meal.db") as log:
        plates = [e.data["plate"] for e in log.events("image")]
    assert labels == plates and all(labels)
    with SessionLog.open(tmp_path / "meal.db") as log:
        outcomes = [e.data["status"] for e in log.events("robot_outcome")]
        assert outcomes == ["SUCCESS", "SUCCESS"]
        assert len(log.events("robot_sent")) == 2


class WatchingFront(ScriptedFront):
    """Answers from a list; at the "Try again?" question, notes what the robot side holds."""

    def __init__(self, replies: list[str], server: RosbridgeLoopback) -> None:
        super().__init__(replies)
        self.server = server
        self.at_retry: tuple[list[str], list[str], int] | None = None

    async def ask(self, question: Question) -> Reply:
        if question.kind is QuestionKind.RETRY:
            firsts = [str(m.get("service", m["op"])) for m in self.server.first_messages]
            acquires = _goals(self.server).count("AcquireFood")
            self.at_retry = (self.server.active("AcquireFood"), firsts, acquires)
            self.server.actions["AcquireFood"].hold = False  # the next goal gets there
        return await super().ask(question)


def test_a_dropped_link_cancels_every_goal_first_and_offers_try_again_only_after(
    tmp_path: Path,
) -> None:
    with RosbridgeLoopback() as server:
        server.speak_ada_feeding(hold=True)

        def drop_when_moving() -> None:
            if server.goal_arrived.wait(TIMEOUT_S):
                server.drop()

        threading.Thread(target=drop_when_moving, daemon=True).start()
        front = WatchingFront(["banana", "scoop", "retry", "strawberry", "skewer"], server)
        session = _session(tmp_path, server.port, front)
        assert asyncio.run(asyncio.wait_for(session.run(), TIMEOUT_S)) == "finished"
        session.log.close()
    assert front.at_retry is not None
    active, firsts, acquires = front.at_retry
    # "Try again?" came once the robot had no AcquireFood goal active, after one was sent;
    assert active == [] and acquires == 1
    # the reconnected link's first message cancelled every AcquireFood goal;
    assert firsts == ["send_action_goal", "AcquireFood/_action/cancel_goal"]
    # never two goals at once, and the meal went on with one more goal after "Try again".
    assert server.most_active == 1
    assert _goals(server).count("AcquireFood") == 3
