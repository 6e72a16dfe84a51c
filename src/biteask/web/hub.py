"""The sessions a server runs: one SQLite log each in its folder, all in one event loop.

``DIR/<sid>.db`` is session ``sid``'s log (the live engine's
:class:`~biteask.live.log.SessionLog`), locked by this server while it runs
(``DIR/<sid>.db.lock``), so a second server on the same folder is refused
instead of asking the person twice. At start every session of the folder
that has not ended is resumed: the engine replays its log and shows the same
question again, so a restarted server loses nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.io.locking import FileLock
from biteask.live.operating import TARGET_RANGE, LiveOperating, asking_words, nudge
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.simulated import SimulatedRobot
from biteask.rules.runtime import RuleFault
from biteask.web.front import WebFrontEnd
from biteask.web.motion import PageGuardedRobot
from biteask.web.person import (
    SETTINGS_EVENT,
    PersonSettings,
    load_person,
    save_person,
    save_person_async,
)
from biteask.web.state_json import StateCache

SESSION_ID = re.compile(r"[a-z0-9][a-z0-9-]{0,39}")
#: The session settings a request may set when it opens a session (JSON API).
#: Seconds a STOP's answer waits for its cancel to go out: a robot out of reach must
#: not hold the person's press (the cancel goes on, and the settle loop keeps cancelling).
STOP_ANSWER_S = 1.0
OVERRIDABLE = ("rule_m1", "rule_m2", "epsilon_m1", "epsilon_m2", "seed", "outcome")


@dataclass
class LiveSession:
    """One running session: its engine, its page's front end, the guarded robot, the person."""

    sid: str
    engine: Session
    front: WebFrontEnd
    robot: PageGuardedRobot
    person: PersonSettings
    lock: FileLock
    task: asyncio.Task[None] | None = None
    reason: str | None = None
    #: The JSON API's state, encoded once per change (every client polls it).
    state_json: StateCache = field(default_factory=StateCache)

    def summary(self) -> dict[str, str]:
        """Its id, status and URLs (an entry of ``/api/sessions``; the state's first keys)."""
        return {
            "id": self.sid,
            "status": self.status,
            "url": f"/s/{self.sid}",
            "researcher_url": f"/s/{self.sid}/researcher",
        }

    async def set_person(self, settings: PersonSettings) -> None:
        """The person changed their settings: keep them with the session (once on disk).

        Awaited, as every commit on the loop: another meal's STOP never waits for it.
        """
        await save_person_async(self.engine.log, settings)
        self.person = settings

    async def kept_knob(self, op: LiveOperating) -> None:
        """A controller moved: the person's settings keep its state and target (next meal)."""
        await self.set_person(
            self.person.model_copy(
                update={
                    "operating": {**self.person.operating, op.scope: op.record()},
                    "asking": {**self.person.asking, op.scope: op.controller.target},
                }
            )
        )

    async def ask(self, direction: str) -> None:
        """ "Ask me less" (``less``) or "Ask me more" (``more``): each steered target a step on."""
        for op in self.engine.operating:
            target = nudge(op.controller.target, direction)
            if target != op.controller.target:
                await self.engine.set_target(op.scope, target)

    def asking_levels(self) -> list[dict[str, Any]]:
        """Each steered scope's target now, and in plain words (the settings page shows them)."""
        low, high = TARGET_RANGE
        return [
            {
                "scope": op.scope,
                "target": op.controller.target,
                "words": asking_words(op.scope, op.controller.target),
                "least": op.controller.target <= low,
                "most": op.controller.target >= high,
            }
            for op in self.engine.operating
        ]

    def auto_continue_wait(self) -> float | None:
        """Seconds a CONTINUE question waits for the person (None: forever), as set now."""
        return self.person.continue_s if self.person.auto_continue else None

    @property
    def status(self) -> str:
        """working, question, motion, unreachable or ended."""
        return self.front.screen.kind


#: Cancels still waiting for a robot out of reach (held here so none is dropped unrun).
_PENDING: set[asyncio.Future[None]] = set()


def _log_late_cancel(live: LiveSession, press: dict[str, Any], done: asyncio.Future[None]) -> None:
    """A STOP's cancel that outlasted its answer: log how it ended (never lose its error)."""
    if done.cancelled() or done.exception() is None:
        return
    with contextlib.suppress(Exception):  # the log may be closed by now (the meal ended)
        # A callback cannot wait: handed over, and a failed commit fails the meal's next append.
        live.engine.log.append_later(
            "stop_pressed", {**press, "cancel_failed": repr(done.exception())}
        )


@dataclass
class HubSettings:
    """What every new session of a server starts from, and how the page guards motion."""

    sources: SessionSources = field(default_factory=SessionSources)
    settings: SessionSettings = field(default_factory=SessionSettings)
    heartbeat_timeout: float = 4.0
    #: Seconds a simulated robot takes per attempt (so the page shows the motion and STOP).
    motion_seconds: float = 2.0


class SessionHub:
    """Every session in ``folder``: create, resume, look up, and stop them all at shutdown."""

    def __init__(self, folder: Path, settings: HubSettings) -> None:
        self.folder = folder
        self.settings = settings
        self.sessions: dict[str, LiveSession] = {}
        self.on_end: Callable[[LiveSession], None] | None = None
        #: Sessions being opened on a worker thread (:meth:`create`), by id.
        self._opening: dict[str, asyncio.Future[LiveSession]] = {}
        self._closed = False

    def path(self, sid: str) -> Path:
        """The log of session ``sid``."""
        return self.folder / f"{sid}.db"

    def get(self, sid: str) -> LiveSession:
        """The running session ``sid``, or KeyError."""
        return self.sessions[sid]

    def resume_all(self) -> list[str]:
        """Open every session of the folder (started by :meth:`start_all`); the unfinished ones.

        An ended meal is served too: its page says how it ended (a page that
        missed the end while the server was down finds it, not a 404).
        """
        resumed = []
        for db in sorted(self.folder.glob("*.db")):
            sid = db.stem
            if SESSION_ID.fullmatch(sid) is None or sid in self.sessions:
                continue
            live = self._open(sid, resume=True)
            self.sessions[sid] = live
            if live.engine.log.find("end") is None:
                resumed.append(sid)
        return resumed

    def unfinished(self) -> list[str]:
        """The sessions whose meal has not ended."""
        return [sid for sid, live in self.sessions.items() if live.engine.log.find("end") is None]

    def open_new(self, overrides: Mapping[str, Any] | None = None, dish: str | None = None) -> str:
        """Open a new session (the next free ``meal-N``), not yet started; its id."""
        sid = self._next_id()
        person = self._latest_person()
        self.sessions[sid] = self._open(
            sid, resume=False, overrides=overrides or {}, dish=dish, person=person
        )
        return sid

    async def create(
        self, overrides: Mapping[str, Any] | None = None, dish: str | None = None
    ) -> str:
        """Open a new session and start it (in the running event loop); its id.

        The opening runs on a worker thread: it fits the meal's rules, makes
        and fsyncs its log file and commits its first events (20–50 ms), and on
        the loop every other meal's STOP would wait it out. The session is
        registered when the thread is done, whatever becomes of this request.
        """
        sid = self._next_id()
        person = self._latest_person()  # other meals' logs: read here, on their thread
        front = WebFrontEnd()
        opening = asyncio.ensure_future(
            asyncio.to_thread(
                self._open,
                sid,
                resume=False,
                overrides=overrides or {},
                dish=dish,
                person=person,
                front=front,
            )
        )
        self._opening[sid] = opening
        opening.add_done_callback(lambda done: self._opened(sid, done))
        await asyncio.shield(opening)
        return sid

    def _opened(self, sid: str, opening: asyncio.Future[LiveSession]) -> None:
        """A session opened on a worker thread, handed to the loop: served, or closed if late."""
        del self._opening[sid]
        if opening.cancelled() or opening.exception() is not None:
            return  # the request that asked for it says why (nothing was made, or it is undone)
        live = opening.result()
        live.engine.log.adopt()  # from now its log is the loop's, like every other meal's
        if self._closed:
            self._close(live)
            return
        self.sessions[sid] = live
        self._start(live)

    def start_all(self) -> None:
        """Start every open session that is not running yet (in the running event loop)."""
        for live in self.sessions.values():
            if live.task is None:
                self._start(live)

    def _next_id(self) -> str:
        number = 1
        while (
            self.path(f"meal-{number}").exists()
            or f"meal-{number}" in self.sessions
            or f"meal-{number}" in self._opening
        ):
            number += 1
        return f"meal-{number}"

    def _open(
        self,
        sid: str,
        *,
        resume: bool,
        overrides: Mapping[str, Any] | None = None,
        dish: str | None = None,
        person: PersonSettings | None = None,
        front: WebFrontEnd | None = None,
    ) -> LiveSession:
        """Session ``sid``, opened; ``person``: the latest settings of the folder's meals.

        It reads no other session (their logs are the loop's), so it may run on a
        worker thread (:meth:`create`).
        """
        db = self.path(sid)
        lock = FileLock(
            db, "biteask serve", "session log", "Two servers would both move the robot."
        )
        lock.acquire()
        try:
            settings = replace(self.settings.settings, confirm_next=True, **(overrides or {}))
            sources = self.settings.sources
            if dish is not None:
                sources = replace(sources, dish=dish)
            front = front or WebFrontEnd()
            if person is not None and settings.targets:
                # The person's own targets (Ask me less / more) hold for the scopes steered.
                own = dict(person.asking)
                settings = replace(
                    settings, targets=tuple((s, own.get(s, t)) for s, t in settings.targets)
                )
            carried = None if person is None else person.operating
            engine = open_session(db, front, sources, settings, resume=resume, carried=carried)
            if person is not None:
                # The person's settings are theirs, not the meal's: the new meal keeps them.
                save_person(engine.log, person)
        except BaseException:
            lock.release()
            raise
        if isinstance(engine.robot, SimulatedRobot):
            engine.robot.latency = self.settings.motion_seconds
        robot = PageGuardedRobot(
            engine.robot, front, engine.log, self.settings.heartbeat_timeout, resumed=resume
        )
        engine.robot = robot
        live = LiveSession(sid, engine, front, robot, load_person(engine.log), lock)
        engine.on_knob = live.kept_knob
        # An answer's request waits for its commit: woken by it, not by polling the log.
        engine.on_answer = front.answer_committed
        front.auto_continue_s = live.auto_continue_wait
        # One guard window, the person's: no answer is taken and no motion starts in it.
        front.stop_guard_s = lambda: live.person.stop_guard_s
        robot.guard_s = lambda: live.person.stop_guard_s
        return live

    def _latest_person(self) -> PersonSettings | None:
        """The person's latest settings in this folder's sessions (None: never set)."""
        latest: tuple[float, PersonSettings] | None = None
        for live in self.sessions.values():
            event = live.engine.log.last(SETTINGS_EVENT)
            if event is not None and (latest is None or event.at > latest[0]):
                latest = (event.at, PersonSettings.model_validate(event.data))
        return None if latest is None else latest[1]

    def _start(self, live: LiveSession) -> None:
        live.task = asyncio.get_running_loop().create_task(self._run(live), name=live.sid)

    async def _run(self, live: LiveSession) -> None:
        try:
            live.reason = await live.engine.run()
            live.front.ended(live.front.screen.message or "The meal has ended.")
        except BiteaskInputError as exc:
            try:
                await live.engine.log.append_async("error", {"error": str(exc)})
            finally:
                # A log that cannot take the error either (a failed disk): the page still says it.
                live.front.ended(f"The session stopped: {exc}")
        except RuleFault as exc:
            # A bug in a rule, not the person's doing: the meal ends, what was answered is
            # kept, the log names the rule and its file, and the server goes on serving.
            await live.engine.log.append_async(
                "rule_fault", {"rule": exc.rule, "file": exc.file, "problem": exc.problem}
            )
            live.front.ended(
                "The session stopped: biteask could not decide what to do next. "
                "Nothing you answered is lost. Please tell the person who runs the robot."
            )
        if self.on_end is not None:
            self.on_end(live)

    async def stop(self, sid: str) -> dict[str, Any]:
        """STOP: cancel every goal of the session's robot, whatever the screen shows.

        The guard window starts first (memory only: from now no answer is taken
        for the person's ``stop_guard_s`` seconds), then the cancel goes out,
        and nothing is written to disk before it: the press's record is
        returned, for :meth:`log_stop` once the answer to STOP is sent. Nor
        does anything wait for another meal's commits: those are made on each
        log's own thread (:mod:`biteask.live.log_commits`), never on this loop.
        A cancel that fails is logged at once.
        """
        live = self.get(sid)
        pressed = time.perf_counter()
        live.front.stop_pressed()
        press: dict[str, Any] = {"screen": live.front.screen.kind}
        try:
            # Inline, not a task: the cancel goes out before the loop runs anything else.
            async with asyncio.timeout(STOP_ANSWER_S):
                await live.robot.cancel()
        except TimeoutError:
            # A robot out of reach: its cancel waits for the reconnect (the first thing
            # sent on it). The person's press is answered now; a cancel goes on waiting.
            press["cancel_pending"] = True
            pending = asyncio.ensure_future(live.robot.cancel())
            _PENDING.add(pending)
            pending.add_done_callback(_PENDING.discard)
            pending.add_done_callback(lambda done: _log_late_cancel(live, press, done))
            return press
        except BaseException as exc:
            await live.engine.log.append_async(
                "stop_pressed", {**press, "cancel_failed": repr(exc)}
            )
            raise
        # How long the cancel took to go out once the press was read (the log's own figure).
        press["cancel_ms"] = round((time.perf_counter() - pressed) * 1000, 3)
        # When the robot had it, by the wall clock a client on this machine shares: the
        # click-to-cancel figure (the simulated robot's cancel is this call itself).
        press["cancel_at"] = time.time()
        return press

    async def log_stop(self, sid: str, press: dict[str, Any]) -> None:
        """Write a STOP's record (from :meth:`stop`) to its session's log, if it is still open."""
        live = self.sessions.get(sid)
        if live is not None:
            # Awaited: the commit is the log's thread's, so no other meal waits for it.
            await live.engine.log.append_async("stop_pressed", press)

    async def close(self) -> None:
        """Stop every robot, end every task, close every log (the server is going down)."""
        self._closed = True
        for opening in list(self._opening.values()):
            # A meal being opened is closed once it is (by _opened, seeing _closed).
            with contextlib.suppress(Exception):
                await asyncio.shield(opening)
        for live in self.sessions.values():
            with contextlib.suppress(Exception):
                await live.robot.cancel()
            if live.task is not None:
                live.task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await live.task
            self._close(live)
        self.sessions.clear()

    @staticmethod
    def _close(live: LiveSession) -> None:
        live.engine.log.close()
        live.lock.release()
