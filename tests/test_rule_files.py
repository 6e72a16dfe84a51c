"""``path.py:Name`` is loaded by its path, for rules and backends alike, and reaches workers.

A file named like a module of the standard library (``statistics.py``) is the
user's file, not that module; its classes pickle, so a study's process
workers run the rule too.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from biteask.backends.registry import BackendOptions, build_backend
from biteask.cli import app
from biteask.foods import default_catalog
from biteask.rules import resolve_rule

#: Asks iff c* < 60: a rule whose file shares the standard library's `statistics`.
STATISTICS_RULE = """
from biteask.rules import Rule, Verdicts


class LowTop(Rule):
    name = "low_top"
    title = "LOW TOP 60"
    colour = "tab:olive"

    def decide_many(self, features, workload):
        return Verdicts(features.c_star < 60.0, self.common(workload))
"""

BACKEND = """
from biteask.backends.simulated.backend import SimulatedBackend


def build(argument, options):
    return SimulatedBackend(options.catalog, seed=options.seed)
"""

STUDY = ["--seeds", "4", "--epsilons", "0.2,0.4", "--n-batch", "2", "--max-timesteps", "2"]
STUDY += ["--no-plots", "--no-end-to-end", "--no-references"]


def write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_rule_file_named_statistics_is_the_users_file(tmp_path: Path) -> None:
    path = write(tmp_path, "statistics.py", STATISTICS_RULE)
    cls = resolve_rule(f"{path}:LowTop")
    assert cls.name == "low_top"
    assert sys.modules[cls.__module__].__file__ == str(path.resolve())
    import statistics

    assert hasattr(statistics, "mean") and not hasattr(statistics, "LowTop")
    # Its classes pickle by reference (the module is registered under its own name).
    assert pickle.loads(pickle.dumps(cls)) is cls


def test_two_files_of_one_stem_are_two_modules(tmp_path: Path) -> None:
    from biteask.plugins import file_module

    one = file_module(write(tmp_path / "a", "rule.py", "X = 1\n"), "--rules")
    two = file_module(write(tmp_path / "b", "rule.py", "X = 2\n"), "--rules")
    assert (one.X, two.X) == (1, 2) and one.__name__ != two.__name__


def test_a_backend_file_named_statistics_loads_the_same_way(tmp_path: Path) -> None:
    path = write(tmp_path, "statistics.py", BACKEND)
    backend, _ = build_backend(f"{path}:build", BackendOptions(default_catalog()))
    assert backend.name == "simulated"
    import statistics

    assert not hasattr(statistics, "build")


def test_reproduce_runs_a_rule_from_statistics_py(tmp_path: Path) -> None:
    path = write(tmp_path / "rules", "statistics.py", STATISTICS_RULE)
    args = ["reproduce", "--rules", f"baseline,{path}:LowTop", "--no-plots", "--no-end-to-end"]
    done = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "r")])
    assert done.exit_code == 0, done.output
    assert "has no class" not in done.output
    results = json.loads((tmp_path / "r" / "results.json").read_text(encoding="utf-8"))
    assert "low_top" in json.dumps(results)


def study(out: Path, rules: str, *extra: str) -> dict[str, Any]:
    done = CliRunner().invoke(app, ["study", "--rules", rules, "--out", str(out), *STUDY, *extra])
    assert done.exit_code == 0, done.output
    document: dict[str, Any] = json.loads((out / "study.json").read_text(encoding="utf-8"))
    return document


@pytest.mark.slow
def test_a_rule_file_runs_under_the_process_executor(tmp_path: Path) -> None:
    # The file's folder is not on the workers' import path by name: they get
    # the file itself (Portable), under the name the parent gave it.
    path = write(tmp_path / "mine", "statistics.py", STATISTICS_RULE)
    rules = f"baseline,{path}:LowTop,{path}:LowTop+retry"
    serial = study(tmp_path / "serial", rules, "--executor", "serial")
    pooled = study(tmp_path / "pool", rules, "--executor", "process", "--workers", "2")
    assert pooled["modules"] == serial["modules"]
    assert {"low_top", "low_top+retry"} <= set(pooled["modules"]["m1"])


def test_portable_loads_the_files_before_the_value(tmp_path: Path) -> None:
    from biteask.plugins import Portable

    path = write(tmp_path, "portable_rule.py", STATISTICS_RULE)
    cls = resolve_rule(f"{path}:LowTop")
    payload = pickle.dumps(Portable((cls, 3)))
    name = cls.__module__
    held = sys.modules.pop(name)
    try:
        value = pickle.loads(payload).value
        assert value[1] == 3 and value[0].__module__ == name and value[0] is not cls
        assert sys.modules[name].__file__ == str(path.resolve())
    finally:
        sys.modules[name] = held
