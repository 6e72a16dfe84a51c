"""`biteask fit-simulator`'s parts: statistics by hand, the TOML round trip, recording lines.

The fit itself (12 pooled seeds of a known profile, recovered within stated
tolerances) is in ``test_simulator_fit_pooled.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer
from typer.testing import CliRunner

from biteask.backends.simulated.backend import (
    SimulatedBackend,
    load_simulator_profile,
)
from biteask.backends.simulated.fit import (
    ItemObservations,
    Trial,
    profile_to_toml,
    simulate_recording,
    statistics_of,
)
from biteask.cli.fit import register
from biteask.foods import FoodCatalog, FoodItem, PlateImage, default_catalog
from biteask.record.lines import read_recording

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
