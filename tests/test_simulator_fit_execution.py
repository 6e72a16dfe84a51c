"""`biteask fit-simulator` fits the `[execution]` table from the robot trials beside a recording.

By hand: (landed + 1) / (tried + 2) per action, the report's accuracy and
concentration by moments; `biteask record` writes the trials of a profile
with an execution table (and none without); a recording without trials
fits no table and says so; a bad trials file is one line naming it and the
field.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from scipy import stats
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile
from biteask.backends.simulated.fit import FitResult, recorded_trials, simulate_recording
from biteask.backends.simulated.fit_execution import fit_execution
from biteask.calibration import ExecutionTrials
from biteask.cli.fit import execution_lines, register
from biteask.cli.record_protocol import record_protocol
from biteask.errors import BiteaskInputError
from biteask.foods import FoodItem, PlateImage, default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig
from biteask.record.execution import (
    execution_trials_path,
    read_execution_trials,
    write_execution_trials,
)
from biteask.robot.execution_trials import draw_execution_trials

app = typer.Typer(add_completion=False)


@app.callback()
def _root() -> None:
    """fit-simulator only."""


register(app)


def _hand_made() -> ExecutionTrials:
    """Skewer: 3 of 4 landed; scoop: 0 of 2. Reports 0.9, 0.7, 0.8 after landings, 0.2 after a
    slip (mirrored: 0.8), and 0.3, 0.1 after the scoops' slips (mirrored 0.7 and 0.9)."""
    return ExecutionTrials(
        ("skewer", "skewer", "skewer", "skewer", "scoop", "scoop"),
        ("banana", "grape", "banana", "grape", "oatmeal", "oatmeal"),
        np.array([True, True, False, True, False, False]),
        np.array([0.9, 0.7, 0.2, 0.8, 0.3, 0.1]),
    )


def test_each_action_is_landed_plus_one_over_tried_plus_two() -> None:
    fit = fit_execution([_hand_made()])
    assert fit.counts == {"skewer": (3, 4), "scoop": (0, 2)}
    assert fit.actions["skewer"].value == pytest.approx(4 / 6)
    assert fit.actions["scoop"].value == pytest.approx(1 / 4)
    assert fit.table.actions == {"skewer": 0.667, "scoop": 0.25}
    # The interval is the Beta(landed + 1, tried − landed + 1) posterior's 95 %.
    low, high = stats.beta(4, 2).ppf([0.025, 0.975])
    assert (fit.actions["skewer"].low, fit.actions["skewer"].high) == pytest.approx((low, high))


def test_the_report_is_fitted_by_moments_of_the_mirrored_reports() -> None:
    # Mirrored: 0.9, 0.7, 0.8, 0.8, 0.7, 0.9: mean 0.8, variance 0.02 / 3, so
    # concentration = 0.8 · 0.2 / (0.02 / 3) − 1 = 23.
    fit = fit_execution([_hand_made()])
    assert fit.report["accuracy"].value == pytest.approx(0.8)
    assert fit.report["concentration"].value == pytest.approx(23.0)
    assert fit.table.report is not None
    assert (fit.table.report.accuracy, fit.table.report.concentration) == (0.8, 23.0)
    assert any("wrong_item_on_fork: not fitted" in note for note in fit.notes)


def test_trials_without_reports_fit_no_report() -> None:
    trials = _hand_made()
    fit = fit_execution([ExecutionTrials(trials.actions, trials.foods, trials.succeeded)])
    assert fit.table.report is None and not fit.report
    assert any("carry no food-on-fork report" in note for note in fit.notes)


def test_the_trials_file_reads_back_what_was_written(tmp_path: Path) -> None:
    path = tmp_path / "rec.jsonl.execution.json"
    write_execution_trials(path, _hand_made(), seed=3)
    back = read_execution_trials(path)
    assert back.actions == _hand_made().actions and back.foods == _hand_made().foods
    assert back.succeeded.tolist() == _hand_made().succeeded.tolist()
    assert back.reports is not None and back.reports.tolist() == [0.9, 0.7, 0.2, 0.8, 0.3, 0.1]


@pytest.mark.parametrize(
    ("document", "said"),
    [
        ({"schema": "biteask.execution-trials/1", "trials": [
            {"action": "skewer", "food": "banana", "landed": "maybe"}]},
         "field `trials.0.landed`"),
        ({"schema": "biteask.execution-trials/1", "trials": [
            {"action": "skewer", "food": "banana", "landed": True, "report": 1.5}]},
         "field `trials.0.report`"),
        ({"schema": "biteask.recording/1", "trials": [
            {"action": "skewer", "food": "banana", "landed": True}]},
         "`schema` must be 'biteask.execution-trials/1'"),
        ({"schema": "biteask.execution-trials/1", "trials": [
            {"action": "skewer", "food": "banana", "landed": True, "report": 0.5},
            {"action": "skewer", "food": "banana", "landed": True}]},
         "every trial has one, or none has"),
    ],
)  # fmt: skip
def test_a_bad_trials_file_names_the_file_and_the_field(
    tmp_path: Path, document: dict[str, object], said: str
) -> None:
    path = tmp_path / "rec.jsonl.execution.json"
    path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(BiteaskInputError) as caught:
        read_execution_trials(path)
    message = str(caught.value)
    assert message.startswith(str(path)) and said in message and "\n" not in message


def test_the_published_rates_lie_in_the_fits_intervals_over_eight_seeds() -> None:
    # paper-slips' table, the trials of the 8 recording seeds (30 right bites per action each).
    catalog = default_catalog()
    table = load_simulator_profile(catalog, "paper-slips").execution
    assert table is not None and table.report is not None
    fit = fit_execution([draw_execution_trials(table, catalog, seed) for seed in range(8)])
    for action, truth in table.actions.items():
        interval = fit.actions[action]
        assert fit.counts[action][1] == 240
        assert interval.low <= truth <= interval.high, (action, interval, truth)
    for name in ("accuracy", "concentration"):
        interval, truth = fit.report[name], getattr(table.report, name)
        assert interval.low <= truth <= interval.high, (name, interval, truth)


def test_record_writes_the_robot_trials_of_a_profile_with_an_execution_table(
    tmp_path: Path,
) -> None:
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    slips = load_simulator_profile(catalog, "paper-slips")
    out = tmp_path / "slips.jsonl"
    done = record_protocol(
        SimulatedBackend(catalog, slips, seed=2), dishes, catalog, ProtocolConfig(seed=2), out
    )
    assert done.execution_trials == execution_trials_path(out)
    assert slips.execution is not None
    want = draw_execution_trials(slips.execution, catalog, 2)
    got = read_execution_trials(execution_trials_path(out))
    assert got.succeeded.tolist() == want.succeeded.tolist() and got.actions == want.actions
    plain = tmp_path / "paper.jsonl"
    done = record_protocol(
        SimulatedBackend(catalog, seed=2), dishes, catalog, ProtocolConfig(seed=2), plain
    )
    assert done.execution_trials is None and not execution_trials_path(plain).exists()


def _small_recording(path: Path) -> None:
    """A few hundred answers of the paper profile on two-item plates (quick to fit)."""
    catalog = default_catalog()
    foods = ["banana", "oatmeal", "chicken", "grape"]
    images = []
    for k in range(40):
        food, other = foods[k % 4], foods[(k + 1) % 4]
        items = (FoodItem(food, catalog.action_of(food)), FoodItem(other, catalog.action_of(other)))
        images.append(PlateImage(f"img{k}", f"dish{k % 2}", "test", items, items[0]))
    samples = simulate_recording(SimulatedBackend(catalog, seed=0), images, 4)
    path.write_text("".join(s.to_line() for s in samples), encoding="utf-8")


def test_without_trials_the_fit_says_it_fits_no_execution_table(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    _small_recording(rec)
    assert recorded_trials([rec]) == {rec: None}
    result = FitResult(load_simulator_profile(default_catalog()), {}, {}, {})
    (line,) = execution_lines(result, [])
    assert "no recording carries robot trials" in line and "fits no execution table" in line


@pytest.mark.slow  # a whole fit: about 10 s, 20 s on a loaded machine
def test_a_recording_without_trials_fits_no_execution_table_and_says_so(tmp_path: Path) -> None:
    rec, out = tmp_path / "rec.jsonl", tmp_path / "fitted.toml"
    _small_recording(rec)
    result = CliRunner().invoke(app, ["fit-simulator", str(rec), "--out", str(out)])
    assert result.exit_code == 0, result.output
    said = " ".join(result.output.split())
    assert "the fit fits no execution table" in said
    assert "[execution" not in out.read_text(encoding="utf-8").replace("# ", "").split("schema")[1]


@pytest.mark.slow  # a whole fit: about 10 s, 20 s on a loaded machine
def test_the_fit_writes_the_execution_table_from_the_trials_beside_a_recording(
    tmp_path: Path,
) -> None:
    rec, out = tmp_path / "rec.jsonl", tmp_path / "fitted.toml"
    _small_recording(rec)
    write_execution_trials(execution_trials_path(rec), _hand_made(), seed=None)
    result = CliRunner().invoke(app, ["fit-simulator", str(rec), "--out", str(out)])
    assert result.exit_code == 0, result.output
    said = " ".join(result.output.split())
    assert "execution.actions.skewer = 0.667 [" in said and "(3 of 4 right bites landed)" in said
    profile = load_simulator_profile(default_catalog(), out)
    assert profile.execution is not None
    assert profile.execution.actions == {"skewer": 0.667, "scoop": 0.25}
    assert profile.execution.report is not None and profile.execution.report.concentration == 23.0


def test_a_bad_trials_file_beside_a_recording_stops_the_fit_in_one_line(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    _small_recording(rec)
    execution_trials_path(rec).write_text("{not json", encoding="utf-8")
    result = CliRunner().invoke(app, ["fit-simulator", str(rec), "--out", str(tmp_path / "p")])
    assert result.exit_code == 2
    line = result.output.strip()
    assert "rec.jsonl.execution.json: is not valid JSON" in line and "\n" not in line
