"""The ``biteask session`` command: a meal in the terminal (registered by :func:`register`).

``biteask session --backend simulated --robot simulated --db meal.db`` runs
one meal with one person: questions with numbered answers (number keys and
Enter; ``s`` skips a food, ``d`` says the meal is done, ``q`` stops, once
confirmed with ``y``). Every
event is in ``meal.db`` before the next step; ``--resume`` continues a
session that was stopped or killed, at the same question. Replies are read
from stdin when it is not a terminal, so a script can drive a meal; when its
input ends, the log says ``input_ended`` and ``--resume`` goes on from there.

Exit codes: 0 the meal ended (finished, done or stopped) or its input ended, 2 bad input, 130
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
    AlphaOption,
    BackendOption,
    DishesOption,
    FoodsOption,
    MaxTimestepsOption,
    MemoryOption,
    ModulesOption,
    NBatchOption,
    ProfileOption,
    bad_rule,
    console,
    fail,
    guard,
    run_alone,
)
from biteask.cli.live_options import (
    DishOption,
    EpsilonM1Option,
    EpsilonM2Option,
    GammaOption,
    ImagesOption,
    LiveOperatingOption,
    MemoryFileOption,
    ModuleRuleOption,
    OutcomeOption,
    QuestionBudgetOption,
    RobotOption,
    RuleM1Option,
    RuleM2Option,
    SeedOption,
    TargetSrOption,
    meal_sources,
    settings_of,
)
from biteask.errors import BiteaskInputError
from biteask.io.locking import FileLock
from biteask.live.session import Session
from biteask.live.session_setup import live_scopes, open_session
from biteask.live.terminal import InputEnded, TerminalFrontEnd
from biteask.rules.runtime import RuleFault

EXIT_INTERRUPTED = 130
CameraOption = Annotated[
    bool,
    typer.Option(
        "--camera",
        help="Plate images from the robot's camera topic (--robot rosbridge:HOST:PORT and a"
        " model backend): a fresh frame per bite, saved in DB.frames/, until you say done.",
    ),
]


def session(
    db: Annotated[
        Path, typer.Option(help="The session's log (SQLite); must not exist unless --resume.")
    ],
    backend: BackendOption = "simulated",
    robot: RobotOption = "simulated",
    resume: Annotated[bool, typer.Option("--resume", help="Continue the session in --db.")] = False,
    dish: DishOption = None,
    dishes: DishesOption = None,
    foods: FoodsOption = None,
    images: ImagesOption = None,
    camera: CameraOption = False,
    rule_m1: RuleM1Option = "rule_2",
    rule_m2: RuleM2Option = "rule_2",
    rule: ModuleRuleOption = None,
    epsilon_m1: EpsilonM1Option = "0.4",
    epsilon_m2: EpsilonM2Option = "0.4",
    n_batch: NBatchOption = 10,
    max_timesteps: MaxTimestepsOption = 5,
    profile: ProfileOption = "mobility_limited",
    outcome: OutcomeOption = "robot",
    seed: SeedOption = 0,
    alpha: AlphaOption = "0.1",
    memory: MemoryOption = False,
    memory_file: MemoryFileOption = None,
    modules: ModulesOption = None,
    target_sr: TargetSrOption = None,
    operating: LiveOperatingOption = None,
    gamma: GammaOption = None,
    question_budget: QuestionBudgetOption = None,
) -> None:
    """Run a meal in the terminal: the robot asks, the person answers, every answer is kept."""
    options = dict(locals())

    def prepare() -> Session:
        sources = meal_sources(
            backend=backend,
            robot=robot,
            foods=foods,
            dishes=dishes,
            dish=dish,
            images=images,
            camera=camera,
            modules=modules,
        )
        settings = settings_of(options, live_scopes(sources))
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
    except RuleFault as exc:
        # A rule broke the contract mid-meal: what is answered is kept, the rule is named.
        bad_rule(exc)
    except InputEnded as exc:
        # Not the person's stop: the meal is unfinished, and --resume asks this question again.
        live.log.append("input_ended", {"question": exc.question})
        console.print(
            f"Input ended at question {escape(exc.question)}: nothing is lost; --resume continues."
        )
        reason = "input ended"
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
