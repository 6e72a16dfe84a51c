"""What the templates are given: the screen of a session as plain data.

:func:`screen_view` turns a :class:`~biteask.web.front.Screen` and the
session's log into the ``screen`` context of ``screen.html`` (its keys are
listed in :class:`ScreenView`); :func:`researcher_rows` turns the log's
decisions into the rows of the researcher's table. Nothing here decides
anything: it only says in words and numbers what the engine did.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, TypedDict

from biteask.live.log import SessionLog
from biteask.live.questions import (
    CONTROL_KEYS,
    MORE_FOODS,
    SOMETHING_ELSE,
    UNREACHABLE_TEXT,
    Question,
    QuestionKind,
    food_page_id,
    place_on_plate,
)
from biteask.web.front import Screen

#: The icon of a choice, by its value (an action's own name, yes/no, …); food otherwise.
_CHOICE_ICONS = {
    "yes": "yes",
    "no": "no",
    "skewer": "skewer",
    "scoop": "scoop",
    "twirl": "twirl",
    "other": "other",
    "retry": "retry",
    "resume": "resume",
    "back": "back",
    "continue": "continue",
}
_CONTROL_ICONS = {"skip": "skip", "done": "done", "stop": "stop"}
#: The motion screen's words while a goal may still be active (a dropped link, a restart).
MAY_MOVE = "The robot may still be moving. I am stopping it."
#: The unreachable screen's words under its heading, and its end-meal button (the ``q`` control).
UNREACHABLE_HELP = "STOP still works here. You can end the meal."
UNREACHABLE_BARE_HELP = "STOP still works here."
END_MEAL = "End the meal"


@dataclass(frozen=True)
class PlateView:
    """The plate of a screen: a photo, or a drawing of its items (circles in a 0..100 box).

    A class, not a dict: a template's ``plate.items`` must be these items, not ``dict.items``.
    """

    image_url: str | None
    alt: str
    where: str
    items: list[dict[str, Any]]


class ScreenView(TypedDict):
    """The ``screen`` context of ``screen.html`` (see the web contract in docs/web.md)."""

    kind: str
    version: int
    message: str | None
    speak: str
    question: dict[str, Any] | None
    plate: PlateView | None
    motion: dict[str, str] | None
    unreachable: dict[str, str] | None
    ended: dict[str, str] | None


def _choice_icon(question: Question, number: int, value: str) -> str:
    """A choice's icon: its own (an action, yes, no, …); on "Is this the …?", yes, then foods."""
    if value in _CHOICE_ICONS:
        return _CHOICE_ICONS[value]
    if question.kind is QuestionKind.LABEL:
        # The robot's guess reads "Yes, it is the …" ("Which food is it?" has no guess).
        return "yes" if question.choices[number - 1].text.startswith("Yes") else "food"
    return "continue"


def question_view(question: Question, auto_continue_s: float | None) -> dict[str, Any]:
    """A question as the template shows it: numbered choices with icons, then the controls."""
    choices = [
        {
            "number": number,
            "text": choice.text,
            "value": choice.value,
            "icon": _choice_icon(question, number, choice.value),
        }
        for number, choice in enumerate(question.choices, start=1)
    ]
    controls = [
        {
            "key": key,
            "value": CONTROL_KEYS[key][0].value,
            "text": CONTROL_KEYS[key][1],
            "icon": _CONTROL_ICONS[CONTROL_KEYS[key][0].value],
        }
        for key in question.controls
    ]
    return {
        "id": question.id,
        "kind": question.kind.value,
        "text": question.text,
        "choices": choices,
        "controls": controls,
        "auto_continue_s": auto_continue_s,
    }


def plate_view(log: SessionLog, sid: str, bite: int | None) -> PlateView | None:
    """The bite's plate: its photo (when it has one) or a drawing with the item ringed."""
    if bite is None:
        return None
    image = log.find(f"bite-{bite}/image")
    if image is None:
        return None
    data = image.data
    if data.get("path"):
        return PlateView(
            image_url=f"/s/{sid}/image/{bite}",
            alt="The plate, as the robot's camera sees it.",
            where="The robot is looking at one item on this plate.",
            items=[],
        )
    plate = list(data.get("plate") or [])
    target = plate.index(data["target"]) if data.get("target") in plate else 0
    count = max(len(plate), 1)
    items = []
    for index in range(count):
        angle = 2 * math.pi * index / count
        # One item sits in the middle; more go round the plate, the first at the top.
        radius = 0.0 if count == 1 else 28.0
        items.append(
            {
                "cx": round(50 + radius * math.sin(angle), 1),
                "cy": round(50 - radius * math.cos(angle), 1),
                "r": 12 if count <= 4 else 9,
                "target": index == target,
            }
        )
    where = f"the ringed item, {place_on_plate(plate or [''], plate[target] if plate else '')}"
    return PlateView(
        image_url=None,
        alt=f"A drawing of the plate: {count} items, {where}.",
        where=f"The robot means {where} of the plate.",
        items=items,
    )


def screen_view(screen: Screen, log: SessionLog, sid: str) -> ScreenView:
    """The ``screen`` context of ``screen.html`` for ``screen``."""
    question = (
        question_view(screen.question, screen.auto_continue_s)
        if screen.kind in ("question", "unreachable") and screen.question is not None
        else None
    )
    unreachable = None
    if screen.kind == "unreachable":
        # Without the question (before it, or once the meal has ended) only STOP answers.
        unreachable = {
            "text": UNREACHABLE_TEXT,
            "help": UNREACHABLE_HELP if question is not None else UNREACHABLE_BARE_HELP,
        }
        for control in question["controls"] if question is not None else []:
            if control["value"] == "stop":  # here "Stop now" means the meal: say so
                control["text"] = END_MEAL
    motion = None
    if screen.kind == "motion" and screen.motion is not None:
        food, action = screen.motion
        motion = {"food": food, "action": action, "text": f"I am going to {action} the {food}."}
        if screen.may_move:
            motion["note"] = MAY_MOVE
    ended = {"text": screen.message or "The meal has ended."} if screen.kind == "ended" else None
    # The end's words are its heading: not said a second time above it.
    message = None if ended is not None and screen.message == ended["text"] else screen.message
    return {
        "kind": screen.kind,
        "version": screen.version,
        "message": message,
        "speak": _speak(message, question, motion, ended)
        or (f"{UNREACHABLE_TEXT} Press STOP to stop." if unreachable else ""),
        "question": question,
        "plate": plate_view(log, sid, screen.bite)
        if screen.kind in ("question", "motion")
        else None,
        "motion": motion,
        "unreachable": unreachable,
        "ended": ended,
    }


def _speak(
    message: str | None,
    question: dict[str, Any] | None,
    motion: dict[str, str] | None,
    ended: dict[str, str] | None,
) -> str:
    """What the live region says (and speech speaks): an outcome, a question, the motion, the end.

    Only those: a screen between them ("One moment") says nothing, so the person
    hears each question and each outcome once and nothing else.
    """
    if question is not None and question["kind"] == QuestionKind.UNREACHABLE.value:
        return f"{question['text']} Press STOP to stop."
    if question is not None:
        # The message before a question is an outcome ("I missed the kiwi at the top.").
        return f"{message} {question['text']}" if message else str(question["text"])
    if motion is not None:
        return f"{motion.get('note', motion['text'])} Press STOP to stop."
    if ended is not None:
        return ended["text"]
    return ""


def researcher_rows(log: SessionLog) -> list[dict[str, Any]]:
    """Every decision so far, newest first: what the rule saw and used, and the person's reply."""
    rows = []
    for event in log.events("decision"):
        data = event.data
        base = f"bite-{data['bite']}/t-{data['timestep']}/{data['module']}"
        rows.append(
            {
                "seq": event.seq,
                "bite": data["bite"],
                "timestep": data["timestep"],
                "module": data["module"],
                "rule": data["rule"],
                "epsilon": data["epsilon"],
                "workload": float(data["workload"]),
                "queried": bool(data["queried"]),
                "answer": data["answer"],
                "reply": _reply(log, base) if data["queried"] else None,
                "candidates": _first_candidates(log, base, data.get("picked") or []),
                "confidences": [float(c) for c in data.get("confidences") or []],
                "quantities": {
                    name: float(value)
                    for name, value in data["quantities"].items()
                    if isinstance(value, int | float)
                },
            }
        )
    return rows[::-1]


def _reply(log: SessionLog, base: str) -> str | None:
    """The person's answer to ``base``: after "Something else", the food they then chose.

    None while they have not answered (or are still choosing among the pages of foods).
    """
    answer = log.find(f"{base}/answer")
    if answer is None or answer.data["value"] != SOMETHING_ELSE:
        return None if answer is None else str(answer.data["value"])
    for shown in itertools.count(1):
        page = log.find(f"{food_page_id(f'{base}/which', shown)}/answer")
        if page is None or page.data["value"] != MORE_FOODS:
            return None if page is None else str(page.data["value"])
    raise AssertionError("unreachable")


def _first_candidates(log: SessionLog, base: str, picked: list[int | None]) -> list[list[Any]]:
    """The model's ranked candidates in the first readable trial (m1: the bite's detection)."""
    model = log.find(f"{base}/model")
    readable = [a for a in (model.data["answers"] if model else []) if a.get("problem") is None]
    if not readable or not readable[0]["outputs"]:
        return []
    index = picked[0] if picked and picked[0] is not None else 0
    outputs = readable[0]["outputs"]
    chosen = outputs[index] if index < len(outputs) else outputs[0]
    return [[str(token), float(confidence)] for token, confidence in chosen[:3]]
