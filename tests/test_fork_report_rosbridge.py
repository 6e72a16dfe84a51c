"""The rosbridge robot reads ada_feeding's food-on-fork detection after each acquisition.

Against the loopback rosbridge server, which runs the food-on-fork node as
ada_feeding_perception's ``food_on_fork_detection.py`` does (it publishes only
while toggled on).
"""

from __future__ import annotations

import asyncio
import copy
import time
from collections.abc import Iterator

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.robot import AcquisitionOutcome, AcquisitionStatus
from biteask.robot.mapping import load_mapping
from biteask.robot.rosbridge import RosbridgeRobot
from rosbridge_server import (
    FEEDBACK,
    FORK_TOGGLE,
    FORK_TOO_FEW_POINTS,
    FORK_TOPIC,
    REPORT_SERVICE,
    ActionScript,
    RosbridgeLoopback,
    mask,
)

pytestmark = pytest.mark.slow  # each test starts a loopback rosbridge server

ITEMS = [mask("food_id_0", 0.6), mask("food_id_1", 0.9)]


@pytest.fixture
def server() -> Iterator[RosbridgeLoopback]:
    with RosbridgeLoopback() as loopback:
        loopback.speak_ada_feeding(copy.deepcopy(ITEMS))
        yield loopback


def attempt(server: RosbridgeLoopback) -> AcquisitionOutcome:
    robot = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)
    try:
        return asyncio.run(robot.acquire("strawberry", "skewer"))
    finally:
        robot.close()


def toggles(server: RosbridgeLoopback, expected: int = 0, wait_s: float = 10.0) -> list[bool]:
    """The toggle calls the server got, waiting up to ``wait_s`` for ``expected`` of them.

    The robot turns detection off without awaiting the reply (fork_topic.py), so that
    call may reach the server after the acquisition has returned, later under load.
    """
    deadline = time.monotonic() + wait_s
    while True:
        calls = [c for c in server.ops("call_service") if c["service"] == FORK_TOGGLE]
        if len(calls) >= expected or time.monotonic() > deadline:
            return [c["args"]["data"] for c in calls]
        time.sleep(0.02)


def test_the_shipped_mapping_names_ada_feedings_detector() -> None:
    fork = load_mapping().fork
    assert fork is not None
    assert (fork.topic, fork.type) == (FORK_TOPIC, "ada_feeding_msgs/msg/FoodOnForkDetection")
    assert (fork.toggle, fork.toggle_type) == (FORK_TOGGLE, "std_srvs/srv/SetBool")
    assert (fork.status_field, fork.success_status, fork.probability_field) == (
        "status",
        1,
        "probability",
    )


def test_the_report_after_an_acquisition_is_the_detectors_probability(
    server: RosbridgeLoopback,
) -> None:
    server.detect_food_on_fork(0.83)
    outcome = attempt(server)
    assert outcome.status is AcquisitionStatus.SUCCESS
    assert outcome.food_on_fork == 0.83
    # Subscribed with the message type; detection turned on after the result, off after.
    (subscribe,) = [s for s in server.ops("subscribe") if s["topic"] == FORK_TOPIC]
    assert subscribe["type"] == "ada_feeding_msgs/msg/FoodOnForkDetection"
    assert toggles(server, expected=2) == [True, False]
    services = [c["service"] for c in server.ops("call_service")]
    assert services.index(REPORT_SERVICE) < services.index(FORK_TOGGLE)
    assert server.fork_published  # published only while on


def test_a_failed_acquisition_reports_too(server: RosbridgeLoopback) -> None:
    server.actions["AcquireFood"] = ActionScript(result={"status": 2}, feedback=[FEEDBACK])
    server.detect_food_on_fork(0.9)
    outcome = attempt(server)
    assert outcome.status is AcquisitionStatus.MOTION_FAILED
    assert outcome.food_on_fork == 0.9  # the wrong item is on the fork, says the robot


def test_a_detection_error_is_no_report(server: RosbridgeLoopback) -> None:
    server.detect_food_on_fork(0.0, status=FORK_TOO_FEW_POINTS)
    outcome = attempt(server)
    assert outcome.succeeded and outcome.food_on_fork is None
    assert server.fork_published and server.fork_published[0]["status"] == -1


def test_a_stack_without_the_detector_gives_no_report(server: RosbridgeLoopback) -> None:
    outcome = attempt(server)  # no toggle service: "Service ... does not exist"
    assert outcome.succeeded and outcome.food_on_fork is None
    assert toggles(server) == [True]
    assert server.fork_published == []


def test_nothing_is_published_before_the_toggle(server: RosbridgeLoopback) -> None:
    server.detect_food_on_fork(0.5)
    asyncio.run(asyncio.sleep(0.1))
    assert server.fork_published == [] and not server.fork_on
    assert attempt(server).food_on_fork == 0.5
