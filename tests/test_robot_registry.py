"""build_robot and the mapping file: specs, defaults, and bad input naming the option or field."""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.robot import AcquisitionStatus
from biteask.robot.mapping import load_mapping
from biteask.robot.registry import build_robot
from biteask.robot.simulated import SimulatedRobot


def test_simulated_is_a_seeded_simulated_robot() -> None:
    assert isinstance(build_robot("simulated", seed=3), SimulatedRobot)


def test_rosbridge_defaults_to_localhost_9090_and_takes_host_and_port() -> None:
    pytest.importorskip("roslibpy")
    from biteask.robot.rosbridge import RosbridgeRobot

    default = build_robot("rosbridge")
    other = build_robot("rosbridge:robot.local:9091")
    assert isinstance(default, RosbridgeRobot) and isinstance(other, RosbridgeRobot)
    assert (default.address, other.address) == ("ws://localhost:9090", "ws://robot.local:9091")


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("arm", "unknown robot 'arm'"),
        ("simulated:x", "unknown robot"),
        ("rosbridge:host:port", "the port must be a number"),
        ("rosbridge:h:70000", "1-65535"),
    ],
)
def test_a_bad_spec_names_the_option(spec: str, problem: str) -> None:
    with pytest.raises(BiteaskInputError, match=f"^--robot: .*{problem}"):
        build_robot(spec)


def test_the_shipped_mapping_maps_every_acquire_food_status_to_itself() -> None:
    acquire = load_mapping().acquire
    assert {int(k): v for k, v in acquire.statuses.items()} == {
        int(s): s.name for s in AcquisitionStatus
    }


def test_a_bad_mapping_names_file_and_field(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        'schema = "biteask.robot-mapping/1"\n[acquire]\naction = "A"\ntype = "t"\n'
        '[acquire.goal]\ndetected_food = "plate"\n',
        encoding="utf-8",
    )
    with pytest.raises(BiteaskInputError, match=r"robot\.toml.*acquire\.goal\.detected_food"):
        load_mapping(path)
    path.write_text(
        'schema = "biteask.robot-mapping/1"\n[acquire]\naction = "A"\ntype = "t"\n'
        '[acquire.goal]\ndetected_food = "item"\n',
        encoding="utf-8",
    )
    with pytest.raises(BiteaskInputError, match=r"needs a \[segment\] table"):
        load_mapping(path)
    path.write_text(
        'schema = "biteask.robot-mapping/1"\n[acquire]\naction = "A"\ntype = "t"\n'
        '[acquire.statuses]\n0 = "DONE"\n',
        encoding="utf-8",
    )
    with pytest.raises(BiteaskInputError, match=r"acquire\.statuses\.0.*unknown status 'DONE'"):
        load_mapping(path)
