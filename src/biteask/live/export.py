"""``biteask export``: a session log as a decision log, and the person's answers as labels.

**Decisions.** Each timestep of a session where every module decided gives
one line per module (two for m1 and m2, three with a ``--modules`` file's m3)
of the decision log (:class:`biteask.io.decision_log.DecisionRecord`),
mode ``end_to_end``, split ``live``, so ``biteask metrics`` reads them as
it reads ``reproduce``'s (``biteask report`` rebuilds Tables I and II, which
need the calibration sweep of the offline protocol, and refuses the split
``live`` with a one-line error). ``dish`` is
``SESSION/DISH`` (the log's file stem and the dish or image folder), so
several sessions exported together stay apart; ``item`` is the bite,
``clock`` the meal's timestep (the workload session).

**What "correct" means live.** A module is correct when its answer (the
first trial's top token, or the majority for batch rules) is the truth, and
the truth is, in this order: what the person answered to that module's
question; else (nobody asked, or the meal ended at that question) the dish's
ground truth (a session on dishes); else (a folder of images) the attempt's
outcome: a bite got counts an unasked module as right, a missed one as wrong.
Every decision of an ended meal is exported, the timestep it ended at too: when
nothing of the above says its truth (a folder of images, the meal stopped
before the outcome), its target is ``unknown`` and it counts as not correct. In
a meal that has not ended, such a timestep is not exported yet (``--resume``
may still say it), nor is a timestep without both modules' decisions.

**Labels.** Every answer the person gave to a food, action or "Did I get
it?" question is one JSON line (schema ``biteask.live-labels/1``): the image
(id, SHA-256, path), the bite and timestep, the module, what it was told
from upstream, the model's answer, the person's answer, how long they took
and how they answered. Later calibration can use them as labelled examples.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from biteask.errors import BiteaskInputError
from biteask.io.decision_log import DECISIONS_SCHEMA, DecisionRecord
from biteask.live.log import Event, SessionLog
from biteask.live.questions import MORE_FOODS, SOMETHING_ELSE, Control, food_page_id

LABELS_SCHEMA = "biteask.live-labels/1"
_QUESTION = re.compile(r"^bite-(\d+)/t-(\d+)/([a-z0-9]+)(/which)?(/page-\d+)?$")


@dataclass(frozen=True)
class ExportCounts:
    """What an export wrote: decision lines, label lines, sessions."""

    decisions: int
    labels: int
    sessions: int


@dataclass
class _Session:
    """One session's events, indexed by key."""

    name: str
    dish: str
    start: dict[str, Any]
    by_key: dict[str, Event]

    def data(self, key: str) -> dict[str, Any] | None:
        event = self.by_key.get(key)
        return None if event is None else event.data


def _load(path: Path) -> _Session:
    if not path.is_file():
        raise BiteaskInputError(str(path), "no such session log")
    log = SessionLog.open(path)
    try:
        events = log.events()
    finally:
        log.close()
    by_key = {e.key: e for e in events if e.key is not None}
    start = by_key.get("start")
    if start is None:
        raise BiteaskInputError(str(path), "the session never started (no start event)")
    first = by_key.get("bite-1/image")
    place = first.data.get("dish") if first is not None else None
    return _Session(path.stem, f"{path.stem}/{place or 'meal'}", start.data, by_key)


def _picked(session: _Session, qid: str) -> str | None:
    """The answer to ``qid``, following "More foods" through the pages of foods."""
    for shown in itertools.count(1):
        answer = session.data(f"{food_page_id(qid, shown)}/answer")
        if answer is None or answer["value"] in set(Control):
            return None
        if answer["value"] != MORE_FOODS:
            return str(answer["value"])
    raise AssertionError("unreachable")


def _person(session: _Session, base: str) -> str | None:
    """What the person answered to the question ``base`` (following "something else")."""
    value = _picked(session, base)
    if value == SOMETHING_ELSE:
        return _picked(session, f"{base}/which")
    return value


def _timestep_outcome(session: _Session, base: str) -> dict[str, Any] | None:
    """The outcome of the timestep ``base``: its last attempt's (earlier ones were stopped)."""
    for attempt in itertools.count(1):
        key = f"{base}/robot" if attempt == 1 else f"{base}/robot-{attempt}"
        outcome = session.data(f"{key}/outcome")
        if outcome is not None:
            return outcome
        if session.data(key) is None:
            return None
    raise AssertionError("unreachable")


#: The target of a decision of an ended meal whose truth nothing says (see the module's doc).
UNKNOWN_TRUTH = "unknown"


def _truth(session: _Session, decision: dict[str, Any], image: dict[str, Any]) -> str | None:
    base = f"bite-{decision['bite']}/t-{decision['timestep']}"
    if decision["queried"]:
        answered = _person(session, f"{base}/{decision['module']}")
        # The meal may have ended at this question (stop, done): the dish still knows.
        if answered is not None:
            return answered
    known = _dish_truth(decision["module"], image)
    if known is not None:
        return known
    outcome = _timestep_outcome(session, base)
    if outcome is None:
        # An ended meal keeps every decision; an unfinished one's last step may yet be said.
        return UNKNOWN_TRUTH if "end" in session.by_key else None
    # Nobody said the truth: a bite got shows the unasked module was right.
    answer = decision["answer"]
    return str(answer) if outcome["succeeded"] else f"not {answer}"


def _dish_truth(module: str, image: dict[str, Any]) -> str | None:
    """The truth of ``module`` the dish says (m1: the target; m2: its action; later: ``truths``)."""
    if module == "m1":
        found = image.get("target")
    elif module == "m2":
        found = image.get("target_action")
    else:
        found = (image.get("truths") or {}).get(module)
    return None if found is None else str(found)


def _pipeline(session: _Session) -> list[str]:
    """The session's modules, upstream first (a start event without them: m1 and m2)."""
    return list(session.start.get("modules", ["m1", "m2"]))


def _records(session: _Session) -> Iterator[DecisionRecord]:
    decisions = [e.data for e in session.by_key.values() if e.kind == "decision"]
    steps: dict[tuple[int, int], dict[str, dict[str, Any]]] = {}
    for data in decisions:
        steps.setdefault((data["bite"], data["timestep"]), {})[data["module"]] = data
    for (bite, _timestep), modules in sorted(steps.items()):
        image = session.data(f"bite-{bite}/image") or {}
        truths = {m: _truth(session, d, image) for m, d in modules.items()}
        pipeline = _pipeline(session)
        if set(modules) != set(pipeline) or any(t is None for t in truths.values()):
            continue
        for name in pipeline:
            data = modules[name]
            yield _record(session, data, image, str(truths[name]))


def _record(
    session: _Session, data: dict[str, Any], image: dict[str, Any], truth: str
) -> DecisionRecord:
    target = image.get("target") or _person(session, f"bite-{data['bite']}/t-{data['timestep']}/m1")
    return DecisionRecord.model_validate(
        {
            "schema": DECISIONS_SCHEMA,
            "module": data["module"],
            "rule": data["rule"],
            "epsilon": data["epsilon"],
            "split": "live",
            "mode": "end_to_end",
            "dish": session.dish,
            "item": data["bite"],
            "instance": f"{image.get('image_id', '')}#{target or 'unknown'}",
            "target": truth,
            "timestep": data["timestep"],
            "clock": data["clock"],
            "queried": data["queried"],
            "correct": data["answer"] == truth,
            "answer": data["answer"],
            "workload": data["workload"],
            "quantities": {k: float(v) for k, v in data["quantities"].items() if v is not None},
            "backend": session.start["backend"],
            "model": session.start["model"],
            "simulated": session.start["simulated"],
        }
    )


def _labels(session: _Session) -> Iterator[dict[str, Any]]:
    for event in session.by_key.values():
        if event.kind != "answer" or event.data["value"] in set(Control):
            continue
        if event.data["value"] in (SOMETHING_ELSE, MORE_FOODS):
            continue
        # Not answers about the food: "try again?", "ready?", "stopped: resume or back?".
        if event.data.get("kind") in ("retry", "continue", "stopped"):
            continue
        match = _QUESTION.match(str(event.data["question"]))
        if match is None:
            continue
        bite, timestep, about = int(match[1]), int(match[2]), match[3]
        base = f"bite-{bite}/t-{timestep}"
        image = session.data(f"bite-{bite}/image") or {}
        decision = session.data(f"{base}/{about}/decision") or {}
        model = session.data(f"{base}/{about}/model") or {}
        yield {
            "schema": LABELS_SCHEMA,
            "session": session.name,
            "question": event.data["question"],
            "kind": event.data.get("kind"),
            "module": about if about in _pipeline(session) else None,
            "bite": bite,
            "timestep": timestep,
            "image_id": image.get("image_id"),
            "image_sha256": image.get("sha256"),
            "image_path": image.get("path"),
            "upstream": model.get("upstream"),
            "model_answer": decision.get("answer"),
            "answer": event.data["value"],
            "latency_s": event.data["latency_s"],
            "modality": event.data["modality"],
        }


def export_sessions(paths: Sequence[Path], out: Path) -> ExportCounts:
    """Write ``decisions.jsonl`` and ``labels.jsonl`` of the sessions at ``paths`` into ``out``."""
    if not paths:
        raise BiteaskInputError("SESSION.db", "name at least one session log")
    sessions = [_load(path) for path in paths]
    names = [s.name for s in sessions]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise BiteaskInputError(
            "SESSION.db", f"two session logs are named {repeated[0]!r}; their bites would mix"
        )
    out.mkdir(parents=True, exist_ok=True)
    decisions = labels = 0
    with (out / "decisions.jsonl").open("w", encoding="utf-8") as handle:
        for session in sessions:
            for record in _records(session):
                handle.write(record.model_dump_json(by_alias=True) + "\n")
                decisions += 1
    with (out / "labels.jsonl").open("w", encoding="utf-8") as handle:
        for session in sessions:
            for line in _labels(session):
                handle.write(json.dumps(line, ensure_ascii=False) + "\n")
                labels += 1
    return ExportCounts(decisions, labels, len(sessions))
