"""The rosbridge action mapping (schema ``biteask.robot-mapping/1``): which ROS 2 actions and
service a :class:`~biteask.robot.rosbridge.RosbridgeRobot` calls, and how each goal is filled.

A goal or request field is filled from a *source*:

- ``segment.FIELD``: that field of the segmentation action's result;
- ``item``: the chosen detected item (a whole ``Mask``), ``item.FIELD`` one of its fields;
- ``feedback.FIELD``: that field of the acquisition action's last feedback;
- ``food``, ``action``, ``item_id``: what the session asked for;
- ``loss``: 0.0 when the robot reports success, else 1.0 (for the report).

``[camera]`` names the compressed image topic (``sensor_msgs/msg/CompressedImage``)
that ``biteask session --camera`` takes each bite's plate image from.

``[fork]`` names the robot's food-on-fork detection topic and the service that
turns it on: after each acquisition the robot's probability that the fork holds
food is read from it (:mod:`biteask.robot.fork_topic`).

The shipped ``data/ada_feeding.toml`` targets ``ada_feeding_msgs``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, field_validator, model_validator

from biteask.formats.base import FileModel, check_schema, fail, read_toml, validate_file
from biteask.robot.base import AcquisitionStatus

MAPPING_SCHEMA = "biteask.robot-mapping/1"
BUILTIN_MAPPING = "ada_feeding.toml"
_PLAIN_SOURCES = frozenset({"item", "food", "action", "item_id", "loss", "plate"})
_FIELD_SOURCES = ("segment.", "item.", "feedback.")


def _check_sources(fields: dict[str, str], allowed: tuple[str, ...]) -> dict[str, str]:
    for name, source in fields.items():
        head = source.split(".", 1)[0]
        plain = source in _PLAIN_SOURCES
        dotted = source.startswith(_FIELD_SOURCES) and len(source) > len(head) + 1
        if not (plain or dotted) or head not in allowed:
            fail(
                (name,),
                f"unknown source {source!r}; expected one of {', '.join(allowed)}"
                " (segment, item and feedback as PREFIX.FIELD; item also whole)",
            )
    return fields


class SegmentAction(FileModel):
    """``[segment]``: the action that detects the items on the plate (run first).

    Its ``goal`` is empty unless the action takes fields: ``plate`` is the plate's
    foods (SegmentAllItems' ``input_labels`` on ada_feeding's semantic-labeling branch).
    """

    action: str = Field(min_length=1)
    type: str = Field(min_length=1)
    status_field: str = "status"
    success_status: int = 0
    items_field: str = "detected_items"
    item_id_field: str = "item_id"
    confidence_field: str = "confidence"
    #: A result field naming each item's food (absent in ada_feeding_msgs' published action).
    labels_field: str | None = None
    goal: dict[str, str] = Field(default_factory=dict)

    @field_validator("goal")
    @classmethod
    def _goal_sources(cls, goal: dict[str, str]) -> dict[str, str]:
        return _check_sources(goal, ("food", "action", "plate"))


class AcquireAction(FileModel):
    """``[acquire]``: the action that acquires the bite, its goal and its result statuses."""

    action: str = Field(min_length=1)
    type: str = Field(min_length=1)
    status_field: str = "status"
    goal: dict[str, str] = Field(default_factory=dict)
    #: The robot's result status value (as a TOML key) → an AcquisitionStatus name.
    statuses: dict[str, str] = Field(default_factory=dict)

    @field_validator("goal")
    @classmethod
    def _goal_sources(cls, goal: dict[str, str]) -> dict[str, str]:
        return _check_sources(goal, ("segment", "item", "food", "action", "item_id"))

    @field_validator("statuses")
    @classmethod
    def _status_names(cls, statuses: dict[str, str]) -> dict[str, str]:
        names = [status.name for status in AcquisitionStatus]
        for key, name in statuses.items():
            if not key.lstrip("-").isdigit():
                fail((key,), "a status value must be an integer")
            if name not in names:
                fail((key,), f"unknown status {name!r}; expected one of {', '.join(names)}")
        return statuses

    def status_of(self, value: object) -> AcquisitionStatus | None:
        """The AcquisitionStatus the robot's result value means, or ``None`` if unmapped."""
        if isinstance(value, bool) or not isinstance(value, int):
            return None
        name = self.statuses.get(str(value))
        return AcquisitionStatus[name] if name is not None else None


class ReportService(FileModel):
    """``[report]``: the service told how each acquisition went, after it ends."""

    service: str = Field(min_length=1)
    type: str = Field(min_length=1)
    #: A feedback field that must be true for a report to make sense (else none is sent).
    requires: str | None = None
    request: dict[str, str] = Field(default_factory=dict)

    @field_validator("request")
    @classmethod
    def _request_sources(cls, request: dict[str, str]) -> dict[str, str]:
        allowed = ("segment", "item", "feedback", "food", "action", "item_id", "loss")
        return _check_sources(request, allowed)


class CameraTopic(FileModel):
    """``[camera]``: the compressed image topic a session takes its plate images from."""

    topic: str = Field(min_length=1)
    type: str = "sensor_msgs/msg/CompressedImage"
    #: Seconds to wait for the next frame before the session says the camera sends nothing.
    timeout_s: float = Field(default=5.0, gt=0)


class ForkDetection(FileModel):
    """``[fork]``: the food-on-fork detection read after each acquisition.

    ``topic`` publishes ``type`` messages whose ``status_field`` equals
    ``success_status`` when ``probability_field`` holds a probability;
    ``toggle`` (optional) is a ``std_srvs/srv/SetBool`` service that turns
    the detection on (it publishes only while on). No message within
    ``timeout_s`` seconds: no report.
    """

    topic: str = Field(min_length=1)
    type: str = "ada_feeding_msgs/msg/FoodOnForkDetection"
    status_field: str = "status"
    success_status: int = 1
    probability_field: str = "probability"
    toggle: str | None = None
    toggle_type: str = "std_srvs/srv/SetBool"
    timeout_s: float = Field(default=1.0, gt=0)

    def probability_of(self, message: dict[str, Any]) -> float | None:
        """The message's probability if its status is a success (and it is one), else None.

        >>> fork = ForkDetection(topic="/food_on_fork_detection")
        >>> fork.probability_of({"status": 1, "probability": 0.8})
        0.8
        >>> fork.probability_of({"status": -1, "probability": 0.0}) is None
        True
        """
        value = message.get(self.probability_field)
        if message.get(self.status_field) != self.success_status:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            return None
        return float(value) if 0.0 <= value <= 1.0 else None  # NaN fails both


class RobotMapping(FileModel):
    """A whole mapping file: the acquisition action, optionally segmentation, report, camera,
    food-on-fork detection."""

    schema_: str = Field(alias="schema")
    segment: SegmentAction | None = None
    acquire: AcquireAction
    report: ReportService | None = None
    camera: CameraTopic | None = None
    fork: ForkDetection | None = None

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_schema(data, MAPPING_SCHEMA)
        return data

    @model_validator(mode="after")
    def _segment_when_used(self) -> RobotMapping:
        if self.segment is not None:
            return self
        tables: list[tuple[str, dict[str, str]]] = [("acquire.goal", self.acquire.goal)]
        if self.report is not None:
            tables.append(("report.request", self.report.request))
        for table, fields in tables:
            for name, source in fields.items():
                if source.split(".", 1)[0] in ("segment", "item"):
                    where = (*table.split("."), name)
                    fail(where, f"source {source!r} needs a [segment] table")
        return self


def load_mapping(path: Path | None = None) -> RobotMapping:
    """The mapping in ``path``, else the shipped ``data/ada_feeding.toml``; errors name the field.

    >>> load_mapping().acquire.type
    'ada_feeding_msgs/action/AcquireFood'
    """
    raw, where = read_toml(path, BUILTIN_MAPPING)
    return validate_file(RobotMapping, raw, where)
