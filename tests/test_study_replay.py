"""`biteask study --backend replay:PATH`: a bootstrap over a recording's items.

The recording is made here from the simulator the way `biteask record` makes
one from a real model: m1 on every instance, and m2 for every label m1 named
in a trial plus the ground truth, so that whatever substitutes a resample's
seed draws, the recording has the answer.
"""

from __future__ import annotations

import functools
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from biteask.backends.base import (
    ActionRequests,
    DetectionRequests,
    action_vocabulary,
    label_vocabulary,
)
from biteask.backends.batching import detect_foods
from biteask.backends.replay import ReplayBackend
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.cli.study import register
from biteask.foods import FoodCatalog, PlateImage, default_catalog, load_dishes
from biteask.outputs import NO_TOKEN, ModuleOutput
from biteask.protocol.calibrate import calibration_instances
from biteask.protocol.run import ProtocolConfig
from biteask.protocol.simulation import SimulationSettings
from biteask.record.lines import ImageRef, RecordedCandidate, RecordedItem, RecordedSample
from biteask.study import (
    RESAMPLE_STREAM,
    AliasedBackend,
    StudyContext,
    StudySpec,
    resample_dishes,
    run_seeds,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SETTINGS = SimulationSettings(max_timesteps=2, n_batch=2)
CONFIG = ProtocolConfig(
    rules=("baseline", "rule_1a", "rule_2"), epsilons=(0.2, 0.4), settings=SETTINGS
)


def _sample(
    image: PlateImage,
    module: str,
    purpose: str,
    trial: int,
    outputs: list[ModuleOutput],
    input_label: str | None = None,
) -> RecordedSample:
    return RecordedSample.model_validate(
        {
            "schema": "biteask.recording/1",
            "instance": image.instance_id,
            "dish": image.dish,
            "split": image.split,
            "image": ImageRef(path=None, sha256=image.sha256),
            "items": [RecordedItem(label=i.label, action=i.action) for i in image.items],
            "target": RecordedItem(label=image.target.label, action=image.target.action),
            "module": module,
            "purpose": purpose,
            "trial": trial,
            "input_label": input_label,
            "backend": "simulated",
            "model": "test",
            "outputs": [
                [RecordedCandidate(token=c.token, confidence=c.confidence) for c in o.candidates]
                for o in outputs
            ],
        }
    )


def _record(
    sim: SimulatedBackend,
    catalog: FoodCatalog,
    instances: list[PlateImage],
    purpose: str,
    trials: int,
) -> list[RecordedSample]:
    """m1 on every instance; m2 on every label m1 named in each trial, and on the truth."""
    labels, actions = label_vocabulary(catalog), action_vocabulary(catalog)
    found = sim.detect_foods(DetectionRequests(instances, purpose, trials), labels)  # type: ignore[arg-type]
    out: list[RecordedSample] = []
    rows: list[tuple[int, int, str]] = []
    for i, image in enumerate(instances):
        for t in range(trials):
            detections = [
                found.output((i, t, d))
                for d in range(found.token_ids.shape[2])
                if found.token_ids[i, t, d, 0] != NO_TOKEN
            ]
            out.append(_sample(image, "m1", purpose, t, detections))
            named = {o.top.token for o in detections} | {image.target.label}
            rows += [(i, t, label) for label in sorted(named)]
    requests = ActionRequests(
        instances,
        np.array([i for i, _, _ in rows], dtype=np.int64),
        np.array(
            [instances[i].items.index(instances[i].target) for i, _, _ in rows], dtype=np.int64
        ),
        np.array([labels.id(label) for _, _, label in rows], dtype=np.int64),
        np.array([t for _, t, _ in rows], dtype=np.int64),
        labels,
        purpose,  # type: ignore[arg-type]
    )
    answers = sim.select_actions(requests, actions)
    for r, (i, t, label) in enumerate(rows):
        out.append(_sample(instances[i], "m2", purpose, t, [answers.output(r)], label))
    return out


@functools.cache
def recording(folder: Path) -> Path:
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    sim = SimulatedBackend(catalog, seed=13)
    calibration_images = [img for d in dishes if d.split == "calibration" for img in d.images]
    targets = [
        inst
        for group in calibration_instances(calibration_images, catalog.actions)
        for inst in group
    ]
    every = [img for d in dishes for img in d.images]
    samples = _record(sim, catalog, targets, "calibration", 1)
    samples += _record(sim, catalog, every, "simulation", SETTINGS.n_trials)
    path = folder / "recording.jsonl"
    path.write_text("".join(s.to_line() for s in samples))
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return recording(tmp_path_factory.mktemp("study-replay"))


def test_resampling_keeps_dish_sizes_and_eating_order() -> None:
    dishes = load_dishes(default_catalog())
    first, aliases = resample_dishes(dishes, np.random.default_rng(4))
    again, _ = resample_dishes(dishes, np.random.default_rng(4))
    assert first == again
    assert [len(d.images) for d in first] == [len(d.images) for d in dishes]
    ids = [img.image_id for d in first for img in d.images]
    assert len(set(ids)) == len(ids)  # every copy is an instance of its own
    for original, resampled in zip(dishes, first, strict=True):
        assert (resampled.name, resampled.split) == (original.name, original.split)
        order = [img.image_id for img in original.images]
        drawn = [aliases.get(img.image_id, img.image_id) for img in resampled.images]
        assert all(d in order for d in drawn)
        assert [order.index(d) for d in drawn] == sorted(order.index(d) for d in drawn)
        copies = Counter(drawn)
        for img in resampled.images:
            if img.image_id in aliases:
                assert img.image_id.startswith(aliases[img.image_id] + "~")
                assert copies[aliases[img.image_id]] > 1
    assert aliases, "with 30 items some are drawn twice"


def test_a_copy_is_answered_as_its_original(recorded: Path) -> None:
    catalog = default_catalog()
    replay = ReplayBackend(recorded, catalog)
    dishes, aliases = resample_dishes(replay.dishes(), np.random.default_rng(1))
    alias, original_id = next(iter(aliases.items()))
    copy = next(img for d in dishes for img in d.images if img.image_id == alias)
    original = next(img for d in replay.dishes() for img in d.images if img.image_id == original_id)
    labels = label_vocabulary(catalog)
    aliased = AliasedBackend(replay, aliases)
    a = detect_foods(aliased, DetectionRequests([copy], "simulation", 2), labels)
    b = detect_foods(replay, DetectionRequests([original], "simulation", 2), labels)
    assert np.array_equal(a.token_ids, b.token_ids)
    assert np.array_equal(a.confidences, b.confidences, equal_nan=True)
    assert (aliased.name, aliased.simulated) == ("replay", False)


def test_bootstrap_resamples_count_copies_in_the_calibration_set(recorded: Path) -> None:
    spec = StudySpec(backend=f"replay:{recorded}", config=CONFIG)
    context = StudyContext(spec)
    metrics = [context.run(b) for b in (0, 1, 2)]
    for b, m in zip((0, 1, 2), metrics, strict=True):
        assert not m.simulated and m.backend_name == "replay"
        dishes, _ = resample_dishes(context.dishes, np.random.default_rng([b, RESAMPLE_STREAM]))
        images = [img for d in dishes if d.split == "calibration" for img in d.images]
        entries = sum(
            len(group) for group in calibration_instances(images, default_catalog().actions)
        )
        assert m.intervals["m1"].n_entries == entries
        assert m.n_items == {
            split: sum(len(d.images) for d in dishes if d.split == split)
            for split in ("calibration", "test")
        }
    # Different resamples, different calibration sets.
    assert len({m.intervals["m1"] for m in metrics}) > 1
    assert run_seeds(spec, [1])[0] == metrics[1]  # the same resample again: the same metrics


def _app() -> typer.Typer:
    app = typer.Typer(add_completion=False)

    @app.callback()
    def _root() -> None:
        """Test root."""

    register(app)
    return app


def test_cli_bootstrap_study(recorded: Path, tmp_path: Path) -> None:
    args = ["--rules", "baseline,rule_1a,rule_2", "--epsilons", "0.2,0.4"]
    args += ["--max-timesteps", "2", "--n-batch", "2", "--no-plots"]
    outputs = {}
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        result = CliRunner().invoke(
            _app(),
            [
                "study",
                *("--backend", f"replay:{recorded}", "--seeds", "4", "--out", str(out)),
                *("--workers", workers, *args),
            ],
        )
        assert result.exit_code == 0, result.output
        assert "SIMULATED" not in result.output
        assert "bootstrap resamples" in result.output
        outputs[workers] = (out / "study.json").read_bytes()
    assert outputs["1"] == outputs["2"]
    doc = json.loads(outputs["1"])
    assert doc["kind"] == "bootstrap" and doc["simulated"] is False and doc["backend"] == "replay"
    assert doc["settings"]["recording"] == "recording.jsonl"
    assert doc["settings"]["sim_difficulty"] is None and doc["settings"]["dishes"] is None
    assert "recording.jsonl" in doc["model"]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_recording_without_enough_trials_is_a_clear_error(
    recorded: Path, tmp_path: Path, workers: str
) -> None:
    # The default T = 5, N_batch = 10 needs trials the recording lacks; with two
    # workers the error is raised in a worker process and must arrive whole.
    out = tmp_path / "s"
    result = CliRunner().invoke(
        _app(),
        [
            "study",
            *("--backend", f"replay:{recorded}", "--seeds", "2", "--workers", workers),
            *("--out", str(out), "--no-plots"),
        ],
    )
    assert result.exit_code == 2, result.output
    assert "no m1 simulation sample" in result.output
    assert not out.exists()


def test_ray_reports_bad_input_from_a_worker(recorded: Path) -> None:
    pytest.importorskip("ray")
    from biteask.errors import BiteaskInputError
    from biteask.study.executors import RayExecutor

    spec = StudySpec(backend=f"replay:{recorded}", config=ProtocolConfig())
    with pytest.raises(BiteaskInputError, match="no m1 simulation sample"):
        RayExecutor(num_cpus=2).run(spec, [0, 1], lambda _n: None)
