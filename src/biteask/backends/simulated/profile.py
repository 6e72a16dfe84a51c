"""The simulator's profile: its parameters, read from and written to ``simulator.toml``.

The file format and its checks are :class:`biteask.formats.simulator.SimulatorFile`;
this module holds the runtime objects built from it (what
:class:`~biteask.backends.simulated.backend.SimulatedBackend` reads), the loader, and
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
from biteask.formats.simulator import (
    MAX_CONFUSABLE,
    SCHEMAS,
    SIMULATOR_SCHEMA,
    SIMULATOR_SCHEMA_2,
    ExecutionSpec,
    ModuleSpec,
    ModuleSpec2,
    file_model,
    lay_over_base,
)
from biteask.robot.execution import ExecutionTable
from biteask.robot.fork_report import ForkReportModel
from biteask.spec import MODULES, Module, module_named

__all__ = [
    "BUILTIN_PROFILES",
    "DEFAULT_PROFILE",
    "MAX_CONFUSABLE",
    "SIMULATOR_SCHEMA",
    "FoodProfile",
    "ModuleProfile",
    "SimulatorProfile",
    "finite_number",
    "load_simulator_profile",
    "profile_label",
    "profile_to_toml",
]

#: The built-in profiles ``--sim-profile`` takes by name, and their data files.
BUILTIN_PROFILES: dict[str, str] = {
    "paper": "simulator.toml",
    "confident-errors": "simulator-confident-errors.toml",
    "informative": "simulator-informative.toml",
    "paper-slips": "simulator-paper-slips.toml",
}
DEFAULT_PROFILE = "paper"

_FINITE: TypeAdapter[float] = TypeAdapter(Finite)


@dataclass(frozen=True)
class ModuleProfile:
    """Generative parameters of one simulated module (see :mod:`.backend`).

    ``margin`` and ``image_noise`` set the persistent latent ``u`` (and so how
    often an image-item is systematically wrong); ``error_margin``,
    ``error_gain`` and ``error_noise`` set how confident a systematic error is
    (its lead is ``(error_margin + error_gain · (−u)) · exp(error_noise · z′)``);
    ``call_noise`` is redrawn at every call; ``rest`` is the logit of the
    unshown vocabulary. ``right_margin`` (default 0) is added to a right
    answer's lead ``u``: above 0, right answers are sure even at the boundary
    (a jump the other way, for a profile whose confidences tell errors apart).
    """

    margin: float
    temperature: float
    call_noise: float
    image_noise: float
    rest: float
    error_margin: float
    error_noise: float
    error_gain: float = 0.0
    right_margin: float = 0.0

    @classmethod
    def from_spec(cls, spec: ModuleSpec | ModuleSpec2) -> ModuleProfile:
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
    (dishes not listed: 0). ``schema`` is the file's: under /2 a systematic
    error of m1 keeps the truth as runner-up at logit 0; under /3 the truth
    takes the wrong label's ordinary logit (the two swap), so at ``u = 0``
    both sides of the boundary have the same logits. ``name`` and
    ``description`` say what the profile is. ``execution`` is the robot's
    success on a right bite (None: it always lands; :mod:`biteask.robot.execution`).
    """

    m1: ModuleProfile
    m2: ModuleProfile
    clutter: Mapping[str, Mapping[str, float]]
    foods: Mapping[str, FoodProfile]
    schema: str = SIMULATOR_SCHEMA
    name: str = ""
    description: str = ""
    execution: ExecutionTable | None = None

    @property
    def swaps_truth(self) -> bool:
        """Whether m1's truth takes the wrong label's logit in a systematic error (/3)."""
        return self.schema != SIMULATOR_SCHEMA_2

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


def load_simulator_profile(
    catalog: FoodCatalog, path: Path | str | None = None
) -> SimulatorProfile:
    """Load and check a simulator profile: ``path`` is a built-in name, a TOML file or None.

    None is the default profile (``paper``). A name of :data:`BUILTIN_PROFILES`
    wins over a file of the same name (write ``./paper`` for the file); any
    other value must be a readable file, or the error names ``--sim-profile``
    and the built-in names. A profile with ``base = "NAME"`` is laid over that
    built-in profile (:func:`biteask.formats.simulator.lay_over_base`).
    """
    builtin = _builtin_file(path)
    if builtin is None:
        file_path = Path(path or "")
        if not file_path.is_file() and str(path).startswith("family:"):
            raise BiteaskInputError(
                "--sim-profile",
                f"{str(path)!r} is several profiles: run them with `biteask study "
                f"--sim-profile {path}` (or write one with `biteask simulator-profile`)",
            )
        if not file_path.is_file():
            names = ", ".join(BUILTIN_PROFILES)
            raise BiteaskInputError(
                "--sim-profile",
                f"{str(path)!r} is neither a built-in simulator profile ({names}) "
                "nor an existing TOML file",
            )
        data, where = read_toml(file_path, "")
    else:
        data, where = read_toml(None, builtin)
    data, inherited = _with_base(data, where)
    context = {"catalog": catalog, "builtin": builtin is not None, "inherited": inherited}
    file = validate_file(file_model(data), data, where, context)
    modules = {m.name: ModuleProfile.from_spec(getattr(file, m.name)) for m in MODULES}
    clutter = {m.name: dict(getattr(file.clutter, m.name)) for m in MODULES}
    foods = {
        label: FoodProfile(spec.m1, spec.m2, tuple(spec.confusable), spec.wrong_action)
        for label, spec in file.foods.items()
    }
    name = file.name or (Path(where).stem if builtin is None else "")
    execution = None if file.execution is None else _execution_table(file.execution)
    return SimulatorProfile(
        modules["m1"],
        modules["m2"],
        clutter,
        foods,
        file.schema_,
        name,
        file.description,
        execution,
    )


def _execution_table(spec: ExecutionSpec) -> ExecutionTable:
    """The ``[execution]`` table as the robot reads it (with its report model, if given)."""
    report = (
        None
        if spec.report is None
        else ForkReportModel(
            spec.report.accuracy, spec.report.concentration, spec.report.wrong_item_on_fork
        )
    )
    return ExecutionTable(dict(spec.actions), dict(spec.foods), report)


def _with_base(data: dict[str, Any], where: str) -> tuple[dict[str, Any], frozenset[str]]:
    """``data`` laid over its ``base`` (none: as it is), and the tables taken from the base.

    A base is a built-in profile without a base of its own; anything else,
    or a schema other than the base's, is an error naming ``where`` and the field.
    """
    if "base" not in data:
        return data, frozenset()
    name = data["base"]
    roots = [n for n, f in BUILTIN_PROFILES.items() if "base" not in read_toml(None, f)[0]]
    expected = f"expected the name of a built-in profile without a base ({', '.join(roots)})"
    if not isinstance(name, str) or name not in BUILTIN_PROFILES:
        raise BiteaskInputError(where, f"field `base`: {expected}, got {name!r}")
    base, _ = read_toml(None, BUILTIN_PROFILES[name])
    if "base" in base:
        raise BiteaskInputError(
            where,
            f"field `base`: {name!r} has a base of its own ({base['base']!r}); "
            f"a base cannot have one: {expected}",
        )
    schema = data.get("schema")
    if schema in SCHEMAS and schema != base.get("schema"):
        raise BiteaskInputError(
            where,
            f"field `schema`: {schema!r}, but base {name!r} is {base.get('schema')!r}; "
            "a profile with a base has its base's schema",
        )
    return lay_over_base(data, base)


def _builtin_file(path: Path | str | None) -> str | None:
    """The data file of a built-in profile name (None: not a name, a file path)."""
    if path is None:
        return BUILTIN_PROFILES[DEFAULT_PROFILE]
    return BUILTIN_PROFILES.get(str(path))


def profile_label(profile: SimulatorProfile) -> str:
    """One line saying which profile this is: ``name — description`` (reports print it)."""
    name = profile.name or "unnamed"
    return f"{name} — {profile.description}" if profile.description else name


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
    if profile.name:
        lines.append(f"name = {_string(profile.name)}")
    if profile.description:
        lines.append(f"description = {_string(profile.description)}")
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
    if profile.execution is not None:
        for part in ("actions", "foods"):
            lines += ["", f"[execution.{part}]"]
            for key, p in sorted(getattr(profile.execution, part).items()):
                lines.append(f"{_key(key)} = {p!r}")
        report = profile.execution.report
        if report is not None:
            lines += ["", "[execution.report]"]
            for field in fields(ForkReportModel):
                lines.append(f"{field.name} = {getattr(report, field.name)!r}")
    return "\n".join(lines) + "\n"
