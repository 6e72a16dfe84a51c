"""Confidence continuous in the latent margin, the built-in profiles and their AUROC bands.

Issue 17: in the /2 simulator an image-item just past the decision boundary
(latent u just below 0) was wrong at ~90 % confidence and one just before it
(u just above 0) right at ~50 %: the confidence jumped at u = 0, and a low
confidence meant "right". Under /3 (``error_margin = 0``) both sides of the
boundary hold the same logits at u = 0, so their confidences meet there.
The 200-seed means are in ``benchmarks/simulator_profile.py``; here a few
seeds and hand-worked cases.
"""

from __future__ import annotations

import math
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score  # type: ignore[import-untyped]

from biteask.backends.base import (
    ActionRequests,
    DetectionRequests,
    action_vocabulary,
    label_vocabulary,
)
from biteask.backends.simulated.backend import (
    SimulatedBackend,
    SimulatorProfile,
    load_simulator_profile,
)
from biteask.backends.simulated.check import AUROC_BANDS, first_attempt_auroc
from biteask.backends.simulated.profile import BUILTIN_PROFILES, profile_label
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, FoodItem, PlateImage, default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.spec import Split

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out


def _plate(catalog: FoodCatalog, name: str, label: str) -> PlateImage:
    item = FoodItem(label, catalog.action_of(label))
    return PlateImage(name, "plate", "test", (item,), item)


def _band_profile(catalog: FoodCatalog) -> SimulatorProfile:
    """The paper profile with banana's latent spread over the boundary: u ~ N(0, 1).

    margin 3, banana difficulty 3 for both modules, image noise 1, no call noise;
    so half of banana's image-items are systematic errors, most of them close to 0.
    """
    base = load_simulator_profile(catalog)
    spread = {"margin": 3.0, "image_noise": 1.0, "call_noise": 0.0}
    foods = dict(base.foods)
    foods["banana"] = replace(foods["banana"], m1=3.0, m2=3.0)
    return replace(base, m1=replace(base.m1, **spread), m2=replace(base.m2, **spread), foods=foods)


def _band_means(
    u: np.ndarray, confidence: np.ndarray, right: np.ndarray, width: float
) -> tuple[float, float]:
    near = np.abs(u) < width
    return float(confidence[near & right].mean()), float(confidence[near & ~right].mean())


def test_m1_confidence_has_no_jump_at_the_boundary() -> None:
    catalog = default_catalog()
    backend = SimulatedBackend(catalog, _band_profile(catalog), seed=3)
    images = [_plate(catalog, f"img-{k}", "banana") for k in range(4000)]
    u = backend.persistent_state("m1", images, ["banana"] * len(images)).u
    out = backend.detect_foods(
        DetectionRequests(images, "simulation", 1), label_vocabulary(catalog)
    )
    top = out.top_ids[:, 0, 0]
    right = top == label_vocabulary(catalog).id("banana")
    c_star = out.confidences[:, 0, 0, 0]
    # Right exactly where u >= 0 (no call noise), and both sides well populated.
    assert np.array_equal(right, u >= 0)
    near_right, near_wrong = _band_means(u, c_star, right, 0.1)
    # At u = 0: two logits at 0 (truth and its first confusable), −1.5, −2.5, −3, −3:
    # c* = 1 / (2 + e^−1.5 + e^−2.5 + 2e^−3 + e^−4) at temperature 1; the profile's is
    # 0.71, so c* = 1 / (2 + e^(−1.5/0.71) + …). Within 0.1 of u = 0 both sides sit
    # near that and within 4 points of each other.
    t = backend.profile.m1.temperature
    at_zero = 100 / (2 + sum(math.exp(x / t) for x in (-1.5, -2.5, -3, -3, -4)))
    assert abs(near_right - at_zero) < 6 and abs(near_wrong - at_zero) < 6
    assert abs(near_right - near_wrong) < 4, (near_right, near_wrong)
    # Far from the boundary both are confident; the /2 model's errors were at ~90 %
    # even next to it.
    far = np.abs(u) > 2
    assert c_star[far & right].mean() > 90 and c_star[far & ~right].mean() > 80


def test_m1_confidence_jumped_under_schema_2() -> None:
    # The same spread under the /2 semantics (error_margin 2.3, no gain): wrong
    # answers next to the boundary are far more confident than right ones.
    catalog = default_catalog()
    profile = _band_profile(catalog)
    old = replace(
        profile,
        schema="biteask.simulator/2",
        m1=replace(profile.m1, error_margin=2.3, error_gain=0.0, error_noise=0.49),
    )
    backend = SimulatedBackend(catalog, old, seed=3)
    images = [_plate(catalog, f"img-{k}", "banana") for k in range(4000)]
    u = backend.persistent_state("m1", images, ["banana"] * len(images)).u
    out = backend.detect_foods(
        DetectionRequests(images, "simulation", 1), label_vocabulary(catalog)
    )
    right = out.top_ids[:, 0, 0] == label_vocabulary(catalog).id("banana")
    near_right, near_wrong = _band_means(u, out.confidences[:, 0, 0, 0], right, 0.1)
    assert near_wrong - near_right > 25, (near_right, near_wrong)


def test_m2_confidence_has_no_jump_at_the_boundary() -> None:
    catalog = default_catalog()
    backend = SimulatedBackend(catalog, _band_profile(catalog), seed=5)
    images = [_plate(catalog, f"img-{k}", "banana") for k in range(4000)]
    u = backend.persistent_state("m2", images, ["banana"] * len(images)).u
    labels = label_vocabulary(catalog)
    n = len(images)
    out = backend.select_actions(
        ActionRequests(
            images,
            np.arange(n),
            np.zeros(n, dtype=np.int64),
            np.full(n, labels.id("banana")),
            np.zeros(n, dtype=np.int64),
            labels,
            "simulation",
        ),
        action_vocabulary(catalog),
    )
    right = out.top_ids == action_vocabulary(catalog).id("skewer")
    assert np.array_equal(right, u >= 0)
    near_right, near_wrong = _band_means(u, out.confidences[:, 0], right, 0.1)
    # At u = 0: believed and wrong action both at 0, the third at −2: c* ≈ 1/2 − a bit.
    assert 40 < near_right < 52 and 40 < near_wrong < 52
    assert abs(near_right - near_wrong) < 4, (near_right, near_wrong)


def _aurocs(profile: str, seeds: range) -> dict[str, float]:
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    loaded = load_simulator_profile(catalog, profile)
    values: dict[str, list[float]] = {"m1": [], "m2": []}
    for seed in seeds:
        result = run_protocol(
            SimulatedBackend(catalog, loaded, seed),
            dishes,
            catalog,
            ProtocolConfig(rules=("baseline",), seed=seed, end_to_end=False),
        )
        for module in values:
            values[module].append(first_attempt_auroc(result, module, Split.TEST))
    return {m: float(np.nanmean(v)) for m, v in values.items()}


@pytest.mark.parametrize("profile", list(BUILTIN_PROFILES))
def test_each_builtin_profile_lands_in_its_auroc_band(profile: str) -> None:
    # 40 seeds: the mean's standard error is about 0.02; the bands are checked
    # on 200 seeds by the benchmark. A margin of 0.03 for the 40-seed noise.
    low, high = AUROC_BANDS[profile]
    for module, value in _aurocs(profile, range(40)).items():
        assert low - 0.03 <= value <= high + 0.03, (profile, module, value)


def test_the_auroc_is_sklearns() -> None:
    catalog = default_catalog()
    result = run_protocol(
        SimulatedBackend(catalog, seed=11),
        load_dishes(catalog),
        catalog,
        ProtocolConfig(rules=("baseline",), seed=11, end_to_end=False),
    )
    features = result.samples["test"].features("m1")
    wrong = ~features.correct_single[:, 0]
    expected = roc_auc_score(wrong, -features.features.c_star[:, 0])
    assert first_attempt_auroc(result, "m1", Split.TEST) == pytest.approx(expected)


def test_profiles_by_name_say_what_they_are() -> None:
    catalog = default_catalog()
    for name in BUILTIN_PROFILES:
        profile = load_simulator_profile(catalog, name)
        assert profile.name == name and profile.description.endswith(".")
        assert profile_label(profile).startswith(f"{name} — ")
        assert f"profile {name} — " in SimulatedBackend(catalog, profile).model
    # None is the paper profile.
    assert load_simulator_profile(catalog).name == "paper"


def test_an_unknown_profile_name_names_the_option_and_the_choices() -> None:
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(default_catalog(), "papr")
    assert str(info.value) == (
        "--sim-profile: 'papr' is neither a built-in simulator profile "
        "(paper, confident-errors, informative, paper-slips) nor an existing TOML file"
    )


def test_a_bad_profile_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('schema = "biteask.simulator/3"\n[m1]\nmargin = 1\n', encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(default_catalog(), path)
    assert info.value.where == str(path)
    assert "m1.temperature" in info.value.problem


def test_a_file_without_a_name_is_named_by_its_stem(tmp_path: Path) -> None:
    builtin = resources.files("biteask.data").joinpath("simulator.toml").read_text("utf-8")
    text = "\n".join(
        line for line in builtin.splitlines() if not line.startswith(("name = ", "description = "))
    )
    path = tmp_path / "my-model.toml"
    path.write_text(text + "\n", encoding="utf-8")
    profile = load_simulator_profile(default_catalog(), path)
    assert (profile.name, profile.description) == ("my-model", "")
    assert profile_label(profile) == "my-model"
