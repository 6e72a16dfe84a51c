"""RosbridgeRobot against a loopback rosbridge server: the messages biteask sends, the statuses
it reads, STOP, and a dropped connection."""

from __future__ import annotations

import asyncio
import copy
from collections.abc import Iterator
from typing import Any

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.robot import AcquisitionOutcome, AcquisitionStatus, Robot, RobotDisconnected
from biteask.robot.rosbridge import RosbridgeRobot
from rosbridge_server import (
    CAMERA_INFO,
    FEEDBACK,
    FORK_TOGGLE,
    HEADER,
    REPORT_SERVICE,
    ActionScript,
    RosbridgeLoopback,
    mask,
)

# As ada_feeding_perception names masks (food_id_N), in the order it returns them.
ITEMS = [mask("food_id_0", 0.6), mask("food_id_1", 0.9)]


@pytest.fixture
def server() -> Iterator[RosbridgeLoopback]:
    with RosbridgeLoopback() as loopback:
        loopback.speak_ada_feeding(copy.deepcopy(ITEMS))
        yield loopback


def reports(server: RosbridgeLoopback) -> list[dict[str, Any]]:
    """The service calls but the food-on-fork toggle (tests/test_fork_report_rosbridge.py)."""
    return [call for call in server.ops("call_service") if call["service"] != FORK_TOGGLE]


def attempt(server: RosbridgeLoopback, item_id: str | None = None) -> AcquisitionOutcome:
    robot = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)
    try:
        return asyncio.run(robot.acquire("strawberry", "skewer", item_id))
    finally:
        robot.close()


def test_one_acquisition_sends_segment_acquire_and_report_as_mapped(
    server: RosbridgeLoopback,
) -> None:
    outcome = attempt(server)
    assert outcome.status is AcquisitionStatus.SUCCESS
    segment, acquire = server.ops("send_action_goal")
    assert (segment["action"], segment["action_type"], segment["args"]) == (
        "SegmentAllItems",
        "ada_feeding_msgs/action/SegmentAllItems",
        {"input_labels": []},  # no plate named: the branch's labels are empty
    )
    assert (acquire["action"], acquire["action_type"]) == (
        "AcquireFood",
        "ada_feeding_msgs/action/AcquireFood",
    )
    # the goal holds exactly AcquireFood's fields; with no item id the surest mask is chosen
    assert acquire["args"] == {
        "header": HEADER,
        "camera_info": CAMERA_INFO,
        "detected_food": ITEMS[1],
    }
    (report,) = reports(server)
    assert report["service"] == REPORT_SERVICE
    assert report["args"] == {"id": "sel-7", "posthoc": [0.5], "action_index": 2, "loss": 0.0}


def test_an_item_id_chooses_that_mask(server: RosbridgeLoopback) -> None:
    attempt(server, item_id="food_id_0")
    assert server.ops("send_action_goal")[1]["args"]["detected_food"] == ITEMS[0]


def test_an_item_id_not_detected_is_a_perception_failure_and_no_goal(
    server: RosbridgeLoopback,
) -> None:
    outcome = attempt(server, item_id="food_id_9")
    assert outcome.status is AcquisitionStatus.PERCEPTION_FAILED
    assert [goal["action"] for goal in server.ops("send_action_goal")] == ["SegmentAllItems"]


def test_a_failed_segmentation_is_a_perception_failure(server: RosbridgeLoopback) -> None:
    server.actions["SegmentAllItems"] = ActionScript(result={"status": 1})
    assert attempt(server).status is AcquisitionStatus.PERCEPTION_FAILED
    assert reports(server) == []


@pytest.mark.parametrize("status", list(AcquisitionStatus))
def test_each_acquire_food_status_maps_to_its_acquisition_status(
    server: RosbridgeLoopback, status: AcquisitionStatus
) -> None:
    server.actions["AcquireFood"] = ActionScript(
        result={"status": int(status)}, feedback=[FEEDBACK]
    )
    assert attempt(server).status is status
    (report,) = reports(server)
    assert report["args"]["loss"] == (0.0 if status is AcquisitionStatus.SUCCESS else 1.0)


def test_a_status_outside_the_mapping_is_unknown(server: RosbridgeLoopback) -> None:
    server.actions["AcquireFood"] = ActionScript(result={"status": 42}, feedback=[FEEDBACK])
    outcome = attempt(server)
    assert outcome.status is AcquisitionStatus.UNKNOWN and "42" in outcome.detail


def test_no_report_without_action_info_as_the_web_app(server: RosbridgeLoopback) -> None:
    server.actions["AcquireFood"] = ActionScript(
        result={"status": 0}, feedback=[{**FEEDBACK, "action_info_populated": False}]
    )
    assert attempt(server).succeeded
    assert reports(server) == []


def test_stop_cancels_the_goal_in_flight(server: RosbridgeLoopback) -> None:
    server.actions["AcquireFood"] = ActionScript(feedback=[FEEDBACK], hold=True)
    robot = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)

    async def go() -> tuple[AcquisitionOutcome, bool]:
        task = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)
        await asyncio.sleep(0.05)
        busy = (await robot.status()).busy
        await robot.cancel()
        return await asyncio.wait_for(task, 5.0), busy

    outcome, busy = asyncio.run(go())
    robot.close()
    assert outcome.status is AcquisitionStatus.CANCELED and busy
    goal = server.ops("send_action_goal")[1]
    (cancel,) = server.ops("cancel_action_goal")
    assert (cancel["id"], cancel["action"]) == (goal["id"], "AcquireFood")


def test_a_server_that_closes_the_connection_raises_robot_disconnected(
    server: RosbridgeLoopback,
) -> None:
    server.actions["AcquireFood"] = ActionScript(hold=True)
    robot = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)

    async def go() -> AcquisitionOutcome:
        task = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)
        server.drop()
        return await asyncio.wait_for(task, 10.0)

    with pytest.raises(RobotDisconnected, match="closed the connection"):
        asyncio.run(go())


def test_no_server_raises_robot_disconnected() -> None:
    with RosbridgeLoopback() as loopback:
        port = loopback.port  # free while nobody listens after the server stops
    robot = RosbridgeRobot("127.0.0.1", port, connect_timeout=0.5)
    with pytest.raises(RobotDisconnected, match="cannot reach rosbridge"):
        asyncio.run(robot.acquire("strawberry", "skewer"))


def test_the_rosbridge_robot_speaks_the_robot_protocol() -> None:
    assert isinstance(RosbridgeRobot("127.0.0.1", 9), Robot)


def test_a_robot_made_after_a_crash_cancels_every_goal_the_dead_one_left(
    server: RosbridgeLoopback,
) -> None:
    server.actions["AcquireFood"] = ActionScript(feedback=[FEEDBACK], hold=True)
    dead = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)

    async def send_and_die() -> None:
        asyncio.get_running_loop().create_task(dead.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)

    asyncio.run(send_and_die())  # the process is gone; its goal is not
    dead.close()
    assert len(server.active("AcquireFood")) == 1
    fresh = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)

    async def settle() -> tuple[bool, bool]:
        before = (await fresh.status()).busy
        await fresh.cancel()
        return before, (await fresh.status()).busy

    try:
        assert asyncio.run(settle()) == (False, False)
    finally:
        fresh.close()
    assert server.active("AcquireFood") == []
    # Every goal of each action, by the ROS 2 action's own cancel service, and rosapi's list
    # of servers; each cancel's reply says what to wait for. The cancels go out in the
    # actions' order. roslibpy sends from its reactor thread (callFromThread), so where the
    # rosapi read falls among them is not fixed (under load it has come first); it is a
    # read, and no goal goes out before the cancels (the safety tests hold that).
    services = [call["service"] for call in server.ops("call_service")]
    cancels = ["AcquireFood/_action/cancel_goal", "SegmentAllItems/_action/cancel_goal"]
    assert sorted(services) == sorted([*cancels, "/rosapi/action_servers"])
    assert [s for s in services if s in cancels] == cancels
    topics = [sub["topic"] for sub in server.ops("subscribe")]
    assert topics[:1] == ["AcquireFood/_action/status"]  # the cancelled goal's end is heard


def test_after_a_dropped_link_the_robot_is_busy_until_its_goal_is_cancelled(
    server: RosbridgeLoopback,
) -> None:
    server.actions["AcquireFood"] = ActionScript(feedback=[FEEDBACK], hold=True)
    robot = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)

    async def go() -> tuple[bool, bool]:
        task = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)
        server.drop()
        with pytest.raises(RobotDisconnected):
            await asyncio.wait_for(task, 10.0)
        busy = (await robot.status()).busy  # the arm may still move
        await robot.cancel()  # reconnects; the cancel is the new link's first message
        return busy, (await robot.status()).busy

    try:
        assert asyncio.run(go()) == (True, False)
    finally:
        robot.close()
    assert server.active("AcquireFood") == []
    assert server.first_messages[1]["service"] == "AcquireFood/_action/cancel_goal"
