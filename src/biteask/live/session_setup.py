"""Getting a session ready: its rules fitted, its bites, and the engine built from a log.

**Fitting the rules.** A rule that learns from calibration data (Rules 1a
and 1b learn the confidence intervals) is fitted, before the meal, on one
calibration run of the session's backend on the calibration dishes (the
built-in ones, or ``--dishes``), exactly as ``biteask reproduce`` builds its
calibration set (Section II-A), with the session's seed (a rule with
``fit_bite``, the joint conformal and which-module rules, on both modules'
data; the conformal rules at the session's ``alpha``). A rule that learns
nothing (the baseline, always, Rule 2) costs no calibration call. A resumed
session fits again from the same seed and dishes; with the simulated
backend that gives the same rules.

**A pipeline from a file** (``--modules FILE``, :mod:`biteask.formats.modules`)
runs its modules in order at each bite; m1 takes ``--rule-m1``, and m2 and
every later module take ``--rule-m2`` and its ε, unless ``--rule MODULE=NAME``
gives a module its own rule (at ``--epsilon-m2``'s ε). What a live meal cannot
run is refused before the log is made (:func:`check_live_pipeline`).

**A target** (``--target-sr``, :mod:`biteask.live.operating`) is checked before
the log is made too; its scope's rule is built and fitted once per rung of its
knob's ladder (on the same calibration run) and wrapped as one steered rule,
and a new log starts with each controller's ``knob_start`` event.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biteask.backends.base import Backend, action_vocabulary, label_vocabulary
from biteask.backends.registry import BackendOptions, build_backend
from biteask.calibration import CalibrationData
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog, load_catalog, load_dishes, split_dishes
from biteask.formats.modules import load_modules
from biteask.live.camera import Camera, CameraBites, frames_folder
from biteask.live.log import SessionLog
from biteask.live.memory import LiveMemory
from biteask.live.operating import (
    END_TO_END,
    LiveOperating,
    OperatingPlan,
    plan_operating,
    rung_rules,
    start_events,
    steer_rules,
)
from biteask.live.questions import Control
from biteask.live.session import FrontEnd, Session
from biteask.live.session_data import Bite, SessionSettings, dish_bites, folder_bites
from biteask.protocol.calibrate import build_calibration
from biteask.protocol.chunks import module_calibration
from biteask.protocol.collection import pipeline_vocabularies
from biteask.robot.execution import execution_of
from biteask.robot.execution_trials import draw_execution_trials
from biteask.robot.registry import build_robot
from biteask.rules import Rule, build_rule, resolve_rule
from biteask.rules.base import tags_of
from biteask.rules.conformal import AlphaSchedule
from biteask.spec import M1, M2, MODULES, Module
from biteask.workload import INITIAL_WORKLOAD, DecayingWorkload


def _needs_fit(rule: Rule) -> bool:
    # A rule that does not override Rule.fit learns nothing from calibration;
    # one with fit_bite (the joint and which-module rules) is fitted on the bite.
    return tags_of(rule).fits_bite or type(rule).fit is not Rule.fit


def _fit(rule: Rule, data: CalibrationData, module: Module) -> Rule:
    """``rule`` fitted: on the whole bite's calibration when tagged ``fits_bite``, else on
    ``module``'s (as ``biteask reproduce`` fits them)."""
    if tags_of(rule).fits_bite:
        bite_rule: Any = rule
        return bite_rule.fit_bite(data, module)  # type: ignore[no-any-return]
    return rule.fit(module_calibration(data, module))


def build_rules(
    settings: SessionSettings, modules: tuple[Module, ...] = MODULES
) -> dict[str, Rule]:
    """The rule of each module, unfitted (a bad name or ε is an error naming its option).

    m1 takes ``--rule-m1``; m2 and every module after it ``--rule-m2`` (each its own copy),
    unless ``--rule MODULE=NAME`` names the module's own (``settings.rules``).
    """
    names = [module.name for module in modules]
    for named, _ in settings.rules:
        if named not in names:
            raise BiteaskInputError(
                "--rule",
                f"{named!r} is not a module of the pipeline; expected one of {', '.join(names)}",
            )
    rules: dict[str, Rule] = {}
    for module in modules:
        first = module is M1
        name, option = settings.rule_of(module.name, first)
        epsilon = settings.epsilon_m1 if first else settings.epsilon_m2
        eps_option = "--epsilon-m1" if first else "--epsilon-m2"
        cls = resolve_rule(name, option)
        if tags_of(cls).reference:
            raise BiteaskInputError(
                option,
                f"{cls.name} is a reference for studies (it asks at random or from the "
                "truth), not for use with a person",
            )
        if tags_of(cls).plans_bite and modules != MODULES:
            # The which-module rules plan a bite of the paper's m1 and m2 by enumeration.
            raise BiteaskInputError(
                option, f"{cls.name} plans a bite of m1 and m2 only; it cannot run --modules"
            )
        if tags_of(cls).takes_epsilon and epsilon is None:
            raise BiteaskInputError(eps_option, f"{cls.name} needs epsilon")
        try:
            # ε is for rules that take it; a rule with its own knob runs at its default.
            value = epsilon if tags_of(cls).takes_epsilon else None
            rules[module.name] = build_rule(cls, value, AlphaSchedule(settings.alpha))
        except ValueError as exc:
            raise BiteaskInputError(eps_option, str(exc)) from None
    return rules


def fit_rules(
    rules: Mapping[str, Rule],
    backend: Backend,
    dishes: Sequence[Dish],
    catalog: FoodCatalog,
    seed: int,
    modules: tuple[Module, ...] = MODULES,
    module_of: Mapping[str, str] | None = None,
) -> dict[str, Rule]:
    """Fit the rules that learn, on one calibration run of ``backend`` on the calibration dishes.

    ``rules`` is keyed by module name, or by any key ``module_of`` maps to one
    (a steered module's rungs).
    """
    if not any(_needs_fit(rule) for rule in rules.values()):
        return dict(rules)
    images = [image for dish in split_dishes(dishes, "calibration") for image in dish.images]
    if not images:
        raise BiteaskInputError("--dishes", "the rules need calibration dishes; none is listed")
    labels, actions = label_vocabulary(catalog), action_vocabulary(catalog)
    data = build_calibration(
        backend,
        images,
        np.random.default_rng(seed),
        labels,
        actions,
        modules=modules,
        vocabularies=pipeline_vocabularies(modules, catalog, labels, actions),
    )
    table = execution_of(backend)
    if table is not None:
        # The robot's own calibration, as an offline run of the same profile and seed
        # makes it (robot/execution_trials.py): a bite rule blames the robot too.
        data = data.with_executions(draw_execution_trials(table, catalog, seed))
    named = {module.name: module for module in modules}
    of = module_of or {}
    return {
        name: _fit(rule, data, named[of.get(name, name)]) if _needs_fit(rule) else rule
        for name, rule in rules.items()
    }


def _fitted_rules(
    rules: Mapping[str, Rule],
    plans: Sequence[OperatingPlan],
    settings: SessionSettings,
    fit: Callable[[Mapping[str, Rule], Mapping[str, str]], dict[str, Rule]],
    carried: Mapping[str, Mapping[str, Any]] | None,
) -> tuple[dict[str, Rule], tuple[LiveOperating, ...], dict[str, str]]:
    """The meal's rules fitted, a steered module's as one rule of its fitted rungs."""
    rungs = rung_rules(plans, settings.alpha)
    flat: dict[str, Rule] = dict(rules)
    module_of: dict[str, str] = {}
    for module, per_rung in rungs.items():
        for k, rule in enumerate(per_rung):
            flat[f"{module}#{k}"] = rule
            module_of[f"{module}#{k}"] = module
    fitted = fit(flat, module_of)
    own = {name: fitted[name] for name in rules}
    fitted_rungs = {m: [fitted[f"{m}#{k}"] for k in range(len(r))] for m, r in rungs.items()}
    return steer_rules(plans, own, fitted_rungs, settings.gamma, carried)


def meal_bites(dishes: Sequence[Dish], dish: str | None, images: Path | None) -> tuple[Bite, ...]:
    """The meal's bites: a folder of plate images, or one dish (default: the first test dish)."""
    if images is not None:
        return folder_bites(images)
    if dish is None:
        tests = split_dishes(dishes, "test") or tuple(dishes)
        if not tests:
            raise BiteaskInputError("--dishes", "no dish to eat")
        return dish_bites(tests[0].images)
    for candidate in dishes:
        if candidate.name == dish:
            return dish_bites(candidate.images)
    known = ", ".join(d.name for d in dishes)
    raise BiteaskInputError("--dish", f"no dish {dish!r}; the dishes are {known}")


@dataclass(frozen=True)
class SessionSources:
    """Where a meal's parts come from: the backend and robot specs and the plate's files."""

    backend: str = "simulated"
    robot: str = "simulated"
    foods: str | None = None
    dishes: str | None = None
    dish: str | None = None
    images: str | None = None
    camera: bool = False
    #: A ``biteask.modules/1`` file (None: the paper's m1 and m2).
    modules: str | None = None

    def as_dict(self) -> dict[str, str | None]:
        """The sources as the log's meta keeps them (a meal of m1 and m2 as it always did)."""
        data = asdict(self)
        if self.modules is None:
            del data["modules"]
        return data


def check_live_pipeline(
    modules: tuple[Module, ...], catalog: FoodCatalog, where: str
) -> tuple[Module, ...]:
    """``modules`` if a live meal can run them; else a :class:`BiteaskInputError` at ``where``.

    The robot acts on a food and an action, so the second module must be m2
    (m1 alone names the food but no action to take it with). A person answers
    a module's question by choosing one of its answers, so no answer may be a
    word the session keeps for the person's controls (stop, skip, done).
    """
    if len(modules) < 2 or modules[1] is not M2:
        second = modules[1].name if len(modules) > 1 else "nothing"
        raise BiteaskInputError(
            where,
            f"field `modules`: a live meal needs m2 (the action the robot takes) second, "
            f"after m1; this file has {second}",
        )
    controls = {c.value for c in Control}
    for k, module in enumerate(modules[2:], start=2):
        clash = sorted(controls.intersection(module.space(catalog)))
        if clash:
            raise BiteaskInputError(
                where,
                f"field `modules.{k}.answers`: {clash[0]!r} is a word the person says to "
                "stop, skip or end the meal; it cannot be asked live",
            )
    return modules


def live_modules(sources: SessionSources, catalog: FoodCatalog | None = None) -> tuple[Module, ...]:
    """The meal's pipeline: the ``--modules`` file's, checked for a live meal, or m1 and m2."""
    if sources.modules is None:
        return MODULES
    catalog = catalog or load_catalog(_path(sources.foods))
    modules = load_modules(sources.modules, catalog)
    return check_live_pipeline(modules, catalog, sources.modules)


def live_scopes(sources: SessionSources) -> tuple[str, ...]:
    """The scopes ``--target-sr`` may name for this meal: its modules, and ``end_to_end``."""
    return (*(module.name for module in live_modules(sources)), END_TO_END)


def _check_backend_asks(backend: Backend, modules: tuple[Module, ...]) -> None:
    """A backend with prompts (openai) refuses now a module it cannot ask, not mid-meal."""
    # Built the prompt of each later module offline: no request is sent.
    prompt_of = getattr(backend, "prompt_template_sha256", None)
    if prompt_of is not None:
        for module in modules[2:]:
            prompt_of(module)


def _path(text: str | None) -> Path | None:
    return None if text is None else Path(text)


def open_session(
    db: Path,
    front: FrontEnd,
    sources: SessionSources | None = None,
    settings: SessionSettings | None = None,
    *,
    resume: bool = False,
    carried: Mapping[str, Mapping[str, Any]] | None = None,
) -> Session:
    """A new session in ``db`` (which must not exist), or, with ``resume``, the one it holds.

    A resumed session takes its sources and settings from the log (those
    given here are ignored), so it goes on exactly as it began, and its
    steered rules from the log's last controller state. ``carried`` (a new
    session only): per steered scope, the controller an earlier meal of the
    person left (:meth:`~biteask.live.operating.LiveOperating.record`).
    """
    log: SessionLog | None = None
    if resume:
        if not db.is_file():
            raise BiteaskInputError("--db", f"no session {db} to resume")
        log = SessionLog.open(db)
        sources = SessionSources(**log.meta["sources"])
        settings = SessionSettings.from_dict(log.meta["settings"])
    elif db.exists():
        raise BiteaskInputError("--db", f"{db} exists; pass --resume to continue that session")
    sources = sources or SessionSources()
    settings = (settings or SessionSettings()).check()
    parts = _build_parts(sources, settings, frames_folder(db), None if resume else carried)
    origin = parts.pop("origin")
    if log is None:
        log = SessionLog.create(db, {"sources": sources.as_dict(), "settings": settings.as_dict()})
        start_events(log, parts["operating"], origin)
    return Session(log=log, front=front, settings=settings, **parts)


def _build_parts(
    sources: SessionSources,
    settings: SessionSettings,
    frames: Path,
    carried: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Everything a session is built of, checked before a log file is made."""
    if settings.profile not in INITIAL_WORKLOAD:
        raise BiteaskInputError(
            "--profile",
            f"unknown profile {settings.profile!r}; expected one of {', '.join(INITIAL_WORKLOAD)}",
        )
    catalog = load_catalog(_path(sources.foods))
    modules = live_modules(sources, catalog)
    rules = build_rules(settings, modules)
    plans = plan_operating(settings, modules, rules)
    backend, brought = build_backend(sources.backend, BackendOptions(catalog, settings.seed))
    dishes = brought if brought is not None else load_dishes(catalog, _path(sources.dishes))
    _check_backend_asks(backend, modules)
    for option, given in (("--images", sources.images is not None), ("--camera", sources.camera)):
        if given and backend.simulated:
            raise BiteaskInputError(
                option, "the simulator answers only about its dishes; name a model backend"
            )
    # The simulator's execution table (if its profile has one) drives the simulated robot too.
    robot = build_robot(sources.robot, seed=settings.seed, execution=execution_of(backend))
    bites: tuple[Bite, ...] | CameraBites
    if sources.camera:
        if sources.images is not None:
            raise BiteaskInputError("--camera", "take the plate images from --images or --camera")
        if not isinstance(robot, Camera):
            raise BiteaskInputError("--camera", "the camera needs --robot rosbridge:HOST:PORT")
        bites = CameraBites(robot, frames)
    else:
        bites = meal_bites(dishes, sources.dish, _path(sources.images))

    def fit(flat: Mapping[str, Rule], module_of: Mapping[str, str]) -> dict[str, Rule]:
        return fit_rules(flat, backend, dishes, catalog, settings.seed, modules, module_of)

    fitted, operating, origin = _fitted_rules(rules, plans, settings, fit, carried)
    return {
        "backend": backend,
        "robot": robot,
        "bites": bites,
        "rules": fitted,
        "operating": operating,
        "origin": origin,
        "modules": modules,
        "catalog": catalog,
        "workload": DecayingWorkload.for_profile(settings.profile),  # type: ignore[arg-type]
        "memory": _memory(settings),
    }


def _memory(settings: SessionSettings) -> LiveMemory | None:
    """The session's memory of answers: none, this meal's, or also the file's."""
    if not (settings.memory or settings.memory_file is not None):
        return None
    return LiveMemory(_path(settings.memory_file))
