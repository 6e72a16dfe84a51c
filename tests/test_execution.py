"""The ``[execution]`` table of a simulator profile: its checks, paper-slips, and one source.

Both simulators read one table through one function
(:func:`biteask.robot.execution.success_probability`): the offline engine's slips
(:mod:`biteask.protocol.slips`) and the live :class:`SimulatedRobot`.
"""

from __future__ import annotations

import asyncio
import math
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from biteask.backends.registry import BackendOptions, build_backend
from biteask.backends.simulated.profile import (
    BUILTIN_PROFILES,
    load_simulator_profile,
    profile_to_toml,
)
from biteask.errors import BiteaskInputError
from biteask.foods import FoodItem, default_catalog, virtual_images
from biteask.protocol.samples import SplitSamples
from biteask.protocol.slips import slip_array
from biteask.robot.base import AcquisitionStatus, Attempt
from biteask.robot.execution import ExecutionTable, execution_of, success_probability
from biteask.robot.fork_report import ForkReportModel
from biteask.robot.registry import build_robot
from biteask.robot.simulated import SimulatedRobot, SuccessModel

BUILTIN = resources.files("biteask.data").joinpath("simulator.toml").read_text("utf-8")


def _message(tmp_path: Path, table: str) -> str:
    path = tmp_path / "profile.toml"
    path.write_text(BUILTIN + "\n" + table, encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(default_catalog(), path)
    assert info.value.where == str(path)  # the error names the file …
    return info.value.problem  # … and the field


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        (
            "[execution.actions]\nskewer = 1.5\n",
            "field `execution.actions.skewer`: must be a probability in [0, 1], got 1.5",
        ),
        (
            "[execution.actions]\nscoop = -0.1\n",
            "field `execution.actions.scoop`: must be a probability in [0, 1], got -0.1",
        ),
        (
            "[execution.foods]\nbanana = 2\n",
            "field `execution.foods.banana`: must be a probability in [0, 1], got 2.0",
        ),
        (
            "[execution.actions]\nskewer = 'high'\n",
            "field `execution.actions.skewer`: must be a number, got 'high'",
        ),
        (
            "[execution.actions]\ntwirl = nan\n",
            "field `execution.actions.twirl`: must be a finite number, got nan",
        ),
        (
            "[execution.actions]\npoke = 0.5\n",
            "field `execution.actions.poke`: unknown action 'poke'; "
            "expected one of skewer, scoop, twirl",
        ),
        (
            "[execution.foods]\npizza = 0.5\n",
            "field `execution.foods.pizza`: food 'pizza' is not in the food catalog",
        ),
        (
            "[execution.foods]\nbanana = 0.5\nbananas = 0.4\n",
            "field `execution.foods.bananas`: food 'banana' is given twice",
        ),
        (
            "[execution.report]\naccuracy = 1.0\n",
            "field `execution.report.accuracy`: must be in (0, 1), got 1.0",
        ),
        (
            "[execution.report]\nconcentration = 0\n",
            "field `execution.report.concentration`: must be > 0, got 0.0",
        ),
        (
            "[execution.report]\nwrong_item_on_fork = 1.5\n",
            "field `execution.report.wrong_item_on_fork`: must be a probability in [0, 1], got 1.5",
        ),
        (
            "[execution.report]\naccuracy = 'high'\n",
            "field `execution.report.accuracy`: must be a number, got 'high'",
        ),
        (
            "[execution.report]\nnoise = 0.1\n",
            "field `execution.report.noise`: unknown field; expected one of accuracy, "
            "concentration, wrong_item_on_fork",
        ),
        (
            "[execution]\nskewer = 0.5\n",
            "field `execution.skewer`: unknown field; expected one of actions, foods, report",
        ),
    ],
)
def test_a_bad_execution_table_names_the_file_and_field(
    tmp_path: Path, table: str, expected: str
) -> None:
    assert _message(tmp_path, table) == expected


def test_a_food_overrides_its_action_and_an_alias_is_its_label(tmp_path: Path) -> None:
    path = tmp_path / "profile.toml"
    table = "[execution.actions]\nskewer = 0.7\n\n[execution.foods]\nstrawberries = 0.25\n"
    path.write_text(BUILTIN + "\n" + table, encoding="utf-8")
    execution = load_simulator_profile(default_catalog(), path).execution
    assert execution == ExecutionTable({"skewer": 0.7}, {"strawberry": 0.25})
    assert execution.success("skewer", "strawberry") == 0.25  # the food's own wins
    assert execution.success("skewer", "banana") == 0.7
    assert execution.success("scoop", "oatmeal") == 1.0  # an action not listed never slips


def test_every_profile_without_a_table_has_none_and_the_writer_round_trips(
    tmp_path: Path,
) -> None:
    catalog = default_catalog()
    for name in ("paper", "confident-errors", "informative"):
        profile = load_simulator_profile(catalog, name)
        assert profile.execution is None
        assert "[execution" not in profile_to_toml(profile)
    slips = load_simulator_profile(catalog, "paper-slips")
    path = tmp_path / "written.toml"
    path.write_text(profile_to_toml(slips), encoding="utf-8")
    assert load_simulator_profile(catalog, path).execution == slips.execution


def test_a_report_table_is_read_written_and_defaults_what_it_omits(tmp_path: Path) -> None:
    path = tmp_path / "profile.toml"
    table = "[execution.report]\naccuracy = 0.9\n"
    path.write_text(BUILTIN + "\n" + table, encoding="utf-8")
    profile = load_simulator_profile(default_catalog(), path)
    assert profile.execution == ExecutionTable({}, {}, ForkReportModel(accuracy=0.9))
    assert "[execution.report]\naccuracy = 0.9\nconcentration = 6.0\n" in profile_to_toml(profile)
    path.write_text(profile_to_toml(profile), encoding="utf-8")
    assert load_simulator_profile(default_catalog(), path) == profile


def test_paper_slips_is_paper_plus_the_published_rates() -> None:
    catalog = default_catalog()
    slips = load_simulator_profile(catalog, "paper-slips")
    rates = {"skewer": 0.71, "scoop": 0.87, "twirl": 0.80}
    # The report's numbers are assumed (the defaults): none is published.
    assert slips.execution == ExecutionTable(rates, {}, ForkReportModel())
    assert slips.name == "paper-slips"
    # Every other number is paper's by `base = "paper"` (tests/test_simulator_base.py).
    for cited in ("Sundaresan", "Grannen", "Nanavati"):
        assert cited in slips.description
    assert BUILTIN_PROFILES["paper-slips"] == "simulator-paper-slips.toml"
    data = resources.files("biteask.data").joinpath("simulator-paper-slips.toml")
    assert tomllib.loads(data.read_text("utf-8"))["execution"]["actions"]["skewer"] == 0.71


def test_paper_slips_is_selectable_wherever_paper_is() -> None:
    options = BackendOptions(default_catalog(), simulator_profile=Path("paper-slips"))
    backend, _ = build_backend("simulated", options)
    rates = {"skewer": 0.71, "scoop": 0.87, "twirl": 0.8}
    assert execution_of(backend) == ExecutionTable(rates, {}, ForkReportModel())
    paper, _ = build_backend("simulated", replace(options, simulator_profile=Path("paper")))
    assert execution_of(paper) is None
    assert "paper-slips" in backend.model  # the Backend line names the profile


def test_the_live_robot_keeps_its_default_without_a_table() -> None:
    assert SuccessModel().probability("strawberry", "skewer") == 0.9
    assert success_probability(None, "skewer", "strawberry", 0.9) == 0.9
    assert success_probability(None, "skewer", "strawberry", 1.0) == 1.0  # the engine's
    robot = build_robot("simulated")
    assert isinstance(robot, SimulatedRobot) and robot.model.execution is None


def test_the_live_robot_reads_the_table_for_right_actions_only() -> None:
    model = SuccessModel(execution=ExecutionTable({"skewer": 0.71}, {"banana": 0.5}))
    assert model.probability("strawberry", "skewer") == 0.71
    assert model.probability("banana", "skewer") == 0.5
    assert model.probability("oatmeal", "scoop") == 1.0  # scoop unlisted: never slips
    assert model.probability("strawberry", "twirl") == 0.1  # a wrong action: `wrong`
    robot = build_robot("simulated", execution=ExecutionTable({"skewer": 0.71}))
    assert isinstance(robot, SimulatedRobot)
    assert robot.model.probability("strawberry", "skewer") == 0.71


# ---------------------------------------------------- one table, two simulators ---

N = 4000  # draws of each simulator


def _offline_slips(table: ExecutionTable, seed: int) -> np.ndarray:
    """The engine's slip marks of N strawberry bites (one dish of N items, timestep 1)."""
    items = [FoodItem("strawberry", "skewer")] * N
    images = virtual_images("plate", "test", items)
    samples = SplitSamples(images, (), np.zeros((1, N), dtype=np.int64), (), (), (), ())
    marks: np.ndarray = slip_array(table, samples, seed, 1)[:, 0]
    return marks


def _live_slips(table: ExecutionTable, seed: int) -> np.ndarray:
    robot = SimulatedRobot(seed=seed, model=SuccessModel(execution=table))

    async def go() -> list[bool]:
        out = []
        for k in range(N):
            attempt = Attempt(f"bite-{k}/t-1/robot")
            result = await robot.acquire("strawberry", "skewer", attempt=attempt)
            out.append(result.status != AcquisitionStatus.SUCCESS)
        return out

    return np.array(asyncio.run(go()), dtype=bool)


def test_success_zero_fails_every_skewer_bite_in_both_simulators() -> None:
    never = ExecutionTable({"skewer": 0.0})
    assert _offline_slips(never, 0).all()
    assert _live_slips(never, 0).all()
    always = ExecutionTable({"skewer": 1.0})
    assert not _offline_slips(always, 0).any() and not _live_slips(always, 0).any()


def test_both_simulators_slip_at_the_tables_rate() -> None:
    # p = 0.71: slips ~ Binomial(N, 0.29), sd = sqrt(N · 0.29 · 0.71) = 28.7 at N = 4000.
    # Four sd either side (a false alarm about 6e-5 per simulator) is ±0.0287 on the rate.
    p = 0.71
    tolerance = 4 * math.sqrt(p * (1 - p) / N)
    for seed in (0, 1):
        for rate in (
            _offline_slips(ExecutionTable({"skewer": p}), seed).mean(),
            _live_slips(ExecutionTable({"skewer": p}), seed).mean(),
        ):
            assert abs(rate - (1 - p)) < tolerance, (seed, rate)
