"""A loopback rosbridge server for tests: a real WebSocket on 127.0.0.1 speaking rosbridge v2 JSON.

It answers what roslibpy 2.x sends for ROS 2 actions and services:
``send_action_goal`` → the scripted ``action_feedback`` messages, then
``action_result`` (unless the script holds the goal until a
``cancel_action_goal``, which is answered with a CANCELED result);
``call_service`` → ``service_response``; ``subscribe`` / ``unsubscribe`` add
and remove the connection as a subscriber of the topic, and
:meth:`~RosbridgeLoopback.stream` publishes frames on a topic (``publish`` ops
with a ``sensor_msgs/msg/CompressedImage`` message, its ``data`` base64 as
rosbridge encodes ``uint8[]``) to its subscribers, as a camera does. Every
message received is kept in ``received`` so tests assert what the client sent;
every frame sent is kept in ``published``. ``drop()`` closes every
connection, as a robot that goes away does.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

Json = dict[str, Any]

#: action_msgs/GoalStatus values rosbridge puts in action_result's "status"
GOAL_SUCCEEDED = 4
GOAL_CANCELED = 5


@dataclass
class ActionScript:
    """How the server answers one action: feedback messages, then the result's values.

    ``hold`` keeps the goal in flight until it is cancelled (or the connection drops).
    """

    result: Json = field(default_factory=dict)
    feedback: list[Json] = field(default_factory=list)
    hold: bool = False


class RosbridgeLoopback:
    """Run in a thread of its own; ``with RosbridgeLoopback() as server: ... server.port``."""

    def __init__(self) -> None:
        self.actions: dict[str, ActionScript] = {}
        self.services: dict[str, Callable[[Json], Json]] = {}
        self.received: list[Json] = []
        self.port = 0
        self._loop = asyncio.new_event_loop()
        self._server: Server | None = None
        self._held: dict[str, tuple[ServerConnection, Json]] = {}
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self.goal_arrived = threading.Event()
        self.subscribers: dict[str, list[ServerConnection]] = {}
        self.subscribed = threading.Event()
        self.published: list[tuple[str, bytes]] = []
        self._streams: list[asyncio.Task[None]] = []

    def __enter__(self) -> RosbridgeLoopback:
        self._thread.start()
        self._server = asyncio.run_coroutine_threadsafe(self._start(), self._loop).result(10)
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    def __exit__(self, *_: object) -> None:
        asyncio.run_coroutine_threadsafe(self._stop(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)

    async def _start(self) -> Server:
        return await serve(self._handle, "127.0.0.1", 0)

    async def _stop(self) -> None:
        for task in self._streams:
            task.cancel()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    def ops(self, op: str) -> list[Json]:
        """The received messages of one op, in order."""
        return [message for message in self.received if message.get("op") == op]

    def drop(self) -> None:
        """Close every client connection (the robot went away)."""

        async def close_all() -> None:
            assert self._server is not None
            for connection in list(self._server.connections):
                await connection.close()

        asyncio.run_coroutine_threadsafe(close_all(), self._loop).result(10)

    def stream(self, topic: str, frame: Callable[[int], bytes], period_s: float = 0.05) -> None:
        """Publish ``frame(0)``, ``frame(1)``, … on ``topic`` every ``period_s``, as a camera."""

        async def run() -> None:
            for index in range(1_000_000):
                await asyncio.sleep(period_s)
                data = frame(index)
                message = {
                    "header": {"stamp": {"sec": index, "nanosec": 0}, "frame_id": "camera"},
                    "format": "jpeg",
                    "data": base64.b64encode(data).decode("ascii"),
                }
                for connection in list(self.subscribers.get(topic, [])):
                    with contextlib.suppress(ConnectionClosed):
                        await _send(connection, {"op": "publish", "topic": topic, "msg": message})
                        self.published.append((topic, data))

        def start() -> None:
            self._streams.append(self._loop.create_task(run()))

        self._loop.call_soon_threadsafe(start)

    async def _handle(self, connection: ServerConnection) -> None:
        try:
            await self._serve(connection)
        finally:
            for connections in self.subscribers.values():
                with contextlib.suppress(ValueError):
                    connections.remove(connection)

    async def _serve(self, connection: ServerConnection) -> None:
        async for raw in connection:
            message: Json = json.loads(raw)
            self.received.append(message)
            op = message.get("op")
            if op == "send_action_goal":
                await self._goal(connection, message)
            elif op == "cancel_action_goal":
                await self._cancel(message)
            elif op == "subscribe":
                self.subscribers.setdefault(message["topic"], []).append(connection)
                self.subscribed.set()
            elif op == "unsubscribe":
                with contextlib.suppress(ValueError):
                    self.subscribers.get(message["topic"], []).remove(connection)
            elif op == "call_service":
                values = self.services[message["service"]](message.get("args", {}))
                await _send(
                    connection,
                    {
                        "op": "service_response",
                        "id": message["id"],
                        "service": message["service"],
                        "values": values,
                        "result": True,
                    },
                )

    async def _goal(self, connection: ServerConnection, message: Json) -> None:
        script = self.actions[message["action"]]
        for values in script.feedback:
            await _send(
                connection,
                {
                    "op": "action_feedback",
                    "id": message["id"],
                    "action": message["action"],
                    "values": values,
                },
            )
        if script.hold:
            self._held[message["id"]] = (connection, message)
            self.goal_arrived.set()
            return
        await _send(connection, _result(message, script.result, GOAL_SUCCEEDED))

    async def _cancel(self, message: Json) -> None:
        held = self._held.pop(message["id"], None)
        if held is not None:
            connection, goal = held
            await _send(connection, _result(goal, {"status": 3}, GOAL_CANCELED))


def _result(goal: Json, values: Json, status: int) -> Json:
    return {
        "op": "action_result",
        "id": goal["id"],
        "action": goal["action"],
        "values": values,
        "status": status,
        "result": status == GOAL_SUCCEEDED,
    }


async def _send(connection: ServerConnection, message: Json) -> None:
    await connection.send(json.dumps(message))
