"""A loopback rosbridge server for tests: a real WebSocket on 127.0.0.1 speaking rosbridge v2 JSON.

It answers what roslibpy 2.x sends for ROS 2 actions and services:
``send_action_goal`` → the scripted ``action_feedback`` messages, then
``action_result`` (unless the script holds the goal until a
``cancel_action_goal``); ``call_service`` → ``service_response``;
``subscribe`` / ``unsubscribe`` add and remove the connection as a subscriber
of the topic, and :meth:`~RosbridgeLoopback.stream` publishes frames on a topic
(``publish`` ops with a ``sensor_msgs/msg/CompressedImage`` message, its
``data`` base64 as rosbridge encodes ``uint8[]``) to its subscribers, as a
camera does. Every message received is kept in ``received`` so tests assert
what the client sent; every frame sent is kept in ``published``. ``drop()``
closes every connection, as a robot that goes away does: a held goal stays
active (the arm does not stop because its client went), as on a ROS 2 action
server.

**It answers as the real stack does** (ada_feeding ros2-devel, c97f770, behind
rosbridge_suite), not as biteask would like; each behaviour names the code it
follows where it is implemented:

- a cancelled goal ends with goal status CANCELED (5) and the result ada_feeding
  fills for a stopped tree, ``{"status": 99}`` for AcquireFood (``cancel_result``);
- ``ACTION/_action/status`` is published only when a goal changes; a new
  subscriber of an idle server hears nothing;
- a goal is rejected while another goal of the action servers' node is active,
  or while the watchdog is not OK (``watchdog_ok``);
- an action not in ``actions`` has no server: its goal is answered "No action
  server available", its cancel service does not exist, its status is silent;
- ``/rosapi/action_servers`` lists the actions that have servers;
- while ``refusing`` (a robot still out of reach) a new connection is closed at
  once, and counted in ``refused``.

It speaks ada_feeding's names (``speak_ada_feeding``): the masks of a
segmentation are named ``food_id_N`` as ``ada_feeding_perception`` names them,
the action servers are ``SegmentAllItems`` (only on the branch
``sriramk/semantic-labeling``: ``speak_ada_feeding(segment=False)`` is
ros2-devel, with no server for it) and ``AcquireFood``, the report service
``/ada_feeding_action_select/action_report``. Every action with a server also
has the ROS 2 action's own interfaces: ``ACTION/_action/cancel_goal``
(``action_msgs/srv/CancelGoal``; a zero goal id cancels all its goals) and
``ACTION/_action/status`` (``action_msgs/msg/GoalStatusArray``).
``most_active`` is the most goals of one action active at once;
``goals_and_cancels`` lists the goals and cancels of an action in the order they
came.

:meth:`~RosbridgeLoopback.detect_food_on_fork` adds ada_feeding_perception's
food-on-fork node: the ``std_srvs/SetBool`` service
``/toggle_food_on_fork_detection`` and, only while it is on,
``FoodOnForkDetection`` messages on ``/food_on_fork_detection``
(``food_on_fork_detection.py``: ``toggle_food_on_fork_detection`` sets
``is_on``, ``FoodOnForkDetectionNode.run`` publishes at its rate only while it
is set; the names as ``ada_feeding_perception.launch.py`` remaps them).
Without it the stack has no such service: a toggle is answered "does not exist".
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import json
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

Json = dict[str, Any]

#: action_msgs/GoalStatus values rosbridge puts in action_result's "status"
GOAL_UNKNOWN = 0
GOAL_EXECUTING = 2
GOAL_CANCELING = 3
GOAL_SUCCEEDED = 4
GOAL_CANCELED = 5
#: What rosbridge_suite sends for a goal it could not send (capabilities/send_action_goal.py,
#: ``_failure``: ``values`` is the exception's text, status UNKNOWN, ``result`` false), with the
#: texts of internal/actions.py ``SendGoal.send_goal`` and ``goal_response_cb``.
NO_SERVER = "No action server available"
REJECTED = "Action goal was rejected"
#: rosapi's service listing the actions that have a server (rosapi_msgs/srv/GetActionServers).
ACTION_SERVERS_SERVICE = "/rosapi/action_servers"
#: action_msgs/srv/CancelGoal return codes: goals are canceling; none is (the list is empty).
CANCEL_ERROR_NONE = 0
CANCEL_ERROR_REJECTED = 1
#: As ada_feeding's report service is named (ada_feeding_launch.xml remaps ~/action_report).
REPORT_SERVICE = "/ada_feeding_action_select/action_report"
#: The food-on-fork node's topic and toggle, as ada_feeding_perception.launch.py remaps them.
FORK_TOPIC = "/food_on_fork_detection"
FORK_TOGGLE = "/toggle_food_on_fork_detection"
#: ada_feeding_msgs/msg/FoodOnForkDetection status constants.
FORK_SUCCESS = 1
FORK_TOO_FEW_POINTS = -1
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
    ``cancel_result`` is the result's values after a cancel: ada_feeding's AcquireFood gives
    99, as ``MoveToTree.get_result`` (ada_feeding/ada_feeding/trees/move_to_tree.py) does for
    the tree that ``create_action_servers.py`` ``execute_callback`` stopped with
    ``ActionServerBT.preempt_goal`` (``tree.root.stop(Status.INVALID)``: INVALID → UNKNOWN)
    before ``goal_handle.canceled()``. ``tree`` says the action is one of the tree servers of
    ``create_action_servers.py``, which share one active goal (``get_goal_callback``).
    """

    result: Json = field(default_factory=dict)
    feedback: list[Json] = field(default_factory=list)
    hold: bool = False
    cancel_result: Json = field(default_factory=lambda: {"status": 99})
    tree: bool = True
    #: Seconds from a cancel to the goal's end: execute_callback sees ``is_cancel_requested``
    #: at its next tick (tick_rate 10 Hz in ada_feeding_action_servers_default.yaml).
    preempt_s: float = 0.1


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
        self._canceling: set[str] = set()
        self.most_active = 0
        #: The first message of each connection, in the order the connections came.
        self.first_messages: list[Json] = []
        #: While true, a new connection is closed at once (the robot is still out of reach).
        self.refusing = False
        #: How many connections were closed at once while ``refusing``.
        self.refused = 0
        #: ada_feeding's watchdog (ada_watchdog_listener): no goal is accepted while it fails.
        self.watchdog_ok = True
        #: Every goal's last action_msgs/GoalStatus, by action and goal id (terminal ones too).
        self.goal_statuses: dict[str, dict[str, int]] = {}
        #: Goals refused (rejected, or no server), as (action, why).
        self.refusals: list[tuple[str, str]] = []
        #: While true a ``cancel_action_goal`` op does nothing: roslibpy's ActionClient.cancel_goal
        #: notes that rosbridge does not support it asynchronously (rosbridge_suite issue 909).
        self.ignore_cancels = False
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self.goal_arrived = threading.Event()
        self.subscribers: dict[str, list[ServerConnection]] = {}
        self.subscribed = threading.Event()
        self.published: list[tuple[str, bytes]] = []
        self._streams: list[asyncio.Task[None]] = []
        #: The food-on-fork node's is_on, and every detection it published.
        self.fork_on = False
        self.fork_published: list[Json] = []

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

    def speak_ada_feeding(
        self, items: list[Json] | None = None, hold: bool = False, *, segment: bool = True
    ) -> None:
        """Answer as ada_feeding does: segmentation, AcquireFood (held if ``hold``), report.

        ``segment=False`` is ros2-devel, where SegmentAllItems has no server: it is in
        ada_feeding_msgs (CMakeLists.txt) but in no config or launch file of c97f770; its
        server, ``segment_all_items.py``, is on the branch ``sriramk/semantic-labeling``.
        """
        detected = items if items is not None else ada_feeding_masks([0.9, 0.6])
        if segment:
            # segment_all_items.py (sriramk/semantic-labeling) execute_callback: a cancelled
            # goal's result status is STATUS_CANCELED (3); it is its own node (tree=False).
            self.actions["SegmentAllItems"] = ActionScript(
                result={
                    "status": 0,
                    "header": HEADER,
                    "camera_info": CAMERA_INFO,
                    "detected_items": detected,
                },
                cancel_result={"status": 3},
                tree=False,
            )
        self.actions["AcquireFood"] = ActionScript(
            result={"status": 0}, feedback=[FEEDBACK], hold=hold
        )
        self.services[REPORT_SERVICE] = lambda args: {"success": True, "status": "Success"}

    def detect_food_on_fork(
        self, probability: float, status: int = FORK_SUCCESS, period_s: float = 0.02
    ) -> None:
        """Run ada_feeding_perception's food-on-fork node, reporting ``probability``.

        ``FoodOnForkDetectionNode.toggle_food_on_fork_detection`` sets ``is_on``
        from the request's ``data`` and answers success; ``run`` publishes one
        ``FoodOnForkDetection`` per period only while ``is_on`` (ada_feeding at
        10 Hz; faster here). Its message at ``ERROR_TOO_FEW_POINTS`` is the
        node's own text.
        """
        message = {
            "header": HEADER,
            "status": status,
            "probability": probability,
            "message": "No errors."
            if status == FORK_SUCCESS
            else "Error: Too few detected points. This typically means there is no food on "
            "the fork.",
        }

        def toggle(args: Json) -> Json:
            self.fork_on = bool(args.get("data"))
            return {"success": True, "message": f"Successfully set is_on to {self.fork_on}"}

        async def run() -> None:
            while True:
                await asyncio.sleep(period_s)
                if not self.fork_on:
                    continue  # run(): "if not is_on: continue"
                for connection in list(self.subscribers.get(FORK_TOPIC, [])):
                    with contextlib.suppress(ConnectionClosed):
                        publish = {"op": "publish", "topic": FORK_TOPIC, "msg": message}
                        await _send(connection, publish)
                        self.fork_published.append(message)

        self.services[FORK_TOGGLE] = toggle
        self._loop.call_soon_threadsafe(lambda: self._streams.append(self._loop.create_task(run())))

    def active(self, action: str) -> list[str]:
        """The ids of the goals of ``action`` active now (held, not cancelled)."""
        return [gid for gid, (_, goal) in self._held.items() if goal["action"] == action]

    def _tree_goal_active(self) -> bool:
        return any(self.actions[goal["action"]].tree for _, goal in self._held.values())

    def finish(self, action: str, values: Json) -> None:
        """End every held goal of ``action`` with ``values`` (the arm got there)."""

        async def run() -> None:
            for gid in self.active(action):
                connection, goal = self._held.pop(gid)
                with contextlib.suppress(ConnectionClosed):
                    await _send(connection, _result(goal, values, GOAL_SUCCEEDED))
                await self._set_status(action, gid, GOAL_SUCCEEDED)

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
            elif op == "cancel_action_goal" and not self.ignore_cancels:
                await self._cancel(message)
            elif op == "subscribe":
                # Nothing is sent now: a ROS 2 action server publishes its status only when a
                # goal changes (rclpy ActionServer._publish_status, called on goal events), so
                # a new subscriber of an idle server hears nothing.
                self.subscribers.setdefault(message["topic"], []).append(connection)
                self.subscribed.set()
            elif op == "unsubscribe":
                with contextlib.suppress(ValueError):
                    self.subscribers.get(message["topic"], []).remove(connection)
            elif op == "call_service":
                await self._call(connection, message)

    async def _call(self, connection: ServerConnection, message: Json) -> None:
        service = message["service"]
        action = service.removesuffix("/_action/cancel_goal")
        if service == ACTION_SERVERS_SERVICE:
            # rosapi (rosbridge_suite) lists the actions with a server, by their full names.
            values: Json | str = {"action_servers": sorted(f"/{name}" for name in self.actions)}
        elif action != service and action in self.actions:
            values = await self._cancel_all(action)
        elif service in self.services:
            values = self.services[service](message.get("args", {}))
        else:
            # rosbridge_suite internal/services.py ServiceCaller: no such service is an error.
            values = f"Service {service} does not exist"
        response = {"op": "service_response", "id": message.get("id"), "service": service}
        await _send(connection, {**response, "values": values, "result": isinstance(values, dict)})

    async def _goal(self, connection: ServerConnection, message: Json) -> None:
        action = message["action"]
        script = self.actions.get(action)
        refused = None
        if script is None:
            # rosbridge_suite internal/actions.py SendGoal.send_goal: wait_for_server fails.
            refused = NO_SERVER
        elif script.tree and (self._tree_goal_active() or not self.watchdog_ok):
            # create_action_servers.py get_goal_callback: REJECT unless the watchdog is OK
            # and the node has no active goal (one active_goal_request for all its servers).
            refused = REJECTED
        if refused is not None or script is None:
            refused = refused or NO_SERVER
            self.refusals.append((action, refused))
            failure = {"op": "action_result", "id": message["id"], "action": action}
            await _send(
                connection,
                {**failure, "values": refused, "status": GOAL_UNKNOWN, "result": False},
            )
            return
        await self._set_status(action, message["id"], GOAL_EXECUTING)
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
            self.most_active = max(self.most_active, len(self.active(action)))
            self.goal_arrived.set()
            return
        await _send(connection, _result(message, script.result, GOAL_SUCCEEDED))
        await self._set_status(action, message["id"], GOAL_SUCCEEDED)

    async def _cancel(self, message: Json) -> None:
        gid = message["id"]
        held = self._held.get(gid)
        if held is None or gid in self._canceling:
            return
        self._canceling.add(gid)
        action = held[1]["action"]
        await self._set_status(action, gid, GOAL_CANCELING)
        later = self.actions[action].preempt_s
        self._loop.call_later(later, lambda: self._loop.create_task(self._canceled(gid)))

    async def _canceled(self, gid: str) -> None:
        held = self._held.pop(gid, None)
        self._canceling.discard(gid)
        if held is None:
            return
        connection, goal = held
        action = goal["action"]
        # create_action_servers.py execute_callback: preempt_goal stops the tree, then
        # goal_handle.canceled() and the stopped tree's get_result (cancel_result).
        values = self.actions[action].cancel_result
        # The goal's own client may be gone (a dropped link): its result goes nowhere.
        with contextlib.suppress(ConnectionClosed):
            await _send(connection, _result(goal, values, GOAL_CANCELED))
        await self._set_status(action, gid, GOAL_CANCELED)

    async def _cancel_all(self, action: str) -> Json:
        # create_action_servers.py get_cancel_callback: every cancel request is accepted.
        # action_msgs/srv/CancelGoal: with no goal to cancel, goals_canceling is empty and the
        # return code is ERROR_REJECTED.
        # A goal already canceling is not cancelable again: it is not listed.
        canceling = [gid for gid in self.active(action) if gid not in self._canceling]
        for gid in canceling:
            await self._cancel({"id": gid})
        code = CANCEL_ERROR_NONE if canceling else CANCEL_ERROR_REJECTED
        goals = [{"goal_id": goal_uuid(gid)} for gid in canceling]
        return {"return_code": code, "goals_canceling": goals}

    async def _set_status(self, action: str, gid: str, status: int) -> None:
        """A goal changed: the action's GoalStatusArray goes to its subscribers, only now."""
        self.goal_statuses.setdefault(action, {})[gid] = status
        goals = [
            {"goal_info": {"goal_id": goal_uuid(goal)}, "status": code}
            for goal, code in self.goal_statuses[action].items()
        ]
        topic = f"{action}/_action/status"
        message = {"op": "publish", "topic": topic, "msg": {"status_list": goals}}
        for connection in list(self.subscribers.get(topic, [])):
            with contextlib.suppress(ConnectionClosed):
                await _send(connection, message)


def goal_uuid(gid: str) -> Json:
    """A goal's ``unique_identifier_msgs/UUID`` as rosbridge sends it (16 bytes as numbers)."""
    return {"uuid": list(hashlib.sha256(gid.encode()).digest()[:16])}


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
