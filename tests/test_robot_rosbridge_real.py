"""RosbridgeRobot against the loopback robot answering as the real stack does (ada_feeding
ros2-devel behind rosbridge_suite): a cancelled AcquireFood says 99 and CANCELED, the status
topic is silent while nothing changes, goals are rejected while another is active or the
watchdog fails, SegmentAllItems has no server on ros2-devel, and a link can stay down.

Each test of a defect failed on the code before these behaviours were handled (a hang, a wrong
status, a settle that never returns, an empty segmentation goal); the last one guards what
ros2-devel's message has (an empty goal), which did not change.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.robot import AcquisitionOutcome, AcquisitionStatus, Attempt, safety
from biteask.robot.base import RobotDisconnected, RobotRefused, RobotUnreachable
from biteask.robot.mapping import load_mapping
from biteask.robot.rosbridge import RosbridgeRobot
from rosbridge_server import FEEDBACK, NO_SERVER, REJECTED, ActionScript, RosbridgeLoopback

#: A bound no test here should reach (the old code hung or waited its 10 s per look).
QUICK_S = 3.0


@pytest.fixture
def server() -> Iterator[RosbridgeLoopback]:
    with RosbridgeLoopback() as loopback:
        loopback.speak_ada_feeding()
        yield loopback


def robot_on(server: RosbridgeLoopback, service_timeout: float = 10.0) -> RosbridgeRobot:
    return RosbridgeRobot(
        "127.0.0.1", server.port, connect_timeout=5.0, service_timeout=service_timeout
    )


def _stop_while_moving(server: RosbridgeLoopback) -> tuple[AcquisitionOutcome, float]:
    robot = robot_on(server)

    async def go() -> tuple[AcquisitionOutcome, float]:
        task = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)
        started = time.monotonic()
        await robot.cancel()
        outcome = await asyncio.wait_for(task, 10.0)
        return outcome, time.monotonic() - started

    try:
        return asyncio.run(go())
    finally:
        robot.close()


def test_stop_on_the_real_stack_is_canceled_although_the_result_says_99(
    server: RosbridgeLoopback,
) -> None:
    server.actions["AcquireFood"].hold = True
    outcome, _ = _stop_while_moving(server)
    # The fake answered as create_action_servers.py does: goal CANCELED, result status 99.
    (result,) = [m for m in server.received if m.get("op") == "cancel_action_goal"]
    assert server.goal_statuses["AcquireFood"][result["id"]] == 5
    assert outcome.status is AcquisitionStatus.CANCELED, outcome


def test_stop_with_no_result_after_the_cancel_is_canceled_within_a_bounded_time(
    server: RosbridgeLoopback,
) -> None:
    server.actions["AcquireFood"] = ActionScript(feedback=[FEEDBACK], hold=True)
    server.ignore_cancels = True  # rosbridge_suite issue 909: the cancel op does nothing
    outcome, took = _stop_while_moving(server)
    assert outcome.status is AcquisitionStatus.CANCELED, outcome
    assert took < QUICK_S


def _acquire(server: RosbridgeLoopback) -> AcquisitionOutcome:
    robot = robot_on(server)
    try:
        return asyncio.run(asyncio.wait_for(robot.acquire("strawberry", "skewer"), 10.0))
    finally:
        robot.close()


def test_a_goal_rejected_while_the_watchdog_fails_is_a_refusal_not_a_hang(
    server: RosbridgeLoopback,
) -> None:
    server.watchdog_ok = False
    with pytest.raises(RobotRefused, match=f"AcquireFood: {REJECTED}"):
        _acquire(server)
    assert server.refusals == [("AcquireFood", REJECTED)]
    assert server.ops("call_service") == []  # no report of an attempt that never was


def test_a_goal_rejected_while_another_is_active_is_a_refusal(server: RosbridgeLoopback) -> None:
    server.actions["AcquireFood"].hold = True
    other = robot_on(server)

    async def go() -> None:
        asyncio.get_running_loop().create_task(other.acquire("banana", "scoop"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)
        second = robot_on(server)
        try:
            with pytest.raises(RobotRefused, match=REJECTED):
                await asyncio.wait_for(second.acquire("strawberry", "skewer"), 10.0)
        finally:
            second.close()

    try:
        asyncio.run(go())
    finally:
        other.close()
    assert server.most_active == 1


def test_segment_all_items_without_a_server_on_ros2_devel_is_a_refusal(
    server: RosbridgeLoopback,
) -> None:
    server.actions.clear()
    server.speak_ada_feeding(segment=False)
    with pytest.raises(RobotRefused, match=f"SegmentAllItems: {NO_SERVER}"):
        _acquire(server)
    assert [goal["action"] for goal in server.ops("send_action_goal")] == ["SegmentAllItems"]


def _settle_fresh(server: RosbridgeLoopback) -> tuple[int, float]:
    fresh = robot_on(server, service_timeout=10.0)

    async def go() -> tuple[int, float]:
        started = time.monotonic()
        looks = await asyncio.wait_for(safety.settle(fresh), 30.0)
        return looks, time.monotonic() - started

    try:
        return asyncio.run(go())
    finally:
        fresh.close()


def test_settling_an_idle_real_stack_after_a_crash_returns_at_once(
    server: RosbridgeLoopback,
) -> None:
    looks, took = _settle_fresh(server)  # nothing is published: the cancel's reply says idle
    assert looks == 1 and took < QUICK_S
    assert ("/rosapi/action_servers") in [c["service"] for c in server.ops("call_service")]


def test_settling_when_segmentation_has_no_server_returns_at_once(
    server: RosbridgeLoopback,
) -> None:
    server.actions.clear()
    server.speak_ada_feeding(segment=False)
    looks, took = _settle_fresh(server)
    assert looks == 1 and took < QUICK_S
    # The new link's first messages cancel both (safety first), but rosapi lists no
    # SegmentAllItems server: nobody waits for its status, which never comes.
    topics = [sub["topic"] for sub in server.ops("subscribe")]
    assert "SegmentAllItems/_action/status" not in topics


def test_a_goal_left_by_a_crash_is_cancelled_and_settled_on_the_real_stack(
    server: RosbridgeLoopback,
) -> None:
    server.actions["AcquireFood"].hold = True
    dead = robot_on(server)

    async def send_and_die() -> None:
        asyncio.get_running_loop().create_task(dead.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)

    asyncio.run(send_and_die())
    dead.close()
    looks, took = _settle_fresh(server)
    assert server.active("AcquireFood") == [] and looks == 1 and took < QUICK_S


def test_a_link_that_stays_down_gives_up_in_a_bounded_time_and_says_so(
    server: RosbridgeLoopback, monkeypatch: pytest.MonkeyPatch
) -> None:
    server.actions["AcquireFood"].hold = True
    monkeypatch.setattr(safety, "SETTLE_GIVE_UP_S", 2.0, raising=False)
    robot = robot_on(server)
    robot.connect_timeout = 0.5

    async def go() -> float:
        task = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        assert await asyncio.to_thread(server.goal_arrived.wait, 5.0)
        server.refusing = True  # every reconnect is refused from now on
        server.drop()
        with pytest.raises(RobotDisconnected):
            await asyncio.wait_for(task, 10.0)
        started = time.monotonic()
        with pytest.raises(RobotUnreachable, match="2 s"):
            await asyncio.wait_for(safety.settle(robot), 15.0)
        return time.monotonic() - started

    try:
        took = asyncio.run(go())
    finally:
        robot.close()
    assert took < 2.0 + QUICK_S and server.refused >= 1
    assert len(server.active("AcquireFood")) == 1  # the arm's goal is still there


def test_segmentation_carries_the_plates_foods_as_input_labels(server: RosbridgeLoopback) -> None:
    robot = robot_on(server)
    plate = Attempt("bite-1/t-1/robot", plate=("banana", "strawberry"))
    try:
        asyncio.run(robot.acquire("banana", "scoop", attempt=plate))
    finally:
        robot.close()
    segment = server.ops("send_action_goal")[0]
    # SegmentAllItems.action on sriramk/semantic-labeling: string[] input_labels.
    assert segment["args"] == {"input_labels": ["banana", "strawberry"]}


def test_a_mapping_for_ros2_devel_keeps_the_empty_segmentation_goal(
    server: RosbridgeLoopback, tmp_path: Path
) -> None:
    shipped = (resources.files("biteask") / "data" / "ada_feeding.toml").read_text()
    devel = tmp_path / "ros2-devel.toml"
    devel.write_text(shipped.replace('[segment.goal]\ninput_labels = "plate"\n', ""))
    assert load_mapping(devel).segment.goal == {}  # type: ignore[union-attr]
    robot = RosbridgeRobot("127.0.0.1", server.port, mapping=devel, connect_timeout=5.0)
    try:
        asyncio.run(robot.acquire("banana", "scoop", attempt=Attempt("k", plate=("banana",))))
    finally:
        robot.close()
    assert server.ops("send_action_goal")[0]["args"] == {}


def test_a_link_lost_as_the_goal_goes_out_fails_the_goal_instead_of_waiting_for_ever(
    server: RosbridgeLoopback, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The close callback runs on roslibpy's thread; under load it can run between send_goal
    # and the goal's registration, so it saw no goal in flight: acquire then awaited a result
    # that never comes (a held goal). Here the drop is delivered in exactly that window.
    import roslibpy

    server.actions["AcquireFood"].hold = True
    robot = robot_on(server)
    sent = roslibpy.ActionClient.send_goal

    def send_then_drop(self: roslibpy.ActionClient, *args: object, **kwargs: object) -> str:
        goal_id: str = sent(self, *args, **kwargs)
        if self.name == "AcquireFood":  # not the segmentation goal that goes first
            robot._connection_lost()
        return goal_id

    monkeypatch.setattr(roslibpy.ActionClient, "send_goal", send_then_drop)

    async def go() -> None:
        await asyncio.wait_for(robot.acquire("strawberry", "skewer"), QUICK_S)

    try:
        with pytest.raises(RobotDisconnected):
            asyncio.run(go())
    finally:
        robot.close()
    assert "AcquireFood" in robot._orphans  # the next cancel goes to it first


def test_a_service_call_on_a_link_that_drops_fails_at_once_not_after_its_timeout(
    server: RosbridgeLoopback, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A settle's look asks rosapi; if the link drops before the answer, none will come. The
    # look waited its whole service timeout (10 s), and two such looks used up the settle's
    # 12 s: the page said "unreachable" although the robot was back. Here the call is lost
    # (the link dies as it goes out) and the drop follows 0.2 s later.
    import roslibpy

    robot = robot_on(server)
    monkeypatch.setattr(roslibpy.Service, "call", lambda self, *args, **kwargs: None)

    async def go() -> tuple[str, float]:
        await robot._connection()
        asyncio.get_running_loop().call_later(0.2, robot._connection_lost)
        started = time.monotonic()
        with pytest.raises(RobotDisconnected) as raised:
            await robot._reply(robot._call("/rosapi/action_servers", "x", {}), "rosapi")
        return str(raised.value), time.monotonic() - started

    try:
        problem, took = asyncio.run(go())
    finally:
        robot.close()
    assert "closed the connection" in problem
    assert took < QUICK_S
