"""A ROS 2 robot driven through rosbridge with roslibpy (``pip install 'biteask[ros]'``).

One acquisition runs the mapping's segmentation action (if any), picks the
item, sends the acquisition goal filled from the mapping, maps the result's
status to :class:`~biteask.robot.base.AcquisitionStatus`, then calls the report
service. roslibpy runs its own (twisted) event loop in a thread; its callbacks
come back to the session's asyncio loop through ``call_soon_threadsafe``, so a
goal in flight never blocks the loop and STOP is heard at once.

A dropped link does not end the arm's goal: the goals in flight when it
dropped are kept as *orphans*, and the first thing sent on the next connection
(roslibpy reconnects by itself) is a cancel of every goal of those actions:
the ROS 2 ``ACTION/_action/cancel_goal`` service (``action_msgs/srv/CancelGoal``)
with a zero goal id and stamp, which cancels all goals of that action server.
:meth:`RosbridgeRobot.cancel` then watches ``ACTION/_action/status``
(``action_msgs/msg/GoalStatusArray``) until the robot reports no goal accepted,
executing or canceling; until then :meth:`RosbridgeRobot.status` says busy. A
robot just made (a session resumed after a crash) does the same on its first
``cancel``: a killed process's goal ids died with it.

The camera (the mapping's ``[camera]`` topic, a ``sensor_msgs/msg/CompressedImage``)
is subscribed to on first use; :meth:`RosbridgeRobot.next_frame` returns the image
bytes of the first frame published after the call.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    RobotDisconnected,
    RobotStatus,
)
from biteask.robot.mapping import AcquireAction, RobotMapping, SegmentAction, load_mapping

Values = dict[str, Any]

#: action_msgs/msg/GoalStatus values of a goal still active: ACCEPTED, EXECUTING, CANCELING.
ACTIVE_GOAL_STATUSES = frozenset({1, 2, 3})
#: A CancelGoal request with a zero goal id and stamp: cancel every goal of the action.
CANCEL_ALL = {"goal_info": {"goal_id": {"uuid": [0] * 16}, "stamp": {"sec": 0, "nanosec": 0}}}


def import_roslibpy() -> Any:
    """roslibpy, or a ``--robot`` error that says how to install it."""
    try:
        import roslibpy
    except ImportError:
        raise BiteaskInputError(
            "--robot", "rosbridge needs roslibpy: pip install 'biteask[ros]'"
        ) from None
    return roslibpy


@dataclass
class _Goal:
    """A goal in flight: its roslibpy client and id, the future of its result, its feedback."""

    client: Any
    goal_id: str
    done: asyncio.Future[tuple[int, Values]]
    feedback: list[Values] = field(default_factory=list)


class RosbridgeRobot:
    """A :class:`~biteask.robot.base.Robot` on the far side of a rosbridge WebSocket."""

    name = "rosbridge"

    def __init__(
        self,
        host: str = "localhost",
        port: int = 9090,
        *,
        mapping: Path | None = None,
        connect_timeout: float = 10.0,
        service_timeout: float = 10.0,
    ) -> None:
        self._roslibpy = import_roslibpy()
        self.mapping: RobotMapping = load_mapping(mapping)
        self.host, self.port = host, port
        self.connect_timeout = connect_timeout
        self.service_timeout = service_timeout
        self._ros: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._in_flight: dict[str, _Goal] = {}
        #: Actions that may still have a goal of this session active (a link dropped, a restart).
        self._orphans: set[str] = set()
        self._unknown = True  # made after a crash? the first cancel cancels all goals
        self._connects = 0  # links opened (roslibpy reopens a dropped one by itself)
        self._stopped = 0  # bumped by cancel(): an acquisition started before it ends
        self._topic: Any = None
        self._frame_waiters: list[asyncio.Future[Values]] = []

    @property
    def address(self) -> str:
        """The rosbridge URL."""
        return f"ws://{self.host}:{self.port}"

    async def _connection(self) -> Any:
        if self._ros is not None and self._ros.is_connected:
            return self._ros
        self._loop = asyncio.get_running_loop()
        if self._ros is None:
            self._ros = self._roslibpy.Ros(host=self.host, port=self.port)
            self._ros.on("close", self._connection_lost)
            # Registered first: on a reconnect, the cancel goes out before anything else.
            self._ros.on("ready", self._connected)
        try:
            await asyncio.to_thread(self._ros.run, self.connect_timeout)
        except Exception as exc:
            raise RobotDisconnected(f"cannot reach rosbridge at {self.address} ({exc})") from exc
        return self._ros

    def _connected(self, *_: object) -> None:
        # Runs on roslibpy's thread at every (re)connect: a goal left by a drop is cancelled.
        self._connects += 1
        for action in sorted(self._orphans):
            self._send_cancel_all(action)

    def _send_cancel_all(self, action: str) -> Any:
        service = self._roslibpy.Service(
            self._ros, f"{action}/_action/cancel_goal", "action_msgs/srv/CancelGoal"
        )
        service.call(self._roslibpy.ServiceRequest(CANCEL_ALL), _ignore, _ignore)
        return service

    def _connection_lost(self, *_: object) -> None:
        # Runs on roslibpy's thread: every goal in flight has lost its result, not its motion.
        loop, goals = self._loop, list(self._in_flight.values())
        self._orphans.update(goal.client.name for goal in goals)
        if loop is None:
            return
        problem = RobotDisconnected(f"rosbridge at {self.address} closed the connection")
        waiting = [goal.done for goal in goals] + list(self._frame_waiters)
        with contextlib.suppress(RuntimeError):  # the session's loop has already ended
            for future in waiting:
                loop.call_soon_threadsafe(_fail, future, problem)

    async def next_frame(self) -> bytes:
        """The image bytes of the next frame on the camera topic; none in time is an error."""
        camera = self.mapping.camera
        if camera is None:
            raise BiteaskInputError("--camera", "the robot mapping has no [camera] table")
        ros = await self._connection()
        waiter: asyncio.Future[Values] = asyncio.get_running_loop().create_future()
        self._frame_waiters.append(waiter)
        if self._topic is None:
            self._topic = self._roslibpy.Topic(ros, camera.topic, camera.type, queue_length=1)
            self._topic.subscribe(self._frame_arrived)
        try:
            message = await asyncio.wait_for(waiter, camera.timeout_s)
        except TimeoutError:
            problem = f"no frame on {camera.topic} within {camera.timeout_s:g} s"
            raise BiteaskInputError("--camera", f"{problem}; is the camera publishing?") from None
        finally:
            with contextlib.suppress(ValueError):
                self._frame_waiters.remove(waiter)
        return frame_bytes(message, camera.topic)

    def _frame_arrived(self, message: Any) -> None:
        # Runs on roslibpy's thread: the frame goes to every next_frame() waiting now.
        loop, waiting = self._loop, list(self._frame_waiters)
        if loop is None or not waiting:
            return
        with contextlib.suppress(RuntimeError):
            for future in waiting:
                loop.call_soon_threadsafe(_settle, future, dict(message))

    async def _run_action(
        self, name: str, action_type: str, goal: Values, attempt: Attempt | None = None
    ) -> _Goal:
        ros = await self._connection()
        loop = asyncio.get_running_loop()
        client = self._roslibpy.ActionClient(ros, name, action_type)
        done: asyncio.Future[tuple[int, Values]] = loop.create_future()
        feedback: list[Values] = []

        def resultback(result: Any) -> None:
            status = result["status"]
            values = dict(result.get("values") or {})
            loop.call_soon_threadsafe(
                _settle, done, (int(getattr(status, "value", status)), values)
            )

        def on_feedback(values: Any) -> None:
            loop.call_soon_threadsafe(feedback.append, dict(values))

        goal_id = client.send_goal(self._roslibpy.Goal(goal), resultback, on_feedback, resultback)
        flight = _Goal(client, goal_id, done, feedback)
        self._in_flight[goal_id] = flight
        self._unknown = False
        if attempt is not None:
            attempt.sent()
        try:
            await done
        finally:
            self._in_flight.pop(goal_id, None)
        return flight

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        """Segment (if mapped), send the goal for the chosen item, report how it went.

        ``item_id`` names one of the segmentation's masks (ada_feeding names
        them ``food_id_N``); without it the mask labelled ``food`` is chosen,
        else the surest. ``attempt.sent`` is called once the AcquireFood goal is out.
        """
        stopped = self._stopped
        context: dict[str, Any] = {"food": food, "action": action, "item_id": item_id}
        segment = self.mapping.segment
        if segment is not None:
            found = await self._segment(segment, food, item_id, context)
            if isinstance(found, AcquisitionOutcome):
                return found
        if self._stopped != stopped:
            return AcquisitionOutcome(
                AcquisitionStatus.CANCELED, "stopped before the goal was sent"
            )
        acquire = self.mapping.acquire
        goal = {name: _source(source, context) for name, source in acquire.goal.items()}
        flight = await self._run_action(acquire.action, acquire.type, goal, attempt)
        outcome = _outcome(acquire, *flight.done.result())
        context["feedback"] = flight.feedback[-1] if flight.feedback else {}
        context["loss"] = 0.0 if outcome.succeeded else 1.0
        await self._report(context)
        return outcome

    async def _segment(
        self, segment: SegmentAction, food: str, item_id: str | None, context: dict[str, Any]
    ) -> AcquisitionOutcome | None:
        flight = await self._run_action(segment.action, segment.type, {})
        goal_status, values = flight.done.result()
        if values.get(segment.status_field) != segment.success_status:
            status = AcquisitionStatus.PERCEPTION_FAILED
            if goal_status == 5:  # action_msgs/GoalStatus CANCELED: STOP during segmentation
                status = AcquisitionStatus.CANCELED
            detail = f"{segment.action}: status {values.get(segment.status_field)!r}"
            return AcquisitionOutcome(status, detail)
        item = choose_item(segment, values, food, item_id)
        if item is None:
            wanted = f"item {item_id!r}" if item_id else "any item"
            return AcquisitionOutcome(
                AcquisitionStatus.PERCEPTION_FAILED, f"{segment.action}: {wanted} not detected"
            )
        context["segment"], context["item"] = values, item
        context["item_id"] = item.get(segment.item_id_field, item_id)
        return None

    async def _report(self, context: dict[str, Any]) -> None:
        report = self.mapping.report
        if report is None:
            return
        if report.requires is not None and not context["feedback"].get(report.requires):
            return  # as the web app: no selection to report on
        request = {name: _source(source, context) for name, source in report.request.items()}
        ros = await self._connection()
        service = self._roslibpy.Service(ros, report.service, report.type)
        loop = asyncio.get_running_loop()
        done: asyncio.Future[object] = loop.create_future()
        service.call(
            self._roslibpy.ServiceRequest(request),
            lambda response: loop.call_soon_threadsafe(_settle, done, response),
            lambda error: loop.call_soon_threadsafe(_settle, done, error),
        )
        try:
            await asyncio.wait_for(done, self.service_timeout)
        except TimeoutError:
            raise RobotDisconnected(
                f"{report.service} did not answer within {self.service_timeout:g} s"
            ) from None

    async def cancel(self) -> None:
        """STOP: ``cancel_action_goal`` for every goal in flight, then settle any orphans.

        Goals a dropped link left (or, on a robot just made, any goal at all)
        are cancelled with the action's ``cancel_goal`` service, and this
        returns once ``_action/status`` reports none active; a robot out of
        reach raises :class:`RobotDisconnected` (the caller tries again).
        """
        self._stopped += 1
        for flight in list(self._in_flight.values()):
            flight.client.cancel_goal(flight.goal_id)
        if self._unknown and not self._in_flight:
            self._orphans.update(self._actions())
        if self._orphans:
            await self._clear_orphans()
        self._unknown = False

    def _actions(self) -> list[str]:
        """The actions this robot sends goals to."""
        segment = self.mapping.segment
        return [self.mapping.acquire.action] + ([segment.action] if segment is not None else [])

    async def _clear_orphans(self) -> None:
        connects = self._connects
        ros = await self._connection()
        for action in sorted(self._orphans):
            if self._connects == connects:  # no new link: its first message did not cancel
                self._send_cancel_all(action)
            await self._until_idle(ros, action)
            self._orphans.discard(action)

    async def _until_idle(self, ros: Any, action: str) -> None:
        """Return once ``action/_action/status`` reports no active goal (else RobotDisconnected)."""
        loop = asyncio.get_running_loop()
        idle: asyncio.Future[None] = loop.create_future()

        def on_status(message: Any) -> None:
            statuses = [goal.get("status") for goal in message.get("status_list") or []]
            if not ACTIVE_GOAL_STATUSES.intersection(statuses):
                loop.call_soon_threadsafe(_settle, idle, None)

        topic = self._roslibpy.Topic(
            ros, f"{action}/_action/status", "action_msgs/msg/GoalStatusArray"
        )
        topic.subscribe(on_status)
        try:
            await asyncio.wait_for(idle, self.service_timeout)
        except TimeoutError:
            raise RobotDisconnected(
                f"{action} still reports an active goal after {self.service_timeout:g} s"
            ) from None
        finally:
            topic.unsubscribe()

    async def status(self) -> RobotStatus:
        """Connected if the WebSocket is open; busy while a goal is in flight or orphaned."""
        connected = self._ros is not None and bool(self._ros.is_connected)
        busy = bool(self._in_flight) or bool(self._orphans)
        return RobotStatus(connected, busy, self.address)

    def close(self) -> None:
        """Close the WebSocket (roslibpy's loop keeps running for other connections)."""
        if self._ros is not None and self._ros.is_connected:
            self._ros.close()


def choose_item(
    segment: SegmentAction, values: Values, food: str, item_id: str | None
) -> Values | None:
    """The detected item to acquire: ``item_id``'s, else one labelled ``food``, else the surest."""
    items = [item for item in values.get(segment.items_field) or [] if isinstance(item, dict)]
    if item_id is not None:
        return next((i for i in items if str(i.get(segment.item_id_field)) == item_id), None)
    labels = values.get(segment.labels_field) if segment.labels_field else None
    if isinstance(labels, list) and len(labels) == len(items):
        labelled = [item for item, label in zip(items, labels, strict=True) if label == food]
        items = labelled or items
    if not items:
        return None
    return max(items, key=lambda item: float(item.get(segment.confidence_field) or 0.0))


def frame_bytes(message: Values, topic: str) -> bytes:
    """A CompressedImage message's image bytes (rosbridge sends ``uint8[]`` as base64).

    >>> frame_bytes({"format": "jpeg", "data": "/9j/"}, "/camera")
    b'\\xff\\xd8\\xff'
    """
    data = message.get("data")
    try:
        if isinstance(data, str):
            return base64.b64decode(data, validate=True)
        if isinstance(data, list):
            return bytes(data)
    except (binascii.Error, ValueError, TypeError) as exc:
        raise BiteaskInputError(
            f"--camera {topic}", f"a frame's data is not bytes ({exc})"
        ) from None
    raise BiteaskInputError(f"--camera {topic}", "a frame has no data (not a CompressedImage?)")


def _outcome(acquire: AcquireAction, goal_status: int, values: Values) -> AcquisitionOutcome:
    value = values.get(acquire.status_field)
    status = acquire.status_of(value)
    if status is None and goal_status == 5:  # canceled before the server filled a result
        status = AcquisitionStatus.CANCELED
    detail = f"{acquire.action}: {acquire.status_field} = {value!r}"
    return AcquisitionOutcome(status if status is not None else AcquisitionStatus.UNKNOWN, detail)


def _source(source: str, context: dict[str, Any]) -> Any:
    head, _, rest = source.partition(".")
    value = context.get(head)
    return value.get(rest) if rest and isinstance(value, dict) else value


def _settle(future: asyncio.Future[Any], value: Any) -> None:
    if not future.done():
        future.set_result(value)


def _ignore(_: object) -> None:
    return None


def _fail(future: asyncio.Future[Any], problem: BaseException) -> None:
    if not future.done():
        future.set_exception(problem)
