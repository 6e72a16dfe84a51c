"""A family of simulator profiles, ``family-*.toml`` (schema ``biteask.family/1``).

What ``--sim-profile family:N`` and ``biteask simulator-profile --family`` read
(:mod:`biteask.backends.simulated.family` draws from it). A family names a
centre profile and, for each parameter that varies, a range and how it is
drawn; every other number is the centre's. A parameter is a field of the
profile: ``m1.<field>`` / ``m2.<field>`` of ``[m1]`` / ``[m2]`` (``margin``,
``call_noise``, ``error_gain``, …) or ``execution.actions.<action>``. Its
``low`` and ``high`` must lie where the profile file allows the field
(a temperature > 0, a noise or margin of an error ≥ 0, a probability in
[0, 1]); ``log-uniform`` needs ``low > 0``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from biteask.formats.base import FileModel, Finite, check_schema, fail, first_repeated

if TYPE_CHECKING:
    from biteask.foods import FoodCatalog

FAMILY_SCHEMA = "biteask.family/1"
#: What a parameter stands for (documentation; the draw is the same for every role).
ROLES = ("persistence", "informativeness", "base_error", "execution")
#: The smallest value each module field may take, and whether it must exceed it.
MODULE_FIELDS: dict[str, tuple[float | None, bool]] = {
    "margin": (None, False),
    "temperature": (0.0, True),
    "call_noise": (0.0, False),
    "image_noise": (0.0, False),
    "rest": (None, False),
    "error_margin": (0.0, False),
    "error_gain": (0.0, False),
    "error_noise": (0.0, False),
    "right_margin": (0.0, False),
}


class ParameterSpec(FileModel):
    """``[[parameter]]``: one field of the profile, its range and its draw."""

    field: str
    role: Literal["persistence", "informativeness", "base_error", "execution"]
    low: Finite
    high: Finite
    draw: Literal["uniform", "log-uniform"] = "uniform"

    @model_validator(mode="after")
    def _a_range(self) -> ParameterSpec:
        if self.low > self.high:
            fail(("high",), f"must be >= low ({self.low}), got {self.high}")
        if self.draw == "log-uniform" and self.low <= 0:
            fail(("low",), f"must be > 0 for a log-uniform draw, got {self.low}")
        return self


class FamilyFile(FileModel):
    """A whole family: its name, its centre profile and the parameters that vary."""

    schema_: str = Field(alias="schema")
    name: str
    description: str = ""
    #: A built-in profile name (``paper``) or a profile file.
    centre: str = "paper"
    parameter: list[ParameterSpec]

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: object) -> object:
        check_schema(data, FAMILY_SCHEMA)
        return data

    @field_validator("name")
    @classmethod
    def _a_name(cls, name: str) -> str:
        if not name.strip() or ":" in name or "," in name:
            raise ValueError(f"must be a non-empty name without ':' or ',', got {name!r}")
        return name

    @field_validator("parameter")
    @classmethod
    def _known_fields(
        cls, parameters: list[ParameterSpec], info: ValidationInfo
    ) -> list[ParameterSpec]:
        if not parameters:
            raise ValueError("must list at least one parameter")
        catalog: FoodCatalog = (info.context or {})["catalog"]
        for k, spec in enumerate(parameters):
            _check_field(k, spec, catalog)
        repeated = first_repeated(p.field for p in parameters)
        if repeated is not None:
            fail((len(parameters) - 1, "field"), f"{repeated!r} is given twice")
        return parameters


def _check_field(k: int, spec: ParameterSpec, catalog: FoodCatalog) -> None:
    """``spec.field`` names a field of a profile, and its range lies where the field may."""
    parts = spec.field.split(".")
    if len(parts) == 3 and parts[:2] == ["execution", "actions"]:
        if parts[2] not in catalog.actions:
            known = ", ".join(catalog.actions)
            fail((k, "field"), f"unknown action {parts[2]!r}; expected one of {known}")
        if spec.low < 0 or spec.high > 1:
            fail((k, "low" if spec.low < 0 else "high"), "must be a probability in [0, 1]")
        return
    if len(parts) != 2 or parts[0] not in ("m1", "m2") or parts[1] not in MODULE_FIELDS:
        fail(
            (k, "field"),
            f"{spec.field!r} is not m1.<field>, m2.<field> (fields: "
            f"{', '.join(MODULE_FIELDS)}) or execution.actions.<action>",
        )
    floor, strict = MODULE_FIELDS[parts[1]]
    if floor is not None and (spec.low <= floor if strict else spec.low < floor):
        fail((k, "low"), f"{parts[1]} must be {'>' if strict else '>='} {floor}, got {spec.low}")
