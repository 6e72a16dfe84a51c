"""The robot side of a live session: the protocol, the simulated robot, rosbridge, the registry."""

from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    Robot,
    RobotDisconnected,
    RobotStatus,
)

__all__ = [
    "AcquisitionOutcome",
    "AcquisitionStatus",
    "Attempt",
    "Robot",
    "RobotDisconnected",
    "RobotStatus",
]
