"""Backends by name: what ``--backend NAME[:ARGUMENT]`` builds.

A backend is one file that defines a class speaking
:class:`~biteask.backends.base.Backend` (``name``, ``model``, ``simulated``,
``ask``) and a factory ``build(argument, options) -> Backend``. Registering it
is one line: an entry in :data:`BACKENDS` for a backend of this package, a
``[project.entry-points."biteask.backends"]`` line in a plugin's
``pyproject.toml``, or a :func:`register_backend` call::

    register_backend("echo", "my_backends.echo:build")

Factories are named as ``"module:function"`` strings and imported only when
their backend is asked for, so ``biteask --help`` stays fast. A backend in a
file of its own needs no registration: ``--backend path/to/file.py:build``
(or ``file.py:build:ARGUMENT``), as rules are named ``path.py:Class``.

A backend may say what it is in a ``description`` attribute ("a model that
knows the truth"); banners and captions quote it (:func:`describe_backend`).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Protocol

from biteask.backends.base import Backend
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog
from biteask.plugins.files import file_module

#: The entry-point group plugins register their backends in.
ENTRY_POINT_GROUP = "biteask.backends"


@dataclass(frozen=True)
class BackendOptions:
    """What a factory may use: the catalog, the seed, and the simulator's knobs."""

    catalog: FoodCatalog
    seed: int = 0
    difficulty: float = 1.0
    temperature: float = 1.0
    simulator_profile: Path | None = None


class BackendFactory(Protocol):
    """``build(argument, options)``: ``argument`` is what follows ``NAME:`` (or None)."""

    def __call__(self, argument: str | None, options: BackendOptions) -> Backend: ...


def _simulated(argument: str | None, options: BackendOptions) -> Backend:
    from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile

    if argument is not None:
        raise BiteaskInputError("--backend", "the simulated backend takes no argument")
    profile = load_simulator_profile(options.catalog, options.simulator_profile)
    return SimulatedBackend(
        options.catalog, profile, options.seed, options.difficulty, options.temperature
    )


def _replay(argument: str | None, options: BackendOptions) -> Backend:
    from biteask.backends.replay import ReplayBackend

    if not argument or argument == ".":
        raise BiteaskInputError(
            "--backend", "replay needs a path: --backend replay:RECORDING.jsonl"
        )
    return ReplayBackend(Path(argument), options.catalog)


def _openai(argument: str | None, options: BackendOptions) -> Backend:
    # The SDK's own environment: OPENAI_BASE_URL for a local server (vLLM,
    # llama.cpp, Ollama), OPENAI_API_KEY for the key. `biteask record` has
    # flags for every setting; this is the short form for the other commands.
    from biteask.backends.openai import OpenAIBackend, OpenAIConfig

    if argument == "":
        raise BiteaskInputError("--backend", "openai needs a model: --backend openai:MODEL")
    base_url = os.environ.get("OPENAI_BASE_URL") or None
    config = OpenAIConfig(model=argument or "gpt-4o", base_url=base_url)
    return OpenAIBackend(config, options.catalog)


#: The backends of this package: one line each.
BACKENDS: dict[str, BackendFactory | str] = {
    "simulated": _simulated,
    "replay": _replay,
    "openai": _openai,
}


def register_backend(name: str, factory: BackendFactory | str) -> None:
    """Make ``--backend name`` build with ``factory`` (a callable or ``"module:function"``)."""
    if not name or ":" in name:
        raise ValueError(f"a backend name must be non-empty and hold no ':', got {name!r}")
    BACKENDS[name] = factory


def backend_names() -> tuple[str, ...]:
    """Every registered name: this package's, then the plugins' (entry points)."""
    plugins = [ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)]
    return tuple(dict.fromkeys([*BACKENDS, *plugins]))


def _factory(name: str) -> BackendFactory:
    found: BackendFactory | str | None = BACKENDS.get(name)
    if found is None:
        for ep in entry_points(group=ENTRY_POINT_GROUP, name=name):
            found = ep.value
    if found is None:
        known = ", ".join(f"'{n}'" for n in backend_names())
        raise BiteaskInputError(
            "--backend", f"unknown backend {name!r}; expected one of {known} (replay:PATH)"
        )
    if not isinstance(found, str):
        return found
    module_name, _, attribute = found.partition(":")
    try:
        loaded: Callable[..., Backend] = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as exc:
        raise BiteaskInputError(
            "--backend",
            f"backend {name!r} is registered as {found!r}, which cannot be loaded: {exc}",
        ) from None
    return loaded


#: What the package's own backends are, for those that do not say (``description``).
_DESCRIPTIONS = {"simulated": "biteask's built-in VLM simulator"}


def describe_backend(backend: Backend) -> str:
    """What ``backend`` is, in words: its own ``description``, else its name and model."""
    own = getattr(backend, "description", None)
    if isinstance(own, str) and own:
        return own
    known = _DESCRIPTIONS.get(backend.name)
    return known if known is not None else f"the {backend.name} backend ({backend.model})"


def _file_factory(path: str, rest: str) -> tuple[BackendFactory, str | None]:
    """The factory ``FUNCTION`` of ``path`` (a ``.py`` file) and the argument after it."""
    function, sep, argument = rest.partition(":")
    where = "--backend"
    if not function:
        raise BiteaskInputError(where, f"name the factory: --backend {path}:build")
    found = getattr(file_module(path, where, "backend file"), function, None)
    if not callable(found):
        raise BiteaskInputError(where, f"{path} has no function {function!r}")
    return found, (argument if sep else None)


def build_backend(spec: str, options: BackendOptions) -> tuple[Backend, tuple[Dish, ...] | None]:
    """The backend ``spec`` names (``NAME``, ``NAME:ARGUMENT`` or ``FILE.py:FUNCTION[:ARG]``),
    and the dishes it brings.

    A backend that defines its own dishes (a recording) offers ``dishes()``;
    the others run on the catalog's dishes (None).
    """
    name, sep, argument = spec.partition(":")
    if name.endswith(".py"):
        factory, given = _file_factory(name, argument)
        backend = factory(given, options)
    else:
        backend = _factory(name)(argument if sep else None, options)
    if not isinstance(backend, Backend):
        raise BiteaskInputError(
            "--backend", f"backend {name!r} built a {type(backend).__name__}, which has no ask()"
        )
    dishes = getattr(backend, "dishes", None)
    return backend, (tuple(dishes()) if callable(dishes) else None)
