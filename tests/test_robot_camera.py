"""RosbridgeRobot.next_frame against the loopback rosbridge server: the subscription it sends,
the frame bytes it returns, a camera that sends nothing, and a dropped connection."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.errors import BiteaskInputError
from biteask.robot import RobotDisconnected
from biteask.robot.mapping import load_mapping
from biteask.robot.rosbridge import RosbridgeRobot
from camera_frames import TOPIC, jpeg_frame
from rosbridge_server import RosbridgeLoopback


@pytest.fixture
def server() -> Iterator[RosbridgeLoopback]:
    with RosbridgeLoopback() as loopback:
        yield loopback


def robot_on(server: RosbridgeLoopback, timeout_s: float = 5.0) -> RosbridgeRobot:
    # A generous connect timeout: a busy machine took over 5 s to connect to the loopback
    # server (a made connection returns at once); the frame timeout is what is tested.
    robot = RosbridgeRobot("127.0.0.1", server.port, connect_timeout=30.0)
    camera = robot.mapping.camera
    assert camera is not None
    robot.mapping = robot.mapping.model_copy(
        update={"camera": camera.model_copy(update={"timeout_s": timeout_s})}
    )
    return robot


def test_the_shipped_mapping_names_the_web_apps_camera_topic() -> None:
    camera = load_mapping().camera
    assert camera is not None
    assert (camera.topic, camera.type) == (TOPIC, "sensor_msgs/msg/CompressedImage")


def test_next_frame_subscribes_and_returns_a_published_frames_bytes(
    server: RosbridgeLoopback,
) -> None:
    server.stream(TOPIC, jpeg_frame)
    robot = robot_on(server)

    async def two() -> tuple[bytes, bytes]:
        return await robot.next_frame(), await robot.next_frame()

    try:
        first, second = asyncio.run(two())
    finally:
        robot.close()
    (subscribe,) = server.ops("subscribe")
    assert subscribe["topic"] == TOPIC
    assert subscribe["type"] == "sensor_msgs/msg/CompressedImage"
    sent = [data for topic, data in server.published if topic == TOPIC]
    assert first in sent and second in sent
    # Each call waits for a frame published after it: the second is a later one.
    assert sent.index(second) > sent.index(first)
    assert first.startswith(b"\xff\xd8\xff")


def test_a_camera_that_sends_nothing_is_a_clear_error(server: RosbridgeLoopback) -> None:
    robot = robot_on(server, timeout_s=0.3)
    try:
        with pytest.raises(BiteaskInputError, match=f"no frame on {TOPIC} within 0.3 s"):
            asyncio.run(robot.next_frame())
    finally:
        robot.close()


def test_a_dropped_connection_while_waiting_is_robot_disconnected(
    server: RosbridgeLoopback,
) -> None:
    robot = robot_on(server, timeout_s=10.0)

    def drop_once_subscribed() -> None:
        server.subscribed.wait(10)
        server.drop()

    threading.Thread(target=drop_once_subscribed, daemon=True).start()
    try:
        with pytest.raises(RobotDisconnected, match="closed the connection"):
            asyncio.run(asyncio.wait_for(robot.next_frame(), 8.0))
    finally:
        robot.close()
