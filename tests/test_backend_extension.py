"""Adding a backend is one file plus one registration line: ``examples/truth_backend.py``.

The truth backend answers m1 with the plate's items (target first) and m2
with the action of the food it is told, always at 90 % with the runner-up
at 10 %. Worked out by hand:

* calibration: every top confidence is 90 and every runner-up 10, so
  I_TopConf = [90, 90] and I_SecondTopConf = [10, 10] for both modules;
  c* = 90 on every test answer, so Rule 1a never asks;
* every answer is right, so each test item succeeds at its first timestep:
  per module TN = items, FP = FN = TP = 0, N_q = 0, SR = 1.0; end to end
  timesteps = successes = items, questions 0.
"""

from __future__ import annotations

import importlib.util
import json
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest
from typer.testing import CliRunner

from biteask.backends import registry
from biteask.backends.base import Answer, Backend, Query
from biteask.backends.recording import recorded_sample
from biteask.backends.registry import BackendOptions, build_backend, register_backend
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog, load_dishes, virtual_images
from biteask.metrics import Confusion
from biteask.outputs import Candidate, ModuleOutput
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.protocol.simulation import SimulationSettings
from biteask.spec import M1, M2
from biteask.workload import DecayingWorkload

EXAMPLE = Path(__file__).parents[1] / "examples" / "truth_backend.py"


def load_example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("truth_backend", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def truth_registered() -> Iterator[ModuleType]:
    module = load_example()
    register_backend("truth", module.build)  # the one registration line
    yield module
    registry.BACKENDS.pop("truth")


def test_the_example_is_a_backend_and_answers_the_truth(truth_registered: ModuleType) -> None:
    catalog = default_catalog()
    backend, dishes = build_backend("truth:80", BackendOptions(catalog))
    assert isinstance(backend, Backend) and dishes is None
    image = load_dishes(catalog)[0].images[0]
    m1 = backend.ask(Query(image, M1, "simulation", (0, 1)))
    assert len(m1) == 2 and m1[0].outputs[0].top.token == image.target.label
    assert m1[0].outputs[0].top.confidence == 80.0
    assert m1[0].outputs[0].second is not None and m1[0].outputs[0].second.confidence == 20.0
    m2 = backend.ask(Query(image, M2, "simulation", (3,), upstream=image.target.label))
    assert [a.outputs[0].top.token for a in m2] == [image.target.action]


def test_the_protocol_runs_on_the_example_backend(truth_registered: ModuleType) -> None:
    catalog = default_catalog()
    backend, _ = build_backend("truth", BackendOptions(catalog))
    dishes = load_dishes(catalog)
    config = ProtocolConfig(
        rules=("baseline", "rule_1a"), settings=SimulationSettings(max_timesteps=2, n_batch=2)
    )
    result = run_protocol(backend, dishes, catalog, config, DecayingWorkload())
    items = sum(len(d.images) for d in dishes if d.split == "test")
    for module in ("m1", "m2"):
        for rule in ("baseline", "rule_1a"):
            assert result.results[(module, rule, "test")] == Confusion(0, items, 0, 0)
    for rule in ("baseline", "rule_1a"):
        outcome = result.end_to_end[(rule, "test")]
        assert (outcome.timesteps, outcome.successes, outcome.questions) == (items, items, 0)
    intervals = result.calibration.intervals("m1")
    assert intervals.top_interval == (90.0, 90.0) and intervals.second_interval == (10.0, 10.0)


def test_the_cli_runs_the_example_backend(truth_registered: ModuleType, tmp_path: Path) -> None:
    out = tmp_path / "report"
    args = ["reproduce", "--backend", "truth", "--out", str(out), "--no-plots"]
    result = CliRunner().invoke(app, [*args, "--max-timesteps", "2", "--n-batch", "2"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "results.json").read_text())
    assert summary["backend"] == "truth"


def test_bad_backend_specs_name_the_option(truth_registered: ModuleType) -> None:
    options = BackendOptions(default_catalog())
    with pytest.raises(BiteaskInputError, match=r"unknown backend 'nope'.*'truth'"):
        build_backend("nope", options)
    with pytest.raises(BiteaskInputError, match="needs a number, got 'high'"):
        build_backend("truth:high", options)
    register_backend("broken", "no_such_module:build")
    try:
        with pytest.raises(BiteaskInputError, match="'broken' is registered as"):
            build_backend("broken", options)
    finally:
        registry.BACKENDS.pop("broken")


def test_a_plugin_registers_the_backend_by_entry_point(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What `pip install` of a plugin leaves on sys.path: a dist-info folder whose
    # entry_points.txt names the factory (the pyproject line of docs/extending.md).
    info = tmp_path / "truth_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: truth-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[biteask.backends]\ntruth = truth_backend:build\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(EXAMPLE.parent))
    assert "truth" not in registry.BACKENDS
    assert "truth" in registry.backend_names()
    backend, _ = build_backend("truth:70", BackendOptions(default_catalog()))
    assert (backend.name, backend.model) == ("truth", "truth at 70%")


def test_a_backend_that_brings_its_dishes_gives_them(tmp_path: Path) -> None:
    # A recording defines its own dishes: a one-dish recording (not a built-in
    # dish) must come back as exactly that dish, or reproduce would ask it
    # about the built-in ones.
    catalog = default_catalog()
    items = (catalog.item("banana"), catalog.item("tofu"))
    images = virtual_images("mine", "test", list(items))
    answer = Answer((ModuleOutput((Candidate("banana", 90.0),)),))
    line = recorded_sample(
        images[0], M1, "simulation", 0, None, answer, backend="x", model="y", prompt_sha256=""
    )
    path = tmp_path / "one.jsonl"
    path.write_text(line.to_line())
    _, dishes = build_backend(f"replay:{path}", BackendOptions(catalog))
    assert dishes is not None and [d.name for d in dishes] == ["mine"]
    assert [img.instance_id for img in dishes[0].images] == [images[0].instance_id]
    _, none = build_backend("simulated", BackendOptions(catalog))
    assert none is None


@pytest.mark.slow
def test_the_openai_backend_is_registered_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_BASE_URL", "http://127.0.0.1:9/v1")
    backend, dishes = build_backend("openai:qwen-vl", BackendOptions(default_catalog()))
    assert (backend.name, backend.model, dishes) == ("openai", "qwen-vl", None)
    with pytest.raises(BiteaskInputError, match="openai needs a model"):
        build_backend("openai:", BackendOptions(default_catalog()))
