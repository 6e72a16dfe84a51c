"""The rooms keep their shape: small modules and functions, and no library room imports the CLI."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).parents[1] / "src" / "biteask"
MODULES = sorted(SRC.rglob("*.py"))
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def test_the_modules_are_found() -> None:
    assert len(MODULES) > 50 and SRC / "spec.py" in MODULES


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_module_is_over_500_lines(path: Path) -> None:
    lines = path.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_MODULE_LINES, f"{path.relative_to(SRC)} has {lines} lines"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_function_is_over_60_lines(path: Path) -> None:
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(_tree(path))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno is not None
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{path.relative_to(SRC)}: {', '.join(long)}"


def _imported(tree: ast.Module) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize(
    "path",
    [p for p in MODULES if "cli" not in p.relative_to(SRC).parts],
    ids=lambda p: str(p.relative_to(SRC)),
)
def test_library_rooms_do_not_import_the_cli(path: Path) -> None:
    # The CLI builds on the library; the other way round makes import cycles
    # and makes a library user pay for typer and rich.
    wrong = sorted(
        n for n in _imported(_tree(path)) if n == "biteask.cli" or n.startswith("biteask.cli.")
    )
    assert not wrong, f"{path.relative_to(SRC)} imports {wrong}"


#: The flat layer of the package holds foundations only; everything else has a room.
FOUNDATIONS = {
    "__init__.py",
    "calibration.py",
    "errors.py",
    "foods.py",
    "metrics.py",
    "outputs.py",
    "paths.py",
    "spec.py",
    "workload.py",
}


def test_the_flat_layer_holds_at_most_ten_foundations() -> None:
    flat = {p.name for p in SRC.glob("*.py")}
    assert len(flat) <= 10 and flat == FOUNDATIONS


@pytest.mark.parametrize("room", ["biteask.rules", "biteask.spec", "biteask.outputs"])
def test_a_room_does_not_load_the_protocol_run(room: str) -> None:
    # A rule author importing biteask.rules does not pay for the protocol, the report or
    # the backends' HTTP clients (biteask's public names load on first use).
    code = (
        f"import sys, {room}; "
        "print(sorted(m for m in sys.modules if m.startswith(('biteask.protocol.run', "
        "'biteask.report', 'biteask.study', 'openai', 'biteask.backends.openai'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("name", sorted(FOUNDATIONS - {"__init__.py"}))
def test_a_foundation_imports_only_foundations_and_formats(name: str) -> None:
    flat = {f"biteask.{n.removesuffix('.py')}" for n in FOUNDATIONS}
    used = {n for n in _imported(_tree(SRC / name)) if n.startswith("biteask.")}
    # "from biteask.foods import FoodItem" names the module and the module.name pair.
    modules = {n for n in used if n in flat or n.startswith("biteask.formats")}
    stray = sorted(n for n in used - modules if n.rsplit(".", 1)[0] not in flat)
    assert not stray, f"{name} imports {stray}"


def test_every_public_name_of_biteask_loads_from_its_home() -> None:
    import biteask

    loaded = {name: getattr(biteask, name) for name in biteask.__all__}
    assert loaded["run_protocol"].__module__ == "biteask.protocol.run"
    assert all(value is not None for value in loaded.values()) and len(loaded) == 20
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        biteask.nothing  # noqa: B018
