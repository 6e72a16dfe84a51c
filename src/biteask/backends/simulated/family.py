"""Profiles drawn from a family: ``--sim-profile family:N`` (:mod:`biteask.formats.family`).

Profile ``k`` of a family named ``NAME`` is drawn by its own generator,
``numpy.random.default_rng(family_seed(NAME, k))``, where
``family_seed(NAME, k)`` is the first 8 bytes, big-endian, of
``sha256("biteask.family/1:NAME:k")``: it depends on the family's name and
``k`` only, never on a study's seeds, so the same ``family:N`` gives the same
profiles on every machine and ``family:20`` begins with ``family:5``'s. The
generator draws one ``u = rng.random()`` per parameter, in the file's order;
a ``uniform`` parameter is ``low + u · (high − low)``, a ``log-uniform`` one
``exp(log low + u · (log high − log low))``, each rounded to 3 decimals (as
every written profile is, so the profile and its TOML are the same). Every
other number is the centre profile's. Profile ``k`` is named ``family-k``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from biteask.backends.simulated.profile import (
    SimulatorProfile,
    load_simulator_profile,
    profile_to_toml,
)
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog
from biteask.formats.base import read_toml, validate_file
from biteask.formats.family import FAMILY_SCHEMA, FamilyFile, ParameterSpec
from biteask.robot.execution import ExecutionTable

__all__ = [
    "BUILTIN_FAMILIES",
    "DEFAULT_FAMILY",
    "FAMILY_PREFIX",
    "Family",
    "draw_profile",
    "draw_values",
    "drawn_toml",
    "family_seed",
    "load_family",
    "parse_family_option",
]

#: The built-in families ``family:N`` and ``--family`` take by name, and their data files.
BUILTIN_FAMILIES: dict[str, str] = {"default": "family-default.toml"}
DEFAULT_FAMILY = "default"
#: How ``--sim-profile`` names a family: ``family:N`` or ``family:NAME|PATH:N``.
FAMILY_PREFIX = "family:"


@dataclass(frozen=True)
class Family:
    """A checked family: its name, description, centre profile and parameters."""

    name: str
    description: str
    centre: SimulatorProfile
    parameters: tuple[ParameterSpec, ...]
    where: str


def load_family(catalog: FoodCatalog, value: str | Path = DEFAULT_FAMILY) -> Family:
    """A built-in family name or a family file, checked (errors name the file and the field).

    The centre is a built-in profile name or a profile file (relative to the
    family file's folder).
    """
    builtin = BUILTIN_FAMILIES.get(str(value))
    if builtin is None:
        path = Path(value)
        if not path.is_file():
            names = ", ".join(BUILTIN_FAMILIES)
            raise BiteaskInputError(
                "--family" if not str(value).startswith(FAMILY_PREFIX) else "--sim-profile",
                f"{str(value)!r} is neither a built-in family ({names}) nor an existing TOML file",
            )
        data, where = read_toml(path, "")
    else:
        data, where = read_toml(None, builtin)
    file = validate_file(FamilyFile, data, where, {"catalog": catalog})
    centre_value: str | Path = file.centre
    if builtin is None and file.centre not in _builtin_profiles():
        centre_value = Path(value).parent / file.centre
    try:
        centre = load_simulator_profile(catalog, centre_value)
    except BiteaskInputError as exc:
        raise BiteaskInputError(where, f"field `centre`: {exc}") from None
    return Family(file.name, file.description, centre, tuple(file.parameter), where)


def _builtin_profiles() -> tuple[str, ...]:
    from biteask.backends.simulated.profile import BUILTIN_PROFILES

    return tuple(BUILTIN_PROFILES)


def family_seed(name: str, index: int) -> int:
    """The seed of profile ``index`` of family ``name`` (see the module docstring)."""
    digest = hashlib.sha256(f"{FAMILY_SCHEMA}:{name}:{index}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


def draw_values(family: Family, index: int) -> dict[str, float]:
    """Each varied field's value in profile ``index``, in the file's order."""
    if index < 0:
        raise BiteaskInputError("--index", f"must be >= 0, got {index}")
    rng = np.random.default_rng(family_seed(family.name, index))
    out: dict[str, float] = {}
    for spec in family.parameters:
        u = float(rng.random())
        if spec.draw == "log-uniform":
            low, high = math.log(spec.low), math.log(spec.high)
            value = math.exp(low + u * (high - low))
        else:
            value = spec.low + u * (spec.high - spec.low)
        out[spec.field] = round(value, 3)
    return out


def draw_profile(family: Family, index: int) -> SimulatorProfile:
    """Profile ``index`` of ``family``: the centre with the drawn values, named ``family-k``."""
    values = draw_values(family, index)
    centre = family.centre
    modules = {name: centre.module(name) for name in ("m1", "m2")}
    actions = dict(centre.execution.actions) if centre.execution else {}
    foods = dict(centre.execution.foods) if centre.execution else {}
    for field, value in values.items():
        parts = field.split(".")
        if parts[0] == "execution":
            actions[parts[2]] = value
        else:
            modules[parts[0]] = replace(modules[parts[0]], **{parts[1]: value})
    # The centre's food-on-fork report model (if any) is kept: a family draws no report numbers.
    report = centre.execution.report if centre.execution else None
    execution = ExecutionTable(actions, foods, report) if actions or foods or report else None
    drawn = ", ".join(f"{field} {value:g}" for field, value in values.items())
    return replace(
        centre,
        m1=modules["m1"],
        m2=modules["m2"],
        execution=execution,
        name=f"family-{index}",
        description=f"Profile {index} of family {family.name!r} around "
        f"{centre.name or 'its centre'}: {drawn}.",
    )


def drawn_toml(family: Family, index: int) -> str:
    """Profile ``index`` as a profile file (``--sim-profile`` reads it back)."""
    comment = [
        f"Profile {index} of the simulator family {family.name!r} ({family.where}),",
        f"drawn with numpy.random.default_rng({family_seed(family.name, index)}):",
        "see docs/simulator.md, 'A family of profiles'.",
    ]
    return profile_to_toml(draw_profile(family, index), comment)


def parse_family_option(value: str) -> tuple[str, int] | None:
    """``family:N`` → (default, N); ``family:NAME|PATH:N`` → (it, N); anything else None."""
    if not value.startswith(FAMILY_PREFIX):
        return None
    rest = value[len(FAMILY_PREFIX) :]
    source, _, count = rest.rpartition(":")
    try:
        n = int(count)
    except ValueError:
        n = 0
    if n < 1:
        raise BiteaskInputError(
            "--sim-profile", f"{value!r}: expected family:N or family:PATH.toml:N with N >= 1"
        )
    return source or DEFAULT_FAMILY, n
