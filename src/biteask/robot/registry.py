"""``--robot SPEC`` → a :class:`~biteask.robot.base.Robot`.

``simulated`` (the default) is the seeded :class:`~biteask.robot.simulated.SimulatedRobot`;
``rosbridge`` or ``rosbridge:HOST:PORT`` (default ``localhost:9090``, the port
the feeding web app uses) is a :class:`~biteask.robot.rosbridge.RosbridgeRobot`
driven through the action mapping ``mapping`` (the shipped
``data/ada_feeding.toml`` when ``None``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from biteask.errors import BiteaskInputError
from biteask.robot.base import Robot

if TYPE_CHECKING:
    from biteask.robot.execution import ExecutionTable

DEFAULT_HOST = "localhost"
DEFAULT_PORT = 9090


def parse_rosbridge_address(argument: str) -> tuple[str, int]:
    """``HOST:PORT`` (either part may be empty) → (host, port); bad → ``--robot`` error.

    >>> parse_rosbridge_address(""), parse_rosbridge_address("robot.local:9091")
    (('localhost', 9090), ('robot.local', 9091))
    """
    if not argument:
        return DEFAULT_HOST, DEFAULT_PORT
    host, colon, port_text = argument.rpartition(":")
    if not colon:
        host, port_text = argument, ""
    try:
        port = int(port_text) if port_text else DEFAULT_PORT
    except ValueError:
        port = -1
    if not 0 < port < 65536:
        problem = f"the port must be a number in 1-65535, got {port_text!r}"
        raise BiteaskInputError("--robot", f"rosbridge:{argument}: {problem}")
    return host or DEFAULT_HOST, port


def build_robot(
    spec: str,
    *,
    seed: int = 0,
    mapping: Path | None = None,
    execution: ExecutionTable | None = None,
) -> Robot:
    """The robot that ``--robot spec`` names.

    ``execution`` (a simulator profile's table) sets the simulated robot's
    success on a right bite; None keeps its default (:class:`SuccessModel`).

    >>> build_robot("simulated").name
    'simulated'
    """
    kind, _, argument = spec.partition(":")
    if kind == "simulated" and not argument:
        from biteask.robot.simulated import SimulatedRobot, SuccessModel

        return SimulatedRobot(seed=seed, model=SuccessModel(execution=execution))
    if kind == "rosbridge":
        from biteask.robot.rosbridge import RosbridgeRobot

        host, port = parse_rosbridge_address(argument)
        return RosbridgeRobot(host, port, mapping=mapping)
    raise BiteaskInputError(
        "--robot", f"unknown robot {spec!r}; expected simulated, rosbridge or rosbridge:HOST:PORT"
    )
