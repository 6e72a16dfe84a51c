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
connection, as a robot that goes away does: a held goal stays active (the arm
does not stop because its client went), as on a ROS 2 action server.

It speaks ada_feeding's names (``speak_ada_feeding``): the masks of a
segmentation are named ``food_id_N`` as ``ada_feeding_perception`` names them,
the action servers are ``SegmentAllItems`` and ``AcquireFood``, the report
service ``/ada_feeding_action_select/action_report``. Every action also has
the ROS 2 action's own interfaces: ``ACTION/_action/cancel_goal``
(``action_msgs/srv/CancelGoal``; a zero goal id cancels all its goals) and
``ACTION/_action/status`` (``action_msgs/msg/GoalStatusArray``, sent at once
to a new subscriber, as its transient-local QoS does, and on every change).
``most_active`` is the most goals of one action active at once;
``goals_and_cancels`` lists the goals and cancels of an action in the order they
came. While ``refusing`` (a robot still out of reach) a new connection is closed
at once, and counted in ``refused``.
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
GOAL_EXECUTING = 2
GOAL_SUCCEEDED = 4
GOAL_CANCELED = 5
#: As ada_feeding's report service is named (ada_feeding_launch.xml remaps ~/action_report).
REPORT_SERVICE = "/ada_feeding_action_select/action_report"
HEADER = {"stamp": {"sec": 12, "nanosec": 5}, "frame_id": "camera_color_optical_frame"}
CAMERA_INFO = {"height": 480, "width": 640, "k": [1.0] * 9}
FEEDBACK = {
    "is_planning": False,
    "action_info_populated": True,
    "action_index": 2,
    "posthoc": [0.5],
    "selection_id": "sel-7",
}


def mask(item_id: str, confidence: float) -> Json:
    """One ``ada_feeding_msgs/Mask`` as rosbridge sends it."""
    return {
        "roi": {"x_offset": 10, "y_offset": 20, "height": 30, "width": 40},
        "mask": {"format": "png", "data": []},
        "average_depth": 0.3,
        "item_id": item_id,
        "confidence": confidence,
    }


def ada_feeding_masks(confidences: list[float]) -> list[Json]:
    """Masks named as ada_feeding_perception names them: ``food_id_0``, ``food_id_1``, …

    (``segment_from_point.py``: ``item_id = f"food_id_{mask_num:d}"``, surest first.)
    """
    ranked = sorted(confidences, reverse=True)
    return [mask(f"food_id_{number:d}", score) for number, score in enumerate(ranked)]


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
        self.most_active = 0
        #: The first message of each connection, in the order the connections came.
        self.first_messages: list[Json] = []
        #: While true, a new connection is closed at once (the robot is still out of reach).
        self.refusing = False
        #: How many connections were closed at once while ``refusing``.
        self.refused = 0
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

    def speak_ada_feeding(self, items: list[Json] | None = None, hold: bool = False) -> None:
        """Answer as ada_feeding does: segmentation, AcquireFood (held if ``hold``), report."""
        detected = items if items is not None else ada_feeding_masks([0.9, 0.6])
        self.actions["SegmentAllItems"] = ActionScript(
            result={
                "status": 0,
                "header": HEADER,
                "camera_info": CAMERA_INFO,
                "detected_items": detected,
            }
        )
        self.actions["AcquireFood"] = ActionScript(
            result={"status": 0}, feedback=[FEEDBACK], hold=hold
        )
        self.services[REPORT_SERVICE] = lambda args: {"success": True, "status": "Success"}

    def active(self, action: str) -> list[str]:
        """The ids of the goals of ``action`` active now (held, not cancelled)."""
        return [gid for gid, (_, goal) in self._held.items() if goal["action"] == action]

    def finish(self, action: str, values: Json) -> None:
        """End every held goal of ``action`` with ``values`` (the arm got there)."""

        async def run() -> None:
            for gid in self.active(action):
                connection, goal = self._held.pop(gid)
                with contextlib.suppress(ConnectionClosed):
                    await _send(connection, _result(goal, values, GOAL_SUCCEEDED))
            await self._publish_status(action)

        asyncio.run_coroutine_threadsafe(run(), self._loop).result(10)

    def ops(self, op: str) -> list[Json]:
        """The received messages of one op, in order."""
        return [message for message in self.received if message.get("op") == op]

    def goals_and_cancels(self, action: str) -> list[str]:
        """What came for ``action``, in order: ``goal`` (a goal sent), ``cancel`` (one or all).

        A cancel is a ``cancel_action_goal`` of one goal or a call of the action's
        ``_action/cancel_goal`` service (all its goals).
        """
        cancel_all = f"{action}/_action/cancel_goal"
        came = []
        for message in self.received:
            op = message.get("op")
            if op == "send_action_goal" and message["action"] == action:
                came.append("goal")
            elif (op == "cancel_action_goal" and message["action"] == action) or (
                op == "call_service" and message["service"] == cancel_all
            ):
                came.append("cancel")
        return came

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
        if self.refusing:
            self.refused += 1
            await connection.close()
            return
        try:
            await self._serve(connection)
        finally:
            for connections in self.subscribers.values():
                with contextlib.suppress(ValueError):
                    connections.remove(connection)

    async def _serve(self, connection: ServerConnection) -> None:
        first = True
        async for raw in connection:
            message: Json = json.loads(raw)
            self.received.append(message)
            if first:
                self.first_messages.append(message)
                first = False
            op = message.get("op")
            if op == "send_action_goal":
                await self._goal(connection, message)
            elif op == "cancel_action_goal":
                await self._cancel(message)
            elif op == "subscribe":
                self.subscribers.setdefault(message["topic"], []).append(connection)
                self.subscribed.set()
                if message["topic"].endswith("/_action/status"):
                    action = message["topic"].removesuffix("/_action/status")
                    await _send(connection, self._status_message(action))
            elif op == "call_service" and message["service"].endswith("/_action/cancel_goal"):
                await self._cancel_all(connection, message)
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
            self.most_active = max(self.most_active, len(self.active(message["action"])))
            self.goal_arrived.set()
            await self._publish_status(message["action"])
            return
        await _send(connection, _result(message, script.result, GOAL_SUCCEEDED))

    async def _cancel(self, message: Json) -> None:
        held = self._held.pop(message["id"], None)
        if held is not None:
            connection, goal = held
            # The goal's own client may be gone (a dropped link): its result goes nowhere.
            with contextlib.suppress(ConnectionClosed):
                await _send(connection, _result(goal, {"status": 3}, GOAL_CANCELED))
            await self._publish_status(goal["action"])

    async def _cancel_all(self, connection: ServerConnection, message: Json) -> None:
        action = message["service"].removesuffix("/_action/cancel_goal")
        canceling = self.active(action)
        for gid in canceling:
            await self._cancel({"id": gid})
        values = {"return_code": 0, "goals_canceling": [{"goal_id": gid} for gid in canceling]}
        response = {"op": "service_response", "id": message.get("id"), "values": values}
        await _send(connection, {**response, "service": message["service"], "result": True})

    def _status_message(self, action: str) -> Json:
        goals = [
            {"goal_info": {"goal_id": gid}, "status": GOAL_EXECUTING} for gid in self.active(action)
        ]
        topic = f"{action}/_action/status"
        return {"op": "publish", "topic": topic, "msg": {"status_list": goals}}

    async def _publish_status(self, action: str) -> None:
        message = self._status_message(action)
        for connection in list(self.subscribers.get(message["topic"], [])):
            with contextlib.suppress(ConnectionClosed):
                await _send(connection, message)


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
