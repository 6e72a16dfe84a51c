"""What the rosbridge robot reads from and writes into ROS 2 messages, as plain functions.

Nothing here talks to rosbridge: the goal's fields filled from the mapping's
sources, the item chosen from a segmentation, a camera frame's bytes, the
outcome an AcquireFood result means, and the replies of the ROS 2 action
interfaces a settle uses (``action_msgs/srv/CancelGoal``,
``action_msgs/msg/GoalStatusArray``, rosapi's ``GetActionServers``).
"""

from __future__ import annotations

import base64
import binascii
import json
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus
from biteask.robot.mapping import AcquireAction, SegmentAction

Values = dict[str, Any]

#: action_msgs/msg/GoalStatus values of a goal still active: ACCEPTED, EXECUTING, CANCELING.
ACTIVE_GOAL_STATUSES = frozenset({1, 2, 3})
#: action_msgs/msg/GoalStatus: the goal was cancelled, it succeeded.
GOAL_CANCELED = 5
GOAL_SUCCEEDED = 4
#: A CancelGoal request with a zero goal id and stamp: cancel every goal of the action.
CANCEL_ALL = {"goal_info": {"goal_id": {"uuid": [0] * 16}, "stamp": {"sec": 0, "nanosec": 0}}}
#: rosapi's service (rosbridge_suite) listing the actions that have a server.
ACTION_SERVERS = ("/rosapi/action_servers", "rosapi_msgs/srv/GetActionServers")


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


def outcome(
    acquire: AcquireAction, goal_status: int, values: Values, *, stopped: bool = False
) -> AcquisitionOutcome:
    """What an AcquireFood result means; after a cancel biteask sent, it is CANCELED.

    ada_feeding answers a cancelled goal with goal status CANCELED and the stopped
    tree's result, status 99 (``create_action_servers.py`` ``execute_callback``,
    ``trees/move_to_tree.py`` ``MoveToTree.get_result``): that is a stop, not an
    unknown end. Only a goal that SUCCEEDED keeps its word after a STOP (it ended
    before the cancel reached it).

    >>> from biteask.robot.mapping import load_mapping
    >>> acquire = load_mapping(None).acquire
    >>> outcome(acquire, 5, {"status": 99}).status.name
    'CANCELED'
    >>> outcome(acquire, 6, {"status": 99}, stopped=True).status.name
    'CANCELED'
    >>> outcome(acquire, 6, {"status": 99}).status.name
    'UNKNOWN'
    """
    value = values.get(acquire.status_field)
    detail = f"{acquire.action}: {acquire.status_field} = {value!r}"
    if goal_status == GOAL_CANCELED or (stopped and goal_status != GOAL_SUCCEEDED):
        return AcquisitionOutcome(AcquisitionStatus.CANCELED, f"{detail} (stopped)")
    status = acquire.status_of(value)
    return AcquisitionOutcome(status if status is not None else AcquisitionStatus.UNKNOWN, detail)


def source(name: str, context: dict[str, Any]) -> Any:
    """The value a mapping source names in ``context`` (``segment.header``, ``item``, …)."""
    head, _, rest = name.partition(".")
    value = context.get(head)
    return value.get(rest) if rest and isinstance(value, dict) else value


def goal_key(goal_id: object) -> str:
    """A goal id (``unique_identifier_msgs/UUID`` as rosbridge sends it) as a comparable key."""
    return json.dumps(goal_id, sort_keys=True)


def canceling(reply: Values) -> set[str]:
    """The goals a CancelGoal reply says are now canceling (empty: none was active).

    >>> canceling({"return_code": 1, "goals_canceling": []})
    set()
    >>> sorted(canceling({"return_code": 0, "goals_canceling": [{"goal_id": {"uuid": [1]}}]}))
    ['{"uuid": [1]}']
    """
    goals = reply.get("goals_canceling") or []
    return {goal_key(goal.get("goal_id")) for goal in goals if isinstance(goal, dict)}


def still_active(message: Values, goals: set[str]) -> set[str]:
    """Which of ``goals`` a GoalStatusArray still reports active (absent ones count as active)."""
    heard = {
        goal_key((entry.get("goal_info") or {}).get("goal_id")): entry.get("status")
        for entry in message.get("status_list") or []
        if isinstance(entry, dict)
    }
    return {goal for goal in goals if heard.get(goal, 1) in ACTIVE_GOAL_STATUSES}


def action_servers(reply: Values) -> set[str]:
    """The action names rosapi lists, without their leading slash.

    >>> sorted(action_servers({"action_servers": ["/AcquireFood", "/MoveAbovePlate"]}))
    ['AcquireFood', 'MoveAbovePlate']
    """
    return {str(name).lstrip("/") for name in reply.get("action_servers") or []}
