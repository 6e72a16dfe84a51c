"""Load: 20 sessions on one ``biteask serve``, each answered through a whole meal at once.

Every session is opened through the JSON API and answered by its own client
(asyncio + httpx, one connection each, as one page per person), all at the
same time. Each client is a bounded loop: at most ``max_iterations`` rounds
and a deadline, after which it fails saying which session, after how many
rounds and what it last saw. A round sends a heartbeat (twice a second at
most), reads the state, and answers the question shown: mostly the robot's
guess, sometimes another choice, sometimes "something else" then a food;
sometimes it presses again at once with another value (a double press), which
the server must refuse (409) and never apply. Now and then it presses STOP
while the robot moves (and answers the "Stopped" question that may follow).

Then the server is stopped and each session's log is read: every accepted
answer is there exactly once, under its question id, with the value sent (0
lost, 0 misapplied); no answer is there that was not accepted; every STOP
is logged once; every meal ended. ``benchmarks/bench_serve_load.py`` runs
the same with more figures.

A second test kills the server (SIGKILL) twice mid-meal and restarts it on
the same folder; the clients wait it out. An answer sent as the server died
may or may not be in the log (no reply came back); every other check holds.
"""

from __future__ import annotations

import asyncio
import random
import statistics
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from biteask.live.log import SessionLog
from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
#: The server's options: every step asks, the simulated robot moves for 50 ms.
SERVE_ARGS = ("--rule-m1", "always", "--rule-m2", "always", "--motion-seconds", "0.05")
#: Seconds between a client's heartbeats (the server's timeout is 4 s).
BEAT_EVERY_S = 0.5
#: Seconds a client waits before reading the state again when no question is shown.
POLL_S = 0.02
#: The share of the motions a client sees that it stops (then answers Resume or Back).
STOP_SHARE = 0.1
#: Seconds a client waits when the server is away before it tries again.
OUTAGE_WAIT_S = 0.2
#: The value of "something else" on a food question.
SOMETHING_ELSE = "other"


@dataclass(frozen=True)
class Limits:
    """How far one client's loop may go before it fails."""

    max_iterations: int = 3000
    deadline_s: float = 120.0


@dataclass
class MealRun:
    """What one client sent and what the server said, for one session."""

    sid: str
    #: (question id, value) of every answer the server accepted (200), in order.
    accepted: list[tuple[str, str]] = field(default_factory=list)
    #: (question id, value, status) of every answer it refused.
    refused: list[tuple[str, str, int]] = field(default_factory=list)
    #: Milliseconds of each accepted answer's POST round trip.
    post_ms: list[float] = field(default_factory=list)
    #: Milliseconds from an answer sent to the next question read from the state.
    next_ms: list[float] = field(default_factory=list)
    #: How many answers were accepted, by the kind of question (label, action, …).
    kinds: Counter[str] = field(default_factory=Counter)
    #: STOPs sent during a motion (and accepted).
    stops: int = 0
    #: Milliseconds of each accepted STOP's POST round trip.
    stop_ms: list[float] = field(default_factory=list)
    #: time.time() just before each accepted STOP was sent (its click), in order.
    stop_sent: list[float] = field(default_factory=list)
    #: Answers refused because they came within the guard window after a STOP (423).
    held: int = 0
    #: Answers and STOPs sent when the server went away: applied or not, no one can say.
    uncertain: list[tuple[str, str]] = field(default_factory=list)
    uncertain_stops: int = 0
    #: Rounds that found no server (it was killed and is coming back).
    outages: int = 0
    #: The meal ended while the server was away: a restarted server does not serve an
    #: ended meal again (docs/web.md), so the client saw 404 and not "ended".
    ended_unseen: bool = False
    iterations: int = 0
    ended: bool = False
    #: perf_counter() when the client began and when it saw the meal end.
    began: float = 0.0
    finished: float = 0.0


@dataclass
class Audit:
    """The logs against what the clients were told (see :func:`audit`)."""

    answers: int = 0
    #: Events in the logs, all kinds (each one committed, and fsynced, before the next step).
    events: int = 0
    lost: list[str] = field(default_factory=list)
    misapplied: list[str] = field(default_factory=list)
    unaccepted: list[str] = field(default_factory=list)
    doubled: list[str] = field(default_factory=list)
    #: Sessions whose log holds another number of STOPs than were accepted.
    stops_unlogged: list[str] = field(default_factory=list)
    not_ended: list[str] = field(default_factory=list)


def choose(question: dict[str, Any], rng: random.Random) -> str:
    """The value to answer: the robot's guess (first) mostly, else another choice.

    On a food question "something else" is picked about one time in five (the
    next question then offers every food).
    """
    values = [str(choice["value"]) for choice in question["choices"]]
    others = [v for v in values[1:] if v != SOMETHING_ELSE]
    roll = rng.random()
    if SOMETHING_ELSE in values and roll < 0.2:
        return SOMETHING_ELSE
    if others and roll < 0.45:
        return rng.choice(others)
    return values[0]


def double_press(question: dict[str, Any], sent: str, rng: random.Random) -> str | None:
    """About one time in five, another value to press at once after ``sent``."""
    values = [str(choice["value"]) for choice in question["choices"]]
    other = [v for v in values if v != sent]
    return rng.choice(other) if other and rng.random() < 0.2 else None


class MealClient:
    """One session's client: heartbeat, read the state, answer, until the meal ends."""

    def __init__(
        self, client: httpx.AsyncClient, run: MealRun, csrf: str, seed: int, outages: bool = False
    ) -> None:
        self.client = client
        self.sid = run.sid
        self.headers = {"X-CSRF-Token": csrf}
        self.rng = random.Random(seed)
        #: What is sent and said, filled in as the meal goes (others may read it meanwhile).
        self.run = run
        #: Whether the server may go away (killed and restarted): wait for it, as a page does.
        self.outages = outages
        self.state: dict[str, Any] = {}
        self._last_beat = float("-inf")
        self._answered_at: float | None = None
        #: The share of the motions seen that this client stops.
        self.stop_share = STOP_SHARE
        #: Seconds between state reads while no question is shown.
        self.poll_s = POLL_S

    async def _beat(self) -> None:
        now = time.perf_counter()
        if now - self._last_beat < BEAT_EVERY_S:
            return
        response = await self.client.post(
            f"/api/sessions/{self.sid}/heartbeat", headers=self.headers
        )
        if self._gone(response):
            return
        assert response.status_code == 204, f"{self.sid}: heartbeat → {response.status_code}"
        self._last_beat = now

    def _gone(self, response: httpx.Response) -> bool:
        """Whether a restarted server no longer serves this meal (it ended meanwhile)."""
        if response.status_code == 404 and self.run.outages > 0:
            self.run.ended_unseen = True
        return self.run.ended_unseen

    async def _answer(self, question: dict[str, Any], value: str) -> int:
        started = time.perf_counter()
        try:
            response = await self.client.post(
                f"/api/sessions/{self.sid}/answer",
                json={"question": question["id"], "value": value},
                headers=self.headers,
            )
        except httpx.TransportError:
            self.run.uncertain.append((question["id"], value))
            raise
        if response.status_code == 200:
            self.run.accepted.append((question["id"], value))
            self.run.kinds[question["kind"]] += 1
            self.run.post_ms.append((time.perf_counter() - started) * 1000)
            self._answered_at = started
        elif response.status_code == 409:
            self.run.refused.append((question["id"], value, 409))
        elif response.status_code == 423:
            # Within the guard window after STOP: not taken; asked again once it has passed.
            self.run.held += 1
        else:
            raise AssertionError(f"{self.sid}: answer {value!r} → {response.status_code}")
        return response.status_code

    async def _stop(self) -> None:
        clicked = time.time()  # the wall clock: the server's cancel_at is on the same one
        started = time.perf_counter()
        try:
            response = await self.client.post(
                f"/api/sessions/{self.sid}/stop", headers=self.headers
            )
        except httpx.TransportError:
            self.run.uncertain_stops += 1
            raise
        assert response.status_code == 200, f"{self.sid}: stop → {response.status_code}"
        self.run.stop_ms.append((time.perf_counter() - started) * 1000)
        self.run.stop_sent.append(clicked)
        self.run.stops += 1

    async def meal(self, limits: Limits) -> MealRun:
        """Answer the session's questions until its meal ends (bounded: see :class:`Limits`)."""
        self.run.began = time.perf_counter()
        deadline = self.run.began + limits.deadline_s
        for iteration in range(1, limits.max_iterations + 1):
            self.run.iterations = iteration
            if time.perf_counter() > deadline:
                raise AssertionError(
                    f"{self.sid}: no end after {limits.deadline_s} s ({iteration} rounds); "
                    f"last state {self.state}"
                )
            try:
                if await self._round():
                    return self.run
            except httpx.TransportError:
                if not self.outages:
                    raise
                self.run.outages += 1
                self._last_beat = float("-inf")
                await asyncio.sleep(OUTAGE_WAIT_S)
        raise AssertionError(
            f"{self.sid}: no end after {limits.max_iterations} rounds; last state {self.state}"
        )

    async def _round(self) -> bool:
        """One round: heartbeat, read the state, answer what is shown; whether the meal ended."""
        await self._beat()
        response = await self.client.get(f"/api/sessions/{self.sid}")
        if self._gone(response):
            return True
        assert response.status_code == 200, f"{self.sid}: state → {response.status_code}"
        self.state = response.json()
        if self.state["status"] == "ended":
            self.run.ended, self.run.finished = True, time.perf_counter()
            return True
        if self.state["status"] == "motion" and self.rng.random() < self.stop_share:
            await self._stop()
        question = self.state["question"]
        if question is None:
            await asyncio.sleep(self.poll_s)
            return False
        if self.state.get("hold_s"):
            # After STOP no answer is taken for a while (the person's guard window): wait it out.
            await asyncio.sleep(self.state["hold_s"])
            return False
        if self._answered_at is not None:
            self.run.next_ms.append((time.perf_counter() - self._answered_at) * 1000)
            self._answered_at = None
        value = choose(question, self.rng)
        if await self._answer(question, value) == 200:
            again = double_press(question, value, self.rng)
            if again is not None:
                status = await self._answer(question, again)
                assert status == 409, f"{self.sid}: a double press was accepted"
        return False


async def open_sessions(base: str, count: int) -> list[tuple[str, str]]:
    """Open ``count`` sessions through the API; (id, CSRF token) of each."""
    opened = []
    async with httpx.AsyncClient(base_url=base, timeout=30.0) as client:
        api_csrf = (await client.get("/api/csrf")).json()["csrf"]
        for number in range(count):
            # Half the meals ask the person whether the bite was got (more kinds of question).
            body = {"seed": number, "outcome": "person" if number % 2 else "robot"}
            response = await client.post(
                "/api/sessions", json=body, headers={"X-CSRF-Token": api_csrf}
            )
            assert response.status_code == 201, response.text
            sid, csrf = response.json()["id"], response.json()["csrf"]
            # The shortest guard window after STOP (1 s): the clients stop often and wait it out.
            form = {"text_size": "125", "scan": "off", "stop_guard_s": "1", "csrf": csrf}
            saved = await client.post(f"/s/{sid}/settings", data=form)
            assert saved.status_code == 303, saved.text
            opened.append((sid, csrf))
    return opened


#: Something run alongside the meals, given the number of answers accepted so far.
Meanwhile = Callable[[Callable[[], int]], Awaitable[None]]


async def run_meals(
    base: str,
    count: int,
    limits: Limits,
    seed: int = 0,
    meanwhile: Meanwhile | None = None,
    stop_share: float = STOP_SHARE,
    poll_s: float = POLL_S,
) -> list[MealRun]:
    """Open ``count`` sessions and answer all their meals at the same time.

    ``meanwhile`` runs alongside (it kills and restarts the server, say); the
    clients then wait out the server's absences. ``stop_share``: the share of
    the motions a client sees that it stops; ``poll_s``: seconds between its
    state reads while no question is shown.
    """
    opened = await open_sessions(base, count)
    runs = [MealRun(sid) for sid, _ in opened]

    async def one(csrf: str, number: int) -> MealRun:
        pool = httpx.Limits(max_connections=1)
        async with httpx.AsyncClient(base_url=base, timeout=30.0, limits=pool) as client:
            meal = MealClient(client, runs[number], csrf, seed * 1000 + number, outages)
            meal.stop_share, meal.poll_s = stop_share, poll_s
            return await meal.meal(limits)

    outages = meanwhile is not None
    meals = asyncio.gather(*(one(csrf, n) for n, (_, csrf) in enumerate(opened)))
    if meanwhile is None:
        return list(await meals)
    done, _ = await asyncio.gather(meals, meanwhile(lambda: sum(len(r.accepted) for r in runs)))
    return list(done)


async def wait_for_answers(answered: Callable[[], int], target: int, timeout: float) -> None:
    """Until ``target`` answers were accepted (bounded: fails after ``timeout`` seconds)."""
    deadline = time.perf_counter() + timeout
    while answered() < target:
        assert time.perf_counter() < deadline, f"{answered()} answers after {timeout} s"
        await asyncio.sleep(0.02)


def audit(folder: Path, runs: list[MealRun]) -> Audit:
    """Each session's log against its client's record (read after the server stopped)."""
    result = Audit()
    for run in runs:
        with SessionLog.open(folder / f"{run.sid}.db") as log:
            logged = [(e.data["question"], e.data["value"]) for e in log.events("answer")]
            ended = log.find("end")
            stops = len(log.events("stop_pressed"))
            result.events += len(log.events())
        result.answers += len(run.accepted)
        _audit_answers(run, logged, result)
        if not run.stops <= stops <= run.stops + run.uncertain_stops:
            result.stops_unlogged.append(f"{run.sid}: {run.stops} sent, {stops} logged")
        # Nobody pressed stop or done: each meal ends by finishing its plate.
        seen = run.ended or run.ended_unseen
        if ended is None or ended.data["reason"] != "finished" or not seen:
            result.not_ended.append(run.sid)
    return result


def _audit_answers(run: MealRun, logged: list[tuple[str, str]], result: Audit) -> None:
    """Every accepted answer logged once as sent; none logged that was not sent."""
    values = dict(logged)
    for qid, value in run.accepted:
        if qid not in values:
            result.lost.append(f"{run.sid} {qid}")
        elif values[qid] != value:
            result.misapplied.append(f"{run.sid} {qid}: sent {value!r}, log {values[qid]!r}")
    # An answer sent as the server was killed may or may not have been applied; only those.
    sent = set(run.accepted) | set(run.uncertain)
    result.unaccepted += [f"{run.sid} {q} {v!r}" for q, v in logged if (q, v) not in sent]
    counts = Counter(qid for qid, _ in logged)
    result.doubled += [f"{run.sid} {qid}" for qid, n in counts.items() if n > 1]


def percentile(values: list[float], share: float) -> float:
    """The ``share`` quantile of ``values`` (nearest rank).

    >>> percentile([1.0, 2.0, 3.0, 4.0], 0.5), percentile([1.0, 2.0, 3.0, 4.0], 0.95)
    (2.0, 4.0)
    """
    ranked = sorted(values)
    index = max(0, min(len(ranked) - 1, round(share * len(ranked) + 0.5) - 1))
    return ranked[index]


def test_twenty_meals_at_once_lose_and_misapply_no_answer(tmp_path: Path) -> None:
    server = ServeProcess.start(tmp_path, *SERVE_ARGS)
    try:
        started = time.perf_counter()
        runs = asyncio.run(run_meals(server.base, 20, Limits(deadline_s=90.0)))
        wall = time.perf_counter() - started
    finally:
        code = server.stop()
    assert code == 130  # Ctrl-C: the robots stopped and the logs closed (serve's docstring)
    found = audit(tmp_path, runs)
    assert len(runs) == 20 and all(run.ended for run in runs)
    assert found.lost == [] and found.misapplied == [] and found.doubled == []
    assert found.unaccepted == [] and found.not_ended == [] and found.stops_unlogged == []
    # Every meal asks at least m1 and m2 for each bite, so well over 20 x 2 answers.
    assert found.answers > 40
    # The double presses were all refused, and some were sent (the seed makes ~20%).
    assert all(status == 409 for run in runs for *_, status in run.refused)
    assert sum(len(run.refused) for run in runs) > 0
    # The meals ran at the same time: the last to begin began before the first ended.
    assert max(run.began for run in runs) < min(run.finished for run in runs)
    # The answers varied: "something else" then a food, another action, "did I get it?".
    kinds = sum((run.kinds for run in runs), Counter[str]())
    assert {"label", "action", "confirm", "continue"} <= set(kinds), kinds
    assert any(qid.endswith("/which") for run in runs for qid, _ in run.accepted)
    # Served together, not one after another: the whole took far less than the meals' own
    # times added up (a ratio, so a busy machine slowing every meal alike does not fail it).
    one_by_one = sum(run.finished - run.began for run in runs)
    assert wall < one_by_one / 4, f"20 meals took {wall:.1f} s, {one_by_one:.1f} s added up"
    assert statistics.median(p for run in runs for p in run.post_ms) < 1000


def test_meals_answered_through_server_kills_lose_and_misapply_no_answer(tmp_path: Path) -> None:
    server = ServeProcess.start(tmp_path, *SERVE_ARGS)
    kills = 0

    async def kill_twice(answered: Callable[[], int]) -> None:
        nonlocal kills
        # 8 meals of some 40 answers each: after 40 and 120 answers, every meal is mid-way.
        for target in (40, 120):
            await wait_for_answers(answered, target, timeout=60.0)
            await asyncio.to_thread(server.kill)  # a power cut, mid-meal
            kills += 1
            await asyncio.to_thread(server.restart)

    try:
        runs = asyncio.run(run_meals(server.base, 8, Limits(deadline_s=90.0), 1, kill_twice))
    finally:
        server.stop()
    found = audit(tmp_path, runs)
    assert kills == 2 and all(run.ended or run.ended_unseen for run in runs)
    assert sum(run.outages for run in runs) > 0  # the clients did find the server gone
    assert found.lost == [] and found.misapplied == [] and found.doubled == []
    assert found.unaccepted == [] and found.not_ended == [] and found.stops_unlogged == []
