"""The temperature and call noise as read are biased by what can be read; simulation frees them.

A third candidate is read only where it clears 0.5 %, which its own call
noise helps it do, so at a large call noise the gaps read are small and the
temperature as read too high (issue 25: m2 0.737 against 0.66 at a call noise
of 0.42). :func:`~biteask.backends.simulated.scales.debias` reads a
simulation of the profile the same way and divides the bias out.
"""

from __future__ import annotations

from dataclasses import replace

from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile
from biteask.backends.simulated.observe import observe_answers, simulated_answers
from biteask.backends.simulated.scales import debias, raw_scales
from biteask.foods import FoodItem, PlateImage, default_catalog

FOODS = ("banana", "oatmeal", "chicken", "grape", "spaghetti", "honeydew")


def test_debias_gives_back_the_temperature_and_call_noise_the_reading_biased() -> None:
    catalog = default_catalog()
    paper = load_simulator_profile(catalog)
    # m2 as family-0 has it: a call noise 2.4 times the paper's.
    profile = replace(paper, m2=replace(paper.m2, call_noise=0.424))
    images = []
    for k in range(60):
        food, other = FOODS[k % 6], FOODS[(k + 1) % 6]
        items = (FoodItem(food, catalog.action_of(food)), FoodItem(other, catalog.action_of(other)))
        images.append(PlateImage(f"img{k}", f"dish{k % 3}", "test", items, items[0]))
    answers = simulated_answers(SimulatedBackend(catalog, profile, seed=7), images, 20)
    raw = {m: raw_scales(obs) for m, obs in observe_answers(answers).items()}
    read = raw["m2"].temperature("m2")
    assert read is not None and read > 0.66 + 0.04  # the reading's bias, well past its noise
    freed = debias(profile, raw, catalog, images, 20)
    temperature, call_noise = freed["m2"]
    assert abs(temperature - 0.66) <= 0.02 and abs(call_noise - 0.424) <= 0.03
