"""Systematic errors: wrong on every call for an image-item, with their own confidence.

Hand-worked numbers use profiles with no noise at all (image, call and error
noise 0, temperature 1), so every logit is known and each confidence is one
softmax a reader can redo.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.stats import norm

from biteask.backends.base import (
    ActionRequests,
    DetectionRequests,
    action_vocabulary,
    label_vocabulary,
)
from biteask.backends.simulated.backend import (
    FoodProfile,
    SimulatedBackend,
    SimulatorProfile,
    load_simulator_profile,
)
from biteask.foods import FoodCatalog, FoodItem, PlateImage, default_catalog, load_dishes
from biteask.outputs import OutputArrays


def _plate(catalog: FoodCatalog, name: str, label: str) -> PlateImage:
    item = FoodItem(label, catalog.action_of(label))
    return PlateImage(name, "plate", "test", (item,), item)


def _noiseless(catalog: FoodCatalog, **foods: tuple[float, float]) -> SimulatorProfile:
    """margin 3, temperature 1, rest −4, error margin 2 (no gain), no noise anywhere.

    Every food has difficulty 0 except those given as ``label=(m1, m2)``; the
    built-in confusables and wrong actions stay.
    """
    base = load_simulator_profile(catalog)
    module = replace(
        base.m1,
        margin=3.0,
        temperature=1.0,
        call_noise=0.0,
        image_noise=0.0,
        rest=-4.0,
        error_margin=2.0,
        error_noise=0.0,
        error_gain=0.0,
        right_margin=0.0,
    )
    table = {label: replace(spec, m1=0.0, m2=0.0) for label, spec in base.foods.items()}
    for label, (d1, d2) in foods.items():
        table[label] = replace(table.get(label, FoodProfile()), m1=d1, m2=d2)
    return SimulatorProfile(module, module, {"m1": {}, "m2": {}}, table)


def _actions(backend: SimulatedBackend, images: list[PlateImage], trials: int) -> OutputArrays:
    catalog = backend.catalog
    labels = label_vocabulary(catalog)
    n = len(images)
    return backend.select_actions(
        ActionRequests(
            images,
            np.repeat(np.arange(n), trials),
            np.zeros(n * trials, dtype=np.int64),
            np.array([labels.id(img.target.label) for img in images]).repeat(trials),
            np.tile(np.arange(trials), n),
            labels,
            "simulation",
        ),
        action_vocabulary(catalog),
    )


def _tokens(out: OutputArrays, row: int) -> tuple[str, ...]:
    return tuple(c.token for c in out.output(row).candidates)


def test_m2_confidences_by_hand() -> None:
    catalog = default_catalog()
    # banana (skewer, wrong action scoop): difficulty 5 > margin 3, so u = −2 < 0,
    # a systematic error: scoop 2, skewer (told "banana") 0, twirl −2, rest −4.
    # oatmeal (scoop, wrong action skewer): difficulty 0, u = 3: scoop 3, skewer 0, twirl −2.
    backend = SimulatedBackend(catalog, _noiseless(catalog, banana=(0.0, 5.0)), seed=0)
    out = _actions(backend, [_plate(catalog, "a", "banana"), _plate(catalog, "b", "oatmeal")], 1)
    wrong = math.exp(2) + 1 + math.exp(-2) + math.exp(-4)  # 8.542707
    assert _tokens(out, 0) == ("scoop", "skewer", "twirl")
    assert (
        [c.confidence for c in out.output(0).candidates]
        == [
            round(100 * math.exp(2) / wrong, 2),  # 86.5
            round(100 * 1 / wrong, 2),  # 11.71
            round(100 * math.exp(-2) / wrong, 2),  # 1.58
        ]
        == [86.5, 11.71, 1.58]
    )
    right = math.exp(3) + 1 + math.exp(-2) + math.exp(-4)  # 21.239188
    assert _tokens(out, 1) == ("scoop", "skewer", "twirl")
    assert out.output(1).top.confidence == round(100 * math.exp(3) / right, 2) == 94.57


def test_m1_confidences_by_hand() -> None:
    catalog = default_catalog()
    # banana's row: banana, pineapple (0), apple (−1.5), two distractors (−3), rest −4.
    backend = SimulatedBackend(catalog, _noiseless(catalog), seed=0)
    labels = label_vocabulary(catalog)
    out = backend.detect_foods(
        DetectionRequests([_plate(catalog, "a", "banana")], "simulation", 1), labels
    )
    first = out.output((0, 0, 0))
    total = math.exp(3) + 1 + math.exp(-1.5) + 2 * math.exp(-3) + math.exp(-4)  # 21.426519
    assert tuple(c.token for c in first.candidates[:3]) == ("banana", "pineapple", "apple")
    assert first.top.confidence == round(100 * math.exp(3) / total, 2) == 93.74
    assert first.candidates[1].confidence == round(100 / total, 2) == 4.67


def test_a_systematic_error_names_the_same_wrong_label_on_every_call() -> None:
    catalog = default_catalog()
    # Difficulty 5 > margin 3 on every banana image: all are systematic errors.
    # The wrong label is drawn once per image with odds exp(ordinary logit):
    # pineapple 1, apple e^−1.5, two distractors e^−3 → pineapple 1/1.3227 = 0.756.
    backend = SimulatedBackend(catalog, _noiseless(catalog, banana=(5.0, 0.0)), seed=4)
    images = [_plate(catalog, f"img-{k}", "banana") for k in range(400)]
    labels = label_vocabulary(catalog)
    out = backend.detect_foods(DetectionRequests(images, "simulation", 5), labels)
    tops = out.top_ids[:, :, 0]  # (image, trial)
    assert not np.any(tops == labels.id("banana"))
    assert np.all(tops == tops[:, :1])  # the same wrong label at every call
    share = np.mean(tops[:, 0] == labels.id("pineapple"))
    assert abs(share - 1 / (1 + math.exp(-1.5) + 2 * math.exp(-3))) < 0.07  # 0.756 ± 3 sd
    # With the wrong label at 2 and banana runner-up at 0: pineapple's confidence.
    pineapple = np.flatnonzero(tops[:, 0] == labels.id("pineapple"))[0]
    total = math.exp(2) + 1 + math.exp(-1.5) + 2 * math.exp(-3) + math.exp(-4)
    assert (
        out.output((int(pineapple), 0, 0)).top.confidence
        == round(100 * math.exp(2) / total, 2)
        == 84.64
    )


def test_the_share_of_systematic_errors_is_the_normal_tail() -> None:
    catalog = default_catalog()
    base = _noiseless(catalog, banana=(3.0, 4.0))
    # image_noise 1: P(u < 0) = Φ((difficulty − margin) / 1): m1 Φ(0) = 0.5, m2 Φ(1) = 0.841.
    profile = replace(
        base, m1=replace(base.m1, image_noise=1.0), m2=replace(base.m2, image_noise=1.0)
    )
    backend = SimulatedBackend(catalog, profile, seed=7)
    images = [_plate(catalog, f"img-{k}", "banana") for k in range(1000)]
    labels = ["banana"] * len(images)
    for module, expected in (("m1", norm.cdf(0.0)), ("m2", norm.cdf(1.0))):
        share = backend.persistent_state(module, images, labels).stuck.mean()
        assert abs(share - expected) < 0.05, (module, share)  # sd ≤ 0.016 at n = 1000


def test_default_profile_failures_repeat_across_calls() -> None:
    # The built-in profile, test dishes: m2 image-items that are systematic errors
    # are wrong in nearly all of 50 calls, and the others right in nearly all.
    catalog = default_catalog()
    images = [img for d in load_dishes(catalog) if d.split == "test" for img in d.images]
    backend = SimulatedBackend(catalog, seed=0)
    stuck = backend.persistent_state("m2", images, [img.target.label for img in images]).stuck
    assert 0 < stuck.sum() < len(images)
    out = _actions(backend, images, 50)
    truth = np.array([action_vocabulary(catalog).id(img.target.action) for img in images])
    wrong = (out.top_ids.reshape(len(images), 50) != truth[:, None]).mean(axis=1)
    assert np.all(wrong[stuck] >= 0.9)
    assert np.all(wrong[~stuck] <= 0.5) and wrong[~stuck].mean() < 0.05


def test_same_seed_same_bytes_other_seed_other_answers() -> None:
    catalog = default_catalog()
    images = [img for d in load_dishes(catalog) for img in d.images]
    labels = label_vocabulary(catalog)

    def answers(seed: int) -> bytes:
        out = SimulatedBackend(catalog, seed=seed).detect_foods(
            DetectionRequests(images, "simulation", 3), labels
        )
        return out.token_ids.tobytes() + out.confidences.tobytes()

    assert answers(5) == answers(5)
    assert answers(5) != answers(6)
