"""A ROS 2 robot driven through rosbridge with roslibpy (``pip install 'biteask[ros]'``).

One acquisition runs the mapping's segmentation action (if any), picks the
item, sends the acquisition goal filled from the mapping, maps the result's
status to :class:`~biteask.robot.base.AcquisitionStatus`, then calls the report
service; with a ``[fork]`` table it then reads the robot's food-on-fork
detection (:mod:`biteask.robot.fork_topic`). roslibpy runs its own (twisted)
event loop in a thread; its callbacks come back to the session's asyncio loop
through ``call_soon_threadsafe``, so a goal in flight never blocks the loop and
STOP is heard at once.

A dropped link does not end the arm's goal: the goals in flight when it
dropped are kept as *orphans*, and the first thing sent on the next connection
(roslibpy reconnects by itself) is a cancel of every goal of those actions:
the ROS 2 ``ACTION/_action/cancel_goal`` service (``action_msgs/srv/CancelGoal``)
with a zero goal id and stamp, which cancels all goals of that action server.
:meth:`RosbridgeRobot.cancel` then reads what answers on ROS 2 (a server
publishes ``ACTION/_action/status`` only when a goal changes, so silence there
says nothing): rosapi's ``/rosapi/action_servers`` (an action with no server has
no goal), and the cancel service's reply, whose ``goals_canceling`` lists the
goals it stopped (empty: none was active); only those are then watched on
``ACTION/_action/status`` until they end, for at most ``service_timeout``
seconds. Until then :meth:`RosbridgeRobot.status` says busy. A robot just made
(a session resumed after a crash) does the same on its first ``cancel``: a
killed process's goal ids died with it.

A goal the robot refuses (ada_feeding rejects one while another is active or
its watchdog fails; an action with no server: rosbridge answers with an error
text, not a result) raises :class:`~biteask.robot.base.RobotRefused`. After a
cancel that biteask sent, the acquisition is CANCELED whatever the result says
(ada_feeding gives 99 for a stopped tree), and if no result comes within
:data:`STOP_RESULT_S` it is CANCELED too, its action left to be settled.

The camera (the mapping's ``[camera]`` topic, a ``sensor_msgs/msg/CompressedImage``)
is subscribed to on first use; :meth:`RosbridgeRobot.next_frame` returns the image
bytes of the first frame published after the call.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    RobotDisconnected,
    RobotRefused,
    RobotStatus,
)
from biteask.robot.fork_topic import ForkReader
from biteask.robot.mapping import RobotMapping, SegmentAction, load_mapping
from biteask.robot.ros_connect import run_until_connected
from biteask.robot.ros_messages import (
    ACTION_SERVERS,
    CANCEL_ALL,
    GOAL_CANCELED,
    Values,
    action_servers,
    canceling,
    choose_item,
    frame_bytes,
    outcome,
    source,
    still_active,
)

__all__ = ["STOP_RESULT_S", "RosbridgeRobot", "choose_item", "frame_bytes", "import_roslibpy"]

#: Seconds a goal biteask cancelled has to send its result; then it is taken as stopped (and
#: its action is settled before the next goal). rosbridge_suite may never answer a cancelled
#: goal (roslibpy's ActionClient.cancel_goal: rosbridge_suite issue 909).
STOP_RESULT_S = 2.0
#: Futures of CancelGoal replies, set on roslibpy's thread.
Reply = concurrent.futures.Future[Values | None]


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
    action: str = ""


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
        self._drops = 0  # links lost: a goal sent across a drop is failed, not awaited for ever
        #: Service calls not answered yet: a drop fails them (their answer cannot come).
        self._calls: set[Reply] = set()
        self._stopped = 0  # bumped by cancel(): an acquisition started before it ends
        self._topic: Any = None
        self._frame_waiters: list[asyncio.Future[Values]] = []
        #: The replies of the cancels sent as a new link's first messages, by action.
        self._first_cancels: dict[str, Reply] = {}
        fork = self.mapping.fork
        self._fork = None if fork is None else ForkReader(self._roslibpy, fork)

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
            # Not Ros.run: its wait can miss the connection (see ros_connect).
            await asyncio.to_thread(run_until_connected, self._ros, self.connect_timeout)
        except Exception as exc:
            raise RobotDisconnected(f"cannot reach rosbridge at {self.address} ({exc})") from exc
        return self._ros

    def _connected(self, *_: object) -> None:
        # Runs on roslibpy's thread at every (re)connect: a goal left by a drop is cancelled.
        self._connects += 1
        for action in sorted(self._orphans):
            self._first_cancels[action] = self._send_cancel_all(action)

    def _send_cancel_all(self, action: str) -> Reply:
        """Call ``action``'s CancelGoal for every goal; its reply (None: no such service)."""
        return self._call(f"{action}/_action/cancel_goal", "action_msgs/srv/CancelGoal", CANCEL_ALL)

    def _call(self, name: str, service_type: str, request: Values) -> Reply:
        """Call a service (from any thread); the future of its values, None if it failed."""
        reply: Reply = concurrent.futures.Future()

        def answered(response: Any) -> None:
            if not reply.done():
                reply.set_result(dict(response) if isinstance(response, Mapping) else None)

        def failed(_: object) -> None:
            if not reply.done():
                reply.set_result(None)

        drops = self._drops
        self._calls.add(reply)
        reply.add_done_callback(self._calls.discard)
        service = self._roslibpy.Service(self._ros, name, service_type)
        service.call(self._roslibpy.ServiceRequest(request), answered, failed)
        if self._drops != drops:  # lost before it was sent: _connection_lost may have missed it
            _fail_call(reply, self._link_lost())
        return reply

    def _link_lost(self) -> RobotDisconnected:
        return RobotDisconnected(f"rosbridge at {self.address} closed the connection")

    async def _reply(self, reply: Reply, what: str) -> Values | None:
        try:
            return await asyncio.wait_for(asyncio.wrap_future(reply), self.service_timeout)
        except TimeoutError:
            raise RobotDisconnected(
                f"{what} did not answer within {self.service_timeout:g} s"
            ) from None

    def _connection_lost(self, *_: object) -> None:
        # Runs on roslibpy's thread: every goal in flight has lost its result, not its motion.
        # Counted before the goals are read: a goal registered after this read sees the count.
        self._drops += 1
        loop, goals = self._loop, list(self._in_flight.values())
        self._orphans.update(goal.client.name for goal in goals)
        if loop is None:
            return
        problem = self._link_lost()
        # A call sent on the lost link is never answered: a settle's look fails now and the
        # next one goes out on the new link, rather than waiting its service timeout.
        for call in list(self._calls):
            _fail_call(call, problem)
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
            status, values = result.get("status"), result.get("values")
            if not isinstance(values, dict):
                # rosbridge_suite sends an error's text, not a result: the goal was rejected
                # ("Action goal was rejected") or the action has no server.
                refused = RobotRefused(f"{name}: {values or 'refused'}")
                loop.call_soon_threadsafe(_fail, done, refused)
                return
            code = int(getattr(status, "value", status) or 0)
            loop.call_soon_threadsafe(_settle, done, (code, dict(values)))

        def on_feedback(values: Any) -> None:
            loop.call_soon_threadsafe(feedback.append, dict(values))

        drops = self._drops
        goal_id = client.send_goal(self._roslibpy.Goal(goal), resultback, on_feedback, resultback)
        flight = _Goal(client, goal_id, done, feedback, name)
        self._in_flight[goal_id] = flight
        if self._drops != drops:
            # The link dropped (on roslibpy's thread) between the send and the line above, so
            # _connection_lost did not see this goal: it may be moving, and no result will come.
            self._orphans.add(name)
            _fail(done, self._link_lost())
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
        if self._orphans:  # a goal left by a cancel that got no result: no second goal
            await self._clear_orphans()
        stopped = self._stopped
        context: dict[str, Any] = {"food": food, "action": action, "item_id": item_id}
        context["plate"] = list(attempt.plate) if attempt is not None else []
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
        goal = {name: source(field, context) for name, field in acquire.goal.items()}
        flight = await self._run_action(acquire.action, acquire.type, goal, attempt)
        goal_status, values = flight.done.result()
        stop = self._stopped != stopped or goal_status == GOAL_CANCELED
        ended = outcome(acquire, goal_status, values, stopped=stop)
        context["feedback"] = flight.feedback[-1] if flight.feedback else {}
        context["loss"] = 0.0 if ended.succeeded else 1.0
        if not stop:  # a stopped goal is no attempt: ada_feeding's selector learns nothing
            await self._report(context)
            if self._fork is not None:  # the robot's own word on the fork (robot.fork_topic)
                report = await self._fork.read(await self._connection(), self._call, self._reply)
                ended = replace(ended, food_on_fork=report)
        return ended

    async def _segment(
        self, segment: SegmentAction, food: str, item_id: str | None, context: dict[str, Any]
    ) -> AcquisitionOutcome | None:
        goal = {name: source(field, context) for name, field in segment.goal.items()}
        stopped = self._stopped
        flight = await self._run_action(segment.action, segment.type, goal)
        goal_status, values = flight.done.result()
        if values.get(segment.status_field) != segment.success_status:
            status = AcquisitionStatus.PERCEPTION_FAILED
            if goal_status == GOAL_CANCELED or self._stopped != stopped:  # STOP while segmenting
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
        request = {name: source(field, context) for name, field in report.request.items()}
        await self._connection()
        await self._reply(self._call(report.service, report.type, request), report.service)

    async def cancel(self) -> None:
        """STOP: ``cancel_action_goal`` for every goal in flight, then settle any orphans.

        Goals a dropped link left (or, on a robot just made, any goal at all)
        are cancelled with the action's ``cancel_goal`` service, and this
        returns once ``_action/status`` reports none active; a robot out of
        reach raises :class:`RobotDisconnected` (the caller tries again).
        """
        self._stopped += 1
        loop = asyncio.get_running_loop()
        for flight in list(self._in_flight.values()):
            flight.client.cancel_goal(flight.goal_id)
            loop.call_later(STOP_RESULT_S, self._no_result, flight)
        if self._unknown and not self._in_flight:
            self._orphans.update(self._actions())
        if self._orphans:
            await self._clear_orphans()
        self._unknown = False

    def _no_result(self, flight: _Goal) -> None:
        """A cancelled goal that sent no result in time: stopped, and its action settled."""
        if not flight.done.done():
            self._orphans.add(flight.action)
            flight.done.set_result((GOAL_CANCELED, {"detail": "no result after the cancel"}))

    def _actions(self) -> list[str]:
        """The actions this robot sends goals to."""
        segment = self.mapping.segment
        return [self.mapping.acquire.action] + ([segment.action] if segment is not None else [])

    async def _clear_orphans(self) -> None:
        ros = await self._connection()
        servers = await self._servers()
        for action in sorted(self._orphans):
            first = self._first_cancels.pop(action, None)
            if servers is None or action in servers:  # no server, no goal
                await self._until_idle(ros, action, first)
            self._orphans.discard(action)

    async def _servers(self) -> set[str] | None:
        """The actions rosapi says have a server (None: rosapi did not answer)."""
        reply = await self._reply(self._call(*ACTION_SERVERS, {}), ACTION_SERVERS[0])
        return None if reply is None else action_servers(reply)

    async def _until_idle(self, ros: Any, action: str, first: Reply | None) -> None:
        """Cancel every goal of ``action``; return once those the reply lists have ended.

        The status topic is subscribed before the cancel goes out (``first``: the one a
        new link sent as its first message), so the change that ends a goal is heard.
        """
        loop = asyncio.get_running_loop()
        idle: asyncio.Future[None] = loop.create_future()
        pending: list[set[str]] = []
        heard: list[Values] = []

        def look(message: Values) -> None:
            heard.append(message)
            if pending and not still_active(message, pending[0]):
                _settle(idle, None)

        topic = self._roslibpy.Topic(
            ros, f"{action}/_action/status", "action_msgs/msg/GoalStatusArray"
        )
        topic.subscribe(lambda message: loop.call_soon_threadsafe(look, dict(message)))
        try:
            reply = await self._reply(first or self._send_cancel_all(action), f"{action} cancel")
            goals = canceling(reply) if reply is not None else set()  # None: no such service
            if not goals or (heard and not still_active(heard[-1], goals)):
                return
            pending.append(goals)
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


def _settle(future: asyncio.Future[Any], value: Any) -> None:
    if not future.done():
        future.set_result(value)


def _fail(future: asyncio.Future[Any], problem: BaseException) -> None:
    if not future.done():
        future.set_exception(problem)


def _fail_call(reply: Reply, problem: BaseException) -> None:
    # From any thread: concurrent futures are thread-safe; one answered meanwhile stays.
    with contextlib.suppress(concurrent.futures.InvalidStateError):
        reply.set_exception(problem)
