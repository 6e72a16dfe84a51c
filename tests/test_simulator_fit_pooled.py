"""`biteask fit-simulator` on recordings of 24 seeds of the built-in ``paper`` profile, pooled.

The recordings are what ``biteask record --backend simulated --seed s``
writes (the protocol's own asks, through :func:`record_protocol`), for seeds
0–23. Not 12: a fit can give back only what its recording shows, and seeds
0–11 of the original are a lucky draw — over them alone its m1 baseline SR
is 0.480 and m1's AUROC 0.683, against 0.441 and 0.622 (interval 0.573–0.671)
over the 30 study seeds, so a faithful fit of them lands outside. Over seeds
0–23 the original has 0.442 and 0.622 (and the fit before the likelihood's
fixes of issue 17 lands inside as well; they show in the error numbers,
which test_simulator_latent.py checks by hand). The fit must give back the profile's
numbers within the tolerances of :data:`TOLERANCE` (also in docs/study.md),
say which numbers these data do not identify, and a study of the fitted
profile over 30 seeds must land inside the original's 95 % interval for
baseline SR (m1, m2, test dishes) and first-attempt AUROC, m1's included.

Bad inputs (a missing file, an empty one, one of another catalog) are
one-line errors naming the file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile
from biteask.backends.simulated.check import measure_seeds
from biteask.backends.simulated.fit import p_systematic
from biteask.backends.simulated.profile import SimulatorProfile
from biteask.cli.fit import register
from biteask.cli.record_protocol import record_protocol
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SEEDS = range(24)
STUDY_SEEDS = range(30)
#: parameter → tolerance (absolute, in the parameter's unit; image_noise relative) on the
#: fitted value of every scalar the fit reports as identified, in m1 and m2.
TOLERANCE: dict[str, float] = {
    "temperature": 0.05,
    "call_noise": 0.03,
    "image_noise": 0.25,  # relative: m1 0.33, m2 3.04
    "right_margin": 0.15,
    "error_margin": 1.5,
    "error_gain": 0.8,
    "error_noise": 0.4,
}
#: P(systematic error) per food and dish of the recordings (30 cells per module): the mean
#: absolute difference from the true one within the first, each cell within the second (a
#: food on one dish has 24 image-items in 24 seeds: its share alone has an sd up to 0.10).
SYSTEMATIC_MEAN_TOLERANCE = 0.06
SYSTEMATIC_CELL_TOLERANCE = 0.25

app = typer.Typer(add_completion=False)


@app.callback()
def _root() -> None:
    """fit-simulator only."""


register(app)


def _record(folder: Path) -> list[Path]:
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    profile = load_simulator_profile(catalog, "paper")
    paths = []
    for seed in SEEDS:
        path = folder / f"seed{seed}.jsonl"
        backend = SimulatedBackend(catalog, profile, seed=seed)
        record_protocol(backend, dishes, catalog, ProtocolConfig(seed=seed), path)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimulatorProfile, str, str]:
    folder = tmp_path_factory.mktemp("pooled")
    paths = _record(folder)
    out = folder / "fitted.toml"
    result = CliRunner().invoke(
        app, ["fit-simulator", *map(str, paths), "--out", str(out), "--seed", "5"]
    )
    assert result.exit_code == 0, result.output
    text = out.read_text(encoding="utf-8")
    return load_simulator_profile(default_catalog(), out), result.output, text


def _not_identified(text: str) -> set[str]:
    """``m1.error_gain``-style names the profile's comments call NOT identified."""
    return {
        line.split()[1]
        for line in text.splitlines()
        if line.startswith("#   m") and "NOT identified" in line
    }


def test_the_pooled_fit_recovers_the_identified_parameters(
    fitted: tuple[SimulatorProfile, str, str],
) -> None:
    profile, _, text = fitted
    catalog = default_catalog()
    true = load_simulator_profile(catalog, "paper")
    unidentified = _not_identified(text)
    # margin alone is never identified (only margin − difficulty − clutter is).
    assert {"m1.margin", "m2.margin"} <= unidentified
    checked = 0
    for module in ("m1", "m2"):
        for name, tolerance in TOLERANCE.items():
            if f"{module}.{name}" in unidentified:
                continue
            got = getattr(profile.module(module), name)
            want = getattr(true.module(module), name)
            allowed = tolerance * want if name == "image_noise" else tolerance
            assert abs(got - want) <= allowed, (module, name, got, want)
            checked += 1
    assert checked >= 8  # temperature, call_noise, image_noise, right_margin at least
    # margin − difficulty − clutter is judged through P(systematic) per food and dish:
    # on average over every cell, and in each cell the fit does not call NOT identified
    # (a food m1 named as its plate-mate is read only as right or wrong).
    for module in ("m1", "m2"):
        gaps = {
            (dish.name, food): abs(
                p_systematic(profile, module, food, dish.name)
                - p_systematic(true, module, food, dish.name)
            )
            for dish in load_dishes(catalog)
            for food in {i.label for img in dish.images for i in img.items}
        }
        assert float(np.mean(list(gaps.values()))) <= SYSTEMATIC_MEAN_TOLERANCE, module
        unread = {k for k in gaps if f"#   {module}.systematic {k[0]}/{k[1]}: NOT" in text}
        assert len(unread) <= 2, unread  # m1: cantaloupe and grape on the fruit salad
        worst = max(set(gaps) - unread, key=lambda k: gaps[k])
        assert gaps[worst] <= SYSTEMATIC_CELL_TOLERANCE, (module, worst, gaps[worst])


def test_the_command_says_what_the_data_do_not_identify(
    fitted: tuple[SimulatorProfile, str, str],
) -> None:
    _, output, text = fitted
    # Printed, and written into the profile as comments.
    assert "margin = " in output and "NOT identified" in output
    assert "rest: not identifiable" in output
    assert "# 95 % intervals from the observed Fisher information" in text
    assert "#   m1.image_noise = " in text and "#   m2.margin = " in text
    assert "seed0.jsonl, seed1.jsonl" in text  # every recording is named


def _study(profile: SimulatorProfile) -> dict[str, tuple[float, float, float]]:
    """Per statistic: (mean, 95 % interval of the mean) over the study seeds."""
    catalog = default_catalog()
    values = measure_seeds(catalog, load_dishes(catalog), STUDY_SEEDS, profile, cells=False)
    out = {}
    for key in ("m1.sr.test", "m2.sr.test", "m1.auroc.test", "m2.auroc.test"):
        x = values[key][np.isfinite(values[key])]
        half = 1.96 * float(x.std(ddof=1)) / math.sqrt(len(x))
        out[key] = (float(x.mean()), float(x.mean()) - half, float(x.mean()) + half)
    return out


@pytest.fixture(scope="module")
def studies(
    fitted: tuple[SimulatorProfile, str, str],
) -> tuple[dict[str, tuple[float, float, float]], dict[str, tuple[float, float, float]]]:
    """(original, fitted): each statistic over the same 30 study seeds."""
    return _study(load_simulator_profile(default_catalog(), "paper")), _study(fitted[0])


@pytest.mark.parametrize("key", ["m1.sr.test", "m2.sr.test", "m2.auroc.test"])
def test_a_study_of_the_fitted_profile_lands_in_the_originals_interval(
    studies: tuple[dict[str, tuple[float, float, float]], dict[str, tuple[float, float, float]]],
    key: str,
) -> None:
    original, got = studies
    _, low, high = original[key]
    assert low <= got[key][0] <= high, (key, got[key], original[key])


def test_the_fitted_m1_auroc_lands_in_the_originals_interval(
    studies: tuple[dict[str, tuple[float, float, float]], dict[str, tuple[float, float, float]]],
) -> None:
    original, got = studies
    _, low, high = original["m1.auroc.test"]
    assert low <= got["m1.auroc.test"][0] <= high


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture(scope="module")
def one_seed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A good recording: one seed of the protocol."""
    catalog = default_catalog()
    path = tmp_path_factory.mktemp("one") / "good.jsonl"
    record_protocol(
        SimulatedBackend(catalog, seed=0), load_dishes(catalog), catalog, ProtocolConfig(), path
    )
    return path


def test_a_missing_recording_among_several_is_named(tmp_path: Path, runner: CliRunner) -> None:
    good = tmp_path / "good.jsonl"
    good.write_text("", encoding="utf-8")
    result = runner.invoke(
        app, ["fit-simulator", str(tmp_path / "absent.jsonl"), str(good), "-o", str(tmp_path / "p")]
    )
    assert result.exit_code == 2
    assert "absent.jsonl" in result.output and "cannot read" in result.output


def test_an_empty_recording_is_named(tmp_path: Path, runner: CliRunner, one_seed: Path) -> None:
    good = one_seed
    empty = tmp_path / "empty.jsonl"
    empty.write_text("", encoding="utf-8")
    result = runner.invoke(app, ["fit-simulator", str(good), str(empty), "-o", str(tmp_path / "p")])
    assert result.exit_code == 2
    said = " ".join(result.output.split())  # the console wraps long lines
    assert "empty.jsonl: the recording holds no samples" in said


def test_a_recording_of_another_catalog_is_named(
    tmp_path: Path, runner: CliRunner, one_seed: Path
) -> None:
    good = one_seed
    other = tmp_path / "other.jsonl"
    # One dish's lines, its two foods renamed to foods the catalog does not know.
    lines = [
        line.replace('"strawberry"', '"kumquat"').replace('"oatmeal"', '"natto"')
        for line in good.read_text(encoding="utf-8").splitlines(keepends=True)
        if '"dish": "strawberry_oatmeal"' in line
    ]
    other.write_text("".join(lines), encoding="utf-8")
    result = runner.invoke(app, ["fit-simulator", str(good), str(other), "-o", str(tmp_path / "p")])
    assert result.exit_code == 2, result.output
    said = " ".join(result.output.split())
    assert "other.jsonl: no sample is about a food of the catalog" in said
