"""`biteask fit-simulator`: a recording of the simulator with known knobs is fitted back.

The recording is made by the simulator itself (``simulate_recording``) on
synthetic plates: six foods, each the target of 200 two-item plates spread
over four dishes, 10 trials each. The known profile's foods range from never
to mostly systematically wrong. The fitted profile is then judged by what
it *does*: both profiles are simulated on the same fresh plates with the same
seed (so the per-image draws are shared and only the knobs differ), and
per-food accuracy and persistence must agree within ±0.1.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from biteask.backends.simulated import (
    FoodProfile,
    SimulatedBackend,
    SimulatorProfile,
    load_simulator_profile,
)
from biteask.cli.fit import register
from biteask.foods import FoodCatalog, FoodItem, PlateImage, default_catalog
from biteask.recording import read_recording
from biteask.simulator.fit import (
    ItemObservations,
    ModuleStatistics,
    Trial,
    observe_answers,
    p_systematic,
    profile_to_toml,
    simulate_recording,
    simulated_answers,
    statistics_of,
)

#: food → (m1 difficulty, m2 difficulty) of the known profile.
FOODS = {
    "banana": (0.5, 4.0),
    "oatmeal": (2.0, 5.5),
    "chicken": (3.5, 1.0),
    "grape": (4.5, 3.0),
    "spaghetti": (1.0, 5.0),
    "honeydew": (5.5, 0.0),
}
TRIALS = 10
#: Plates per food: the share of systematically wrong image-items in a sample of
#: 200 has a standard deviation of at most 0.035, well inside the ±0.1 tolerance.
PLATES = 200

app = typer.Typer(add_completion=False)


@app.callback()
def _root() -> None:
    """fit-simulator only."""


register(app)


def known_profile(catalog: FoodCatalog) -> SimulatorProfile:
    """The built-in profile with other knobs: what the fit has to find.

    The fit models the /2 error (a lead of ``error_margin · exp(error_noise · z′)``,
    the truth runner-up at 0), so the known profile is a /2 one: no gain.
    """
    base = load_simulator_profile(catalog)
    foods = dict(base.foods)
    for food, (d1, d2) in FOODS.items():
        foods[food] = replace(foods.get(food, FoodProfile()), m1=d1, m2=d2)
    m1 = replace(
        base.m1,
        margin=4.5,
        temperature=0.8,
        call_noise=0.35,
        image_noise=1.2,
        error_margin=2.5,
        error_noise=0.4,
        error_gain=0.0,
    )
    m2 = replace(
        base.m2,
        margin=4.0,
        temperature=0.6,
        call_noise=0.25,
        image_noise=1.5,
        error_margin=3.0,
        error_noise=0.5,
        error_gain=0.0,
    )
    return SimulatorProfile(m1, m2, {"m1": {}, "m2": {}}, foods, schema="biteask.simulator/2")


def plates(catalog: FoodCatalog, per_food: int, tag: str) -> list[PlateImage]:
    """Two-item plates: each food is the target of ``per_food`` of them, on four dishes."""
    names = list(FOODS)
    out = []
    for k in range(per_food):
        for j, food in enumerate(names):
            other = names[(j + 1 + k) % len(names)]
            items = (
                FoodItem(food, catalog.action_of(food)),
                FoodItem(other, catalog.action_of(other)),
            )
            out.append(PlateImage(f"{tag}-{k}-{food}", f"dish{k % 4}", "test", items, items[0]))
    return out


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimulatorProfile, str]:
    catalog = default_catalog()
    folder = tmp_path_factory.mktemp("fit")
    recording = folder / "recording.jsonl"
    samples = simulate_recording(
        SimulatedBackend(catalog, known_profile(catalog), seed=3),
        plates(catalog, PLATES, "rec"),
        TRIALS,
    )
    recording.write_text("".join(s.to_line() for s in samples), encoding="utf-8")
    out = folder / "profile.toml"
    result = CliRunner().invoke(app, ["fit-simulator", str(recording), "--out", str(out)])
    assert result.exit_code == 0, result.output
    # The written profile loads like any --sim-profile.
    return load_simulator_profile(catalog, out), result.output


def _behaviour(profile: SimulatorProfile) -> dict[str, ModuleStatistics]:
    catalog = default_catalog()
    answers = simulated_answers(
        SimulatedBackend(catalog, profile, seed=11), plates(catalog, PLATES, "fresh"), TRIALS
    )
    return {m: statistics_of(o) for m, o in observe_answers(answers).items()}


def test_the_fitted_profile_fails_like_the_known_one(fitted: tuple[SimulatorProfile, str]) -> None:
    profile, _ = fitted
    known, got = _behaviour(known_profile(default_catalog())), _behaviour(profile)
    for module in ("m1", "m2"):
        for food in FOODS:
            assert abs(got[module].accuracy[food] - known[module].accuracy[food]) <= 0.1, (
                module,
                food,
            )
        # Persistence: P(another call wrong | one call wrong) on the same image-item.
        assert abs(got[module].persistence - known[module].persistence) <= 0.1, module
        assert known[module].persistence > 0.85  # the known model's failures do repeat


def test_the_fit_recovers_the_knobs(fitted: tuple[SimulatorProfile, str]) -> None:
    profile, _ = fitted
    known = known_profile(default_catalog())
    for module in ("m1", "m2"):
        want, got = known.module(module), profile.module(module)
        assert got.temperature == pytest.approx(want.temperature, rel=0.1), module
        assert got.call_noise == pytest.approx(want.call_noise, abs=0.05), module
        assert got.image_noise == pytest.approx(want.image_noise, abs=0.2), module
        assert got.error_margin == pytest.approx(want.error_margin, abs=0.3), module
        assert got.error_noise == pytest.approx(want.error_noise, abs=0.2), module
        for food in FOODS:
            # P(an image-item is systematically wrong) = Φ((difficulty − margin) / image_noise).
            assert (
                abs(p_systematic(profile, module, food) - p_systematic(known, module, food)) <= 0.1
            )
            # Only margin − difficulty is identified; it comes back within half a logit.
            food_margin = got.margin - getattr(profile.foods[food], module)
            assert food_margin == pytest.approx(
                want.margin - getattr(known.foods[food], module), abs=0.5
            )
        # The plates were not cluttered: no dish gets more than a third of a logit.
        assert all(abs(c) < 0.35 for c in profile.clutter[module].values())
    for food in FOODS:
        assert profile.foods[food].confusable == known.foods[food].confusable, food
        assert profile.foods[food].wrong_action == known.foods[food].wrong_action, food


def test_the_command_prints_recording_and_fit_side_by_side(
    fitted: tuple[SimulatorProfile, str],
) -> None:
    _, output = fitted
    assert "persistence P(wrong again | wrong): recording" in output
    assert "accuracy recorded" in output and "accuracy fitted" in output
    assert "rest: not identifiable" in output  # what it could not fit, it says


def test_a_missing_recording_is_a_clear_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["fit-simulator", str(tmp_path / "none.jsonl")])
    assert result.exit_code == 2
    assert "none.jsonl" in result.output and "cannot read" in result.output


def test_the_builtin_profile_survives_a_round_trip_through_toml(tmp_path: Path) -> None:
    catalog = default_catalog()
    builtin = load_simulator_profile(catalog)
    path = tmp_path / "profile.toml"
    path.write_text(profile_to_toml(builtin, ("round trip",)), encoding="utf-8")
    again = load_simulator_profile(catalog, path)
    assert again.m1 == builtin.m1 and again.m2 == builtin.m2
    assert again.foods == builtin.foods
    assert {m: dict(c) for m, c in again.clutter.items()} == {
        m: dict(c) for m, c in builtin.clutter.items()
    }


def test_persistence_is_the_chance_that_another_call_is_wrong_too() -> None:
    # Hand-worked: item A wrong in 3 of 4 trials, item B wrong in 1 of 4.
    # Ordered pairs of distinct trials whose first is wrong: A 3·3 = 9, B 1·3 = 3;
    # of those the second is wrong too: A 3·2 = 6, B 0. Persistence = 6 / 12 = 0.5.
    right = Trial(True, 2.0, True, math.nan, None)
    wrong = Trial(False, -2.0, True, math.nan, "scoop")
    a = ItemObservations("m2", "a", "d", "banana", "skewer", [wrong, wrong, wrong, right])
    b = ItemObservations("m2", "b", "d", "banana", "skewer", [wrong, right, right, right])
    stats = statistics_of([a, b])
    assert stats.persistence == 0.5
    assert stats.accuracy["banana"] == 4 / 8
    assert stats.stuck_share["banana"] == 0.5  # A is wrong in most trials, B is not


def test_a_recording_line_of_the_fit_recording_reads_back(tmp_path: Path) -> None:
    catalog = default_catalog()
    samples = simulate_recording(
        SimulatedBackend(catalog, seed=1), plates(catalog, 1, "one"), n_trials=2
    )
    path = tmp_path / "r.jsonl"
    path.write_text("".join(s.to_line() for s in samples), encoding="utf-8")
    again = read_recording(path)
    # 6 plates × 2 trials for m1, and as many m2 answers told the true label.
    assert len(again) == 24
    assert {s.module for s in again} == {"m1", "m2"}
    assert all(s.input_label == s.target.label for s in again if s.module == "m2")
