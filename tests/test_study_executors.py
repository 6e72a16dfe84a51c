"""Executors of a study: any executor and worker count write the same bytes.

The Ray test runs only where ray is installed (the ``ray`` extra); it starts a
local Ray with two CPUs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.protocol.run import ProtocolConfig
from biteask.protocol.simulation import SimulationSettings
from biteask.study import SeedMetrics, StudyInfo, StudySpec, write_study
from biteask.study.executors import (
    ProcessExecutor,
    RayExecutor,
    SerialExecutor,
    chunked,
    import_ray,
    make_executor,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SPEC = StudySpec(
    config=ProtocolConfig(
        rules=("baseline", "rule_1a", "rule_1b", "rule_2"),
        epsilons=(0.1, 0.3, 0.5),
        settings=SimulationSettings(3, 4),
    )
)
SEEDS = tuple(range(10, 19))

try:
    import matplotlib  # noqa: F401

    PLOTS = True
except ImportError:  # pragma: no cover - the dev extra installs matplotlib
    PLOTS = False


def files_of(per_seed: list[SeedMetrics], folder: Path) -> dict[str, bytes]:
    _, written = write_study(StudyInfo(SPEC, SEEDS), per_seed, folder, plots=PLOTS)
    return {p.name: p.read_bytes() for p in written}


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    ticks: list[int] = []
    per_seed = SerialExecutor().run(SPEC, SEEDS, ticks.append)
    assert [m.seed for m in per_seed] == list(SEEDS)
    assert sum(ticks) == len(SEEDS)
    return files_of(per_seed, tmp_path_factory.mktemp("serial"))


def test_two_workers_write_the_same_bytes_as_one(serial: dict[str, bytes], tmp_path: Path) -> None:
    ticks: list[int] = []
    per_seed = ProcessExecutor(2).run(SPEC, SEEDS, ticks.append)
    assert [m.seed for m in per_seed] == list(SEEDS)
    assert sum(ticks) == len(SEEDS)
    got = files_of(per_seed, tmp_path)
    assert set(got) == set(serial)
    for name, data in serial.items():
        assert got[name] == data, name


def test_ray_writes_the_same_bytes_as_local(serial: dict[str, bytes], tmp_path: Path) -> None:
    pytest.importorskip("ray")
    ticks: list[int] = []
    per_seed = RayExecutor(num_cpus=2).run(SPEC, SEEDS, ticks.append)
    assert sum(ticks) == len(SEEDS)
    got = files_of(per_seed, tmp_path)
    for name, data in serial.items():
        assert got[name] == data, name


def test_chunks_keep_the_seed_order() -> None:
    assert chunked(range(10), 2) == [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9)]
    assert chunked(range(3), 8) == [(0,), (1,), (2,)]
    big = chunked(range(10_000), 2)
    assert max(len(c) for c in big) == 64
    assert [s for c in big for s in c] == list(range(10_000))


def test_make_executor() -> None:
    assert isinstance(make_executor("local", 1), SerialExecutor)
    assert isinstance(make_executor("local", 3), ProcessExecutor)
    with pytest.raises(BiteaskInputError, match="--workers"):
        make_executor("local", 0)
    with pytest.raises(BiteaskInputError, match=r"--executor.*unknown executor 'slurm'"):
        make_executor("slurm", 2)


def test_without_ray_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    # A None entry in sys.modules makes `import ray` raise ImportError.
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(BiteaskInputError, match=r"--executor.*biteask\[ray\]"):
        import_ray()
    with pytest.raises(BiteaskInputError, match=r"biteask\[ray\]"):
        make_executor("ray", 2)
