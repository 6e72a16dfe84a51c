"""The locked toolchain: ``constraints.txt`` pins every package the ``[dev]`` install brings in.

The README's test command installs with ``-c constraints.txt``; these tests fail
when a package reaches the environment that the lock does not pin, or when the
installed version is not the pinned one (the lock is stale or was bypassed).
"""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "constraints.txt"


def locked_pins(text: str) -> dict[str, str]:
    """Name → pinned version of every ``name==version`` line; anything else is refused."""
    pins: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        match = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if match is None:
            raise ValueError(f"constraints.txt:{number}: expected name==version, got {line!r}")
        pins[canonicalize_name(match.group(1))] = match.group(2)
    return pins


def installed_closure(root: str, extras: set[str]) -> dict[str, str]:
    """Name → installed version of every distribution ``root[extras]`` pulls in, transitively."""
    found: dict[str, str] = {}
    todo: list[tuple[str, frozenset[str]]] = [(root, frozenset(extras))]
    seen: set[tuple[str, frozenset[str]]] = set()
    while todo:
        name, wanted = todo.pop()
        if (name, wanted) in seen:
            continue
        seen.add((name, wanted))
        dist = metadata.distribution(name)
        found[canonicalize_name(name)] = dist.version
        for text in dist.requires or []:
            req = Requirement(text)
            # Evaluate the marker once with no extra, then once per extra asked for.
            base = {key: str(value) for key, value in default_environment().items()}
            envs = [{**base, "extra": e} for e in ("", *wanted)]
            if req.marker is not None and not any(req.marker.evaluate(env) for env in envs):
                continue
            todo.append((req.name, frozenset(req.extras)))
    return found


def test_the_lock_parses_and_refuses_a_range() -> None:
    assert locked_pins("# c\nnumpy==2.0.1\n") == {"numpy": "2.0.1"}
    try:
        locked_pins("numpy>=2\n")
    except ValueError as err:
        assert "constraints.txt:1" in str(err)
    else:
        raise AssertionError("a range in the lock was accepted")


def test_the_dev_install_is_exactly_the_lock() -> None:
    pins = locked_pins(LOCK.read_text(encoding="utf-8"))
    installed = installed_closure("biteask", {"dev"})
    installed.pop("biteask")
    unpinned = sorted(set(installed) - set(pins))
    assert unpinned == [], f"installed by .[dev] but not in constraints.txt: {unpinned}"
    drift = {n: (v, pins[n]) for n, v in installed.items() if pins[n] != v}
    assert drift == {}, f"installed ≠ locked (installed, locked): {drift}"


def test_the_toolchain_is_in_the_lock() -> None:
    pins = locked_pins(LOCK.read_text(encoding="utf-8"))
    for tool in ("mypy", "ruff", "pytest", "numpy", "scipy", "hypothesis", "playwright"):
        assert tool in pins, tool


def test_the_readme_and_ci_install_with_the_lock() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    command = '.venv/bin/pip install -c constraints.txt -e ".[dev]"'
    assert command in readme
    assert command in ci
