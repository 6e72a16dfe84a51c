"""The ``biteask session`` command: a meal in the terminal (registered by :func:`register`).

``biteask session --backend simulated --robot simulated --db meal.db`` runs
one meal with one person: questions with numbered answers (number keys and
Enter; ``s`` skips a food, ``d`` says the meal is done, ``q`` stops). Every
event is in ``meal.db`` before the next step; ``--resume`` continues a
session that was stopped or killed, at the same question. Replies are read
from stdin when it is not a terminal, so a script can drive a meal.

Exit codes: 0 the meal ended (finished, done or stopped), 2 bad input, 130
interrupted (Ctrl-C; everything answered so far is kept).
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from biteask.cli.common import (
    BackendOption,
    DishesOption,
    FoodsOption,
    MaxTimestepsOption,
    NBatchOption,
    ProfileOption,
    console,
    fail,
    guard,
    run_alone,
)
from biteask.errors import BiteaskInputError
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.live.terminal import TerminalFrontEnd
from biteask.locking import FileLock

EXIT_INTERRUPTED = 130
CameraOption = Annotated[
    bool,
    typer.Option(
        "--camera",
        help="Plate images from the robot's camera topic (--robot rosbridge:HOST:PORT and a"
        " model backend): a fresh frame per bite, saved in DB.frames/, until you say done.",
    ),
]


def _epsilon(text: str | None, option: str) -> float | None:
    from biteask.errors import BiteaskInputError

    if text is None or text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise BiteaskInputError(option, f"{text!r} is not a number") from None


def session(
    db: Annotated[
        Path, typer.Option(help="The session's log (SQLite); must not exist unless --resume.")
    ],
    backend: BackendOption = "simulated",
    robot: Annotated[
        str, typer.Option(help="The robot: simulated (or rosbridge:HOST:PORT).")
    ] = "simulated",
    resume: Annotated[bool, typer.Option("--resume", help="Continue the session in --db.")] = False,
    dish: Annotated[
        str | None, typer.Option(help="The dish to eat (default: the first test dish).")
    ] = None,
    dishes: DishesOption = None,
    foods: FoodsOption = None,
    images: Annotated[
        Path | None, typer.Option(help="A folder of plate images, one bite each (a model backend).")
    ] = None,
    camera: CameraOption = False,
    rule_m1: Annotated[str, typer.Option("--rule-m1", help="m1's querying rule.")] = "rule_2",
    rule_m2: Annotated[str, typer.Option("--rule-m2", help="m2's querying rule.")] = "rule_2",
    epsilon_m1: Annotated[str | None, typer.Option("--epsilon-m1", help="m1's ε.")] = "0.4",
    epsilon_m2: Annotated[str | None, typer.Option("--epsilon-m2", help="m2's ε.")] = "0.4",
    n_batch: NBatchOption = 10,
    max_timesteps: MaxTimestepsOption = 5,
    profile: ProfileOption = "mobility_limited",
    outcome: Annotated[
        str, typer.Option(help="Who says whether a bite was got: robot or person.")
    ] = "robot",
    seed: Annotated[int, typer.Option(help="Seed of the simulator, the robot and the draws.")] = 0,
) -> None:
    """Run a meal in the terminal: the robot asks, the person answers, every answer is kept."""

    def prepare() -> Session:
        settings = SessionSettings(
            rule_m1=rule_m1,
            rule_m2=rule_m2,
            epsilon_m1=_epsilon(epsilon_m1, "--epsilon-m1"),
            epsilon_m2=_epsilon(epsilon_m2, "--epsilon-m2"),
            n_batch=n_batch,
            max_timesteps=max_timesteps,
            profile=profile,
            outcome=outcome,  # type: ignore[arg-type]
            seed=seed,
        )
        sources = SessionSources(
            backend=backend,
            robot=robot,
            foods=None if foods is None else str(foods),
            dishes=None if dishes is None else str(dishes),
            dish=dish,
            images=None if images is None else str(images),
            camera=camera,
        )
        front = TerminalFrontEnd(console, sys.stdin)
        return open_session(db, front, sources, settings, resume=resume)

    _run_locked(prepare, db)


def _run_locked(prepare: Callable[[], Session], db: Path) -> None:
    """Hold the log's lock, prepare the session, run the meal."""
    # One session per log: two processes resuming one meal would both ask the
    # person and both move the robot.
    lock = FileLock(
        db, "biteask session", "session log", "Two sessions on one log would both move the robot."
    )
    guard(lock.acquire)
    try:
        _run(guard(prepare), db)
    finally:
        lock.release()


def _run(live: Session, db: Path) -> None:
    """The meal, until it ends; Ctrl-C keeps everything answered (exit 130)."""
    try:
        reason = asyncio.run(live.run())
    except BiteaskInputError as exc:
        # A camera that sends nothing is bad input met mid-meal: one clear line, exit 2.
        fail(str(exc))
    except KeyboardInterrupt:
        console.print("\nInterrupted: everything answered so far is kept; --resume continues.")
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    finally:
        live.log.close()
    console.print(f"[dim]session {escape(str(db))}: {reason}[/]")


def register(app: typer.Typer) -> None:
    """Add ``biteask session`` to ``app``."""
    app.command(name="session")(session)


if __name__ == "__main__":  # pragma: no cover
    run_alone("session", register)
