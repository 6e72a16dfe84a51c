"""The simulator's profile: its parameters, read from and written to ``simulator.toml``.

The file format and its checks are :class:`biteask.formats.simulator.SimulatorFile`;
this module holds the runtime objects built from it (what
:class:`~biteask.backends.simulated.SimulatedBackend` reads), the loader, and
the writer that ``biteask fit-simulator`` uses, so a written profile loads
back through the same checks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog
from biteask.formats.base import Finite, read_toml, validate_file
from biteask.formats.simulator import MAX_CONFUSABLE, SIMULATOR_SCHEMA, ModuleSpec, SimulatorFile
from biteask.spec import MODULES, Module, module_named

__all__ = [
    "MAX_CONFUSABLE",
    "SIMULATOR_SCHEMA",
    "FoodProfile",
    "ModuleProfile",
    "SimulatorProfile",
    "finite_number",
    "load_simulator_profile",
    "profile_to_toml",
]

_FINITE: TypeAdapter[float] = TypeAdapter(Finite)


@dataclass(frozen=True)
class ModuleProfile:
    """Generative parameters of one simulated module (see :mod:`biteask.backends.simulated`).

    ``margin`` and ``image_noise`` set the persistent latent ``u`` (and so how
    often an image-item is systematically wrong); ``error_margin`` and
    ``error_noise`` set how confident a systematic error is; ``call_noise``
    is redrawn at every call; ``rest`` is the logit of the unshown vocabulary.
    """

    margin: float
    temperature: float
    call_noise: float
    image_noise: float
    rest: float
    error_margin: float
    error_noise: float

    @classmethod
    def from_spec(cls, spec: ModuleSpec) -> ModuleProfile:
        """The profile a validated ``[m1]`` / ``[m2]`` table describes."""
        return cls(**{f.name: getattr(spec, f.name) for f in fields(cls)})


@dataclass(frozen=True)
class FoodProfile:
    """How hard one food is for m1 and m2, and what it is mistaken for."""

    m1: float = 0.0
    m2: float = 0.0
    confusable: tuple[str, ...] = ()
    wrong_action: str | None = None

    def difficulty(self, module: Module | str) -> float:
        """The food's difficulty for ``module`` (its field is the module's name)."""
        value: float = getattr(self, module_named(module).name)
        return value


@dataclass(frozen=True)
class SimulatorProfile:
    """All parameters of the simulator.

    ``clutter[module][dish]`` is the dish's extra difficulty for that module
    (dishes not listed: 0).
    """

    m1: ModuleProfile
    m2: ModuleProfile
    clutter: Mapping[str, Mapping[str, float]]
    foods: Mapping[str, FoodProfile]

    def module(self, module: Module | str) -> ModuleProfile:
        """The profile of ``module`` (a spec or its name); an unknown name is a ValueError."""
        profile: ModuleProfile = getattr(self, module_named(module).name)
        return profile


def finite_number(value: Any, where: str, field_name: str) -> float:
    """``value`` as a float, or a :class:`BiteaskInputError` naming ``field_name``.

    The same check as every number of a profile file (:data:`biteask.formats.base.Finite`).
    """
    try:
        return _FINITE.validate_python(value)
    except ValidationError as exc:
        problem = exc.errors()[0]["msg"].removeprefix("Value error, ")
        raise BiteaskInputError(where, f"`{field_name}` {problem}") from None


def load_simulator_profile(catalog: FoodCatalog, path: Path | None = None) -> SimulatorProfile:
    """Load and check a simulator profile (the built-in one when ``path`` is None)."""
    data, where = read_toml(path, "simulator.toml")
    context = {"catalog": catalog, "builtin": path is None}
    file = validate_file(SimulatorFile, data, where, context)
    modules = {m.name: ModuleProfile.from_spec(getattr(file, m.name)) for m in MODULES}
    clutter = {m.name: dict(getattr(file.clutter, m.name)) for m in MODULES}
    foods = {
        label: FoodProfile(spec.m1, spec.m2, tuple(spec.confusable), spec.wrong_action)
        for label, spec in file.foods.items()
    }
    return SimulatorProfile(modules["m1"], modules["m2"], clutter, foods)


# ------------------------------------------------------------------- write TOML --


def _key(name: str) -> str:
    bare = name.replace("_", "").replace("-", "")
    return name if bare.isascii() and bare.isalnum() else _string(name)


def _string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'


def _number(value: float) -> str:
    return f"{round(value, 3):.3f}".rstrip("0").rstrip(".") if value else "0.0"


def profile_to_toml(profile: SimulatorProfile, comment: Sequence[str] = ()) -> str:
    """A profile as TOML that :func:`load_simulator_profile` reads back."""
    lines = [f"# {line}" if line else "#" for line in comment]
    lines.append(f"schema = {_string(SIMULATOR_SCHEMA)}")
    for module in MODULES:
        lines += ["", f"[{module.name}]"]
        prof = profile.module(module)
        for field in fields(ModuleProfile):
            lines.append(f"{field.name} = {_number(float(getattr(prof, field.name)))}")
    for module in MODULES:
        lines += ["", f"[clutter.{module.name}]"]
        for dish, value in sorted(profile.clutter.get(module.name, {}).items()):
            lines.append(f"{_key(dish)} = {_number(value)}")
    for food, spec in sorted(profile.foods.items()):
        lines += ["", f"[foods.{_key(food)}]"]
        for module in MODULES:
            lines.append(f"{module.name} = {_number(spec.difficulty(module))}")
        lines.append("confusable = [" + ", ".join(_string(c) for c in spec.confusable) + "]")
        if spec.wrong_action is not None:
            lines.append(f"wrong_action = {_string(spec.wrong_action)}")
    return "\n".join(lines) + "\n"
