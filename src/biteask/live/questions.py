"""The questions a live session puts to the person, in plain words, and reading the replies.

Every question has a deterministic id made from the bite, the timestep and
what it is about (``bite-1/t-2/m1``), so a question shown again after a
restart is the same question, and its answer is kept once.

Answers are numbered (``1``, ``2``, …); three controls are always offered:
``s`` skips this food, ``d`` says the meal is done, ``q`` stops now.

>>> q = label_question("bite-1/t-1/m1", "strawberry", ("strawberry", "banana"))
>>> q.text
'Is this the strawberry?'
>>> [c.text for c in q.choices]
['Yes, it is the strawberry', 'No, it is the banana', 'Something else']
>>> parse_reply(q, "2"), parse_reply(q, " q "), parse_reply(q, "7")
('banana', 'stop', None)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

from biteask.foods import FoodCatalog
from biteask.robot.safety import GUARD_S
from biteask.spec import M2, Module


class Control(StrEnum):
    """What the person can always say instead of an answer."""

    STOP = "stop"
    SKIP = "skip"
    DONE = "done"


#: The key of each control and its words.
CONTROL_KEYS: dict[str, tuple[Control, str]] = {
    "s": (Control.SKIP, "Skip this food"),
    "d": (Control.DONE, "The meal is done"),
    "q": (Control.STOP, "Stop now"),
}
#: The value of "something else" on a food question (then the whole list is offered).
SOMETHING_ELSE = "other"


class QuestionKind(StrEnum):
    """What a question is about (the first three are the workload model's query types)."""

    LABEL = "label"
    ACTION = "action"
    CONFIRM = "confirm"
    #: Not a question about the food: "the model server is away, try again?".
    RETRY = "retry"
    #: The robot's motion was stopped (STOP, a lost page): go on, or go back and choose.
    STOPPED = "stopped"
    #: The person sets the pace: "Ready for the next bite?" (a page's auto-continue may answer).
    CONTINUE = "continue"
    #: The robot stayed out of reach while a goal may be active: try again, or end the meal.
    UNREACHABLE = "unreachable"


@dataclass(frozen=True)
class Choice:
    """One numbered answer: what is shown and the value it stands for."""

    text: str
    value: str


@dataclass(frozen=True)
class Question:
    """A question to the person: its id, kind, words, numbered choices and the controls."""

    id: str
    kind: QuestionKind
    text: str
    choices: tuple[Choice, ...]
    controls: tuple[str, ...] = field(default=tuple(CONTROL_KEYS))

    def as_dict(self) -> dict[str, Any]:
        """The question as the log keeps it."""
        return {
            "id": self.id,
            "kind": self.kind.value,
            "text": self.text,
            "choices": [{"text": c.text, "value": c.value} for c in self.choices],
            "controls": list(self.controls),
        }


@dataclass(frozen=True)
class Reply:
    """The person's reply: a choice's value or a control, how long it took, and how it came."""

    value: str
    latency_s: float
    modality: str

    @property
    def control(self) -> Control | None:
        """The control the reply is, if it is one."""
        return Control(self.value) if self.value in set(Control) else None


def question_id(bite: int, timestep: int, about: str) -> str:
    """The id of a question: bite and timestep (from 1) and what it is about.

    >>> question_id(2, 1, "m2")
    'bite-2/t-1/m2'
    """
    return f"bite-{bite}/t-{timestep}/{about}"


def label_question(qid: str, guess: str, plate: Sequence[str]) -> Question:
    """m1: "Is this the strawberry?": the robot's guess, the plate's other foods, something else."""
    others = [label for label in dict.fromkeys(plate) if label != guess]
    choices = (
        Choice(f"Yes, it is the {guess}", guess),
        *(Choice(f"No, it is the {label}", label) for label in others),
        Choice("Something else", SOMETHING_ELSE),
    )
    return Question(qid, QuestionKind.LABEL, f"Is this the {guess}?", choices)


#: Foods on one page of "Which food is it?": the number keys 1–8, and 9 is "More foods".
FOODS_PER_PAGE = 8
#: The value of "More foods" (the next page of foods; after the last, the first again).
MORE_FOODS = "more"


def food_pages(labels: Sequence[str]) -> int:
    """How many pages "Which food is it?" takes.

    >>> food_pages(["kiwi"] * 8), food_pages(["kiwi"] * 9), food_pages(["kiwi"] * 45)
    (1, 2, 6)
    """
    return max(1, -(-len(labels) // FOODS_PER_PAGE))


def plate_first(plate: Sequence[str], labels: Sequence[str]) -> list[str]:
    """The known foods with the plate's own first (in plate order), then the rest in order.

    A switch user's scan reaches the foods that are likely first: every food of a
    plate of up to eight is on the first page of "Which food is it?".

    >>> plate_first(["kiwi", "apple", "kiwi", "rock"], ["apple", "pear", "kiwi"])
    ['kiwi', 'apple', 'pear']
    """
    known = set(labels)
    first = [label for label in dict.fromkeys(plate) if label in known]
    return [*first, *(label for label in labels if label not in set(first))]


def other_food_question(qid: str, labels: Sequence[str], page: int = 1) -> Question:
    """After "something else": the foods the robot knows, eight to a page, then "More foods".

    A long list is paged so that a switch user's scan cycle stays short and
    every food has a number key. The last page's "More foods" goes back to the first.

    >>> q = other_food_question("x", [f"food {n}" for n in range(1, 11)], page=2)
    >>> [c.text for c in q.choices]
    ['food 9', 'food 10', 'More foods (page 1 of 2)']
    """
    pages = food_pages(labels)
    start = (page - 1) * FOODS_PER_PAGE
    choices = [Choice(label, label) for label in labels[start : start + FOODS_PER_PAGE]]
    if pages > 1:
        following = page % pages + 1
        choices.append(Choice(f"More foods (page {following} of {pages})", MORE_FOODS))
    return Question(qid, QuestionKind.LABEL, "Which food is it?", tuple(choices))


def food_page_id(qid: str, shown: int) -> str:
    """The id of the ``shown``-th page of foods asked under ``qid`` (the first keeps ``qid``).

    >>> food_page_id("bite-1/t-1/m1/which", 1), food_page_id("bite-1/t-1/m1/which", 3)
    ('bite-1/t-1/m1/which', 'bite-1/t-1/m1/which/page-3')
    """
    return qid if shown == 1 else f"{qid}/page-{shown}"


def _spoken_list(words: Sequence[str]) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " or " + words[-1]


def action_question(qid: str, food: str, choice: str, actions: Sequence[str]) -> Question:
    """m2: "Should I skewer, scoop or twirl the banana?", the robot's choice first.

    >>> action_question("x", "banana", "scoop", ("skewer", "scoop", "twirl")).text
    'Should I scoop, skewer or twirl the banana?'
    """
    ordered = [choice, *(a for a in actions if a != choice)]
    choices = (
        Choice(f"{ordered[0].capitalize()} it (my choice)", ordered[0]),
        *(Choice(f"{a.capitalize()} it", a) for a in ordered[1:]),
    )
    return Question(
        qid, QuestionKind.ACTION, f"Should I {_spoken_list(ordered)} the {food}?", choices
    )


def module_question(
    qid: str, module: Module, catalog: FoodCatalog, upstream: str, food: str, guess: str
) -> Question:
    """The question about a module after m1: m2's actions, or the module's own words.

    A module of a pipeline file is asked in the last line of its question
    (its upstream's answer filled in), about ``food``, with its answers as the
    choices, the robot's ``guess`` first.

    >>> from biteask.spec import QueryType
    >>> sizes = ("small", "medium", "large")
    >>> m3 = Module("m3", "bite size", QueryType.ACTION, space=lambda _: sizes, truth=str,
    ...     prompt=str, question=lambda up: f"Action: {up}\\nHow large a bite?")
    >>> q = module_question("x", m3, FoodCatalog(("skewer",), {}), "skewer", "banana", "small")
    >>> q.text, [c.text for c in q.choices]
    ('The banana: how large a bite?', ['Small (my choice)', 'Medium', 'Large'])
    """
    if module is M2:
        actions = catalog.actions
        return action_question(qid, upstream, guess or actions[0], actions)
    answers = module.space(catalog)
    lines = [line.strip() for line in module.question(upstream).splitlines() if line.strip()]
    asked = lines[-1] if lines else "Which one?"
    choice = guess or answers[0]
    ordered = [choice, *(a for a in answers if a != choice)]
    choices = (
        Choice(f"{ordered[0].capitalize()} (my choice)", ordered[0]),
        *(Choice(a.capitalize(), a) for a in ordered[1:]),
    )
    text = f"The {food}: {asked[:1].lower()}{asked[1:]}"
    return Question(qid, QuestionKind(module.query_type.value), text, choices)


def farewell_words(reason: str) -> str:
    """What the person is told when the meal ends (finished, done, stop)."""
    words = {
        "finished": "The plate is done. Enjoy!",
        Control.DONE.value: "The meal is done. Thank you!",
        Control.STOP.value: "Stopped. Everything so far is saved.",
    }
    return words.get(reason, "Stopped.")


#: How many misses, in words ("I missed it once.").
_TIMES = {1: "once", 2: "twice"}


def missed_reason(failures: int) -> str:
    """Why a question at a retry is asked: the misses so far ("" before any).

    >>> missed_reason(0), missed_reason(1), missed_reason(3)
    ('', 'I missed it once.', 'I missed it 3 times.')
    """
    if failures < 1:
        return ""
    return f"I missed it {_TIMES.get(failures, f'{failures} times')}."


def because(question: Question, reason: str) -> Question:
    """``question`` with its reason said first: "I missed it once. Which food is it?".

    >>> because(confirm_question("x", "kiwi"), "I missed it once.").text
    'I missed it once. Did I get it?'
    """
    if not reason:
        return question
    return replace(question, text=f"{reason} {question.text}")


def confirm_question(qid: str, food: str) -> Question:
    """After an attempt: "Did I get it?"."""
    choices = (Choice(f"Yes, you got the {food}", "yes"), Choice("No, try again", "no"))
    return Question(qid, QuestionKind.CONFIRM, "Did I get it?", choices)


def retry_question(qid: str, problem: str) -> Question:
    """Something went away (the model server, the robot): try again, or stop."""
    return Question(
        qid,
        QuestionKind.RETRY,
        f"{problem} Nothing is lost. Try again?",
        (Choice("Try again", "retry"),),
        controls=("q",),
    )


#: What the person is told when the robot stays out of reach (the page shows STOP with it).
UNREACHABLE_TEXT = "The robot cannot be reached. If it moves, use the robot's own emergency stop."


def unreachable_question(qid: str) -> Question:
    """The robot stayed out of reach: look again (it only cancels), or end the meal (``q``).

    >>> question = unreachable_question("x")
    >>> [c.value for c in question.choices], question.controls
    (['retry'], ('q',))
    """
    return Question(
        qid,
        QuestionKind.UNREACHABLE,
        UNREACHABLE_TEXT,
        (Choice("Look for the robot again", "retry"),),
        controls=("q",),
    )


#: The values of the choices of a stopped motion.
RESUME = "resume"
BACK = "back"
#: Seconds after a STOP in which no press is taken (a person's setting on the page; the
#: terminal's window): a panicked second press or a tremor must not move the robot again.
STOP_GUARD_S = GUARD_S


def stopped_question(qid: str, food: str, action: str) -> Question:
    """After STOP (or a lost page) cancelled the robot's motion: go back, or go on with it.

    Back, which moves nothing, comes first (the focus, the scan's start, key 1): a
    second press meant for STOP never lands on Resume.

    >>> [c.value for c in stopped_question("x", "banana", "skewer").choices]
    ['back', 'resume']
    """
    choices = (
        Choice("Back: I choose the food and how", BACK),
        Choice(f"Resume: {action} the {food}", RESUME),
    )
    return Question(qid, QuestionKind.STOPPED, "Stopped. The robot is not moving.", choices)


#: What a CONTINUE question says, by what came before it: (its words, its one choice). The
#: outcome itself ("I got the banana at the top.") is told just before, so it is not said twice.
CONTINUE_WORDS = {
    "got": ("Ready for the next bite?", "Next bite"),
    "missed": ("Ready for me to try again?", "Try again"),
    "gave_up": ("Ready for the next bite?", "Next bite"),
}
#: After a bite that was got or given up there is no food left to skip: done and stop only.
_NO_SKIP = ("d", "q")


def continue_question(qid: str, after: str) -> Question:
    """When the person sets the pace: one choice, go on (``after`` a key of CONTINUE_WORDS).

    >>> q = continue_question("bite-1/continue", "got")
    >>> q.text, q.controls
    ('Ready for the next bite?', ('d', 'q'))
    """
    text, choice = CONTINUE_WORDS[after]
    controls = tuple(CONTROL_KEYS) if after == "missed" else _NO_SKIP
    return Question(qid, QuestionKind.CONTINUE, text, (Choice(choice, "continue"),), controls)


#: Eight directions, clockwise from the top, for naming where an item lies on the plate.
DIRECTIONS = (
    "top",
    "top right",
    "right",
    "bottom right",
    "bottom",
    "bottom left",
    "left",
    "top left",
)


def place_on_plate(plate: Sequence[str] | None, target: str | None) -> str | None:
    """Where the ``target`` item lies on a drawn plate (the first at the top, then clockwise).

    None when the plate is not known (a photo without ground truth).

    >>> place_on_plate(["kiwi", "banana", "grape"], "banana"), place_on_plate(["kiwi"], "kiwi")
    ('at the bottom right', 'in the middle')
    """
    if not plate:
        return None
    items = list(plate)
    index = items.index(target) if target in items else 0
    if len(items) == 1:
        return "in the middle"
    return f"at the {DIRECTIONS[round(8 * index / len(items)) % 8]}"


def outcome_words(got: bool, food: str, where: str | None) -> str:
    """What the robot says after an attempt, naming the food and where it is.

    >>> outcome_words(False, "strawberry", "at the top left")
    'I missed the strawberry at the top left.'
    >>> outcome_words(True, "banana", None)
    'I got the banana.'
    """
    place = f" {where}" if where else ""
    return f"I {'got' if got else 'missed'} the {food}{place}."


def bite_words(food: str | None, where: str | None) -> str:
    """The bite's item as the robot names it: the food it went for and where it lies.

    >>> bite_words("kiwi", "at the top"), bite_words(None, "in the middle"), bite_words(None, None)
    ('the kiwi at the top', 'the food in the middle', 'this food')
    """
    if food is None and where is None:
        return "this food"
    return f"the {food or 'food'}{f' {where}' if where else ''}"


def gave_up_words(food: str | None, where: str | None, tries: int) -> str:
    """What the robot says when it gives a bite up, naming the food and where it is.

    >>> gave_up_words("strawberry", "at the top left", 5)
    'I could not get the strawberry at the top left in 5 tries.'
    >>> gave_up_words("kiwi", None, 1)
    'I could not get the kiwi in 1 try.'
    """
    return (
        f"I could not get {bite_words(food, where)} in {tries} {'try' if tries == 1 else 'tries'}."
    )


def skip_words(food: str | None, where: str | None) -> str:
    """What the robot says when the person skips a bite's food.

    >>> skip_words("banana", "at the top")
    'Skipping the banana at the top.'
    """
    return f"Skipping {bite_words(food, where)}."


def parse_reply(question: Question, text: str) -> str | None:
    """The value the typed ``text`` stands for, or None if it is not one of the offered keys."""
    key = text.strip().lower()
    if key in question.controls:
        return CONTROL_KEYS[key][0].value
    if key.isdigit() and 1 <= int(key) <= len(question.choices):
        return question.choices[int(key) - 1].value
    return None
