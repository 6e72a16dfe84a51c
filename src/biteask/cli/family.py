"""Families of simulator profiles on the command line (:mod:`biteask.backends.simulated.family`).

``biteask simulator-profile --family default --index 3`` prints profile 3
of a family as a profile file (``--out FILE`` writes it), so it can be read
or passed to ``--sim-profile``. ``biteask study --sim-profile family:N``
(or ``family:PATH.toml:N``) draws N profiles, writes each as
``profiles/family-k.toml`` in the study folder and runs them as a
multi-profile study (:func:`family_profiles` prepares it; study.json gains
``family``, :mod:`biteask.study.family`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer

from biteask.backends.simulated.family import (
    DEFAULT_FAMILY,
    draw_values,
    drawn_toml,
    family_seed,
    load_family,
    parse_family_option,
)
from biteask.cli.common import FoodsOption, console, guard, run_alone
from biteask.errors import BiteaskInputError
from biteask.foods import load_catalog
from biteask.paths import check_output_dir
from biteask.study.family import family_markdown, family_section
from biteask.study.profiles import PROFILES_FOLDER

#: Adds the family to a multi-profile study's document: (document, study.md lines).
Finish = Callable[[dict[str, Any]], tuple[dict[str, Any], str]]


@dataclass(frozen=True)
class FamilyRun:
    """The drawn profiles' files, in order, and what to add to the combined study."""

    paths: list[str]
    finish: Finish


def family_profiles(
    value: str | None, out: Path, foods: Path | None, backend: str
) -> FamilyRun | None:
    """For ``--sim-profile family:…``: each drawn profile written under ``out``; else None."""
    parsed = None if value is None else parse_family_option(value.strip())
    if parsed is None:
        return None
    source, count = parsed
    if backend.partition(":")[0] != "simulated":
        raise BiteaskInputError("--sim-profile", f"a family needs the simulator, not {backend!r}")
    family = load_family(load_catalog(foods), source)
    folder = check_output_dir(out, "--out") / PROFILES_FOLDER
    paths: list[str] = []
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for k in range(count):
            path = folder / f"family-{k}.toml"
            path.write_text(drawn_toml(family, k), encoding="utf-8")
            paths.append(str(path))
    except OSError as exc:
        raise BiteaskInputError(
            "--out", f"cannot write the drawn profiles to {exc.filename or folder} ({exc.strerror})"
        ) from None
    names = [f"family-{k}" for k in range(count)]
    seeds = {name: family_seed(family.name, k) for k, name in enumerate(names)}
    values = {name: draw_values(family, k) for k, name in enumerate(names)}

    def finish(combined: dict[str, Any]) -> tuple[dict[str, Any], str]:
        section = family_section(combined, family.name, family.where, seeds, values)
        return {**combined, "family": section}, family_markdown(section)

    return FamilyRun(paths, finish)


FamilyOption = Annotated[
    str, typer.Option(help="A built-in family (default) or a family TOML file.")
]
IndexOption = Annotated[int, typer.Option(help="Which profile of the family (0, 1, …).")]
ProfileOutOption = Annotated[
    Path | None, typer.Option(help="Write the profile here (default: print it).")
]


def simulator_profile(
    family: FamilyOption = DEFAULT_FAMILY,
    index: IndexOption = 0,
    out: ProfileOutOption = None,
    foods: FoodsOption = None,
) -> None:
    """Print (or write) profile INDEX of a simulator family as a profile TOML file."""

    def draw() -> str:
        return drawn_toml(load_family(load_catalog(foods), family), index)

    text = guard(draw)
    if out is None:
        typer.echo(text, nl=False)
        return
    guard(lambda: _write(out, text))
    console.print(f"wrote {out}")


def _write(out: Path, text: str) -> None:
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise BiteaskInputError(
            "--out", f"cannot write the profile to {out} ({exc.strerror})"
        ) from None


def register(app: typer.Typer) -> None:
    """Add the ``simulator-profile`` command to ``app``."""
    app.command("simulator-profile")(simulator_profile)


def main() -> None:
    """Run ``simulator-profile`` as its own program."""
    run_alone("simulator-profile", register)


if __name__ == "__main__":  # pragma: no cover
    main()
